"""A system checked against its FMUs' model descriptions before any FMU is instantiated.

A wrongly wired system often *runs*: an input nobody drives stays at its start value (the
engine's ``T_em`` at 0 gives 0 rpm and exit 0), a binding of the wrong type or out of range
is ignored by some tools and applied by others.  `validate_system` finds, from the model
descriptions alone:

* connections whose ends are not an output / an input of the named component, that couple a
  component to itself, or join variables of different kinds (Integer -> Real excepted, as in
  SSP; an FMI 3 Float32 is a Real, its Int8 ... UInt64 Integers, a Binary joins only a
  Binary) or declared units, or that use an FMI 3 array or Clock variable;
* inputs that no connection drives (reported in `Validation.unconnected`, with their start
  value: left at their start value on purpose is legal, silently is not);
* parameter values (SSP bindings) for unknown variables, for variables that cannot be set
  before initialization, of the wrong type, not finite, outside the range of the variable's
  type (an fmi3Int8 holds -128 ... 127) or outside its [min, max].

Use::

    report = validate_system(system, {c.name: inspect_fmu(c.fmu) for c in system.components})
    report.raise_problems()            # ConfigurationError listing every problem on one line
    report.unconnected                 # ["Engine2.T_em (start 0 N.m)", ...]

The master calls it for every `System` it is given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import ConfigurationError
from .fmi3_arrays import scalar_variables, shape
from .fmi_types import KINDS, UNSUPPORTED, float_range_problem, integer_range_problem
from .system import ParameterValue, System


@dataclass
class Validation:
    """What `validate_system` found: problems (the system cannot run) and undriven inputs."""

    system: str
    problems: list[str] = field(default_factory=list)
    unconnected: list[str] = field(default_factory=list)
    """``component.input (start value unit)`` of every input no connection drives."""
    undriven: list[tuple[str, str]] = field(default_factory=list)
    """The same inputs as (component, variable)."""

    def raise_problems(self) -> None:
        if self.problems:
            more = len(self.problems)
            raise ConfigurationError(
                f"system {self.system!r}: {more} problem{'s' if more > 1 else ''}: "
                + "; ".join(self.problems)
            )


def _unit(variable: Any) -> str | None:
    if variable.unit:
        return variable.unit
    declared = getattr(variable, "declaredType", None)
    return getattr(declared, "unit", None) if declared is not None else None


def settable_before_initialization(variable: Any) -> bool:
    """SSP's rule: not constant, and a parameter, an input, or initial exact/approx; not an
    FMI 3 structural parameter (it is changed in Configuration Mode, which the master does
    not use: the array sizes stay those of the model description)."""
    return (
        variable.variability != "constant"
        and variable.causality != "structuralParameter"
        and (
            variable.causality in ("parameter", "input") or variable.initial in ("exact", "approx")
        )
    )


def check_value(variable: Any, value: ParameterValue, fmi_version: str = "2.0") -> str | None:
    """Why ``value`` cannot be given to ``variable`` (type, finiteness, [min, max]), or None."""
    kind = KINDS.get(variable.type)
    if kind == "Real":
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"is {variable.type}; got {value!r}"
        if not math.isfinite(value):
            return f"must be finite; got {value!r}"
        problem = float_range_problem(value, variable.type)
        if problem is not None:
            return f"is Float32: {problem}"
    elif kind == "Integer":
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            return f"is {variable.type}; got {value!r}"
        problem = integer_range_problem(value, variable.type, fmi_version)
        if problem is not None:
            return f"is {variable.type}: {problem}"
    elif kind == "Boolean":
        if not isinstance(value, bool | int) or value not in (0, 1):
            return f"is Boolean; got {value!r}"
        return None
    elif variable.type == "Binary":
        try:
            bytes.fromhex(str(value))
        except ValueError:
            return f"is Binary (hex text of its bytes); got {value!r}"
        return None
    else:
        return None
    low = float(variable.min) if variable.min is not None else -math.inf
    high = float(variable.max) if variable.max is not None else math.inf
    if not low <= value <= high:
        unit = _unit(variable)
        return f"= {value!r}{f' {unit}' if unit else ''} is outside its range [{low:g}, {high:g}]"
    return None


def unsupported(variable: Any) -> str | None:
    """Why the master cannot move values of ``variable`` (an FMI 3 array or Clock), or None."""
    if variable.type in UNSUPPORTED or variable.type not in KINDS:
        return f"is a {variable.type} variable, which this master does not support"
    if getattr(variable, "dimensions", None):
        if shape(variable) is None:
            return "is an array variable (FMI 3.0 Dimension) of unknown size"
        first = ",".join("1" for _ in variable.dimensions)
        return (
            f"is an array variable (FMI 3.0 Dimension): the master couples, records and sets "
            f"its elements ({variable.name}[{first}], ...)"
        )
    return None


def validate_system(system: System, descriptions: Mapping[str, Any]) -> Validation:
    """Check ``system`` against ``descriptions`` ({component: fmpy ModelDescription})."""
    report = Validation(system.name)
    variables = {name: scalar_variables(md) for name, md in descriptions.items()}
    versions = {name: md.fmiVersion for name, md in descriptions.items()}
    driven: set[tuple[str, str]] = set()
    for c in system.connections:
        src = variables.get(c.src, {}).get(c.src_var)
        dst = variables.get(c.dst, {}).get(c.dst_var)
        for end, var, v, kind in (
            (c.src, c.src_var, src, "output"),
            (c.dst, c.dst_var, dst, "input"),
        ):
            if v is None or v.causality != kind:
                names = [n for n, x in variables.get(end, {}).items() if x.causality == kind]
                report.problems.append(
                    f"connection {c}: {end}.{var} is not an {kind} of {end} "
                    f"({kind}s: {', '.join(names) or 'none'})"
                )
        if src is None or dst is None or src.causality != "output" or dst.causality != "input":
            continue
        driven.add((c.dst, c.dst_var))
        if c.src == c.dst:
            report.problems.append(f"connection {c}: connects {c.src} to its own input")
        ends = ((c.src, c.src_var, src), (c.dst, c.dst_var, dst))
        refused = [f"connection {c}: {e}.{n} {why}" for e, n, v in ends if (why := unsupported(v))]
        if refused:
            report.problems.extend(refused)
            continue
        # An Enumeration is an Integer, a Float32 a Real; a Binary joins only a Binary.
        kinds = (KINDS[src.type], KINDS[dst.type])
        if (src.type == "Binary") != (dst.type == "Binary") or (
            kinds[0] != kinds[1] and kinds != ("Integer", "Real")  # SSP's rule
        ):
            report.problems.append(
                f"connection {c}: {c.src}.{c.src_var} is {src.type} but {c.dst}.{c.dst_var} is "
                f"{dst.type}; connect equal types (or Integer to Real)"
            )
        if _unit(src) and _unit(dst) and _unit(src) != _unit(dst):
            report.problems.append(
                f"connection {c}: joins unit {_unit(src)!r} to unit {_unit(dst)!r}"
            )
    for component in system.components:
        own = variables.get(component.name, {})
        for name, v in own.items():
            if getattr(v, "dimensions", None):
                continue  # an FMI 3 array: its elements are the inputs
            if v.causality == "input" and (component.name, name) not in driven:
                unit = _unit(v)
                start = f"start {v.start}{f' {unit}' if unit else ''}"
                report.unconnected.append(f"{component.name}.{name} ({start})")
                report.undriven.append((component.name, name))
        for name, value in component.parameters.items():
            variable = own.get(name)
            if variable is None:
                report.problems.append(f"parameter {component.name}.{name}: no such variable")
            elif not settable_before_initialization(variable):
                report.problems.append(
                    f"parameter {component.name}.{name}: a {variable.causality} "
                    f"({variable.variability}) variable cannot be set"
                )
            elif why := unsupported(variable):
                report.problems.append(f"parameter {component.name}.{name} {why}")
            else:
                problem = check_value(variable, value, versions[component.name])
                if problem:
                    report.problems.append(f"parameter {component.name}.{name} {problem}")
    return report
