"""Fixed communication steps: the grid start_time + k·h, compiled where it can be.

Steps land on the grid; an off-grid stop time adds a short last step, except with a fixed-step
FMU (canHandleVariableCommunicationStepSize = false), where the run ends on the last grid
point before it (and the summary's notes say so). The step is taken by the compiled module
(`compiled_step`) when the run uses only what it implements, else by the Python
`CommunicationStep`; with `retry_discards` a step an FMU discards is redone as two half steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .compiled_step import CompiledStep, reason
from .errors import FMUError
from .recording import Progress
from .run_state import free_states, snapshot
from .stepping import Stepping


@dataclass(eq=False)
class FixedStepping(Stepping):
    """Advances a run on the fixed grid of `step_size` (see the module docstring)."""

    step_size: float
    hot_path: str = field(init=False, default="python")  # which step the last run took
    _compiled: CompiledStep | None = field(init=False, default=None)  # built when first usable

    def advance(self, stop_time: float, progress: Progress | None) -> None:
        """Step to `stop_time` (see the module docstring)."""
        state, plan = self.state, self.plan
        why = reason(plan, state, self.options)
        self.hot_path = "compiled" if why is None else f"python: {why}"
        if why is None:
            if self._compiled is None:
                self._compiled = CompiledStep(
                    plan,
                    state,
                    self.options,
                    self.step_size,
                    self.recording.recorder,
                    self.step.point.loop_not_converged,
                )
            if not self._compiled.advance(stop_time, progress):
                state.notes.append(self.off_grid_note(stop_time))
            return
        h = self.step_size
        snap = 1e-9 * h
        while stop_time - state.t > snap:
            grid = state.start_time + state.k * h
            on_grid = grid - stop_time <= snap
            if not on_grid and self.plan.fixed_grid:
                state.notes.append(self.off_grid_note(stop_time))
                break
            t_new = stop_time if abs(grid - stop_time) <= snap or not on_grid else grid
            self.step_retrying(state.t, t_new)
            if on_grid:
                state.k += 1
            self.recording.accept(stop_time, progress)

    def off_grid_note(self, stop_time: float) -> str:
        return (
            f"stop time {stop_time:.9g} s is off the fixed-step grid (h = {self.step_size:g} s): "
            f"ended at {self.state.t:.9g} s, without a short last step"
        )

    def step_retrying(self, t: float, t_new: float) -> None:
        """The step, redone as two half steps after a discard if `retry_discards` allows it."""
        if not self.options.retry_discards:
            self.step.step(t, t_new)
            return
        slaves, state = self.plan.slaves, self.state
        snap = snapshot(slaves, state)
        try:
            try:
                self.step.step(t, t_new)
                return
            except FMUError as e:
                can_halve = not self.plan.fixed_grid and 0.5 * (t_new - t) >= self.options.h_min
                self.undo_discard(snap, e, can_halve)
        finally:
            free_states(slaves, snap.states)
        t_mid = t + 0.5 * (t_new - t)
        self.step_retrying(t, t_mid)
        self.step_retrying(t_mid, t_new)
