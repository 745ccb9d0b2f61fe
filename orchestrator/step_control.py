"""Adaptive communication steps by step doubling (needs canGetAndSetFMUstate).

One step h and two steps h/2 are taken from the same saved state (FMU states and the master's
own, a `Snapshot`); the difference on the Real coupling signals and the recorded Real signals,
scaled by atol + rtol·|y| (`MasterOptions.step_tolerance`), is the error estimate. The two half
steps are kept if it is <= 1, else the step is rejected and retried smaller. The next step is
h·safety·error^(-1/(coupling_order + 1)), limited by min_factor/max_factor and h_min/h_max; a
step an FMU discards is retried at half the size.
"""

from __future__ import annotations

import numpy as np

from .communication_point import worst_source
from .errors import FMUError
from .recording import Progress
from .run_state import free_states, rollback, snapshot
from .stepping import Stepping


class AdaptiveStepping(Stepping):
    """Advances a run with step-size control (see the module docstring)."""

    def advance(self, stop_time: float, progress: Progress | None) -> None:
        """Step to exactly `stop_time`, recording the midpoint and end of every kept step."""
        opts, state, slaves = self.options, self.state, self.plan.slaves
        step, recording = self.step.step, self.recording
        tol = opts.step_tolerance
        exponent = -1.0 / (opts.coupling_order + 1)
        while stop_time - state.t > 1e-3 * opts.h_min:
            t = state.t
            remaining = stop_time - t
            h = min(state.h, opts.h_max)
            if h >= remaining or remaining - h < opts.h_min:
                h = remaining if remaining <= opts.h_max else 0.5 * remaining
            t_new = stop_time if h == remaining else t + h
            shortened = h < min(state.h, opts.h_max)
            snap = snapshot(slaves, state)
            try:
                try:
                    step(t, t_new)
                    y_big, r_big = np.array(state.y), np.array(recording.read_record())
                    rollback(slaves, state, snap)
                    t_mid = t + 0.5 * (t_new - t)
                    step(t, t_mid)
                    row_mid = recording.read_row()
                    step(t_mid, t_new)
                except FMUError as e:
                    self.undo_discard(snap, e, h > opts.h_min)
                    state.counters["rejected_steps"] += 1
                    state.h = max(opts.h_min, 0.5 * h)
                    continue
                y_small = np.array(state.y)
                scale = np.maximum(np.abs(y_small), np.abs(y_big))
                error = tol.error((y_small - y_big).tolist(), scale.tolist())
                r = np.array(recording.read_record())
                if r.size:  # the recorded Real outputs, too (issue 11)
                    r_scale = np.maximum(np.abs(r), np.abs(r_big))
                    error = max(error, tol.error((r - r_big).tolist(), r_scale.tolist()))
                factor = (
                    opts.max_factor
                    if error == 0.0
                    else min(opts.max_factor, max(opts.min_factor, opts.safety * error**exponent))
                )
                if error <= 1.0 or h <= opts.h_min:
                    if error > 1.0:
                        state.not_converged(
                            "step size control",
                            error,
                            0,
                            f"h = h_min = {h:.3g} s; "
                            + worst_source(self.plan.graph, y_small - y_big, scale, tol),
                            opts.on_nonconvergence,
                        )
                    recording.recorder.append(t_mid, *row_mid)
                    state.counters["steps"] += 1
                    if progress is not None:
                        progress(t_mid, stop_time)
                    recording.accept(stop_time, progress)
                    if not (shortened and factor >= 1.0):
                        state.h = min(opts.h_max, max(opts.h_min, h * factor))
                else:
                    rollback(slaves, state, snap)
                    state.counters["rejected_steps"] += 1
                    state.h = max(opts.h_min, h * factor)
            finally:
                free_states(slaves, snap.states)
