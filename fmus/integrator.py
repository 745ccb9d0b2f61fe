"""Embedded Runge-Kutta integration of a slave's states over one communication step.

Every slave integrates its own states inside ``doStep`` (MODEL.md §A) with the Dormand-Prince
5(4) pair and local error control, so the accuracy is set by the tolerances and not by the
communication step a master happens to choose:

* error estimate ``e = x5 - x4``, accepted when ``max_i |e_i| / (atol_i + rtol·max(|x_i|,
  |x_new_i|)) <= 1``;
* step update ``h·clip(0.9·err^(-1/5), 0.2, 5)``, and the last substep is shortened to land
  exactly on the communication point;
* the suggested substep is returned so the slave can keep it as (registered) state: a restored
  FMU state then reproduces the same substeps bit for bit.

Inputs are held constant over the communication step (FMI 2.0 CS without input derivatives),
so the right-hand side is autonomous within one call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

Vector = list[float]

# Dormand & Prince (1980) RK5(4)7M coefficients.
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
# Error weights: 5th-order minus embedded 4th-order solution.
_E1 = 71 / 57600
_E3 = -71 / 16695
_E4 = 71 / 1920
_E5 = -17253 / 339200
_E6 = 22 / 525
_E7 = -1 / 40
# The rows of the tableau as the stage sums use them.
_A2 = (_A21,)
_A3 = (_A31, _A32)
_A4 = (_A41, _A42, _A43)
_A5 = (_A51, _A52, _A53, _A54)
_A6 = (_A61, _A62, _A63, _A64, _A65)
_B = (_B1, _B3, _B4, _B5, _B6)

MAX_SUBSTEPS = 200_000
"""Per communication step; more means the state is diverging or the tolerance is unreachable."""


def _error_sum(k1: float, k3: float, k4: float, k5: float, k6: float, k7: float) -> float:
    """Σ_j E_j·k_j of one state: the local error estimate divided by the substep."""
    return _E1 * k1 + _E3 * k3 + _E4 * k4 + _E5 * k5 + _E6 * k6 + _E7 * k7


class IntegrationError(RuntimeError):
    """The embedded method could not meet its tolerance (step-size underflow or too many steps)."""


def _axpy(x: Vector, h: float, a: Sequence[float], k: Sequence[Vector]) -> Vector:
    """x + h·Σ_j a_j·k_j, written out for plain lists (no numpy inside an FMU).

    Summed term by term in the order of `a` as ``x_i + (h·a_1)·k_1,i + (h·a_2)·k_2,i + ...``;
    where the module is compiled (``integrator.pxd``) the locals are C doubles, and the same
    order of operations gives the same bits.
    """
    m = len(a)
    out = []
    s: float
    ki: float
    aj: float
    for i in range(len(x)):
        s = x[i]
        for j in range(m):
            aj = a[j]
            ki = k[j][i]
            s += (h * aj) * ki
        out.append(s)
    return out


def integrate(
    f: Callable[[Vector], Vector],
    x: Vector,
    duration: float,
    h_try: float,
    rtol: float,
    atol: Sequence[float],
    max_step: Callable[[Vector], float],
) -> tuple[Vector, float, int]:
    """Integrate dx/dt = f(x) over ``duration`` seconds starting from ``x``.

    ``h_try`` is the first substep to attempt (the last suggestion), ``max_step(x)`` bounds the
    substep (e.g. a crank-angle limit).  Returns ``(x_end, h_next, n_substeps)``.  Raises
    IntegrationError when the step size underflows, and ValueError from ``f`` propagates.
    """
    t = 0.0
    h_next = h_try
    n = 0
    h: float
    err: float
    e: float
    r: float
    scale: float
    factor: float
    k1 = f(x)
    while duration - t > 1e-15 * max(1.0, duration):
        h = min(h_next, max_step(x))
        last = h >= duration - t
        if last:
            h = duration - t
        k2 = f(_axpy(x, h, _A2, [k1]))
        k3 = f(_axpy(x, h, _A3, [k1, k2]))
        k4 = f(_axpy(x, h, _A4, [k1, k2, k3]))
        k5 = f(_axpy(x, h, _A5, [k1, k2, k3, k4]))
        k6 = f(_axpy(x, h, _A6, [k1, k2, k3, k4, k5]))
        x_new = _axpy(x, h, _B, [k1, k3, k4, k5, k6])
        k7 = f(x_new)
        err = 0.0
        for i in range(len(x)):
            e = h * _error_sum(k1[i], k3[i], k4[i], k5[i], k6[i], k7[i])
            scale = atol[i] + rtol * max(abs(x[i]), abs(x_new[i]))
            r = abs(e) / scale
            if not r <= err:  # also takes a NaN, which then fails the step below
                err = r
        if err != err:  # NaN: the right-hand side blew up inside this substep
            raise IntegrationError(
                f"the state diverged: non-finite error estimate at substep {n} (h = {h:.3g} s)"
            )
        factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err**-0.2))
        if err <= 1.0:
            t = duration if last else t + h
            x = x_new
            k1 = k7  # first-same-as-last
            if not last or factor < 1.0:
                h_next = h * factor
        else:
            h_next = h * factor
        n += 1
        if h_next < 1e-14 * max(1.0, duration) or n > MAX_SUBSTEPS:
            raise IntegrationError(
                f"step size underflow or too many substeps ({n}, h = {h_next:.3g} s)"
            )
    return x, h_next, n
