"""Prediction-error fit of one residual object: global phase, least squares, uncertainty.

``fit`` minimises ½‖r(u)‖² over the scaled free parameters ``u`` (``estimation.space``) with
``scipy.optimize.least_squares`` (trust-region reflective, bounds).  What is written here and
not taken from scipy, and why:

* the finite-difference Jacobian: its p columns are p independent simulations, evaluated in
  parallel on an ``executor`` (processes or Dask; pythonfmu FMUs hold the GIL, so not threads);
* an evaluation cache: every residual vector is kept by the exact bytes of ``u``; with a
  checkpoint file it is also appended to disk, so a killed run replays its finished
  evaluations instantly and, the arithmetic being deterministic, ends with the same result;
* the global phase (thesis failure: a local fit from round guesses stalls): short local fits
  from the start and from scrambled-Sobol starts within the bounds, the best refined, until
  the best cost is reached twice (``estimation.multistart``); on an executor a short fit is
  one task, run whole in a worker (``short_fit_task``);
* the covariance s²(JᵀJ)⁻¹, s² = SSR/(N − p), from the SVD of the scaled Jacobian, so that a
  rank-deficient direction shows as an infinite variance instead of a spuriously small one;
  plus, when the residuals declare their sensors' constant offsets (``offset_sensitivities``),
  the offsets' share Σ σ_c² g_c g_cᵀ (``estimation.uncertainty``) — a constant offset is
  absorbed by the parameters and no residual shows it, so s² alone is too small.

pyPESTO (0.7.0) was measured against ``estimation.multistart`` for the multi-start
(docs/estimation.md, "Multi-start"): why the package keeps its own loop is said there.
"""

from __future__ import annotations

import math
import pickle
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .execution import completed_interruptibly, map_interruptible
from .identifiability import Verdict, assess
from .multistart import MultiStart, search
from .pickle_log import read_records
from .residuals import Evaluation, too_stiff
from .space import ParameterSpace
from .uncertainty import offset_covariance

FD_STEP = 1e-4
"""Forward-difference step in the scaled space (0.023 % of a log10-scaled value)."""

BOUND_TOLERANCE = 1e-3
"""A parameter within this share of its (scaled) range from a bound counts as at the bound."""

RANK_RCOND = 1e-9
"""Singular values below RANK_RCOND·s_max are treated as zero (an undetermined direction)."""


def _call(residuals: Any, method: str, u: np.ndarray) -> Any:
    """Worker entry point (module level, so that it pickles): ``residuals.<method>(u)``."""
    return getattr(residuals, method)(u)


def run_calls(executor: Executor | None, calls: Sequence[tuple[Any, str, np.ndarray]]) -> list:
    """``residuals.<method>(u)`` for each (residuals, method, u) of ``calls``, all submitted
    at once: in the executor's workers, whose FMU instances are made, rather than here,
    where a first simulation makes its own (``Evaluator.calls`` for one residuals)."""
    return map_interruptible(
        executor, _call, [c[0] for c in calls], [c[1] for c in calls], [c[2] for c in calls]
    )


class EvaluationCache:
    """Residual vectors by the exact bytes of u; optionally appended to a checkpoint file.

    The file is a sequence of pickled (key, r, error) records; a record cut short by a kill
    is ignored on reading, so the cache never holds a partial vector.  An evaluation's known
    Jacobian columns (``Evaluation.columns``) stay in memory: the diagnosis's fits, the only
    ones that have them, keep no checkpoint.
    """

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self.entries: dict[bytes, Evaluation] = {}
        self.loaded = 0
        self._good_end = 0
        self._lock = threading.Lock()  # the starts of a multi-start share one cache
        if path is not None:
            records, self._good_end = read_records(path, 3)
            for key, r, error in records:
                self.entries[key] = Evaluation(r, error)
            self.loaded = len(self.entries)
        self._file = None

    def get(self, u: np.ndarray) -> Evaluation | None:
        return self.entries.get(np.ascontiguousarray(u, float).tobytes())

    def put(self, u: np.ndarray, ev: Evaluation) -> None:
        key = np.ascontiguousarray(u, float).tobytes()
        with self._lock:
            self._put(key, ev)

    def _put(self, key: bytes, ev: Evaluation) -> None:
        self.entries[key] = ev
        if self.path is not None:
            if self._file is None:
                # Append after the last complete record: a tail cut short by a kill goes.
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file = self.path.open("r+b" if self.path.exists() else "wb")
                self._file.seek(self._good_end)
                self._file.truncate()
            try:
                pickle.dump((key, ev.r, ev.error), self._file)
                self._file.flush()
            except OSError as e:  # a write to an open file names none: say which (disk full)
                raise OSError(e.errno, e.strerror or str(e), str(self.path)) from e

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class _Reached(Exception):  # noqa: N818 (not an error: how a local fit ends at its target)
    """A local fit with a target cost evaluated a point at or below it (``LocalFit.run``):
    the point and its cost, which end the fit there."""

    def __init__(self, x: np.ndarray, cost: float) -> None:
        super().__init__()
        self.x = x
        self.cost = cost


class Evaluator:
    """Evaluates residuals at many points: cached, in parallel when given an executor."""

    def __init__(
        self,
        residuals: Any,
        executor: Executor | None = None,
        cache: EvaluationCache | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> None:
        self.residuals = residuals
        self.executor = executor
        self.cache = cache or EvaluationCache()
        self.progress = progress
        self.nfev = 0
        self.computed = 0
        self.seen: set[bytes] = set()
        self.failures = 0
        self.too_stiff = 0
        """Of ``failures``: runs an FMU stopped as too stiff to simulate (``too_stiff``)."""
        self.last_error: str | None = None
        self.best_cost = math.inf

    def many(self, points: list[np.ndarray]) -> list[Evaluation]:
        """Residuals at ``points``; computed only where neither this fit nor the checkpoint
        has them, so ``nfev`` (distinct points of this fit) is the same after a resume."""
        todo = {u.tobytes(): u for u in points if self.cache.get(u) is None}
        unique = list(todo.values())
        if unique:
            results = self._compute(unique)
            for u, ev in zip(unique, results, strict=True):
                self.cache.put(u, ev)
            self.computed += len(unique)
        out = [self.cache.get(u) for u in points]
        for u, ev in zip(points, out, strict=True):
            key = u.tobytes()
            if key in self.seen:
                continue
            self.seen.add(key)
            self.nfev += 1
            if ev.error is not None:
                self.failures += 1
                self.too_stiff += too_stiff(ev.error)
                self.last_error = ev.error
            else:
                self.best_cost = min(self.best_cost, 0.5 * float(ev.r @ ev.r))
        if unique and self.progress is not None:
            self.progress(f"{self.nfev} simulations, best cost {self.best_cost:.6g}")
        return out

    def _compute(self, points: list[np.ndarray]) -> list[Evaluation]:
        return self.calls([("evaluate", u) for u in points])

    def calls(self, calls: list[tuple[str, np.ndarray]]) -> list[Any]:
        """``residuals.<method>(u)`` for each (method, u) of ``calls``, all submitted at once.

        On an executor they run in the workers: trial points and Jacobian columns, and also a
        fit's closing simulations (the Fit at the estimate and at the start, the sensor-offset
        sensitivities), which would otherwise run in this process while the workers wait.  A
        residual made of independent parts (a joint fit's records: ``parts``, and
        ``split(method)`` → the parts' method and how to join their results) goes to the
        workers part by part, so that even a single trial point of a joint fit keeps every
        worker busy.  The results are the same wherever they run: each part's simulation is
        the same deterministic code, and the joins are those of the serial methods."""
        parts = getattr(self.residuals, "parts", None)
        if self.executor is None or not parts:
            return run_calls(self.executor, [(self.residuals, m, u) for m, u in calls])
        k = len(parts)
        split = [self.residuals.split(m) for m, _ in calls]
        flat = map_interruptible(
            self.executor,
            _call,
            parts * len(calls),
            [part_method for part_method, _ in split for _ in range(k)],
            [u for _, u in calls for _ in range(k)],
        )
        return [join(flat[i * k : (i + 1) * k]) for i, (_, join) in enumerate(split)]

    def one(self, u: np.ndarray) -> Evaluation:
        return self.many([u])[0]

    def jacobian(
        self,
        u: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        step: float,
        central: bool = False,
    ):
        """Forward differences in the scaled space; a step that would cross a bound goes back.

        ``central``: (r(u + h e_j) − r(u − h e_j)) / 2h, each side cut at its bound (one-sided
        at a bound): twice the simulations, but no error of the second derivative — which
        across a narrow curved valley is larger than the step the fit still has to make
        (``fit``'s ``fd_scheme``).

        The columns the residuals give with their evaluation at ``u`` (``known_columns``: a
        switch-on instant's, ``CrankingResiduals``) are taken from it, not differenced: the
        evaluation at u is the fit's current point, already simulated.  Where it failed, or
        came from a checkpoint file (which keeps no columns), they are differenced too."""
        u = np.asarray(u, float)
        known: dict[int, np.ndarray] = {}
        if getattr(self.residuals, "known_columns", ()):
            at = self.one(u)
            if at.error is None and at.columns:
                known = at.columns
        todo = [j for j in range(u.size) if j not in known]
        cols = dict(known)
        if central:
            lo, hi = np.maximum(u - step, lower), np.minimum(u + step, upper)
            points = []
            for j in todo:
                a, b = u.copy(), u.copy()
                a[j], b[j] = lo[j], hi[j]
                points += [a, b]
            out = self.many(points)
            for i, j in enumerate(todo):
                cols[j] = (out[2 * i + 1].r - out[2 * i].r) / (hi[j] - lo[j])
        else:
            steps = np.where(u + step <= upper, step, -step)
            points = [u.copy() for _ in todo]
            for j, p in zip(todo, points, strict=True):
                p[j] += steps[j]
            r0, *out = self.many([u, *points])
            for j, c in zip(todo, out, strict=True):
                cols[j] = (c.r - r0.r) / steps[j]
        return np.column_stack([cols[j] for j in range(u.size)])


@dataclass(frozen=True)
class LocalFit:
    """scipy's trust-region reflective least squares within the bounds, on an ``Evaluator``
    (``fit``'s local fit: the multi-start's short fits and refinements, the fit after it).
    Picklable, so that a short fit can run whole in a worker (``short_fit_task``)."""

    lower: np.ndarray
    upper: np.ndarray
    fd_step: float
    central: bool
    ftol: float
    xtol: float

    def run(
        self,
        evaluator: Evaluator,
        u_start: np.ndarray,
        budget: int,
        target: tuple[float, float] | None = None,
        last_jacobian: bool = True,
    ) -> Any:
        """scipy's fit from ``u_start`` (its OptimizeResult, or ``_Reached``: x and cost).

        With ``target`` (level, step) it ends at the first trial point below the current
        cost (one scipy accepts) whose cost is at most ``level`` and lies at most ``step``
        below the current one: a fit that reaches the level still descending faster goes
        on, since it may be on its way to a lower minimum.

        ``last_jacobian`` False: the Jacobian that scipy's loop computes after a step
        accepted with the budget's last function evaluation is not simulated (zeros): the
        loop ends before any step uses it, so x and cost are the same, only the returned
        jac, grad and status are not.  A multi-start's fit uses only x and cost; one that is
        refined, or the fit after the phase, computes the Jacobian at that point when it
        starts (p simulations saved per start that ends there: 12 of a Model 2 short fit's
        52)."""
        from scipy.optimize import least_squares

        calls = 0
        current = math.inf

        def residual(u: np.ndarray) -> np.ndarray:
            nonlocal calls, current
            calls += 1
            r = evaluator.one(u).r
            cost = 0.5 * float(r @ r)
            if target is not None and cost < current:
                level, step = target
                if cost <= level and current - cost <= step:
                    raise _Reached(u.copy(), cost)
                current = cost
            return r

        def jacobian(u: np.ndarray) -> np.ndarray:
            if not last_jacobian and calls >= budget:
                return np.zeros((evaluator.one(u).r.size, u.size))
            return evaluator.jacobian(u, self.lower, self.upper, self.fd_step, self.central)

        try:
            return least_squares(
                residual,
                u_start,
                jac=jacobian,
                bounds=(self.lower, self.upper),
                method="trf",
                x_scale=1.0,
                max_nfev=budget,
                ftol=self.ftol,
                xtol=self.xtol,
                gtol=1e-10,
            )
        except _Reached as reached:
            return reached


@dataclass
class PhaseFit:
    """Where one local fit of the multi-start phase (a short fit or a refinement) ended
    (``phase_fit``): what ``multistart.search`` ranks it by and what its stats add."""

    x: np.ndarray
    cost: float
    """½‖r‖² at ``x`` of the residuals that rank it."""
    nfev: int
    stats: tuple[int, int, str | None]
    """(failed simulations, of them too stiff, the last error)."""
    at_end: Evaluation | None = None
    """The ranking residuals' evaluation at ``x`` where the fit knows it apart from its
    descent's (``rank_on``), or a worker sends it back (``short_fit_task``): the caller's
    cache gets it, so a refinement that starts there simulates nothing new."""


def phase_fit(
    local: LocalFit,
    own: Evaluator,
    u_start: np.ndarray,
    budget: int,
    target: tuple[float, float] | None = None,
    rank_on: Evaluator | None = None,
) -> PhaseFit:
    """One local fit of the multi-start phase on ``own`` (no last Jacobian: the phase uses
    only x and cost, ``LocalFit.run``), wherever it runs: the main process's starts over the
    shared cache and a worker's whole short fit alike.  ``rank_on``: the evaluator of the
    residuals whose cost at the end point ranks the fit (a short fit on a battery record's
    screened samples is ranked on all of them), simulated there once; default ``own``'s
    cost."""
    res = local.run(own, u_start, budget, target, last_jacobian=False)
    x = np.asarray(res.x, float)
    if rank_on is None:
        return PhaseFit(x, float(res.cost), own.nfev, _stats(own))
    at_end = rank_on.one(x)
    failures, stiff, last = _stats(own)
    f2, s2, l2 = _stats(rank_on)
    stats = (failures + f2, stiff + s2, last or l2)
    return PhaseFit(x, 0.5 * float(at_end.r @ at_end.r), own.nfev + rank_on.nfev, stats, at_end)


def short_fit_task(
    local: LocalFit,
    descend: Any,
    u_start: np.ndarray,
    budget: int,
    target: tuple[float, float] | None = None,
    rank_on: Any | None = None,
) -> PhaseFit:
    """Worker entry point: one multi-start short fit whole, serially in this process
    (``phase_fit``), with the ranking residuals' evaluation at its end.

    A short fit is a chain of a few cheap simulations (a battery record's screened samples
    cost a third of a full run); sent one by one, each simulation's round trip through the
    process pool (≈ 1 ms of the main process's CPU, which on two cores the workers lose)
    is a tenth of its own cost, and 1 → 2 workers gained only 1.73×.  One task per short
    fit: the starts of a batch keep the workers busy instead, and the arithmetic is the
    same as in the main process.  ``rank_on``: the residuals whose cost at the end point
    ranks the fit (default: ``descend``'s own)."""
    own = Evaluator(descend)
    rank = None if rank_on is None else Evaluator(rank_on)
    out = phase_fit(local, own, u_start, budget, target, rank)
    if out.at_end is None:
        out.at_end = own.one(out.x)
    return out


def _stats(evaluator: Evaluator) -> tuple[int, int, str | None]:
    return evaluator.failures, evaluator.too_stiff, evaluator.last_error


@dataclass
class FitResult:
    """Everything one fit says, like scipy's OptimizeResult, with its uncertainty (thesis §4.2)."""

    names: list[str]
    x: np.ndarray
    """Estimate, physical units."""
    u: np.ndarray
    """Estimate, scaled space."""
    start: np.ndarray
    std: np.ndarray
    rel_std: np.ndarray
    corr: np.ndarray
    cov: np.ndarray
    """Covariance in physical units (delta method from the scaled space): the noise part
    s²(JᵀJ)⁻¹ plus the sensor offsets' part (``sources``)."""
    cov_noise: np.ndarray
    """The white-noise part s²(JᵀJ)⁻¹ alone, physical units."""
    jac: np.ndarray
    """Jacobian of the residuals w.r.t. the scaled parameters at the estimate."""
    singular_values: np.ndarray
    ssr: float
    N: int
    p: int
    fit: dict[str, dict[str, float]]
    start_fit: dict[str, dict[str, float]]
    fpe: float
    nfev: int
    success: bool
    message: str
    wall_time: float
    at_bound: np.ndarray
    identifiable: np.ndarray
    verdict: Verdict
    failures: int = 0
    too_stiff: int = 0
    """Of ``failures``: simulations stopped as too stiff (the FMUs' substep budget)."""
    last_error: str | None = None
    global_phase: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, Any] = field(default_factory=dict)
    """What σ holds: {"noise": s, "offsets": {channel: {"sigma", "unit", "source"}}}."""

    @property
    def std_noise(self) -> np.ndarray:
        """Standard deviations from the white noise alone (s²(JᵀJ)⁻¹)."""
        with np.errstate(invalid="ignore"):
            return np.sqrt(np.diag(self.cov_noise))

    @property
    def values(self) -> dict[str, float]:
        return dict(zip(self.names, self.x.tolist(), strict=True))

    def parameter_table(self) -> dict[str, dict[str, Any]]:
        return {
            n: {
                "value": float(self.x[i]),
                "std": _finite(self.std[i]),
                "std_noise": _finite(self.std_noise[i]),
                "rel_std": _finite(self.rel_std[i]),
                "start": float(self.start[i]),
                "at_bound": bool(self.at_bound[i]),
                "identifiable": bool(self.identifiable[i]),
            }
            for i, n in enumerate(self.names)
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (infinite std → null)."""
        return {
            "parameters": self.parameter_table(),
            "correlation": [[_finite(c) for c in row] for row in self.corr.tolist()],
            "singular_values": self.singular_values.tolist(),
            "fit": self.fit,
            "start_fit": self.start_fit,
            "ssr": self.ssr,
            "fpe": self.fpe,
            "samples": self.N,
            "nfev": self.nfev,
            "success": self.success,
            "message": self.message,
            "wall_time_s": self.wall_time,
            "failed_simulations": self.failures,
            "too_stiff_simulations": self.too_stiff,
            "last_simulation_error": self.last_error,
            "identifiability": self.verdict.to_dict(),
            "global_phase": self.global_phase,
            "uncertainty_sources": self.sources,
        }


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def covariance(jac: np.ndarray, ssr: float) -> tuple[np.ndarray, np.ndarray]:
    """(cov_u, singular values): s²(JᵀJ)⁻¹ in the scaled space, s² = SSR/(N − p).

    Directions with a singular value below RANK_RCOND·s_max carry no information: every
    parameter with a visible loading in such a direction gets an infinite variance.
    """
    N, p = jac.shape
    _, s, vt = np.linalg.svd(jac, full_matrices=False)
    floor = RANK_RCOND * (s[0] if s.size and s[0] > 0 else 1.0)
    informative = s > floor
    inv = np.where(informative, 1.0 / np.maximum(s, floor) ** 2, 0.0)
    cov = (vt.T * inv) @ vt * (ssr / max(N - p, 1))
    for k in np.flatnonzero(~informative):
        loud = np.abs(vt[k]) > 1e-3
        cov[np.ix_(loud, loud)] = np.inf
    return cov, s


def null_directions(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(directions the data do not see (rows), covariance with those directions left out)."""
    _, s, vt = np.linalg.svd(jac, full_matrices=False)
    floor = RANK_RCOND * (s[0] if s.size and s[0] > 0 else 1.0)
    informative = s > floor
    inv = np.where(informative, 1.0 / np.maximum(s, floor) ** 2, 0.0)
    return vt[~informative], (vt.T * inv) @ vt


def correlation(cov: np.ndarray) -> np.ndarray:
    """The correlation matrix of ``cov``: NaN where an infinite or zero variance leaves none,
    1 on the diagonal."""
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.sqrt(np.diag(cov))
        corr = cov / np.outer(s, s)
    corr = np.where(np.isfinite(corr), corr, np.nan)
    np.fill_diagonal(corr, 1.0)
    return corr


def jacobian_verdict(
    space: ParameterSpace,
    u: np.ndarray,
    J: np.ndarray,
    ssr: float,
    cov_u: np.ndarray,
    corr: np.ndarray,
    singular_values: np.ndarray,
    at_bound: np.ndarray,
    rel_std_max: float = 1.0,
    corr_max: float = 0.95,
    cov_offsets_u: np.ndarray | None = None,
) -> Verdict:
    """The identifiability verdict (``identifiability.assess``) of residuals with SSR ``ssr``
    and Jacobian ``J`` (scaled space) at ``u``: each parameter's effect of a 100 % change
    against the noise s = √(SSR/(N − p)), its σ and correlations from ``cov_u``/``corr``, the
    directions J does not see.  ``fit``'s verdict after a fit, and the diagnosis's for a
    Jacobian extended by a column its fit did not move (``diagnosis.condition``).
    ``cov_offsets_u``: the sensor offsets' share of the covariance, also in the one of the
    informative directions."""
    N, p = J.shape
    x, d = space.unscale(u), space.dvalue_du(u)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_log = np.where(d != 0, x / d, 0.0)  # du/d(ln value)⁻¹: J·this = dr/d(ln value)
    effect = np.sqrt(np.mean((J * per_log) ** 2, axis=0))
    noise = math.sqrt(ssr / max(N - p, 1))
    null, pinv = null_directions(J)
    informative = pinv * ssr / max(N - p, 1)
    if cov_offsets_u is not None:
        informative = informative + cov_offsets_u
    return assess(
        space, u, cov_u, corr, at_bound, singular_values, effect, noise, rel_std_max,
        corr_max, null=null, cov_informative=informative,
    )  # fmt: skip


def fit(
    residuals: Any,
    space: ParameterSpace | None = None,
    x0: np.ndarray | None = None,
    *,
    executor: Executor | None = None,
    max_nfev: int = 40,
    fd_step: float = FD_STEP,
    checkpoint: Path | None = None,
    multistart: MultiStart | None = None,
    seeds: Sequence[tuple[str, np.ndarray]] = (),
    progress: Callable[[str], None] | None = None,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    rel_std_max: float = 1.0,
    corr_max: float = 0.95,
    fd_scheme: str = "forward",
    start_fit: bool = True,
    short_residuals: Any | None = None,
) -> FitResult:
    """Fit ``residuals`` (``.evaluate(u)``, ``.fit(u)``, ``.space``) and return a FitResult.

    ``fd_scheme`` ("forward" or "central") is the finite-difference Jacobian of the least
    squares and of the covariance at the end (``Evaluator.jacobian``).

    ``start_fit``: whether the result holds the Fit at the space's start (two simulations, for
    the estimation report's "fit at the start"; else ``FitResult.start_fit`` is {}).

    ``x0`` is a scaled start (default: the space's start).  With ``multistart`` (more than
    one start) the multi-start phase runs first and the fit continues from its best end
    point (``estimation.multistart``; ``seeds``, labelled scaled points, are its first starts
    after ``x0``).  ``checkpoint`` is the evaluation cache's file (and
    ``<checkpoint>.starts`` the phase's ledger); a rerun with the same files replays
    finished work.

    ``short_residuals``: residuals over the same space that the multi-start's short fits
    descend on instead (a battery record's screened samples, ``stage_inputs.short_residuals``:
    a third of the simulation's cost); each short fit's end point is then simulated once on
    ``residuals``, whose cost ranks it, and the refinements and the fit run on ``residuals``
    only.  Their evaluations are cached in ``<checkpoint>.short``.

    On an ``executor`` each short fit runs whole as one task (``short_fit_task``) and only
    its end point's evaluation comes back to the cache; a stopped run redoes the short fits
    that had not finished (the ledger keeps those that had).  The refinements and the fit
    after the phase send their simulations one by one, so that their Jacobian columns
    spread over the workers.
    """
    if fd_scheme not in ("forward", "central"):
        raise ValueError(f"fd_scheme {fd_scheme!r}: 'forward' or 'central'")
    central = fd_scheme == "central"
    t0 = time.perf_counter()
    space = space or residuals.space
    lower, upper = space.bounds
    u0 = space.x0() if x0 is None else np.clip(np.asarray(x0, float), lower, upper)
    cache = EvaluationCache(checkpoint)
    short_cache = EvaluationCache(
        None if checkpoint is None or short_residuals is None else checkpoint.with_suffix(".short")
    )
    ev = Evaluator(residuals, executor, cache, progress)

    def thin_progress(message: str) -> None:
        """The short fits' progress, whose costs are on fewer samples: said so."""
        if progress is not None:
            progress(f"short fits on the screened samples: {message}")

    try:

        def booked(out: PhaseFit) -> tuple[np.ndarray, float, int]:
            """A local fit's end as the multi-start takes it, its stats kept for the result."""
            with lock:
                phase_stats.append(out.stats)
            return out.x, out.cost, out.nfev

        def one_start(
            u_start: np.ndarray, budget: int, target: tuple[float, float] | None
        ) -> tuple[np.ndarray, float, int]:
            """One start of the multi-start phase, on its own evaluator over the shared cache."""
            own = Evaluator(residuals, executor, cache, progress)
            return booked(phase_fit(descent, own, u_start, budget, target))

        def one_short_start(
            u_start: np.ndarray, budget: int, target: tuple[float, float] | None
        ) -> tuple[np.ndarray, float, int]:
            """A short fit on ``short_residuals``, costed at its end on ``residuals``."""
            thin = Evaluator(short_residuals, executor, short_cache, thin_progress)
            full = Evaluator(residuals, executor, cache, progress)
            return booked(phase_fit(descent, thin, u_start, budget, target, full))

        def short_in_worker(
            u_start: np.ndarray, budget: int, target: tuple[float, float] | None
        ) -> tuple[np.ndarray, float, int]:
            """A short fit as one task on the executor (``short_fit_task``)."""
            if short_residuals is None:
                args = (residuals, u_start, budget, target)
            else:
                args = (short_residuals, u_start, budget, target, residuals)
            task = executor.submit(short_fit_task, descent, *args)
            out = next(completed_interruptibly([task])).result()
            cache.put(out.x, out.at_end)
            return booked(out)

        descent = LocalFit(lower, upper, fd_step, central, ftol, xtol)
        lock = threading.Lock()
        phase_stats: list[tuple[int, int, str | None]] = []
        phase: dict[str, Any] = {}
        if multistart is not None and multistart.active:
            n_residuals = ev.one(u0).r.size
            u0, phase = search(
                one_start,
                u0,
                lower,
                upper,
                multistart,
                n_residuals,
                max_nfev,
                executor=executor,
                ledger=None if checkpoint is None else checkpoint.with_suffix(".starts"),
                progress=progress,
                seeds=seeds,
                short=short_in_worker
                if executor is not None
                else (None if short_residuals is None else one_short_start),
            )
        res = descent.run(ev, u0, max_nfev)
        u = res.x
        J = ev.jacobian(u, lower, upper, fd_step, central)
        r = ev.one(u).r
        ssr = float(r @ r)
        N, p = J.shape
        cov_noise_u, sv = covariance(J, ssr)
        fit_now, fit_at_start, offsets = _closing(ev, u, space.x0() if start_fit else None)
        cov_offsets_u, sources = _offset_part(offsets, J)
        cov_u = cov_noise_u + cov_offsets_u
        sources["noise"] = math.sqrt(ssr / max(N - p, 1))
        d = space.dvalue_du(u)
        cov = cov_u * np.outer(d, d)
        with np.errstate(invalid="ignore"):
            std = np.sqrt(np.diag(cov))
            x = space.unscale(u)
            rel = std / np.abs(x)
        corr = correlation(cov_u)
        span = upper - lower
        at_bound = (u - lower <= BOUND_TOLERANCE * span) | (upper - u <= BOUND_TOLERANCE * span)
        verdict = jacobian_verdict(
            space, u, J, ssr, cov_u, corr, sv, at_bound, rel_std_max, corr_max, cov_offsets_u
        )
        identifiable = np.array([n not in verdict.undetermined for n in space.names])
        fpe = (ssr / N) * (1 + p / N) / (1 - p / N) if p < N else math.inf
        return FitResult(
            names=space.names,
            x=x,
            u=u,
            start=space.unscale(space.x0()),
            std=np.where(np.isfinite(std), std, np.inf),
            rel_std=np.where(np.isfinite(rel), rel, np.inf),
            corr=corr,
            cov=cov,
            cov_noise=cov_noise_u * np.outer(d, d),
            jac=J,
            singular_values=sv,
            ssr=ssr,
            N=N,
            p=p,
            fit=fit_now,
            start_fit=fit_at_start,
            fpe=float(fpe),
            nfev=ev.nfev + phase.get("nfev", 0),
            success=bool(res.success),
            message=str(res.message),
            wall_time=time.perf_counter() - t0,
            at_bound=at_bound,
            identifiable=identifiable,
            verdict=verdict,
            failures=ev.failures + sum(f for f, _, _ in phase_stats),
            too_stiff=ev.too_stiff + sum(k for _, k, _ in phase_stats),
            last_error=ev.last_error or next((e for _, _, e in phase_stats if e), None),
            global_phase=phase,
            sources=sources,
        )
    finally:
        cache.close()
        short_cache.close()


def _closing(ev: Evaluator, u: np.ndarray, u_start: np.ndarray | None) -> tuple[dict, dict, Any]:
    """(Fit at the estimate, Fit at the start, the offset sensitivities at the estimate or
    None), simulated at once on the evaluator's executor; a Fit where the simulation fails
    is {}.  Residuals without ``offset_sensitivities`` (test doubles) have no offset part."""
    parts = getattr(ev.residuals, "parts", None) or [ev.residuals]
    calls = {}
    if ev.one(u).error is None:
        calls["fit"] = ("fit", u)
    if u_start is not None and ev.one(u_start).error is None:
        calls["start_fit"] = ("fit", u_start)
    if all(hasattr(p, "offset_sensitivities") for p in parts):
        calls["offsets"] = ("offset_sensitivities", u)
    done = dict(zip(calls, ev.calls(list(calls.values())), strict=True))
    return done.get("fit", {}), done.get("start_fit", {}), done.get("offsets")


def _offset_part(offsets: Any, J: np.ndarray) -> tuple[np.ndarray, dict]:
    """The sensor offsets' share of Cov(u) and what it holds (zero without declared offsets).

    ``offsets`` is what ``residuals.offset_sensitivities(u)`` returned: (columns ∂r/∂δ_c,
    their 1σ, a description per offset), or None for residuals without it.
    """
    p = J.shape[1]
    if offsets is None:
        return np.zeros((p, p)), {"offsets": {}}
    S, sigma, described = offsets
    if not described:
        return np.zeros((p, p)), {"offsets": {}}
    return offset_covariance(J, S, sigma), {"offsets": described}
