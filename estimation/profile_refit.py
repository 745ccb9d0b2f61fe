"""Refits along a profile: one coordinate held at offsets from an estimate, the others refitted.

A profile likelihood (SSR minimised over the other parameters with one held) is what tests a
parameter beyond the Jacobian's paraboloid: the diagnosis's profile intervals of SOC_0 and
R_00 (``diagnosis.profile``) and the estimation stage's profile check of the parameters its
verdict calls determined (``estimation.profile_check``) both run their refits here.

Each ``Chain`` is one side of one profile, an independent task for the stage's or the
diagnosis's executor: warm-started Gauss–Newton refits on a secant (Broyden) Jacobian that
starts as the fit's own (``refit_chain``; why, and the simulations it saves over the forward
differences of ``scipy.optimize.least_squares``, in its docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

STRAIGHT_TOL = 0.05
"""A side of a profile counts as straight when its rise from the estimate at 2σ is 4 times
that at 1σ (a parabola's) to within this share: its signed root √D then bends by at most
2.5 % of √D(1σ) between 1σ and 2σ, and the crossing at k ≈ 2–2.3 (the coverage factor) is
extrapolated from the 1σ and 2σ points with an error below 0.01σ for a quadratic bend (one
of that size moves √D at 2.2σ by 0.24 of it), so the 3σ refit is not made.  A curved side
(the diagnosis's flat lower SOC side: rise ratio 5.0) keeps it.  Twice this tolerance let the
closed-form valley of tests/test_diagnosis_profile.py (rise ratio 3.67, which bends more
beyond 2σ) skip its 3σ point and moved its interval end by 0.08σ."""
REFIT_NFEV = 12
REFIT_TOL = 1e-5
"""The refits must resolve the profile to a small fraction of one unit of D (1e-5 of SSR ≈
0.02 in D at N ≈ 1000): tighter than the main fit's 1e-4."""
DAMPING = 1e-3
"""λ of a damped chain's first step (``Chain.damped``), relative to the columns' squared norms."""
TRUSTED_STEP = 0.5
"""A Gauss–Newton step with the secant Jacobian is trusted when its SSR decrease is at least
this share of the one it predicted; else the Jacobian is measured anew before the refit may
stop (``refit_chain``)."""


@dataclass(frozen=True)
class Chain:
    """One side of one profile: the residuals, the estimate, which coordinate is held."""

    res: Any
    u_hat: np.ndarray
    r_hat: np.ndarray
    """The residuals at the estimate."""
    jac: np.ndarray | None
    """The fit's Jacobian at the estimate (scaled space, every coordinate): the refits'
    first secant Jacobian (None: measured at the first point)."""
    k: int
    offsets: tuple[float, ...]
    """Signed offsets of u_k from û_k, outward."""
    slope: np.ndarray
    """du/du_k along the valley's linear direction (1 at k)."""
    lower: np.ndarray
    upper: np.ndarray
    fd_step: float
    iterations: int = REFIT_NFEV
    """Most Gauss–Newton iterations per offset (each one simulation, or one per free
    coordinate where the Jacobian is measured anew)."""
    stop_below: float | None = None
    """An SSR at which a refit may end at once (the profile check's tolerance: once a point
    below it is found, the side is flat whatever the refit's minimum; None: to the end)."""
    give_up_above: float | None = None
    """An SSR above which a refit ends once the Gauss–Newton model of a freshly measured
    Jacobian puts its floor, ‖r‖² − ‖P_J r‖², higher still (the profile check: a side that
    cannot come down to the tolerance; None: never)."""
    tol: float = REFIT_TOL
    """A refit ends once a step lowers the SSR by less than this share of it (or is predicted
    to): the resolution of the profile, ``REFIT_TOL`` unless the caller sets it from what it
    reads off the profile (the diagnosis: ``diagnosis.profile.REFIT_D``)."""
    damped: bool = False
    """Levenberg–Marquardt steps: min ‖J_f·s + r‖² + λ‖D·s‖² (D the columns' norms), λ
    raised tenfold after a step that fails or raises the SSR and lowered tenfold after one
    that lowers it (``DAMPING``).  For refits of many coordinates some of which the data
    hardly see (the estimation stage's friction constants, singular values 10⁻⁶ of the
    largest): an undamped step along such a direction lands on a bound.  Off (plain
    Gauss–Newton) for the diagnosis's two or three well-seen coordinates."""


def secant(
    J: np.ndarray, du: np.ndarray, dr: np.ndarray, known: dict[int, np.ndarray] | None = None
) -> None:
    """Broyden's rank-one update of ``J`` in place, so that J·du = dr (the step just made).

    ``known``: columns the residuals gave with the new point's evaluation (t_0's,
    ``CrankingResiduals``): they replace J's, and the update spreads the step's misfit over
    the other columns only.  Measured on the six records of the 2 × 3 fleet: 120 profile
    simulations against 129 with the known columns used only where the Jacobian is measured
    anew (benchmarks/README.md, issue 24)."""
    rest = np.ones(du.size, bool)
    for j, col in (known or {}).items():
        J[:, j] = col
        rest[j] = False
    d = np.where(rest, du, 0.0)
    n2 = float(d @ d)
    if n2 > 0.0:
        J += np.outer(dr - J @ du, d / n2)


def straight(ssr: list[float], ssr_hat: float) -> bool:
    """Whether a side's rises at 1σ and 2σ are a parabola's (``STRAIGHT_TOL``)."""
    q1, q2 = ssr[0] - ssr_hat, ssr[1] - ssr_hat
    return q1 > 0.0 and abs(q2 / (4.0 * q1) - 1.0) <= STRAIGHT_TOL


def refit_chain(chain: Chain) -> tuple[list[tuple[np.ndarray, float | None]], int]:
    """(u, SSR) at each offset of ``chain`` (SSR None where a simulation failed: the chain
    stops there, further out it fails too — a battery that runs empty) and the number of
    simulations.

    Each refit is a Gauss–Newton least squares of the free coordinates with u_k held, on a
    secant (Broyden) Jacobian: it starts as the fit's own at the estimate and is updated by
    every simulation of the chain, so a step costs one simulation, not one per coordinate
    more (the forward differences of ``scipy.optimize.least_squares``, which also measured
    a Jacobian after the last step that nothing used: 58 simulations for the six refits of a
    fleet record, 1 kHz speed).  Where a secant step falls short of what it predicted
    (``TRUSTED_STEP``) or raises the SSR, the free columns are measured by forward
    differences before the refit may end, so it ends at a minimum of the true profile
    (to ``Chain.tol``), not of the secant model."""
    from scipy.optimize import lsq_linear

    k, h = chain.k, chain.fd_step
    free = np.array([j for j in range(chain.u_hat.size) if j != k], int)
    lo, hi = chain.lower, chain.upper
    J = np.zeros((chain.r_hat.size, chain.u_hat.size)) if chain.jac is None else chain.jac.copy()
    count = 0
    last = [chain.u_hat, chain.r_hat]  # the last point simulated and its residuals
    known: dict[int, np.ndarray] = {}  # the residuals' own columns at the current point u

    def evaluate(u: np.ndarray) -> Any:
        nonlocal count
        count += 1
        ev = chain.res.evaluate(u.copy())
        if ev.error is None:
            secant(J, u - last[0], ev.r - last[1], ev.columns)
            last[:] = [u.copy(), ev.r]
        return ev

    def measure_free(u: np.ndarray, r: np.ndarray) -> bool:
        """Forward differences of the free columns at u; False where a simulation fails."""
        for j in free:
            if j in known:
                continue
            step = h if u[j] + h <= hi[j] else -h
            v = u.copy()
            v[j] += step
            ev = evaluate(v)
            if ev.error is not None:
                return False
            J[:, j] = (ev.r - r) / step
        for j, col in known.items():  # t_0's, from the simulation at u itself
            J[:, j] = col
        last[:] = [u.copy(), r]
        return True

    def hopeless(r: np.ndarray) -> bool:
        """Whether the linear model of the measured J puts the floor above give_up_above."""
        if chain.give_up_above is None:
            return False
        basis, sv, _ = np.linalg.svd(J[:, free], full_matrices=False)
        seen = basis[:, sv > 1e-9 * (sv[0] if sv.size and sv[0] > 0 else 1.0)]
        return float(r @ r) - float(np.sum((seen.T @ r) ** 2)) > chain.give_up_above

    out: list[tuple[np.ndarray, float | None]] = []
    ssr_hat = float(chain.r_hat @ chain.r_hat)
    prev, prev_off = chain.u_hat, 0.0
    for off in chain.offsets:
        if len(out) == 2 and straight([s for _, s in out], ssr_hat):
            break
        u_k = chain.u_hat[k] + off
        if not lo[k] <= u_k <= hi[k]:
            break
        u = np.clip(prev + chain.slope * (off - prev_off), lo, hi)
        u[k] = u_k
        ev = evaluate(u)
        if ev.error is not None:
            out.append((u, None))
            break
        r, ssr = ev.r, float(ev.r @ ev.r)
        known = ev.columns or {}
        fresh = False  # whether J's free columns were measured at u
        lam = DAMPING if chain.damped else 0.0
        below = chain.stop_below if chain.stop_below is not None else -math.inf
        for _ in range(chain.iterations if free.size and ssr >= below else 0):
            Jf = J[:, free]
            # the Gauss–Newton step within the bounds (t_0's are a few samples wide)
            box = (lo[free] - u[free], hi[free] - u[free])
            if lam > 0.0:
                D = np.diag(np.sqrt(lam) * np.maximum(np.linalg.norm(Jf, axis=0), 1e-300))
                step = lsq_linear(np.vstack([Jf, D]), np.concatenate([-r, np.zeros(free.size)]),
                                  bounds=box).x  # fmt: skip
            else:
                step = lsq_linear(Jf, -r, bounds=box).x
            trial = u.copy()
            trial[free] = np.clip(u[free] + step, lo[free], hi[free])
            moved = trial[free] - u[free]
            predicted = ssr - float(np.sum((r + Jf @ moved) ** 2))
            small = np.linalg.norm(moved) <= REFIT_TOL * (REFIT_TOL + np.linalg.norm(u[free]))
            if small or predicted <= 0.1 * chain.tol * ssr:  # not worth a simulation
                if fresh or not measure_free(u, r) or hopeless(r):
                    break
                fresh = True
                continue
            ev_t = evaluate(trial)  # (its secant update corrects J along the step)
            if ev_t.error is not None:  # the point before it stands
                if chain.damped:  # a shorter step may simulate
                    lam = max(10.0 * lam, DAMPING)
                    continue
                break
            ssr_t = float(ev_t.r @ ev_t.r)
            if chain.damped:
                lam = lam / 10.0 if ssr_t < ssr else max(10.0 * lam, DAMPING)
            if ssr_t < ssr:
                gain = ssr - ssr_t
                u, r, ssr = trial, ev_t.r, ssr_t
                known = ev_t.columns or {}
                trusted = gain >= TRUSTED_STEP * predicted
                if ssr < below or (gain <= chain.tol * (ssr + gain) and (trusted or fresh)):
                    break
                fresh = False
                if trusted:
                    continue
            elif fresh:  # a measured Jacobian's step overshot: the updated J steps shorter
                continue
            if not measure_free(u, r) or hopeless(r):
                break
            fresh = True
        out.append((u.copy(), ssr))
        prev, prev_off = u, off
    return out, count
