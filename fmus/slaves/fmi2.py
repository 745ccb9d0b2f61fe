"""The five slaves as FMI 2.0 Co-Simulation classes on pythonfmu 0.7.0 (``Fmi2Slave``).

Everything FMI 2-specific of the slaves is here: the variable objects registered with
pythonfmu, its status enum, a fast ``get_real`` and pythonfmu 0.7.0's namespace workaround.
The plumbing that both FMI versions share (parameters, sub-stepping, state, errors) is
``base.CrankSlave``; ``fmi3.py`` is the same for FMI 3.0. ``SLAVES`` maps FMU name to its
class, for running a slave in this process (tests) and for the build, whose generated FMI 2
entry scripts import these classes.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Fmi2Slave, Integer, Real
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from ..spec import Var
from . import PHYSICS
from .base import CrankSlave

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}

_ENTRY_NAMESPACE_REFS: list[dict[str, Any]] = []
"""One reference to the FMU entry module's namespace per constructed instance.

pythonfmu 0.7.0's loader (``findClass`` in its wrapper binary) releases the entry module's
``__dict__``, a borrowed reference, once per ``fmi2Instantiate``.  Without a compensating
reference the namespace is freed after a few instances and the next instantiate crashes
(segfault inside ``PyEval_EvalCode``, seen with fmpy).  The generated entry script holds one
reference for the first instantiate; each constructor call (exactly once per instantiate, and
once per ``fmi2Reset``, which only adds a harmless extra reference) holds one for the next.
"""


class Fmi2Plumbing:
    """The FMI 2.0 side of a slave: first in the MRO of ``(Fmi2Plumbing, physics, Fmi2Slave)``."""

    _status = Fmi2Status
    _experiment = DefaultExperiment

    def __init__(self: Any, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._hold_entry_namespace()
        reals = [v for v in self.vars.values() if isinstance(v, Real)]
        self._real_names = {v.value_reference: v.name for v in reals}
        # Outputs and locals: read through `_output_getter`, which refreshes them first.
        computed = (Fmi2Causality.output, Fmi2Causality.local)
        self._computed = frozenset(v.value_reference for v in reals if v.causality in computed)

    def get_real(self: Any, vrs: list[int]) -> list[float]:
        """pythonfmu's ``get_real`` with the same effects in the same order, a third of its cost.

        A master reads outputs several times per step (≈ 19 values per Model 2 step), and
        pythonfmu's version looks up each variable object, checks its type and calls its
        getter closure: 1.6 µs for five outputs against 0.75 µs here (measured 18 Dec 2026).
        Outputs and locals are still refreshed first when stale (`_output_getter`); a
        value reference that is not Real goes to pythonfmu, which raises its TypeError.
        """
        names, computed = self._real_names, self._computed
        values = []
        for vr in vrs:
            name = names.get(vr)
            if name is None:
                return super().get_real(vrs)
            if self._outputs_dirty and vr in computed:
                self._guarded(self._refresh)
            values.append(float(getattr(self, name)))
        return values

    def _hold_entry_namespace(self: Any) -> None:
        """Compensate pythonfmu's extra release of the entry module's namespace (see above).

        The entry module is named in ``resources/slavemodule.txt``; outside an FMU (tests,
        the build) there is no such file and nothing needs holding.
        """
        try:
            name = Path(str(self.resources), "slavemodule.txt").read_text().strip()
        except (OSError, TypeError):
            return
        entry = sys.modules.get(name)
        if entry is not None:
            _ENTRY_NAMESPACE_REFS.append(vars(entry))

    def _register(self: Any, var: Var) -> None:
        getter, setter = self._accessors(var)
        kwargs: dict[str, Any] = {"description": var.description}
        if var.kind == "parameter":
            kwargs["causality"] = Fmi2Causality.parameter
            kwargs["variability"] = (
                Fmi2Variability.tunable if var.tunable else Fmi2Variability.fixed
            )
        elif var.kind == "input":
            kwargs["causality"] = Fmi2Causality.input
            kwargs["variability"] = Fmi2Variability.continuous
        else:
            kwargs["causality"] = (
                Fmi2Causality.output if var.kind == "output" else Fmi2Causality.local
            )
            # FMI 2.0: only Real variables may be continuous.
            kwargs["variability"] = (
                Fmi2Variability.continuous if var.type == "Real" else Fmi2Variability.discrete
            )
            kwargs["initial"] = Fmi2Initial.calculated
        self.register_variable(_TYPES[var.type](var.name, getter=getter, setter=setter, **kwargs))


def slave_class(physics: type[CrankSlave]) -> type:
    """The FMI 2.0 slave class of one FMU: its physics class on pythonfmu."""
    return type(
        physics.__name__,
        (Fmi2Plumbing, physics, Fmi2Slave),
        {"__module__": __name__, "__doc__": physics.__doc__},
    )


SLAVES: dict[str, type] = {name: slave_class(cls) for name, cls in PHYSICS.items()}
Battery = SLAVES["Battery"]
StarterMotor1 = SLAVES["StarterMotor1"]
StarterMotor2 = SLAVES["StarterMotor2"]
Engine1 = SLAVES["Engine1"]
Engine2 = SLAVES["Engine2"]

__all__ = ["SLAVES", "Battery", "Engine1", "Engine2", "StarterMotor1", "StarterMotor2"]
