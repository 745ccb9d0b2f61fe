"""The five slaves as FMI 3.0 Co-Simulation classes on pythonfmu3 (``Fmi3Slave``).

The FMI 3 counterpart of ``fmi2.py``, on the same physics classes and the same shared
plumbing (``base.CrankSlave``): only the variable objects (Float64, Int32, Boolean), the
status enum and the step result differ. pythonfmu3's wrapper binary returns the status of
``do_step``'s ``Fmi3StepResult``, so a failed step is fmi3Error without a shim. Its other
calls cannot report an error (a Python exception becomes fmi3Fatal, which ends the
instance), so a bad parameter is logged with status error when initialization ends and the
first ``fmi3DoStep`` returns fmi3Error with the same message (docs/using-fmus.md).

The generated FMI 3 entry script of an FMU declares its class itself,
``class Battery(Fmi3Plumbing, physics.Battery, Fmi3Slave)``: pythonfmu3 finds the class by
reading that line (`slave_class` builds the same class in this process, for tests).
"""

from __future__ import annotations

from typing import Any

from pythonfmu3 import (
    Boolean,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3Slave,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
)

from ..spec import Var
from . import PHYSICS
from .base import CrankSlave

_TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean}


class Fmi3Plumbing:
    """The FMI 3.0 side of a slave: first in the MRO of ``(Fmi3Plumbing, physics, Fmi3Slave)``."""

    _status = Fmi3Status
    _experiment = DefaultExperiment

    def __init__(self: Any, **kwargs: Any) -> None:
        self._time = 0.0
        super().__init__(**kwargs)
        # FMI 3.0 asks for exactly one independent variable. Registered after the table's
        # variables, so that those keep the value references of the FMI 2 build.
        self.register_variable(
            Float64(
                "time",
                causality=Fmi3Causality.independent,
                variability=Fmi3Variability.continuous,
                description="Simulation time: the last communication point reached",
                getter=lambda: self._time,
            )
        )

    def do_step(self: Any, current_time: float, step_size: float) -> Fmi3StepResult:
        """The shared step; a failure is fmi3Error (its message is already logged)."""
        ok = super().do_step(current_time, step_size)
        if ok:
            self._time = current_time + step_size
        return Fmi3StepResult(status=Fmi3Status.ok if ok else Fmi3Status.error)

    def _get_fmu_state(self: Any) -> dict[str, Any]:
        # pythonfmu3 saves the registered variables; the time has no setter (it is not an
        # input), so it is saved under its attribute's name, which restores it as such.
        return {**super()._get_fmu_state(), "_time": self._time}

    def _register(self: Any, var: Var) -> None:
        getter, setter = self._accessors(var)
        kwargs: dict[str, Any] = {"description": var.description}
        if var.kind == "parameter":
            kwargs["causality"] = Fmi3Causality.parameter
            kwargs["variability"] = (
                Fmi3Variability.tunable if var.tunable else Fmi3Variability.fixed
            )
        elif var.kind == "input":
            kwargs["causality"] = Fmi3Causality.input
            kwargs["variability"] = Fmi3Variability.continuous
        else:
            kwargs["causality"] = (
                Fmi3Causality.output if var.kind == "output" else Fmi3Causality.local
            )
            # As in FMI 2.0: only floating-point variables may be continuous.
            kwargs["variability"] = (
                Fmi3Variability.continuous if var.type == "Real" else Fmi3Variability.discrete
            )
            kwargs["initial"] = Fmi3Initial.calculated
        self.register_variable(_TYPES[var.type](var.name, getter=getter, setter=setter, **kwargs))


def slave_class(physics: type[CrankSlave]) -> type:
    """The FMI 3.0 slave class of one FMU: its physics class on pythonfmu3."""
    return type(
        physics.__name__,
        (Fmi3Plumbing, physics, Fmi3Slave),
        {"__module__": __name__, "__doc__": physics.__doc__},
    )


SLAVES: dict[str, type] = {name: slave_class(cls) for name, cls in PHYSICS.items()}

__all__ = ["SLAVES", "Fmi3Plumbing", "slave_class"]
