"""Solvers for fixed-point problems x = F(x) over coupling values.

Two masters' problems have this form: an algebraic loop at a communication point (x = torn
connection values, F = set them, evaluate the loop, read the sources back) and the
strong-coupling iteration of a step (x = inputs held over the step, F = redo the step from the
saved FMU states and read the held values the end-of-step outputs imply).

Convergence is measured on the residual r = F(x) - x with the scaled max norm
max_i |r_i| / (atol + rtol·|x_i|) <= 1. Every solver returns the point it evaluated last, so the
FMUs are left exactly in the state that belongs to the returned x (their inputs hold x, their
outputs F(x)); nothing has to be re-evaluated after convergence.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Function = Callable[[np.ndarray], np.ndarray]

# Relative finite-difference step: sqrt(machine epsilon), the optimum for forward differences.
FD_STEP = float(np.sqrt(np.finfo(float).eps))


@dataclass(frozen=True)
class Tolerance:
    rtol: float
    atol: float

    def error(self, residual: np.ndarray, x: np.ndarray) -> float:
        """Scaled max norm of `residual`; <= 1 is converged.

        An exact zero residual counts as 0 even where atol + rtol·|x| is 0; NaN counts as
        infinitely wrong, so an FMU returning NaN can never look converged.
        """
        # A plain loop: coupling vectors are short, and numpy's per-call overhead would
        # dominate (this runs several times per communication step).
        atol, rtol = self.atol, self.rtol
        worst = 0.0
        for r, v in zip(residual.tolist(), x.tolist(), strict=True):
            magnitude = abs(r)
            if magnitude == 0.0:
                continue
            scale = atol + rtol * abs(v)
            ratio = magnitude / scale if scale > 0.0 else math.inf
            if math.isnan(ratio):
                return math.inf
            worst = max(worst, ratio)
        return worst


@dataclass
class Solution:
    x: np.ndarray  # the point evaluated last
    fx: np.ndarray  # F(x)
    iterations: int  # updates of x (0: the initial guess was good enough)
    evaluations: int  # calls of F, including finite differences
    error: float  # scaled residual at x
    converged: bool


def single_pass(function: Function, x0: np.ndarray, tol: Tolerance) -> Solution:
    """One evaluation, no iteration: the loop is closed with the previous values (lagged).

    `converged` reports honestly whether the lagged values happen to satisfy the loop; the
    master does not treat a miss as a failure, since not iterating was asked for.
    """
    fx = function(x0)
    error = tol.error(fx - x0, x0)
    return Solution(x0, fx, 0, 1, error, error <= 1.0)


def finite_difference_jacobian(function: Function, x: np.ndarray, fx: np.ndarray) -> np.ndarray:
    """Forward-difference Jacobian of the residual F(x) - x (n extra evaluations)."""
    n = x.size
    jacobian = np.empty((n, n))
    for j in range(n):
        delta = FD_STEP * max(abs(x[j]), 1.0)
        xj = x.copy()
        xj[j] += delta
        jacobian[:, j] = (function(xj) - fx) / delta
    jacobian -= np.eye(n)
    return jacobian


def newton(
    function: Function,
    x0: np.ndarray,
    tol: Tolerance,
    max_iterations: int,
    inverse: np.ndarray | None = None,
) -> tuple[Solution, np.ndarray | None]:
    """Newton on r(x) = F(x) - x with a finite-difference Jacobian, reused and updated.

    `inverse` is the inverted Jacobian left by the previous solve of the same loop. Each
    iteration corrects it with Broyden's rank-one update (for one iteration variable, the
    secant slope), so it tracks a loop whose gain drifts between communication points; it is
    recomputed by finite differences at the current point only when an iteration fails to
    halve the residual. The loops of a co-simulation change little between communication
    points, so most solves cost two or three evaluations instead of n + 2. A singular
    Jacobian is pseudo-inverted. Returns the solution and the inverse to reuse next time.
    """
    x = x0
    fx = function(x)
    evaluations = 1
    r = fx - x
    error = tol.error(r, x)
    iterations = 0
    while error > 1.0 and iterations < max_iterations:
        if inverse is None:
            jacobian = finite_difference_jacobian(function, x, fx)
            evaluations += x.size
            try:
                inverse = np.linalg.inv(jacobian)
            except np.linalg.LinAlgError:
                inverse = np.linalg.pinv(jacobian)
        x_new = x - inverse @ r
        fx = function(x_new)
        evaluations += 1
        iterations += 1
        r_new = fx - x_new
        error_new = tol.error(r_new, x_new)
        if error_new > 0.5 * error:
            inverse = None
        else:
            step, change = x_new - x, r_new - r
            h_change = inverse @ change
            denominator = float(step @ h_change)
            if denominator != 0.0:
                inverse = inverse + np.outer(step - h_change, step @ inverse) / denominator
        x, r, error = x_new, r_new, error_new
    return Solution(x, fx, iterations, evaluations, error, error <= 1.0), inverse


def fixed_point(
    function: Function, x0: np.ndarray, tol: Tolerance, max_iterations: int
) -> Solution:
    """Fixed-point iteration with Aitken's dynamic relaxation (Irons-Tuck form).

    x_{k+1} = x_k + w_k r_k, with w_0 = 1 and w_k = -w_{k-1} (r_{k-1}·Δr) / (Δr·Δr),
    Δr = r_k - r_{k-1}. On a torn loop with one iteration variable this is the secant method:
    exact in three evaluations for a linear loop, whatever its gain, where the plain iteration
    contracts only by the loop gain per pass (0.75 for the cranking system at standstill).
    """
    x = x0
    fx = function(x)
    evaluations = 1
    r = fx - x
    error = tol.error(r, x)
    iterations = 0
    omega = 1.0
    while error > 1.0 and iterations < max_iterations:
        x_new = x + omega * r
        fx = function(x_new)
        evaluations += 1
        iterations += 1
        r_new = fx - x_new
        dr = r_new - r
        denominator = float(dr @ dr)
        if denominator > 0.0:
            omega = -omega * float(r @ dr) / denominator
        x, r = x_new, r_new
        error = tol.error(r, x)
    return Solution(x, fx, iterations, evaluations, error, error <= 1.0)
