"""FMI 3.0 array variables as scalar elements, the only variables the master moves.

An FMI 3.0 variable with ``<Dimension>`` children holds several values under one value
reference (row-major, FMI 3.0 section 2.4.7.3). The master couples, records and sets scalars,
so each array appears as its elements, named as FMI 2.0 names scalarized arrays: ``y[2]``,
``A[1,3]`` (1-based). An element is a scalar variable in every respect the master looks at
(type, causality, variability, unit, start) with a value reference of its own outside the
32-bit range of real ones; the FMI 3 adapter (`fmi3_slave`) reads and writes the whole array
behind it. The array's name itself is refused where a scalar is needed, with its elements in
the message.

An array's size comes from each Dimension's ``start`` or from the start value of the
structural parameter it names (StateSpace: ``n = 3``); structural parameters cannot be
changed (that needs Configuration Mode), so the sizes are those of the model description.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

ELEMENT_VR_BASE = 2**32
"""Element value references start here: above every fmi3ValueReference (a uint32)."""


@dataclass(frozen=True)
class Element:
    """One element of an FMI 3.0 array variable, looking like a scalar variable."""

    name: str
    array: Any  # the fmpy ModelVariable with dimensions
    position: int  # row-major index into the array's values
    size: int  # number of values of the array
    valueReference: int  # the fmpy attribute name the master reads
    start: str | None

    dimensions = ()

    def __getattr__(self, attribute: str) -> Any:
        # type, causality, variability, initial, unit, declaredType, min, max, description
        if attribute == "array":  # not set yet (copying): no recursion
            raise AttributeError(attribute)
        return getattr(self.array, attribute)


def shape(variable: Any) -> tuple[int, ...] | None:
    """The sizes of an array variable's dimensions, or None where one is not known."""
    sizes = []
    for dimension in variable.dimensions:
        text = dimension.start
        if text is None and dimension.variable is not None:
            text = dimension.variable.start
        try:
            sizes.append(int(text))
        except (TypeError, ValueError):
            return None
    return tuple(sizes)


def elements(variable: Any, vrs: itertools.count) -> list[Element]:
    """The elements of `variable` (an array of known shape), drawing value references."""
    sizes = shape(variable)
    if sizes is None:
        return []
    size = math.prod(sizes)
    starts = str(variable.start).split() if variable.start is not None else []
    if len(starts) == 1 and size > 1:
        starts *= size  # one start value for every element
    result = []
    for position, index in enumerate(itertools.product(*(range(1, n + 1) for n in sizes))):
        name = f"{variable.name}[{','.join(map(str, index))}]"
        start = starts[position] if position < len(starts) else None
        result.append(Element(name, variable, position, size, next(vrs), start))
    return result


def scalar_variables(md: Any) -> dict[str, Any]:
    """Every variable of `md` by name, each array followed by its elements (FMI 2.0: the
    model variables as they are)."""
    variables: dict[str, Any] = {}
    vrs = itertools.count(ELEMENT_VR_BASE)
    for v in md.modelVariables:
        variables[v.name] = v
        if getattr(v, "dimensions", None):
            variables.update((e.name, e) for e in elements(v, vrs))
    return variables


def element_names(variable: Any, variables: dict[str, Any]) -> list[str]:
    """The names under which the master sees `variable`: its elements, or itself."""
    if not getattr(variable, "dimensions", None):
        return [variable.name]
    return [n for n, v in variables.items() if isinstance(v, Element) and v.array is variable]
