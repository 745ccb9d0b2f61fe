"""Gauss–Newton to the floor of the SOC_0–R_00 valley, before the estimation core's closing.

**Why.**  A diagnosis's least squares was ``scipy.optimize.least_squares`` (trust-region
reflective, TRF) on central-difference Jacobians, 5 simulations per iteration (one trial
point, 4 for the Jacobian; t_0's column comes with the evaluation).  On the fleet's records
it took 30–67 simulations, 6–13 iterations, nearly every one accepted: the switch-on instant
t_0 ends at (or next to) its upper bound, a sample instant, and TRF keeps its iterates
strictly inside the bounds (Coleman–Li scaling, a step back from the bound), so it
approaches that bound geometrically and the SOC_0–R_00 steps shrink with it — the fit
creeps along the valley (fleet record T001 14 Oct: SOC_0 0.55 → 0.80 in steps of 0.03,
0.014, 0.074, 0.078, 0.034, 0.014, 0.008, 0.0002; benchmarks/README.md, issue 24).  The
Gauss–Newton step of the bounded linear problem min ‖r + J·δ‖ over the box (``lsq_linear``:
an active bound is held exactly, not approached) reached the same floor in 3 iterations
there (16 simulations), 3–5 on the six records of the 2 × 3 fleet (16–27).

**What.**  Iterate δ = argmin ‖r + J δ‖ within the bounds, J the same central difference
(``Evaluator.jacobian``, with the residuals' own t_0 column), and accept u + t·δ for the
first t of 1, ½, ¼ that lowers the cost.  Stop when the step's predicted decrease (of the
linear model) is below ``PREDICTED``·``tol`` of the cost (the point is not moved, and its
Jacobian is the closing's), when the accepted step lowered the cost by less than ``tol`` of
it or moved u by less than ``tol`` of |u| (scipy's ftol and xtol, the diagnosis's
``TOLERANCE``), when no t lowers it, or at the budget.  The estimation core's ``fit`` then
makes the closing at the end point (its central Jacobian, covariance, identifiability
verdict and Fit %) without taking a step of its own: the fit is still the core's, only the
path to its start is this loop; its simulations at that point are those the loop made
last, read again from the co-simulations kept per process (``estimation.residuals``).  No
trust region is needed for the diagnosis's problem: its start is the start grid's best
point (or the first window's fit), already in the right valley, and the step halving guards
the rest.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimation.optimiser import Evaluator
from estimation.space import ParameterSpace

HALVINGS = 3
"""Trial step lengths t = 1, ½, ¼ along a Gauss–Newton step before the loop stops there."""
PREDICTED = 0.1
"""A step whose predicted decrease is below this share of ``tol`` of the cost is not taken
(the loop ends where it is); a larger one is, and the loop then ends only if it gained less
than ``tol`` (as scipy's ftol ended TRF after such a step).  With the share 1 the loop stopped
before steps TRF took: on the fleet record T001 14 Oct its estimate ended 0.2σ from TRF's at
a higher cost (benchmarks/README.md, issue 24)."""
RSTEP = 1e-10
"""Relative distance from a bound at which the iterates are kept (scipy's
``make_strictly_feasible``, which ``least_squares`` applies to its start): the closing fit
then starts at the loop's last point itself, whose simulation and Jacobian it reads from
the co-simulations kept per process (``estimation.residuals``), not at one moved off the bound."""


def strictly_inside(u: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``u`` clipped to the bounds and, within ``RSTEP`` of one, moved to that distance from
    it, as scipy's ``least_squares`` moves a start (so that it leaves the result unchanged)."""
    u = np.clip(u, lower, upper)
    lo_gap, hi_gap = RSTEP * np.maximum(1, np.abs(lower)), RSTEP * np.maximum(1, np.abs(upper))
    near_lo = u - lower <= np.minimum(upper - u, lo_gap)
    near_hi = ~near_lo & (upper - u <= np.minimum(u - lower, hi_gap))
    u[near_lo] = (lower + lo_gap)[near_lo]
    u[near_hi] = (upper - hi_gap)[near_hi]
    return u


@dataclass(frozen=True)
class Descent:
    """Where the loop ended and what it cost."""

    u: np.ndarray
    cost: float
    nfev: int
    iterations: int
    failures: int
    too_stiff: int
    last_error: str | None
    reason: str
    """"predicted decrease below ftol", "ftol", "xtol", "no step length lowers the cost" (all
    at the floor to the loop's resolution) or "budget" (not converged)."""

    @property
    def converged(self) -> bool:
        return self.reason != "budget"


def gauss_newton(
    residuals: Any,
    space: ParameterSpace,
    u0: np.ndarray,
    *,
    fd_step: float,
    tol: float,
    max_nfev: int,
    executor: Executor | None = None,
) -> Descent:
    """Bounded Gauss–Newton on central-difference Jacobians from ``u0`` (module docstring)."""
    from scipy.optimize import lsq_linear

    lower, upper = space.bounds
    ev = Evaluator(residuals, executor)
    u = strictly_inside(np.asarray(u0, float), lower, upper)
    r = ev.one(u).r
    cost = 0.5 * float(r @ r)
    iterations, reason = 0, "budget"
    while ev.nfev + 2 * u.size <= max_nfev:
        J = ev.jacobian(u, lower, upper, fd_step, central=True)
        step = lsq_linear(J, -r, bounds=(lower - u, upper - u)).x
        if not cost - 0.5 * float(np.sum((r + J @ step) ** 2)) > PREDICTED * tol * cost:
            reason = "predicted decrease below ftol"
            break
        accepted = None
        for k in range(HALVINGS):
            trial = strictly_inside(u + 0.5**k * step, lower, upper)
            e = ev.one(trial)
            c = 0.5 * float(e.r @ e.r)
            if e.error is None and c < cost:
                accepted = trial, e.r, c
                break
        if accepted is None:
            reason = "no step length lowers the cost"
            break
        iterations += 1
        moved = float(np.linalg.norm(accepted[0] - u))
        gain = cost - accepted[2]
        u, r, cost = accepted
        if gain < tol * (cost + gain):
            reason = "ftol"
            break
        if moved < tol * (tol + float(np.linalg.norm(u))):
            reason = "xtol"
            break
    return Descent(u, cost, ev.nfev, iterations, ev.failures, ev.too_stiff, ev.last_error, reason)
