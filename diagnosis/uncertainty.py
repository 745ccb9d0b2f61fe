"""The uncertainty budget of a diagnosis: every source that moves the estimate, in σ (GUM).

**The Jacobian of the covariance is a central difference** at the estimate
(``central_jacobian``), not the optimiser's forward difference.  The valley is curved: a
forward step of 3e-3 in the scaled space picks up half the second derivative across it, which
on a fleet record (R_00 × 1.5, −25 °C) doubled the smallest singular value (0.35 against
0.15 from central steps of 1e-3, 3e-3 and 1e-2 alike) and so halved σ.  Four extra
simulations, run in parallel.  A central difference along the valley measures little signal
per step, so the co-simulation must be smooth in the parameters at that scale: the
diagnosis runs the engine's substeps at ``condition.ENGINE_RTOL``, without which σ moved by
±10 % with the fit's end point.

The fit's own covariance (the Newey–West sandwich of ``condition.hac_covariance``) describes
measurement noise.  The virtual fleet showed that it is not what limits a diagnosis: SOC_0
and R_00 correlate at 0.99 along a shallow valley, and errors that last the whole crank move
the estimate along it by several of those σ without showing in the residuals (the fit absorbs
them).  Measured on fleet records (benchmarks/README.md, "diagnosis.py"): a 10 mV offset of
the voltage probe moves SOC_0 by 0.010, five noise σ; without any sensor error the
co-simulation's discretisation alone moves it by 0.0016, eight noise σ.  Each
such source is therefore carried into the covariance as a GUM type-B term, linearised through
the fit's Jacobian J (N × p, scaled space): a systematic change δr of the residuals moves the
least-squares estimate by Δu = −J⁺ δr (Gauss–Newton), so a source with 1σ change δr adds
Δu Δuᵀ (``estimation.uncertainty.offset_covariance`` with δr as its column and σ = 1).

Sources (keys of ``Budget.terms``):

* ``noise``: the HAC covariance of the fit (white and short-correlated residuals), as if the
  switch-on instant were known;
* ``switch-on instant``: what not knowing it adds — t_0 is fitted with the battery
  (docs/onboard.md, (N3)), so its information is shared: the HAC covariance with t_0 free
  less the one with t_0 held (the Schur complement of t_0's block); the sum of both is the
  fit's noise covariance;
* ``sensor offsets``: the constant offset of each fitted channel, 1σ from the record's declared
  accuracy (``estimation.sensors``) — for speed and current what is left after subtracting the
  standstill zero reading (its standard error), for the voltage the declared accuracy itself;
  the sensitivity is the output's residual weight on its block (r = w·(measured − simulated));
* ``discretisation``: the co-simulation at h against the exact solution the records obey,
  estimated by step halving (Richardson): with the master's order p (extrapolation 1: p = 2,
  measured 1.85–2.39 in benchmarks/cosim.py) y_h − y ≈ (y_h − y_{h/2})·2^p/(2^p − 1); one
  simulation at h/2 (twice the cost of one at h);
* ``convergence``: the Gauss–Newton step still left at the end of the fit, −J⁺r (the fit stops
  at a relative cost change of 1e-4; with its central differences, ``condition.FD_SCHEME``,
  that leaves a fraction of σ — σ(SOC_0) 0.0005–0.0018 of 0.003–0.006 on seven of the eight
  EEC1 fleet records; 0.017 of 0.020 on the C_0 × 0.7 one, whose fade the fit cannot
  describe — where the forward-difference fit had stalled, e.g. 0.018 of 0.020 on a new
  battery); free;
* ``calibration``: the engine and starter parameters are estimates; each one whose standard
  deviation the calibration reports (``estimates.json`` beside its ``parameters.json``) is
  moved by +1σ in one simulation, and the change of the residuals is propagated, combined
  with the joint fit's correlation matrix where the calibration's final set is a joint fit
  (friction constants trade off strongly), else as independent (the report says which).

* ``model error``: where the new battery's calibration (the battery stage) found its structure
  misfitting records of known state, the SOC_0/R_00 errors a diagnosis with that battery
  makes on them (``estimation.model_error.diagnosis_error``: Σ_me, with the correlation of
  the two) — the bias a wrong battery model leaves and no residual of the diagnosed record
  shows; present only then (docs/estimation.md, "Model error in a diagnosis").
* ``extrapolation``: where the estimated SOC_0 lies outside the SOC range of those records, the
  model is extrapolated, and its error there was never measured.  The calibration's records
  show how the diagnosis error e(s) = (SOC_0 − SOC_0,true, R_00 ratio − 1) changes with the
  true SOC s toward the range's edge: the least-squares line e(s) = a + b·s through the
  records of the half of the range nearest the edge that the estimate lies beyond
  (``CalibrationRange``).  The error at the edge is the calibration's own (covered by
  ``model error`` where it declared one); beyond it by d (the distance from the edge to the
  estimate) the error changes by b·d, with b known to its standard error: the term is the mean
  square of that change, d²·(b̂ b̂ᵀ + Cov(b̂)), a type-B term with the line's k − 2 degrees of
  freedom (docs/estimation.md, "Outside the calibration's SOC range").  Inside the range it
  is absent (d = 0), so an estimate inside is unchanged bit for bit.

The bias-like terms (discretisation, convergence) are a single estimated error, not a spread:
the estimate is not corrected by them (the step-halving estimate of the error is itself
uncertain), and the estimated size is used as the standard uncertainty of that effect.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estimation.checks import DataError
from estimation.execution import map_interruptible
from estimation.optimiser import Evaluator
from estimation.residuals import CrankingResiduals, Evaluation
from estimation.sensors import SensorAccuracy
from estimation.uncertainty import offset_covariance
from fmus.parameters import ParameterError, merge
from fmus.physics.units import RPM_PER_RAD_S

COSIM_ORDER = 2.0
"""Observed order of the master with extrapolation 1 (benchmarks/README.md, cosim.py)."""

CHANNEL_OF_OUTPUT = {"rpm": "omega", "U_b": "U_b", "I": "I"}
"""Residual output → sensor channel whose constant offset it carries."""

UNIT_OF_OUTPUT = {"rpm": RPM_PER_RAD_S, "U_b": 1.0, "I": 1.0}
"""Channel σ (SI) × this = σ in the output's unit (the speed residual is in rpm)."""


@dataclass
class Budget:
    """Covariance terms of the scaled estimate u, per source, and what each was made of."""

    terms: dict[str, np.ndarray]
    details: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def total(self) -> np.ndarray:
        return sum(self.terms.values())

    def reported(self, g: np.ndarray, names: list[str]) -> dict[str, Any]:
        """Per source the standard deviation of each reported quantity (``g`` = d(reported)/du)
        and its share of the total variance, plus the source's details."""
        total = np.diag(self.total) * g**2
        out = {}
        for source, cov in self.terms.items():
            var = np.diag(cov) * g**2
            out[source] = {
                "std": {n: float(math.sqrt(max(v, 0.0))) for n, v in zip(names, var, strict=True)},
                "variance_share": {
                    n: float(v / t) if t > 0 else None
                    for n, v, t in zip(names, var, total, strict=True)
                },
                **self.details.get(source, {}),
            }
        return out


def central_jacobian(
    res: CrankingResiduals,
    u: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    step: float,
    executor: Executor | None = None,
    r0: np.ndarray | None = None,
    fallback: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """(r(u + h e_k) − r(u − h e_k)) / 2h per column, and the number of simulations.

    One-sided where a bound is nearer than h, or where the simulation on one side fails (a
    battery that runs empty at the lower SOC; needs ``r0`` = r(u)); ``fallback``'s column
    (the fit's forward difference) where both fail.  See the module docstring for why."""
    lower, upper = bounds
    u = np.asarray(u, float)
    lo = np.maximum(u - step, lower)
    hi = np.minimum(u + step, upper)
    points = []
    for k in range(u.size):
        a, b = u.copy(), u.copy()
        a[k], b[k] = lo[k], hi[k]
        points += [a, b]
    ev = Evaluator(res, executor)
    out = ev.many(points)
    cols = []
    for k in range(u.size):
        a, b = out[2 * k], out[2 * k + 1]
        if a.error is None and b.error is None:
            cols.append((b.r - a.r) / (hi[k] - lo[k]))
        elif r0 is not None and b.error is None and hi[k] > u[k]:
            cols.append((b.r - r0) / (hi[k] - u[k]))
        elif r0 is not None and a.error is None and lo[k] < u[k]:
            cols.append((r0 - a.r) / (u[k] - lo[k]))
        elif fallback is not None:
            cols.append(fallback[:, k])
        else:
            raise RuntimeError(f"Jacobian at the estimate: simulation failed: {a.error or b.error}")
    return np.column_stack(cols), ev.nfev


def _column(res: CrankingResiduals, output: str, scale: float) -> np.ndarray:
    """δr of a constant +scale on ``output``'s measured signal: its weight on its block."""
    n = res.t.size
    col = np.zeros(n * len(res.outputs))
    k = res.outputs.index(output)
    col[k * n : (k + 1) * n] = res._weights()[output] * scale
    return col


def offset_term(
    res: CrankingResiduals, jac: np.ndarray, accuracy: SensorAccuracy
) -> tuple[np.ndarray, dict[str, Any]]:
    """Cov(u) of the fitted channels' constant offsets (module docstring)."""
    cols, sigmas, used = [], [], {}
    for output in res.outputs:
        channel = CHANNEL_OF_OUTPUT[output]
        sigma = accuracy.sigma[channel] * UNIT_OF_OUTPUT[output]
        cols.append(_column(res, output, 1.0))
        sigmas.append(sigma)
        used[output] = {"sigma": sigma, "source": accuracy.source[channel]}
    cov = offset_covariance(jac, np.column_stack(cols), np.array(sigmas))
    return cov, {"channels": used}


def _shift(jac: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """Δu = −J⁺ δr: where the least-squares estimate moves when the residuals change by δr."""
    return -np.linalg.lstsq(jac, dr, rcond=None)[0]


def half_step(res: CrankingResiduals) -> CrankingResiduals:
    """The same residuals through the co-simulation at half its communication step."""
    half = copy.copy(res)
    half.step = res.step / 2.0
    return half


def discretisation_term(
    res: CrankingResiduals,
    u: np.ndarray,
    r_h: np.ndarray,
    jac: np.ndarray,
    ev: Evaluation | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Richardson estimate of the co-simulation's error at h, propagated (module docstring).

    ``ev``: ``half_step(res).evaluate(u)`` where the caller has run it already (on a worker,
    beside the simulations at the estimate); else it runs here."""
    if ev is None:
        ev = half_step(res).evaluate(u)
    if ev.error is not None:  # not counted, and said so (the report warns)
        return np.zeros((u.size, u.size)), {"step_s": res.step, "failed": ev.error}
    q = 2.0**COSIM_ORDER / (2.0**COSIM_ORDER - 1.0)
    dr = q * (ev.r - r_h)  # r_exact − r_h (r = w·(m − y), so δr = w·(y_h − y_exact))
    du = _shift(jac, dr)
    rms = {}
    n = res.t.size
    for k, output in enumerate(res.outputs):
        w = res._weights()[output]
        rms[output] = float(np.sqrt(np.mean((dr[k * n : (k + 1) * n] / w) ** 2)))
    return np.outer(du, du), {
        "step_s": res.step,
        "order": COSIM_ORDER,
        "rms_signal_error": rms,
        "shift_u": du.tolist(),
    }


def convergence_term(jac: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """The Gauss–Newton step left at the fit's end, as the standard uncertainty of stopping."""
    du = _shift(jac, r)
    return np.outer(du, du), {"shift_u": du.tolist()}


def _moved(res: CrankingResiduals, fmu: str, name: str, value: float) -> CrankingResiduals:
    out = copy.copy(res)
    out.space = res.space.with_base(merge(res.space.base, {fmu: {name: value}}))
    return out


def _evaluate(args: tuple[CrankingResiduals, np.ndarray]):
    res, u = args
    return res.evaluate(u)


@dataclass(frozen=True)
class CalibrationUncertainty:
    """The calibrated engine/starter values' standard deviations and, where the calibration
    gives it (a joint fit), their correlation matrix (rows in the order of ``sigma``)."""

    sigma: dict[str, float] = field(default_factory=dict)
    correlation: np.ndarray | None = None
    source: str | None = None
    """The estimates.json they came from (None: the calibration is taken as exact)."""


def _sqrt_psd(corr: np.ndarray) -> np.ndarray:
    """L with L Lᵀ = corr (eigen-decomposition; tiny negative eigenvalues from rounding → 0)."""
    w, v = np.linalg.eigh(0.5 * (corr + corr.T))
    return v * np.sqrt(np.clip(w, 0.0, None))


def calibration_term(
    res: CrankingResiduals,
    u: np.ndarray,
    r: np.ndarray,
    jac: np.ndarray,
    cal_unc: CalibrationUncertainty,
    executor: Executor | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Cov(u) from the calibration's own uncertainty: one simulation per parameter at +1σ,
    the columns combined with the calibration's correlation (independent without one):
    Cov = J⁺ S R Sᵀ J⁺ᵀ = Σ_c g_c g_cᵀ over the columns of S·L, L Lᵀ = R."""
    keys = [k for k, s in cal_unc.sigma.items() if s and math.isfinite(s)]
    if not keys:
        return np.zeros((u.size, u.size)), {"parameters": {}, "simulations": 0}
    tasks = []
    for key in keys:
        fmu, name = key.split(".", 1)
        value = float(res.space.base[fmu][name])
        tasks.append((_moved(res, fmu, name, value + cal_unc.sigma[key]), u))
    evs = map_interruptible(executor, _evaluate, tasks)
    cols, per = [], {}
    for key, ev in zip(keys, evs, strict=True):
        if ev.error is not None:  # a +1σ value the co-simulation cannot run: a zero column
            cols.append(np.zeros_like(r))
            per[key] = {"std": cal_unc.sigma[key], "failed": ev.error}
            continue
        cols.append(ev.r - r)
        per[key] = {"std": cal_unc.sigma[key], "shift_u": _shift(jac, ev.r - r).tolist()}
    S = np.column_stack(cols)
    if cal_unc.correlation is not None:
        idx = [list(cal_unc.sigma).index(k) for k in keys]
        S = S @ _sqrt_psd(np.asarray(cal_unc.correlation)[np.ix_(idx, idx)])
        how = "from the calibration's joint fit"
    else:
        how = "not given: taken as independent"
    cov = offset_covariance(jac, S, np.ones(S.shape[1]))
    return cov, {"parameters": per, "simulations": len(keys), "correlations": how}


@dataclass(frozen=True)
class ModelError:
    """The model error a diagnosis inherits from its new battery's calibration: the covariance
    Σ_me of the SOC_0/R_00-ratio errors (reported units) the battery stage measured on
    ``records`` records of known state (``estimation.model_error``), where it declared one."""

    names: tuple[str, ...]
    covariance: np.ndarray
    records: int
    source: str
    note: str = ""

    @property
    def dof(self) -> float:
        """Degrees of freedom of Σ_me (GUM G.4: a variance from k records: ν ≈ k)."""
        return float(self.records)


@dataclass(frozen=True)
class ErrorTrend:
    """How a diagnosis's error changes with the true SOC near one edge of the calibration's
    range: the least-squares slope b̂ (per unit SOC, of ``CalibrationRange.names``) through
    ``records`` records, and Cov(b̂) from their scatter about the line."""

    slope: np.ndarray
    covariance: np.ndarray
    records: int

    @property
    def dof(self) -> float:
        """k − 2: the line's two coefficients are estimated from k records."""
        return float(self.records - 2)


@dataclass(frozen=True)
class CalibrationRange:
    """The SOC range of the records on which the new battery's calibration measured a
    diagnosis's error (``estimation.model_error.diagnosis_error``), and that error's trend
    toward each edge (module docstring, ``extrapolation``)."""

    names: tuple[str, ...]
    soc_range: tuple[float, float]
    below: ErrorTrend | None
    above: ErrorTrend | None
    source: str

    def beyond(self, soc: float) -> tuple[float, ErrorTrend | None]:
        """The distance d ≥ 0 of ``soc`` outside the range and the trend of that side."""
        lo, hi = self.soc_range
        if soc < lo:
            return lo - soc, self.below
        if soc > hi:
            return soc - hi, self.above
        return 0.0, None

    def covariance(self, soc: float) -> np.ndarray | None:
        """d²·(b̂ b̂ᵀ + Cov(b̂)) at ``soc`` (reported units); None inside the range or where the
        side has no trend."""
        d, trend = self.beyond(soc)
        if d <= 0.0 or trend is None:
            return None
        return d * d * (np.outer(trend.slope, trend.slope) + trend.covariance)


MIN_TREND_RECORDS = 4
"""Fewest records for an error trend (a line with at least 2 degrees of freedom)."""


def error_trend(soc: np.ndarray, errors: np.ndarray) -> ErrorTrend | None:
    """The line e = a + b·s through records at true SOC ``soc`` with errors ``errors`` (k × m):
    b̂ = Σ(s − s̄)(e − ē)/S_xx, Cov(b̂) = Σ_res/S_xx with Σ_res = RᵀR/(k − 2) the scatter about
    the line (multivariate least squares); None for too few records or one SOC."""
    k = soc.size
    if k < MIN_TREND_RECORDS:
        return None
    ds = soc - soc.mean()
    sxx = float(ds @ ds)
    if sxx <= 0.0:
        return None
    de = errors - errors.mean(axis=0)
    b = ds @ de / sxx
    resid = de - np.outer(ds, b)
    return ErrorTrend(b, resid.T @ resid / (k - 2) / sxx, k)


_ENTRY_ERRORS = (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError)
"""What a malformed estimates.json entry raises while it is read (turned into a DataError)."""


def _diagnosis_entry(
    path: Path | None, field_name: str, parse: Callable[[dict[str, Any]], Any]
) -> tuple[Path, Any] | None:
    """``parse`` of the battery stage's ``model_error.diagnosis`` entry in the estimates.json
    beside the battery file ``path``, with that file; None where there is no such file or
    ``parse`` returns None.  A malformed entry (``parse`` raising): DataError naming the file
    and ``field_name``, so a diagnosis never stops on a traceback from a calibration's file."""
    if path is None:
        return None
    est = Path(path).with_name("estimates.json")
    if not est.is_file():
        return None
    try:
        doc = json.loads(est.read_text(encoding="utf-8"))
        out = parse((doc.get("model_error") or {}).get("diagnosis") or {})
    except _ENTRY_ERRORS as e:
        raise DataError(
            f"{est}: {field_name}: not a battery stage's entry "
            f"({type(e).__name__}: {e}); it lies beside the battery file {path}",
            file=str(est),
        ) from None
    return None if out is None else (est, out)


def _records_of(entry: dict[str, Any]) -> tuple | None:
    """The names, true SOC, errors and 'not at a bound' flags of an entry's records."""
    rows = [r for r in (entry.get("records") or {}).values() if "error" in r]
    if not rows:
        return None
    names = tuple(entry["names"])
    soc = np.array([float(r["SOC_0"]) for r in rows])
    errors = np.array([[float(x) for x in r["error"]] for r in rows])
    free = np.array([not any(r.get("at_bound") or []) for r in rows])
    if errors.shape != (len(rows), len(names)) or not np.all(np.isfinite(errors)):
        raise ValueError(f"errors {errors.shape} for {len(names)} names")
    return names, soc, errors, free


def calibration_range_of(path: Path | None) -> CalibrationRange | None:
    """The ``CalibrationRange`` of the records in the ``model_error.diagnosis`` entry of the
    estimates.json beside the battery file ``path`` (declared model error or not); None where
    there is none.  A record whose refit ended at a bound (SOC_0 = 1 on a full battery: its
    error is cut off there) marks the range but is left out of the trends."""
    got = _diagnosis_entry(path, "model_error.diagnosis.records", _records_of)
    if got is None:
        return None
    est, (names, soc, errors, free) = got
    lo, hi = float(soc.min()), float(soc.max())
    mid = 0.5 * (lo + hi)
    low, high = free & (soc <= mid), free & (soc >= mid)
    return CalibrationRange(
        names,
        (lo, hi),
        error_trend(soc[low], errors[low]),
        error_trend(soc[high], errors[high]),
        str(est),
    )


def extrapolation_term(
    names: list[str], g: np.ndarray, rng: CalibrationRange, soc: float
) -> tuple[np.ndarray, dict[str, Any]] | None:
    """Cov(u) of the extrapolation beyond the calibration's SOC range at the estimate ``soc``
    (module docstring), in the scaled space as ``model_error_term``; None inside the range or
    without a trend on that side."""
    cov_rep = rng.covariance(soc)
    if cov_rep is None:
        return None
    d, trend = rng.beyond(soc)
    idx = [(i, rng.names.index(n)) for i, n in enumerate(names) if n in rng.names]
    cov = np.zeros((len(names), len(names)))
    for i, a in idx:
        for j, b in idx:
            cov[i, j] = cov_rep[a, b] / (g[i] * g[j])
    return cov, {
        "method": "the change of the diagnosis error over the distance beyond the "
        "calibration's SOC range, from the error trend of its records toward that edge: "
        "d²·(b bᵀ + Cov(b))",
        "soc_range": list(rng.soc_range),
        "distance": d,
        "slope": dict(zip(rng.names, trend.slope.tolist(), strict=True)),
        "slope_std": dict(zip(rng.names, np.sqrt(np.diag(trend.covariance)).tolist(), strict=True)),
        "records": trend.records,
        "dof": trend.dof,
        "file": rng.source,
    }


def _declared_error(entry: dict[str, Any]) -> tuple | None:
    """The names, covariance, record count and note of an entry that declares a misfit."""
    if not entry or not entry.get("misfit"):
        return None
    names = tuple(entry["names"])
    cov = np.asarray(entry["covariance"], dtype=float)
    records = int(entry["records_used"])
    if cov.shape != (len(names), len(names)) or not np.all(np.isfinite(cov)) or records < 1:
        raise ValueError(f"covariance {cov.shape} for {len(names)} names, {records} records")
    return names, cov, records, str(entry.get("note", ""))


def model_error_of(path: Path | None) -> ModelError | None:
    """The ``model_error.diagnosis`` entry of the estimates.json beside the battery file
    ``path`` where it declares a model error; None where there is none (no file, an older
    stage, no misfit).  A malformed entry: DataError naming the file."""
    got = _diagnosis_entry(path, "model_error.diagnosis", _declared_error)
    if got is None:
        return None
    est, (names, cov, records, note) = got
    return ModelError(names, cov, records, str(est), note)


def model_error_term(
    names: list[str], g: np.ndarray, me: ModelError
) -> tuple[np.ndarray, dict[str, Any]]:
    """Cov(u) of the inherited model error: Σ_me over the reported ``names`` it holds, turned
    into the scaled space by the reported-per-u derivatives ``g`` (Cov_u = Σ_me / g gᵀ); the
    others (C_0, t_0) get none."""
    idx = [(i, me.names.index(n)) for i, n in enumerate(names) if n in me.names]
    cov = np.zeros((len(names), len(names)))
    for i, a in idx:
        for j, b in idx:
            cov[i, j] = me.covariance[a, b] / (g[i] * g[j])
    return cov, {
        "method": "SOC_0/R_00 errors of a diagnosis at the calibration's battery on records of "
        "known state, beyond their noise and sensor offsets (method of moments)",
        "records": me.records,
        "dof": me.dof,
        "file": me.source,
        "note": me.note,
    }


def _number(value: Any, where: str) -> float | None:
    if value is None:
        return None
    if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ParameterError(f"{where}: {value!r} is not a number ≥ 0")
    return float(value)


def calibration_uncertainty(
    parameters_path: Path | None, components: tuple[str, ...]
) -> CalibrationUncertainty:
    """The calibrated engine/starter values' σ from the ``estimates.json`` beside the
    calibration's ``parameters.json``: its ``final`` set (what parameters.json holds), with the
    joint fit's correlation matrix when the final set is the joint fit; an older file's
    ``weighted`` (4.1) σ, independent.  Battery values are left out (the diagnosis estimates
    the battery) and so are values without σ (undetermined: the report lists what entered).

    No such file: the calibration is taken as exact.  A file that is not a stage's
    estimates.json: DataError naming it.
    """
    if parameters_path is None:
        return CalibrationUncertainty()
    path = Path(parameters_path).with_name("estimates.json")
    if not path.is_file():
        return CalibrationUncertainty()
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        table = doc.get("final") or doc["weighted"]
        if not isinstance(table, dict):
            raise TypeError("'final'/'weighted' is not an object")
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise DataError(
            f"{path}: weighted: not the estimates.json of a stage ({type(e).__name__}: {e}); "
            f"it lies beside the calibration {parameters_path} and would give its "
            "uncertainty: move it away to take the calibration as exact",
            file=str(path),
        ) from None
    sigma = {}
    for key, entry in table.items():
        fmu = key.split(".", 1)[0]
        if fmu not in components or fmu.startswith("Battery") or not isinstance(entry, dict):
            continue
        std = _number(entry.get("std"), f"{path}: {key}.std")
        if std is not None:
            sigma[key] = std
    return CalibrationUncertainty(sigma, _joint_correlation(doc, table, list(sigma)), str(path))


def _joint_correlation(doc: dict, final: dict, keys: list[str]) -> np.ndarray | None:
    """The joint fit's correlation among ``keys`` when the final set is that fit, else None."""
    joint = doc.get("joint")
    if not keys or not isinstance(joint, dict) or joint.get("status") != "ok":
        return None
    if not all(str(final[k].get("source", "")).startswith("joint fit") for k in keys):
        return None
    names = list(joint.get("parameters") or {})
    corr = np.asarray(joint.get("correlation"), dtype=float)
    if corr.shape != (len(names), len(names)) or not all(k in names for k in keys):
        return None
    idx = [names.index(k) for k in keys]
    sub = corr[np.ix_(idx, idx)]
    return sub if np.all(np.isfinite(sub)) else None


def _psd_part(cov: np.ndarray) -> np.ndarray:
    """``cov`` without its negative eigenvalues.  For white residuals the difference of the
    two noise covariances is a Schur complement, positive semi-definite; the HAC sandwich
    does not guarantee that, and a negative variance must not shrink the total."""
    lam, vec = np.linalg.eigh(0.5 * (cov + cov.T))
    return (vec * np.maximum(lam, 0.0)) @ vec.T


def budget(
    res: CrankingResiduals,
    u: np.ndarray,
    r: np.ndarray,
    jac: np.ndarray,
    cov_noise: np.ndarray,
    accuracy: SensorAccuracy,
    cal,
    executor: Executor | None = None,
    cov_noise_known_t0: np.ndarray | None = None,
    half: Evaluation | None = None,
    reported: tuple[list[str], np.ndarray] | None = None,
    soc: float | None = None,
) -> Budget:
    """Every source of the module docstring at the estimate ``u`` (residuals ``r``, Jacobian
    ``jac``, noise covariance ``cov_noise``; ``cal`` a ``diagnosis.calibration.Calibration``).

    ``cov_noise_known_t0``: the noise covariance had the switch-on instant been known (t_0's
    row and column zero); given, the noise term is split into it and the ``switch-on
    instant`` term, their difference.  ``half``: the residuals at ``u`` at half the step
    (``discretisation_term``), if already simulated.  ``reported``: the reported names of
    u's coordinates and d(reported)/du, for the model-error term (given in reported units);
    ``soc``: the estimated SOC_0, for the extrapolation term."""
    terms = {"noise": cov_noise}
    details: dict[str, dict[str, Any]] = {"noise": {"method": "Newey–West HAC"}}
    if cov_noise_known_t0 is not None:
        terms["noise"] = cov_noise_known_t0
        terms["switch-on instant"] = _psd_part(cov_noise - cov_noise_known_t0)
        details["noise"]["note"] = "with the switch-on instant known"
        details["switch-on instant"] = {
            "method": "the HAC noise covariance with t_0 fitted, less the one with t_0 known "
            "(its positive semi-definite part)"
        }
    terms["sensor offsets"], details["sensor offsets"] = offset_term(res, jac, accuracy)
    terms["discretisation"], details["discretisation"] = discretisation_term(res, u, r, jac, half)
    details["discretisation"]["simulations"] = 1
    terms["convergence"], details["convergence"] = convergence_term(jac, r)
    terms["calibration"], details["calibration"] = calibration_term(
        res, u, r, jac, cal.uncertainty, executor
    )
    details["calibration"]["file"] = cal.uncertainty.source
    if cal.model_error is not None and reported is not None:
        terms["model error"], details["model error"] = model_error_term(*reported, cal.model_error)
    if cal.soc_range is not None and reported is not None and soc is not None:
        outside = extrapolation_term(*reported, cal.soc_range, soc)
        if outside is not None:
            terms["extrapolation"], details["extrapolation"] = outside
    return Budget(terms, details)
