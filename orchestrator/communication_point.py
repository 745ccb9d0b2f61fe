"""The communication point: every coupled input made consistent with its source at time t.

Outputs with direct feedthrough are re-evaluated with the inputs of t, in the topological
order of the dependency graph (`Plan.operations`); algebraic loops are solved there (and at
initialization) by iterating their torn connection values with setReal/getReal (`loops`:
Newton on a reused finite-difference Jacobian, Aitken-accelerated fixed point, or one pass).
Then the Integer/Boolean/String connections are propagated, and the Real graph is evaluated
again if they changed an input. Afterwards every connected input equals its source output.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import ConvergenceError
from .graph import CouplingGraph
from .loops import Tolerance, fixed_point, newton, single_pass
from .options import MasterOptions
from .plan import GET, SET, Operations, Plan
from .run_state import RunState


def worst_source(
    graph: CouplingGraph, residual: Sequence[float], x: Sequence[float], tol: Tolerance
) -> str:
    """Name the coupling signal with the largest scaled residual (vectors over sources)."""
    s = int(np.argmax([tol.error([r], [v]) for r, v in zip(residual, x, strict=True)]))
    return f"largest on {'.'.join(graph.sources[s])}"


class CommunicationPoint:
    """Resolves the coupling of a `Plan` at the current time of a `RunState`."""

    def __init__(self, plan: Plan, state: RunState, options: MasterOptions) -> None:
        self.plan = plan
        self.state = state
        self.options = options

    def read_sources(self) -> None:
        """Read every coupled output into the state's source vector."""
        y = self.state.y
        for w in self.plan.wiring.values():
            if w.out_vrs:
                for i, v in zip(w.out_src, w.slave.get_real(w.reads), strict=False):
                    y[i] = v

    def resolve(self) -> None:
        """Make every coupled input consistent with its source at the current time.

        The Real graph first, then the typed connections (and the Real graph again if they
        changed an input). Expects the sources without feedthrough to be current in the
        state's `y` (read after the step or by `read_sources`).
        """
        self.execute(self.plan.operations)
        if self.plan.discrete and self.propagate_discrete():
            self.read_sources()
            self.execute(self.plan.operations)

    def propagate_discrete(self) -> bool:
        """Copy Integer/Boolean/String outputs to their inputs; True if any input changed.

        Repeated while values change (a discrete output may feed through from a discrete
        input), at most once per component plus one: a longer chain is a discrete loop.
        Values are only set when they differ from the last ones set (the memory is dropped
        whenever FMU states are loaded).
        """
        state = self.state
        links = self.plan.discrete
        passes = len(self.plan.slaves) + 1
        last = state.discrete_last or [None] * len(links)
        changed_any = False
        for _ in range(passes):
            changed = False
            for k, link in enumerate(links):
                value = link.src.get_values(link.src_kind, (link.src_vr,))[0]
                if link.dst_kind == "Real":
                    value = float(value)
                if state.discrete_last is None or last[k] != value:
                    link.dst.set_values(link.dst_kind, (link.dst_vr,), (value,))
                    last[k] = value
                    changed = True
            state.discrete_last = last
            if not changed:
                return changed_any
            changed_any = True
        raise ConvergenceError(
            f"typed (Integer/Boolean/String) connections still change after {passes}"
            f" passes at t = {state.t:.9g} s: a loop of discrete feedthrough",
            state.t,
            math.inf,
            passes,
        )

    def execute(self, operations: Operations) -> None:
        """Run a compiled schedule: set inputs from sources, read outputs, solve loops."""
        y = self.state.y
        for kind, slave, vrs, index in operations:
            if kind == SET:
                slave.set_real(vrs, [y[i] for i in index])
            elif kind == GET:
                values = slave.get_real(vrs)
                for position, i in index:
                    y[i] = values[position]
            else:
                self.solve_loop(index)

    def solve_loop(self, k: int) -> None:
        """Solve algebraic loop k on its torn connections (`MasterOptions.loop_solver`)."""
        plan = self.plan.loops[k]
        state = self.state
        y = state.y

        def evaluate(x: list[float]) -> list[float]:
            for slave, vrs, positions in plan.tear_sets:
                slave.set_real(vrs, [x[p] for p in positions])
            self.execute(plan.operations)
            return [y[i] for i in plan.tear_src]

        opts = self.options
        tol = opts.loop_tolerance
        held = state.held_inputs
        if held is not None and opts.loop_solver != "none":
            # After a step, iterate from the values the torn inputs held over it: the FMUs'
            # outputs already belong to them, so the first evaluation sends and reads nothing
            # up to the first component whose input changes (4 of 21 FMI calls per Model 2
            # step). The solution is the same within the loop tolerance; `used` is rebuilt
            # by every pass, so a restored run starts from the same values. Without
            # iterating ("none") the loop stays closed with the sources' current values.
            x0 = [held[c] for c in self.plan.graph.loops[k].tears]
        else:
            x0 = [y[i] for i in plan.tear_src]
        if opts.loop_solver == "newton":
            solution, inverse = newton(
                evaluate, x0, tol, opts.loop_max_iterations, state.jacobians.get(k)
            )
            if inverse is None:
                state.jacobians.pop(k, None)
            else:
                state.jacobians[k] = inverse
        elif opts.loop_solver == "fixed-point":
            solution = fixed_point(evaluate, x0, tol, opts.loop_max_iterations)
        else:
            solution = single_pass(evaluate, x0, tol)
        c = state.counters
        c["loop_solves"] += 1
        c["loop_iterations"] += solution.iterations
        c["loop_evaluations"] += solution.evaluations
        c["max_loop_iterations"] = max(c["max_loop_iterations"], solution.iterations)
        if opts.loop_solver != "none" and not solution.converged:
            self.loop_not_converged(k, solution.error, solution.iterations, solution.x, solution.fx)

    def loop_not_converged(
        self, k: int, error: float, iterations: int, x: Sequence[float], fx: Sequence[float]
    ) -> None:
        """`RunState.not_converged` for loop k, naming its torn connections and last values."""
        graph = self.plan.graph
        loop = graph.loops[k]
        tears = [str(graph.connections[i]) for i in loop.tears]
        detail = "; ".join(
            f"{name}: x = {xi:.9g}, F(x) = {fxi:.9g}"
            for name, xi, fxi in zip(tears, x, fx, strict=True)
        )
        self.state.not_converged(
            f"algebraic loop {loop.label}",
            error,
            iterations,
            detail,
            self.options.on_nonconvergence,
        )
