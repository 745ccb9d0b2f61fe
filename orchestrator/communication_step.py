"""One communication step from t to t + h: the pass, strong coupling, the point t + h.

1. The pass. Every component gets its connected inputs, held constant over the step, and does
   fmi2DoStep(t, h). Jacobi steps all components with predicted inputs (extrapolated from
   the communication points t and before); Gauss-Seidel steps them one after the other in
   `Plan.order`, and a component stepped later uses the end-of-step outputs of those already
   stepped. With `extrapolation=1` every held value represents the step midpoint t + h/2
   (linear extrapolation of the last two points, or for Gauss-Seidel the mean of the start and
   end values of a component already stepped); with 0 it is the start value (extrapolated)
   or the end value (already stepped). With strong coupling the step is then repeated from
   the saved FMU states until the held values agree with the ones the resolved end-of-step
   values imply (Newton with a reused finite-difference Jacobian, or Aitken-accelerated fixed
   point; see `CommunicationStep.couple`).
2. The communication point t + h (`communication_point`): feedthrough re-evaluated, loops
   solved; afterwards every connected input equals its source output at t + h.

Fixed-step runs normally take the same step compiled (`compiled_step`, `_step.pyx`, bit for
bit); this Python step is its reference and the fallback for everything it does not cover.
"""

from __future__ import annotations

from typing import Any

from .communication_point import CommunicationPoint, worst_source
from .input_binding import apply_inputs
from .loops import fixed_point, newton
from .options import MasterOptions
from .plan import Plan, Wiring
from .run_state import COUPLING, RunState, free_states, load_states, save_states


class CommunicationStep:
    """Steps a `Plan`'s components from the `RunState`'s time (see the module docstring)."""

    def __init__(
        self, plan: Plan, state: RunState, options: MasterOptions, point: CommunicationPoint
    ) -> None:
        self.plan = plan
        self.state = state
        self.options = options
        self.point = point

    def step(self, t: float, t_new: float) -> None:
        """Pass (plus strong coupling) from t to t_new, resolving the point t_new."""
        state, point, slaves = self.state, self.point, self.plan.slaves
        h = t_new - t
        at_point = self.options.input_timing == "point"
        if state.inputs and not at_point:  # the table's values of t, after t was recorded
            apply_inputs(state.inputs, state.table, t)
            point.read_sources()
            point.resolve()
        y0 = state.y  # not modified below: the pass makes a new list
        held = self.predict(h)
        saved = save_states(slaves) if self.options.strong_coupling else None
        try:
            y_end, used = self.run_pass(t, h, y0, held, self.plan.stages)
            state.t = t_new
            state.y = y_end  # fresh end-of-step values; the resolution re-reads what feeds through
            if state.inputs and at_point:
                apply_inputs(state.inputs, state.table, t_new)
                point.read_sources()
            state.held_inputs = used
            try:
                point.resolve()
            finally:
                state.held_inputs = None
            if saved is not None:
                self.couple(t, t_new, y0, used, saved)
        finally:
            if saved is not None:
                free_states(slaves, saved)
        state.t_prev, state.y_prev = t, y0

    def predict(self, h: float) -> list[float]:
        """Held value of every source for components not yet stepped (see module docstring)."""
        state = self.state
        if self.options.extrapolation == 0 or state.y_prev is None:
            return list(state.y)
        factor = 0.5 * h / (state.t - state.t_prev)
        return [y + (y - y_prev) * factor for y, y_prev in zip(state.y, state.y_prev, strict=True)]

    def hold(self, y0: list[float], y_end: list[float]) -> list[float]:
        """Held value implied by a source already stepped: end value, or step midpoint."""
        if self.options.extrapolation == 0:
            return y_end
        return [0.5 * (a + b) for a, b in zip(y0, y_end, strict=True)]

    def run_pass(
        self,
        t: float,
        h: float,
        y0: list[float],
        held: list[float],
        stages: tuple[tuple[Wiring, ...], ...],
    ) -> tuple[list[float], list[float]]:
        """Step every component once; returns end-of-step sources and the inputs each used.

        `held` is updated in place with the held values of the sources already stepped.
        """
        state = self.state
        y_end = list(y0)  # every source is overwritten below
        used = [0.0] * len(self.plan.graph.connections)
        midpoint = self.options.extrapolation == 1
        if state.inputs and self.options.extrapolation == 1:
            apply_inputs(state.inputs, state.table, t + 0.5 * h, midpoint=True)
        for stage in stages:
            for w in stage:
                if w.in_vrs:
                    u = [held[i] for i in w.in_src]
                    for c, v in zip(w.in_conn, u, strict=True):
                        used[c] = v
                    w.slave.set_real(w.in_vrs, u)
            for w in stage:
                w.slave.do_step(t, h)
                if w.out_vrs:
                    values = w.slave.get_real(w.reads)
                    for i, v in zip(w.out_src, values, strict=False):  # reads: outputs first
                        y_end[i] = v
            if len(stages) > 1:
                for w in stage:
                    for i in w.out_src:
                        held[i] = 0.5 * (y0[i] + y_end[i]) if midpoint else y_end[i]
        return y_end, used

    def couple(
        self, t: float, t_new: float, y0: list[float], used: list[float], saved: dict[str, Any]
    ) -> None:
        """Strong coupling: iterate the held inputs of the step to self-consistency.

        The fixed point is held = hold(y0, y(t_new)), where y(t_new) are the *resolved*
        coupling values at the end of the step (feedthrough outputs re-evaluated with the end
        inputs, loops solved), not the raw end-of-step outputs, which a feedthrough FMU
        computes from its held input. So order 0 converges to implicit-Euler coupling and
        order 1 to trapezoidal coupling (second order). The last evaluation leaves the FMUs
        resolved at t_new.
        """
        state, point = self.state, self.point
        tol = self.options.coupling_tolerance
        target = self.hold(y0, state.y)
        expected = [target[i] for i in self.plan.src_of]
        if tol.error([e - u for e, u in zip(expected, used, strict=True)], expected) <= 1.0:
            return
        h = t_new - t

        def redo(held: list[float]) -> list[float]:
            load_states(self.plan.slaves, state, saved)
            state.t = t
            state.y = self.run_pass(t, h, y0, list(held), self.plan.jacobi_stages)[0]
            state.t = t_new
            if state.inputs and self.options.input_timing == "point":
                apply_inputs(state.inputs, state.table, t_new)
                point.read_sources()
            point.resolve()
            return self.hold(y0, state.y)

        limit = self.options.coupling_max_iterations
        if self.options.coupling_solver == "newton":
            solution, inverse = newton(redo, target, tol, limit, state.jacobians.get(COUPLING))
            if inverse is None:
                state.jacobians.pop(COUPLING, None)
            else:
                state.jacobians[COUPLING] = inverse
        else:
            solution = fixed_point(redo, target, tol, limit)
        state.counters["coupling_iterations"] += solution.evaluations
        if not solution.converged:
            state.not_converged(
                f"strong coupling of the step from t = {t:.9g} s",
                solution.error,
                solution.iterations,
                worst_source(self.plan.graph, solution.residual, solution.x, tol),
                self.options.on_nonconvergence,
            )
