"""The profile check: every parameter the verdict calls determined, held off its estimate.

**Why.**  The verdict's σ comes from the Jacobian at the estimate (``identifiability``): a
paraboloid around one point.  On the cranking stage's curved, flat friction valley the
estimate and the benchmark's truth lie at the same noise floor (the truth's SSR minus the
estimate's −17 … +6 s², χ²₁₂,0.95 = 21: benchmarks/README.md, issue 21), yet T_fric_em lies
30–55σ from the truth, C_r −229 %, C_3 +235 %, J −2.3 % at 6σ, all called determined: along
the valley joining them these parameters move at no cost.  The equal-cost minima see it only
when two refined minima happen to lie at both ends.  A profile tests every parameter alike.

**What.**  For each parameter θ_j the verdict (Jacobian, equal-cost minima, records) calls
determined, θ_j is held at θ̂_j·(1 ± δ_j), δ_j = max(``REL_STEP``, 2σ_j/|θ̂_j|) — the
acceptance's own scale, "within 2σ or 10 %" — and the other free parameters are refitted
locally from the estimate (``profile_refit.refit_chain``, the diagnosis's profile refits:
a secant Jacobian that starts as the fit's own, here with Levenberg–Marquardt damping,
``Chain.damped``).  The refit starts with the other determined parameters moved along the
valley's linear direction cov_ij/cov_jj and the undetermined ones where they are: their
covariances are huge, and the linear step put K_2 and C_r on their bounds (measured on the
thesis-start Model 2 trio: T_fric_em at −10 % then cost ΔSSR/s² = 1.7·10⁶, undamped and
from that start, against 68 with both changes and 6 iterations, 20.8 with 12).  θ_j is
undetermined ("profile flat") where a side's refit costs

    ΔSSR/s² = (SSR_profile − SSR̂)/s² < χ²_{1,0.95} = 3.84,   s² = SSR̂/(N − p),

the likelihood-ratio test of the one held parameter (Venzon & Moolgavkar 1988): the data do
not exclude θ_j = θ̂_j(1 ± δ_j) at 95 %, so a truth there (≥ 10 % and ≥ 2σ away) is as
good an explanation.  A side beyond a bound is not tried: every value on it lies within δ_j.

**The tolerance and the direction of its errors.**  Against the true statistic
T = SSR_p* − SSR_min (the profile's minimum against the cost's), the measured ΔSSR errs two
ways: a refit that stops on the valley's slope over-estimates SSR_p*, which makes ΔSSR too
*large* (a miss: the parameter stays "determined", the old verdict, never a wrong new one);
an estimate that stopped above the valley's floor (``identifiability.floor_gap`` g > 0)
makes SSR̂ > SSR_min and ΔSSR too *small* (towards "undetermined").  The equal-cost check's
allowance + g compensates for the other fits stopping above their floors; here it would
count the estimate's own gap in the wrong direction (T = ΔSSR − e_p + g, so a fair
threshold is χ²₁ + e_p − g, with e_p the refit's own stop above its floor), and where the
two stop alike (e_p ≈ g) it is χ²₁ itself.  So the test is χ²₁,0.95, and estimates.json
gives each point's ΔSSR/s² and g, for a reader to judge the borderline.  A refit that ends
*below* the estimate (ΔSSR < 0) is flat by any measure: the estimate was not the minimum.

**Cost.**  Two refits per determined parameter, independent tasks on the stage's executor;
each side checkpoints its evaluations (``<label>.profile/<name>.<side>.evals``) and its end
(``….done``), so a stopped run resumes without redoing a finished refit.  A refit's
iterations are at most ``ITERATIONS``, and it ends at the first point below the tolerance
(the side is flat then, however much lower its minimum lies: the point's ΔSSR is an upper
bound of the profile's there).  It runs where one fit's verdict is the stage's: the
joint fit, or the one estimation record's own fit (``StageOptions.profile_check``; off with
``--no-profile-check``).
"""

from __future__ import annotations

import math
import pickle
import re
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .execution import completed_interruptibly
from .identifiability import CHI2_LEVEL, PROFILE, VALLEY_REL
from .optimiser import EvaluationCache, FitResult, covariance
from .profile_refit import REFIT_NFEV, Chain, refit_chain
from .residuals import Evaluation

REL_STEP = VALLEY_REL
"""Smallest relative offset of a profile point (10 %): below it any value serves the model
alike (``identifiability.VALLEY_REL``), and it is the acceptance's "within 10 %"."""

SIGMAS = 2.0
"""A parameter with a σ wider than REL_STEP/2 is held at ±2σ: "within 2σ"."""

HOPELESS = 10.0
"""A refit ends once the Gauss–Newton model of a measured Jacobian puts the profile's floor
more than this many tolerances (ΔSSR/s² > 38) above the estimate (``Chain.give_up_above``):
the side is not flat by a wide margin.  On the README job's cranking stage the sides of
kappa_em, R_em and J ended at ΔSSR/s² 426–3679 after 29–40 joint points each: 6 of its 14
sides, 185 of its 296 points (6 iterations; with the rule 196)."""

ITERATIONS = REFIT_NFEV
"""Most Gauss–Newton iterations of one profile refit (``profile_refit.Chain.iterations``):
the diagnosis's 12.  Measured on resumed runs (benchmarks/README.md, issue 21): with 6,
random start 2's T_fric_em (+123 % off the truth) cost 6.3 and 9.0 s² at ∓10 % and stayed
determined, with 12 5.6 and −1.2 (caught); the thesis start's T_fric_em at −10 % cost 68.4
with 6, 20.8 with 12 and with 20; the README job's cranking stage took 238 joint points
instead of 196, with the same verdicts."""


def tolerance() -> float:
    """χ²_{1,0.95}: the largest ΔSSR/s² at which the data do not exclude the held value."""
    from scipy.stats import chi2

    return float(chi2.ppf(CHI2_LEVEL, 1))


@dataclass(frozen=True)
class _Side:
    """One profile point: its chain and where it keeps its evaluations."""

    chain: Chain
    evals: Path | None


class _Cached:
    """Residuals whose evaluations go through a checkpoint file (a resumed refit replays)."""

    def __init__(self, inner: Any, cache: EvaluationCache) -> None:
        self.inner, self.cache = inner, cache

    def evaluate(self, u: np.ndarray) -> Evaluation:
        ev = self.cache.get(u)
        if ev is None:
            ev = self.inner.evaluate(u)
            self.cache.put(u, ev)
        return ev


def _refit(side: _Side) -> tuple[float | None, list[float], int]:
    """(SSR at the profile point or None where it fails, its point u, simulations): runs in a
    worker where there is an executor."""
    cache = EvaluationCache(side.evals)
    try:
        points, count = refit_chain(replace(side.chain, res=_Cached(side.chain.res, cache)))
    finally:
        cache.close()
    if not points:
        return None, [], count
    u, ssr = points[0]
    return ssr, u.tolist(), count


def _file_name(name: str, side: int) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) + (".minus" if side < 0 else ".plus")


def profile_check(
    residuals: Any,
    result: FitResult,
    folder: Path | None,
    fd_step: float,
    executor: Executor | None = None,
    r_hat: np.ndarray | None = None,
    floor_gap: float | None = None,
    iterations: int = ITERATIONS,
) -> dict[str, Any] | None:
    """Profile the parameters ``result``'s verdict calls determined (module docstring); add
    what is flat to its verdict (method ``PROFILE``) and mark it not identifiable.  Returns
    what estimates.json shows, or None where the fit's parameters are not the residuals'
    (a refit over a subset, ``--fix-undetermined``).

    ``folder`` holds the refits' checkpoints (None: none); ``r_hat`` the residuals at the
    estimate (None: evaluated here); ``floor_gap`` the estimate's g, shown beside."""
    space = residuals.space
    if list(result.names) != list(space.names):
        return None
    lower, upper = space.bounds
    u_hat = np.asarray(result.u, float)
    if r_hat is None:
        r_hat = residuals.evaluate(u_hat.copy()).r
    ssr_hat = float(r_hat @ r_hat)
    s2 = ssr_hat / max(result.N - result.p, 1)
    cov_u, _ = covariance(result.jac, result.ssr)
    limit = tolerance()
    verdict = result.verdict
    determined = [k for k, n in enumerate(result.names) if n not in verdict.undetermined]
    shown: dict[str, dict[str, Any]] = {}
    sides: dict[tuple[int, int], _Side] = {}
    for k in determined:
        name = result.names[k]
        value, sigma = float(result.x[k]), float(result.std[k])
        delta = max(REL_STEP, SIGMAS * sigma / abs(value)) if value else math.inf
        # the start moves the other determined parameters along the valley's linear
        # direction; the undetermined ones stay (their covariances are huge or infinite:
        # the linear step would throw them onto their bounds)
        slope = np.zeros(len(result.names))
        slope[determined] = cov_u[determined, k] / cov_u[k, k]
        slope[k] = 1.0
        shown[name] = {"value": value, "std": sigma, "step_rel": delta, "points": []}
        for side in (-1, 1):
            held = value * (1.0 + side * delta)
            if not space.free[k].lower <= held <= space.free[k].upper:
                shown[name]["points"].append(
                    {"side": side, "value": held, "skipped": "beyond the bound"}
                )
                continue
            x = np.array(result.x, float)
            x[k] = held
            offset = float(space.scale(x)[k] - u_hat[k])
            chain = Chain(
                residuals, u_hat, r_hat, result.jac, k, (offset,), slope, lower, upper,
                fd_step, iterations, stop_below=ssr_hat + limit * s2,
                give_up_above=ssr_hat + HOPELESS * limit * s2, damped=True,
            )  # fmt: skip
            evals = None if folder is None else folder / (_file_name(name, side) + ".evals")
            sides[(k, side)] = _Side(chain, evals)
    ends = _run(sides, folder, executor)
    found: dict[str, str] = {}
    total = 0
    for (k, side), (ssr, u, count) in ends.items():
        name = result.names[k]
        entry = shown[name]
        held = entry["value"] * (1.0 + side * entry["step_rel"])
        total += count
        point: dict[str, Any] = {"side": side, "value": held, "simulations": count}
        if ssr is None:
            point["skipped"] = "the simulation fails there"
        else:
            delta_ssr = (ssr - ssr_hat) / s2
            point.update(delta_ssr_over_s2=delta_ssr, flat=bool(delta_ssr < limit))
            point["others"] = space.values(np.asarray(u, float))
            if point["flat"] and name not in found:
                found[name] = (
                    f"profile flat: {name} = {held:.4g} ({100 * side * entry['step_rel']:+.0f} %)"
                    f" costs ΔSSR = {delta_ssr:.2f} s² < χ²₁,0.95 = {limit:.2f} "
                    f"(σ {entry['std']:.3g} at the estimate)"
                )
        entry["points"].append(point)
    for entry in shown.values():
        entry["points"].sort(key=lambda p: p["side"])
    for name, why in found.items():
        verdict.add(name, why, PROFILE)
        result.identifiable[result.names.index(name)] = False
    return {
        "method": PROFILE,
        "tolerance_delta_ssr_over_s2": limit,
        "floor_gap_over_s2": floor_gap,
        "rule": f"held at value·(1 ± max({REL_STEP:.0%}, {SIGMAS:g}σ/|value|)), the others "
        "refitted; flat where ΔSSR/s² < χ²₁,0.95",
        "iterations": iterations,
        "parameters": shown,
        "found": found,
        "simulations": total,
    }


def _run(
    sides: dict[tuple[int, int], _Side], folder: Path | None, executor: Executor | None
) -> dict[tuple[int, int], tuple[float | None, list[float], int]]:
    """Each side's refit, from its ``.done`` checkpoint where it finished before; the others
    as independent tasks on ``executor`` (or here), each saved as it ends."""
    ends: dict[tuple[int, int], tuple[float | None, list[float], int]] = {}
    todo = {}
    for key, side in sides.items():
        done = None if side.evals is None else side.evals.with_suffix(".done")
        if done is not None and done.exists():
            try:
                ends[key] = pickle.loads(done.read_bytes())
                continue
            except (OSError, EOFError, pickle.UnpicklingError, ValueError):
                pass  # cut short by a kill: its evaluations replay from the .evals file
        todo[key] = (side, done)
    if folder is not None and todo:
        folder.mkdir(parents=True, exist_ok=True)

    def keep(key, end, done) -> None:
        ends[key] = end
        if done is not None:
            done.write_bytes(pickle.dumps(end))

    if executor is None:
        for key, (side, done) in todo.items():
            keep(key, _refit(side), done)
    else:
        futures = {executor.submit(_refit, side): key for key, (side, _) in todo.items()}
        for fut in completed_interruptibly(futures):
            key = futures[fut]
            keep(key, fut.result(), todo[key][1])
    return {key: ends[key] for key in sides}
