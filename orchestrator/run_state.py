"""The master's state between communication points, and how a step is rolled back.

`RunState` is what the stepping modules share and a checkpoint saves (with the FMU states):
the time and grid index, the coupling values at the last two communication points (for the
extrapolation), the loop solvers' inverse Jacobians, the counters and events of the run, and
the input table bound to it. A rejected or discarded step is undone with a `Snapshot`: the FMU
state handles plus the master's own state.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConvergenceError, ConvergenceWarning, FMUError
from .input_binding import InputPlan
from .inputs import InputTable
from .slave import Slave

COUPLING = -1
"""Key of the strong-coupling iteration's inverse Jacobian next to the loops' (0, 1, ...)."""


def zero_counters() -> dict[str, int]:
    return {
        "steps": 0,
        "rejected_steps": 0,
        "loop_solves": 0,
        "loop_iterations": 0,
        "loop_evaluations": 0,
        "max_loop_iterations": 0,
        "coupling_iterations": 0,
        "discarded_steps": 0,
    }


@dataclass
class RunState:
    """The current run's state (see the module docstring); `y` is indexed by source."""

    y: list[float]
    t: float = 0.0
    k: int = 0  # grid index of the next fixed step: t = start_time + k·step
    h: float = 0.0  # the step the step control tries next
    start_time: float = 0.0
    t_prev: float | None = None
    y_prev: list[float] | None = None
    counters: dict[str, int] = field(default_factory=zero_counters)
    events: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    jacobians: dict[int, np.ndarray] = field(default_factory=dict)
    # The inputs the components held over the step just taken (the pass), while its end
    # point is resolved: where the loop iterations start (`CommunicationPoint.solve_loop`).
    held_inputs: list[float] | None = None
    # The discrete values last set (`CommunicationPoint.propagate_discrete`); None after
    # FMU states were loaded.
    discrete_last: list[Any] | None = None
    inputs: tuple[InputPlan, ...] = ()  # the input table's columns per FMU and kind
    table: InputTable | None = None

    def not_converged(
        self, what: str, error: float, iterations: int, detail: str, action: str
    ) -> None:
        """A loop, coupling or step control that missed its tolerance: raise or warn.

        `action` is `MasterOptions.on_nonconvergence`; a warning is also kept as an event
        of the run summary.
        """
        message = (
            f"{what} did not converge at t = {self.t:.9g} s: scaled residual {error:.3g} "
            f"(<= 1 passes) after {iterations} iteration(s); {detail}"
        )
        if action == "raise":
            raise ConvergenceError(message, self.t, error, iterations)
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
        self.events.append(
            {
                "time": self.t,
                "what": what,
                "error": error,
                "iterations": iterations,
                "detail": detail,
            }
        )


@dataclass
class Snapshot:
    """What a rejected step is rolled back to: FMU state handles plus the master's state."""

    states: dict[str, Any]
    t: float
    y: list[float]
    t_prev: float | None
    y_prev: list[float] | None


def save_states(slaves: Mapping[str, Slave]) -> dict[str, Any]:
    return {name: s.get_state() for name, s in slaves.items()}


def load_states(slaves: Mapping[str, Slave], state: RunState, states: dict[str, Any]) -> None:
    state.discrete_last = None
    for name, fmu_state in states.items():
        slaves[name].set_state(fmu_state)


def free_states(slaves: Mapping[str, Slave], states: dict[str, Any]) -> None:
    for name, fmu_state in states.items():
        slaves[name].free_state(fmu_state)


def snapshot(slaves: Mapping[str, Slave], state: RunState) -> Snapshot:
    return Snapshot(
        save_states(slaves),
        state.t,
        list(state.y),
        state.t_prev,
        None if state.y_prev is None else list(state.y_prev),
    )


def rollback(slaves: Mapping[str, Slave], state: RunState, snap: Snapshot) -> None:
    load_states(slaves, state, snap.states)
    state.t = snap.t
    state.y = list(snap.y)
    state.t_prev = snap.t_prev
    state.y_prev = None if snap.y_prev is None else list(snap.y_prev)


def keeps_final_point(slaves: Mapping[str, Slave], state: RunState, e: FMUError) -> bool:
    """Whether a termination `e` leaves a final point to record (see `Master._end_run`).

    A single FMU ends where it stopped, if its fmi2LastSuccessfulTime lies inside the
    discarded step.
    """
    last = e.last_successful_time
    return (
        e.terminated
        and len(slaves) == 1
        and last is not None
        and state.t < last <= (e.step_end if e.step_end is not None else last)
    )
