"""Solvers for fixed-point problems x = F(x) over coupling values.

Two masters' problems have this form: an algebraic loop at a communication point (x = torn
connection values, F = set them, evaluate the loop, read the sources back) and the
strong-coupling iteration of a step (x = inputs held over the step, F = redo the step from the
saved FMU states and read the held values the end-of-step outputs imply).

Convergence is measured on the residual r = F(x) - x with the scaled max norm
max_i |r_i| / (atol + rtol·|x_i|) <= 1. Every solver returns the point it evaluated last, so the
FMUs are left exactly in the state that belongs to the returned x (their inputs hold x, their
outputs F(x)); nothing has to be re-evaluated after convergence.

Vectors are Python lists of floats: they hold a few coupling values, and on such short vectors
numpy's per-operation overhead (about 1 µs) would cost more than the iteration's arithmetic,
at every communication point. Only the Jacobian's inversion uses numpy.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Vector = list[float]
Function = Callable[[Vector], Vector]

# Relative finite-difference step: sqrt(machine epsilon), the optimum for forward differences.
FD_STEP = float(np.sqrt(np.finfo(float).eps))


@dataclass(frozen=True)
class Tolerance:
    rtol: float
    atol: float

    def error(self, residual: Vector, x: Vector) -> float:
        """Scaled max norm of `residual`; <= 1 is converged.

        An exact zero residual counts as 0 even where atol + rtol·|x| is 0; NaN counts as
        infinitely wrong, so an FMU returning NaN can never look converged.
        """
        atol, rtol = self.atol, self.rtol
        worst = 0.0
        for r, v in zip(residual, x, strict=True):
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
    x: Vector  # the point evaluated last
    fx: Vector  # F(x)
    iterations: int  # updates of x (0: the initial guess was good enough)
    evaluations: int  # calls of F, including finite differences
    error: float  # scaled residual at x
    converged: bool

    @property
    def residual(self) -> Vector:
        return _sub(self.fx, self.x)


def single_pass(function: Function, x0: Vector, tol: Tolerance) -> Solution:
    """One evaluation, no iteration: the loop is closed with the previous values (lagged).

    `converged` reports honestly whether the lagged values happen to satisfy the loop; the
    master does not treat a miss as a failure, since not iterating was asked for.
    """
    fx = function(x0)
    error = tol.error(_sub(fx, x0), x0)
    return Solution(x0, fx, 0, 1, error, error <= 1.0)


def finite_difference_jacobian(function: Function, x: Vector, fx: Vector) -> np.ndarray:
    """Forward-difference Jacobian of the residual F(x) - x (n extra evaluations)."""
    n = len(x)
    jacobian = np.empty((n, n))
    for j in range(n):
        delta = FD_STEP * max(abs(x[j]), 1.0)
        xj = list(x)
        xj[j] += delta
        jacobian[:, j] = [(a - b) / delta for a, b in zip(function(xj), fx, strict=True)]
    jacobian -= np.eye(n)
    return jacobian


def newton(
    function: Function,
    x0: Vector,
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

    One iteration variable (the cranking loops) takes `_newton_scalar`: the same arithmetic
    on floats instead of one-element lists, so the same iterates bit for bit, at a third of
    the Python cost (the solve runs at every communication point).
    """
    if len(x0) == 1:
        return _newton_scalar(function, x0, tol, max_iterations, inverse)
    return _newton_vector(function, x0, tol, max_iterations, inverse)


def _newton_vector(
    function: Function,
    x0: Vector,
    tol: Tolerance,
    max_iterations: int,
    inverse: np.ndarray | None,
) -> tuple[Solution, np.ndarray | None]:
    """`newton` for any number of iteration variables (lists, rows of H as lists)."""
    x = x0
    fx = function(x)
    evaluations = 1
    r = _sub(fx, x)
    error = tol.error(r, x)
    iterations = 0
    H = None if inverse is None else inverse.tolist()
    while error > 1.0 and iterations < max_iterations:
        if H is None:
            jacobian = finite_difference_jacobian(function, x, fx)
            evaluations += len(x)
            try:
                H = np.linalg.inv(jacobian).tolist()
            except np.linalg.LinAlgError:
                H = np.linalg.pinv(jacobian).tolist()
        x_new = _sub(x, _matvec(H, r))
        fx = function(x_new)
        evaluations += 1
        iterations += 1
        r_new = _sub(fx, x_new)
        error_new = tol.error(r_new, x_new)
        if error_new > 0.5 * error:
            H = None
        else:  # H += (s - H·Δr)(sᵀ·H) / (sᵀ·H·Δr) with the step s and Δr = r_new - r
            step = _sub(x_new, x)
            h_change = _matvec(H, _sub(r_new, r))
            denominator = _dot(step, h_change)
            if denominator != 0.0:
                step_h = [_dot(step, column) for column in zip(*H, strict=True)]
                H = [
                    [h + (si - hci) / denominator * shj for h, shj in zip(row, step_h, strict=True)]
                    for row, si, hci in zip(H, step, h_change, strict=True)
                ]
        x, r, error = x_new, r_new, error_new
    return Solution(x, fx, iterations, evaluations, error, error <= 1.0), (
        None if H is None else np.array(H)
    )


def _newton_scalar(
    function: Function,
    x0: Vector,
    tol: Tolerance,
    max_iterations: int,
    inverse: np.ndarray | None,
) -> tuple[Solution, np.ndarray | None]:
    """`newton` for one iteration variable; every operation is the one `newton` does on n = 1.

    (`_dot` of one pair is 0 + a·b = a·b exactly, so the matrix products are plain products.)
    """
    x = x0[0]
    fx = function(x0)
    evaluations = 1
    r = fx[0] - x
    error = tol.error([r], [x])
    iterations = 0
    H = None if inverse is None else float(inverse[0, 0])
    while error > 1.0 and iterations < max_iterations:
        if H is None:
            jacobian = finite_difference_jacobian(function, [x], fx)
            evaluations += 1
            try:
                H = float(np.linalg.inv(jacobian)[0, 0])
            except np.linalg.LinAlgError:
                H = float(np.linalg.pinv(jacobian)[0, 0])
        x_new = x - H * r
        fx = function([x_new])
        evaluations += 1
        iterations += 1
        r_new = fx[0] - x_new
        error_new = tol.error([r_new], [x_new])
        if error_new > 0.5 * error:
            H = None
        else:  # Broyden's update of `newton` on 1 x 1: the secant slope
            step = x_new - x
            h_change = H * (r_new - r)
            denominator = step * h_change
            if denominator != 0.0:
                H = H + (step - h_change) / denominator * (step * H)
        x, r, error = x_new, r_new, error_new
    return Solution([x], fx, iterations, evaluations, error, error <= 1.0), (
        None if H is None else np.array([[H]])
    )


def fixed_point(function: Function, x0: Vector, tol: Tolerance, max_iterations: int) -> Solution:
    """Fixed-point iteration with Aitken's dynamic relaxation (Irons-Tuck form).

    x_{k+1} = x_k + w_k r_k, with w_0 = 1 and w_k = -w_{k-1} (r_{k-1}·Δr) / (Δr·Δr),
    Δr = r_k - r_{k-1}. On a torn loop with one iteration variable this is the secant method:
    exact in three evaluations for a linear loop, whatever its gain, where the plain iteration
    contracts only by the loop gain per pass (0.75 for the cranking system at standstill).
    """
    x = x0
    fx = function(x)
    evaluations = 1
    r = _sub(fx, x)
    error = tol.error(r, x)
    iterations = 0
    omega = 1.0
    while error > 1.0 and iterations < max_iterations:
        x_new = [xi + omega * ri for xi, ri in zip(x, r, strict=True)]
        fx = function(x_new)
        evaluations += 1
        iterations += 1
        r_new = _sub(fx, x_new)
        dr = _sub(r_new, r)
        denominator = _dot(dr, dr)
        if denominator > 0.0:
            omega = -omega * _dot(r, dr) / denominator
        x, r = x_new, r_new
        error = tol.error(r, x)
    return Solution(x, fx, iterations, evaluations, error, error <= 1.0)


def _sub(a: Vector, b: Vector) -> Vector:
    return list(map(operator.sub, a, b))


def _dot(a: Vector, b: Vector) -> float:
    return sum(map(operator.mul, a, b))


def _matvec(matrix: list[Vector], v: Vector) -> Vector:
    return [_dot(row, v) for row in matrix]
