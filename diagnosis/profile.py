"""Profile-likelihood intervals of SOC_0 and R_00 along their curved valley (issue #12).

**Why.**  With the speed alone SOC_0 and R_00 correlate at 0.999: the data fix one
combination and leave a long, curved valley.  The linearised σ of the budget assumes the cost
is a parabola around the estimate.  Measured on the fleet record R × 2.0, SOC 0.6, −10 °C
(white speed noise only, one noise seed of a Monte Carlo; benchmarks/README.md,
"diagnosis.py"): Δ(SSR)/s² at SOC_0 = ŝ + kσ was 5.0, 1.8, 0.36 | 1.8, 4.9, 9.6 for
k = −3, −2, −1 | +1, +2, +3 against k² of a parabola — flatter towards the lower SOC (the
speed's sensitivity to the battery shrinks as the crank slows) and with its minimum 0.4σ
below the estimate (the fit stops at a relative cost change of 1e-4).  The truth lay 2.9σ
below the estimate: outside the linear ±2σ, inside the profile's interval.

**What.**  For each of SOC_0 and R_00 (scaled coordinate k) the other one is refitted with k
held at û_k ± m·σ_k, m = 1, 2, 3 (σ_k the noise term's σ), so the profile
SSR_p(u_k) = min over the other of SSR.  The deviance is

    D(u_k) = (SSR_p(u_k) − SSR_min) / s² · σ²_white,k / σ²_HAC,k

— the white-noise likelihood ratio, rescaled so that where the cost *is* a parabola the
interval is the HAC noise term's (the curvature adjustment of a profile under correlated
residuals; Chandler & Bate 2007).  SSR_min is the lowest profile value (a parabola through
the lowest point and its neighbours): a profile point below the estimate's cost means the
fit had not quite reached the minimum, and the interval is measured from the true one.  The
noise part of the interval is where D = k², k the coverage factor (``coverage_factor``: 2
for an exactly known noise σ, the t quantile of the HAC's degrees of freedom otherwise),
interpolated linearly in the signed root √D (linear in u_k for a parabola; extrapolated from
the outer two points beyond 3σ).

The systematic terms of the budget (offsets, discretisation, convergence, calibration) are
shifts along the linearised Jacobian, not part of the noise likelihood: each side's noise
half-width h is combined with them as √(h² + (k σ_sys)²), σ_sys² = σ²_total − σ²_noise.
Where the cost is a parabola this is value ± k·σ_total, the linearised interval.

**Cost.**  Two independent chains (one per side), each up to three warm-started refits of
the other coordinate(s) (start: the previous point moved along the valley's linear direction
cov_jk/cov_kk), run in parallel on the diagnosis's executor.  The refits are Gauss–Newton on
a secant Jacobian that starts as the fit's own (``estimation.profile_refit.refit_chain``,
shared with the estimation's profile check), and a side whose rises at 1σ and 2σ are a
parabola's skips its 3σ point (``profile_refit.STRAIGHT_TOL``); each refit ends at the
profile's resolution ``REFIT_D``: 18–30 simulations per
profile on three fleet records (1 kHz speed) where the forward-difference refits of
``scipy.optimize.least_squares`` at all three points took 44–58, the intervals within
0.04σ of theirs (benchmarks/README.md, issue 24).
R_00's interval is read from SOC_0's profile path where the two correlate at
|corr| ≥ VALLEY_CORR (speed only), else it has its own.  C_0, when it is fitted, keeps its
linearised interval; each estimate in diagnosis.json names its ``interval_method``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Any

import numpy as np

from estimation.execution import map_interruptible
from estimation.profile_refit import Chain, refit_chain

STEPS_SIGMA = (1.0, 2.0, 3.0)
"""Profile points per side in units of the noise term's σ (the 2σ crossing lies inside
unless the valley is strongly curved; beyond 3σ the signed root is extrapolated).  The last
one is skipped where the side is straight (``profile_refit.STRAIGHT_TOL``)."""
COVERAGE = math.erf(2.0 / math.sqrt(2.0))
"""The level of a normal ±2σ interval (95.45 %), which ``interval_2sigma`` is meant to have."""

REFIT_D = 0.2
"""The profile's resolution in D: each refit ends once a step lowers D by less than this
(``Chain.tol`` = REFIT_D / ((N − p)·σ²_white,k/σ²_HAC,k): the share of the SSR that is this
much D).  What it can change: the interval's noise end lies where √D = k, so an error δ in
D there moves it by δ/(2k) of the noise σ, at most 0.05σ at k ≥ 2 (a refit stops after a
trusted step gaining less than δ, the rest of its way to the minimum no more than that gain
for a Gauss–Newton contraction ≤ ½).  Why not finer: the estimation core's ``REFIT_TOL``
(1e-5 of the SSR, 0.01–0.02 in D on a 1 kHz crank of 1 200 samples) resolved more than the
interval reads, and what it resolved there was the sample grid: with t_0 free the refitted
SSR is kinked at every sample instant, and a refit went on for 5–7 simulations per profile
point with t_0 see-sawing by a fraction of a sample for gains of 1e-5 of the SSR (fleet
record T003 14 Feb 2027: 16 simulations on one side where the other took 4).  Measured on
three records of the 8 × 4 fleet: 53/55/51 simulations per diagnosis where they took
58/60/63, the interval ends within 0.004σ of before (benchmarks/README.md, issue 24,
25 Dec)."""
PROFILED = ("SOC_0", "R_00_ratio")
VALLEY_CORR = 0.99
METHOD_PROFILE = (
    "profile likelihood (other estimate refitted, deviance rescaled to the HAC noise term) "
    "combined with the linearised systematic terms"
)
METHOD_LINEAR = "linearised (Jacobian): value ± k·σ of the whole budget"


def _vertex(x: np.ndarray, y: np.ndarray) -> float:
    """The lowest value of a sampled profile: a parabola through the lowest sample and its
    neighbours where that sample is interior, else the sample itself."""
    i = int(np.argmin(y))
    if 0 < i < len(y) - 1:
        a, b, c = np.polyfit(x[i - 1 : i + 2], y[i - 1 : i + 2], 2)
        if a > 0:
            return float(min(y[i], c - b * b / (4 * a)))
    return float(y[i])


def coverage_factor(
    std_total: float,
    std_noise: float,
    noise_dof: float,
    std_model: float = 0.0,
    model_dof: float = math.inf,
) -> tuple[float, float]:
    """GUM G.4: the effective degrees of freedom of the combined σ (Welch–Satterthwaite over
    the estimated terms: the noise and, where present, the model error inherited from the
    calibration, ``std_model`` from ``model_dof`` records; the other type-B terms count as
    exact) and the coverage factor k = t_ν(COVERAGE) that gives ±kσ the coverage of a
    normal ±2σ.

    Why: the HAC noise term is itself an estimate, with ν ≈ 1.5·N/(lag + 1) degrees of
    freedom (``condition.hac_dof``: 14 on a 1.3 s crank with a 136-sample firing interval; its
    σ varied by 17 % between noise seeds of one record).  Treating it as exact makes ±2σ a
    t-interval with too few degrees of freedom: 93 % instead of 95 % at ν = 14, and much less
    when the noise term dominates a short, slow crank."""
    from scipy.stats import t

    noise = std_noise > 0 and math.isfinite(noise_dof)
    model = std_model > 0 and math.isfinite(model_dof) and model_dof > 0
    if not (noise or model):
        return math.inf, t.ppf(0.5 + COVERAGE / 2, math.inf)
    if not model:  # the noise term alone (the expression of before the model-error term)
        nu = noise_dof * (std_total / std_noise) ** 4
    else:
        inverse = std_model**4 / model_dof + (std_noise**4 / noise_dof if noise else 0.0)
        nu = std_total**4 / inverse
    return nu, float(t.ppf(0.5 + COVERAGE / 2, nu))


def crossing(values: np.ndarray, D: np.ndarray, side: int, level: float) -> float | None:
    """Where the profile ``D`` (at reported ``values``, sorted, minimum already subtracted)
    reaches ``level`` on ``side`` (−1 lower, +1 upper) of its lowest point: linear
    interpolation of the signed root √D, extrapolated from the outer two points beyond
    the last one; None where the profile does not rise (no finite end)."""
    i0 = int(np.argmin(D))
    idx = range(i0, len(D)) if side > 0 else range(i0, -1, -1)
    xs = [values[i] for i in idx]
    rs = [math.sqrt(max(D[i], 0.0)) for i in idx]
    target = math.sqrt(level)
    for a in range(len(xs) - 1):
        if rs[a] < target <= rs[a + 1]:
            return xs[a] + (target - rs[a]) * (xs[a + 1] - xs[a]) / (rs[a + 1] - rs[a])
    if len(xs) >= 2 and rs[-1] > rs[-2]:
        return xs[-1] + (target - rs[-1]) * (xs[-1] - xs[-2]) / (rs[-1] - rs[-2])
    return None


def interval_of(
    value: float,
    std_total: float,
    std_noise: float,
    noise_dof: float,
    profile: dict[str, list[float]] | None = None,
    std_model: float = 0.0,
    model_dof: float = math.inf,
) -> dict[str, Any]:
    """``interval_2sigma`` and how it was made, for one reported quantity: with a ``profile``
    ({"values", "deviance"}, the minimum subtracted) that rises on both sides, its noise
    interval (where D = k²) with each side's half-width h combined with the systematic terms
    as √(h² + (k σ_sys)²), σ_sys² = σ_total² − σ_noise² (module docstring); else
    value ± k·σ_total.  k and ν from ``coverage_factor``."""
    nu, kf = coverage_factor(std_total, std_noise, noise_dof, std_model, model_dof)
    entry: dict[str, Any] = {
        "interval_2sigma": [float(value - kf * std_total), float(value + kf * std_total)],
        "interval_method": METHOD_LINEAR,
        "coverage_factor": kf,
        "effective_dof": nu,
    }
    if profile is None:
        return entry
    values, D = np.asarray(profile["values"], float), np.asarray(profile["deviance"], float)
    ends = [crossing(values, D, side, kf**2) for side in (-1, 1)]
    if any(e is None for e in ends):
        entry["profile_note"] = "the profile does not rise on one side: linearised interval"
        return entry
    sys = kf * math.sqrt(max(std_total**2 - std_noise**2, 0.0))
    half_lo = math.hypot(max(value - ends[0], 0.0), sys)
    half_hi = math.hypot(max(ends[1] - value, 0.0), sys)
    entry.update(
        interval_2sigma=[float(value - half_lo), float(value + half_hi)],
        interval_method=METHOD_PROFILE,
        noise_interval_2sigma=[float(ends[0]), float(ends[1])],
    )
    return entry


def profile_intervals(
    res: Any,
    u_hat: np.ndarray,
    r_hat: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    cov_noise_u: np.ndarray,
    cov_white_u: np.ndarray,
    to_reported: Callable[[np.ndarray], np.ndarray],
    names: list[str],
    std_total: np.ndarray,
    std_noise: np.ndarray,
    fd_step: float,
    noise_dof: float,
    executor: Executor | None = None,
    jac: np.ndarray | None = None,
    std_model: np.ndarray | None = None,
    model_dof: float = math.inf,
) -> dict[str, dict[str, Any]]:
    """Per reported quantity: ``interval_2sigma``, ``interval_method`` and, for the profiled
    ones, the profile itself (module docstring).  ``to_reported(u)`` maps a scaled point to
    the reported values; ``std_total``/``std_noise`` are the budget's σ in reported units;
    ``noise_dof`` the degrees of freedom of the noise term, ``std_model``/``model_dof`` those
    of an inherited model-error term (``coverage_factor``); ``jac`` the fit's Jacobian at
    ``u_hat`` (scaled space; None: measured here by forward differences)."""
    if std_model is None:
        std_model = np.zeros_like(np.asarray(std_total, float))
    lower, upper = bounds
    p = u_hat.size
    s2 = float(r_hat @ r_hat) / max(r_hat.size - p, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(cov_white_u))
        corr = cov_white_u / np.outer(d, d)
    # profiled quantity → the one whose profile path it is read from: itself, or an earlier
    # one it correlates with at |corr| ≥ VALLEY_CORR (both profiles then follow the valley's
    # floor, so one path serves both; measured: their D agreed to 3 % at ±3σ)
    path_of: dict[int, int] = {}
    chains, owner = [], []
    for k, name in enumerate(names):
        if name not in PROFILED or p < 2:
            continue
        path_of[k] = next((j for j in path_of.values() if abs(corr[j, k]) >= VALLEY_CORR), k)
        if path_of[k] != k:
            continue
        sigma = math.sqrt(max(cov_noise_u[k, k], 0.0))
        slope = cov_white_u[:, k] / cov_white_u[k, k]
        adjust = cov_white_u[k, k] / cov_noise_u[k, k] if cov_noise_u[k, k] > 0 else 1.0
        tol = REFIT_D / (max(r_hat.size - p, 1) * adjust)  # a share of SSR: this much D
        for side in (-1, 1):
            offsets = tuple(side * m * sigma for m in STEPS_SIGMA)
            chains.append(
                Chain(res, u_hat, r_hat, jac, k, offsets, slope, lower, upper, fd_step, tol=tol)
            )
            owner.append((k, side))
    results = map_interruptible(executor, refit_chain, chains) if chains else []
    v_hat = to_reported(u_hat)
    out: dict[str, dict[str, Any]] = {}
    for k, name in enumerate(names):
        sigmas = (v_hat[k], std_total[k], std_noise[k], noise_dof)
        model = (std_model[k], model_dof)
        if k not in path_of:
            out[name] = interval_of(*sigmas, None, *model)
            continue
        j = path_of[k]
        pts = [(0.0, u_hat, float(r_hat @ r_hat))]
        nsim = 0
        for (kk, _side), chain, (got, n) in zip(owner, chains, results, strict=True):
            if kk == j:
                pts += [(off, u, ssr) for off, (u, ssr) in zip(chain.offsets, got, strict=False)]
                nsim += n
        pts = sorted((pt for pt in pts if pt[2] is not None), key=lambda pt: pt[0])
        extra = {"simulations": nsim if j == k else 0, "profile_of": names[j]}
        if len(pts) < 3:
            out[name] = {**interval_of(*sigmas, None, *model), **extra}
            continue
        adjust = cov_white_u[j, j] / cov_noise_u[j, j] if cov_noise_u[j, j] > 0 else 1.0
        values = np.array([to_reported(u)[k] for _, u, _ in pts])
        if values[-1] < values[0]:  # read along a path of a negatively correlated quantity
            pts, values = pts[::-1], values[::-1]
        D0 = np.array([(ssr - float(r_hat @ r_hat)) for _, _, ssr in pts]) / s2 * adjust
        D = D0 - _vertex(np.array([off for off, _, _ in pts]), D0)
        # (D is the path owner's deviance; k's own coverage factor sets the level)
        prof = {"values": values.tolist(), "deviance": D.tolist()}
        out[name] = {**interval_of(*sigmas, prof, *model), **extra, "profile": prof}
    return out
