"""Model error in the battery stage's σ: is the chosen structure's misfit noise, or the model?

A fit's covariance s²·(JᵀJ)⁻¹ assumes white residuals.  A structure that cannot follow the
battery leaves residuals that are larger than the sensor noise and correlated from sample to
sample, and its per-record estimates then scatter beyond their σ: the noise-only σ is too
small.  Per estimation record (from its ``signals/<record>.csv``):

* the white noise the residual must hold even for a right model: the voltage sensor's σ_n,
  from the measured U_b on the rest before the switch-on (the fit window's first
  ``margins[0]`` seconds), and the current sensor's noise as the simulation passes it on
  (the simulated U_b is driven by the measured current: R_0·σ_I ≈ 20 mV on the test cell's
  records, as much as σ_n), σ_in from the simulated U_b over the record; both as
  1.4826·MAD(Δ)/√2 of first differences, which neither a slow drift nor the few jumps of the
  inrush inflate; σ_w = √(σ_n² + σ_in²);
* the residual's RMS and its lag-1 autocorrelation ρ₁; the noise-floor Fit
  100·(1 − σ_w·√N/‖y − ȳ‖), the best a right model could reach;
* misfit when RMS > ``RMS_RATIO``·σ_w or ρ₁ > ``RHO_LIMIT``.

Where any record misfits, the stage says so and widens each final σ (docs/estimation.md,
"Model error"):

    σ_w² = ((1 + ρ̄)/(1 − ρ̄))·σ² + τ²

the first term the variance inflation of AR(1)-correlated residuals (ρ̄ the median ρ₁ of the
misfitting records: N samples carry only N·(1 − ρ̄)/(1 + ρ̄) independent ones), the second
the between-record variance τ² of the per-record estimates (DerSimonian–Laird): how much more
the records disagree than their σ allow, the misfit seen from the other records.  Without a
misfit the σ stay as they are.

**The model error a diagnosis inherits** (``diagnosis_error``; docs/estimation.md, "Model
error in a diagnosis").  A diagnosis (``diagnosis.condition``) holds the battery at this
stage's final set and fits only SOC_0 and R_00 to one crank.  Where the structure misfits, the
final set is right on average over the estimation records but not at every SOC and
temperature, and the diagnosis absorbs the difference into SOC_0 and R_00: a bias that no
residual of the diagnosed record shows (its fit moves along the SOC_0–R_00 valley).  The stage
measures that bias where the truth is known — on its own records, whose SOC_0 is set by the
test bench and whose R_00 is the final set's (one battery): each record (estimation and held
out) is refitted in SOC_0 and R_00 alone, over the crank (switch-on to the end: the window a
diagnosis sees), at the final set, giving the error e_i = (SOC_0 − SOC_0,true,
R_00/R_00,final − 1) and its covariance C_i had the model been right (white noise σ_w²(JᵀJ)⁻¹
plus the sensors' declared offsets, as in the fit).  Then

    Q = Σ e_iᵀ C_i⁻¹ e_i  ~  χ²(2k)   for a right model (k records),

and the model error is declared where Q exceeds its ``LEVEL`` quantile (a heterogeneity test,
Cochran's Q with the truth known) *and* the structure misfits the records at the final set
(a refit's residual over the crank fails ``RMS_RATIO`` or ``RHO_LIMIT`` on at least one
record: the rule above).  Both, because on records of the thesis structure made by the
package's own test cell the refit at the *true* battery already gives Q ≈ 3× its degrees of
freedom (SOC_0 errors ≤ 0.015, R_00 −0.3 % on average: the test cell's sensor chain, not
the structure) while every residual is at the noise (RMS/σ_w ≈ 1): that is the diagnosis's
own systematic error, which its budget carries in the sensor-offset and discretisation
terms, not a model error.  Where declared, the method-of-moments covariance

    Σ_me = PSD part of (1/k) Σ (e_i e_iᵀ − C_i)

(E[e_i e_iᵀ] = C_i + Σ_me; the mean error is kept in, since a diagnosis does not correct it),
SOC_0 and R_00's correlation included.  It enters a diagnosis's budget as a type-B term
estimated from k records (``diagnosis.uncertainty.model_error_term``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from fmus.parameters import merge

from .execution import map_interruptible
from .optimiser import fit
from .residuals import BatteryResiduals
from .space import ParameterSpace
from .stage_inputs import base_parameters
from .uncertainty import offset_covariance

RMS_RATIO = 1.5
"""Residual RMS above this multiple of the white noise σ_w is misfit (a right model's residual
has RMS ≈ σ_w; the test cell's constant sensor offsets add ≈ 10 % to it)."""

RHO_LIMIT = 0.5
"""Lag-1 autocorrelation of the residuals above this is misfit (white: |ρ₁| ≲ 2/√N)."""

RHO_CAP = 0.999
"""ρ̄ is capped here so that the inflation stays finite (√1999 ≈ 45)."""

MIN_REST = 8
"""Fewest rest samples for a noise level; below it the record's noise is not judged."""

DIAGNOSED = ("Battery.SOC_0", "Battery.R_00")
"""What a diagnosis fits of the battery (``diagnosis.condition``): the model error a diagnosis
inherits is measured in these."""
DIAGNOSED_NAMES = ("SOC_0", "R_00_ratio")
"""Their names in a diagnosis (R_00 as the ratio to the new battery's, here the final set's)."""
LEVEL = 0.95
"""Q above its χ²(2k) quantile at this level declares a model error: a right model is taken for
a wrong one in 5 % of calibrations, and then with a small Σ_me."""
REFIT_NFEV = 20
"""Least-squares evaluations of a two-parameter refit (from the truth it ends in 5–15)."""


def record_misfit(signals: Path, rest_s: float) -> dict[str, Any] | None:
    """The misfit figures of one record from its signals CSV (None without the columns)."""
    data = np.genfromtxt(signals, delimiter=",", names=True)
    names = data.dtype.names or ()
    measured = next((n for n in names if n.startswith("measured_U_b")), None)
    simulated = next((n for n in names if n.startswith("simulated_U_b")), None)
    if measured is None or simulated is None:
        return None
    t, y, y_sim = data[names[0]], data[measured], data[simulated]
    r = y - y_sim
    rest = y[t < t[0] + rest_s]
    sigma_n = white_noise(rest) if rest.size >= MIN_REST else None
    sigma_in = white_noise(y_sim)
    sigma_w = None if sigma_n is None else math.hypot(sigma_n, sigma_in)
    rms = float(np.sqrt(np.mean(r * r)))
    rho = float(np.sum(r[1:] * r[:-1]) / np.sum(r * r)) if np.any(r) else 0.0
    spread = float(np.linalg.norm(y - np.mean(y)))
    floor = None
    if sigma_w is not None and spread > 0:
        floor = 100.0 * (1.0 - sigma_w * math.sqrt(y.size) / spread)
    reasons = []
    if sigma_w is not None and rms > RMS_RATIO * sigma_w:
        reasons.append(
            f"residual RMS {1e3 * rms:.3g} mV > {RMS_RATIO:g} × white noise {1e3 * sigma_w:.3g} mV"
        )
    if rho > RHO_LIMIT:
        reasons.append(f"residuals correlated: lag-1 autocorrelation {rho:.3f} > {RHO_LIMIT:g}")
    return {
        "samples": int(y.size),
        "noise_sigma_V": sigma_n,
        "input_noise_sigma_V": sigma_in,
        "white_sigma_V": sigma_w,
        "residual_rms_V": rms,
        "rho1": rho,
        "noise_floor_fit_percent": floor,
        "misfit": bool(reasons),
        "reasons": reasons,
    }


def white_noise(x: np.ndarray) -> float:
    """σ of the white part of ``x``: 1.4826·MAD of its first differences / √2 (robust: a slow
    signal and a few jumps leave it alone)."""
    d = np.diff(np.asarray(x, dtype=float))
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def between_records_variance(pairs: list[tuple[float, float]]) -> float:
    """DerSimonian–Laird τ² of estimates (θ_i, σ_i): max(0, (Q − (k − 1))/(S₁ − S₂/S₁)) with
    Q = Σ w_i (θ_i − θ̄)², w_i = 1/σ_i², S₁ = Σ w_i, S₂ = Σ w_i²; 0 for fewer than 2."""
    pairs = [(v, s) for v, s in pairs if s is not None and math.isfinite(s) and s > 0]
    if len(pairs) < 2:
        return 0.0
    w = np.array([1.0 / (s * s) for _, s in pairs])
    v = np.array([v for v, _ in pairs])
    mean = float(np.sum(w * v) / np.sum(w))
    q = float(np.sum(w * (v - mean) ** 2))
    s1, s2 = float(np.sum(w)), float(np.sum(w * w))
    return max(0.0, (q - (len(pairs) - 1)) / (s1 - s2 / s1))


def widen(result: Any, folder: Path) -> dict[str, Any]:
    """Judge the estimation records of a battery ``result`` (a ``stage_result.StageResult`` whose
    signals are in ``folder/signals``) and, where they misfit, widen ``result.final``'s σ in
    place (the noise-only σ kept as ``std_without_model_error``).  The entry for
    estimates.json."""
    rest_s = result.options.margins[0]
    per_record = {}
    for r in result.records:
        if r["role"] != "estimation" or r["status"] != "ok":
            continue
        path = folder / "signals" / f"{Path(r['file']).stem}.csv"
        if path.is_file():
            figures = record_misfit(path, rest_s)
            if figures is not None:
                per_record[Path(r["file"]).name] = figures
    misfits = [f for f in per_record.values() if f["misfit"]]
    entry: dict[str, Any] = {
        "records": per_record,
        "misfit": bool(misfits),
        "misfit_records": sum(1 for _ in misfits),
        "rms_ratio_limit": RMS_RATIO,
        "rho1_limit": RHO_LIMIT,
    }
    if not misfits:
        entry["note"] = "residuals at the noise level and uncorrelated: σ are noise-only"
        return entry
    rho = min(float(np.median([f["rho1"] for f in misfits])), RHO_CAP)
    inflation = math.sqrt((1.0 + max(rho, 0.0)) / (1.0 - max(rho, 0.0)))
    widened = {}
    for name, final in result.final.items():
        pairs = [
            (t[name]["value"], t[name]["std"])
            for t in (r.get("parameters") or {} for r in result.records)
            if name in t and t[name]["identifiable"]
        ]
        tau2 = between_records_variance(pairs)
        std = final.get("std")
        if std is None:
            continue
        new = math.sqrt((inflation * std) ** 2 + tau2)
        widened[name] = {"std": std, "std_widened": new, "between_records_std": math.sqrt(tau2)}
        final["std_without_model_error"] = std
        final["std"] = new
    entry.update(
        note=(
            f"{len(misfits)} of {len(per_record)} estimation records misfit beyond the noise: "
            "σ widened by the residuals' correlation and the records' disagreement"
        ),
        rho1_median=rho,
        inflation=inflation,
        parameters=widened,
    )
    return entry


def _record_error(rec: Any, options: Any, final: dict[str, Any], fmu: Path) -> dict[str, Any]:
    """One record's diagnosis error at the final set (module docstring): e, C and figures."""

    base = merge(base_parameters(options, rec), final)
    space = ParameterSpace.from_keys(DIAGNOSED, base)
    res = BatteryResiduals(
        rec.record, base, space, t_window=(rec.t_switch, rec.t_end), fmu=fmu,
        label=rec.stem, accuracy=rec.accuracy,
    )  # fmt: skip
    f = fit(res, space, max_nfev=REFIT_NFEV)
    t, y = rec.record.t, rec.record.U_b
    rest = y[(t >= rec.t_switch - options.margins[0]) & (t < rec.t_switch)]
    r = res.evaluate(f.u).r
    sigma_n = white_noise(rest) if rest.size >= MIN_REST else white_noise(r)
    sigma_w = math.hypot(sigma_n, white_noise(res.U_b - r))
    rms = float(np.sqrt(np.mean(r * r)))
    rho = float(np.sum(r[1:] * r[:-1]) / np.sum(r * r)) if np.any(r) else 0.0
    J = f.jac
    cov_u = sigma_w**2 * np.linalg.pinv(J.T @ J)
    cols, sig, _ = res.offset_sensitivities(f.u)
    if sig.size:
        cov_u = cov_u + offset_covariance(J, cols, sig)
    R_final = float(final["Battery"]["R_00"])
    g = space.dvalue_du(f.u) * np.array([1.0, 1.0 / R_final])
    x = space.unscale(f.u)
    e = np.array([x[0] - rec.SOC_0, x[1] / R_final - 1.0])
    return {
        "role": rec.role,
        "temperature_C": rec.temperature_C,
        "SOC_0": rec.SOC_0,
        "error": e.tolist(),
        "covariance": (cov_u * np.outer(g, g)).tolist(),
        "white_sigma_V": sigma_w,
        "residual_rms_V": rms,
        "rho1": rho,
        "misfit": bool(rms > RMS_RATIO * sigma_w or rho > RHO_LIMIT),
        "fit_percent": f.fit["U_b"]["fit_percent"],
        "at_bound": [bool(b) for b in f.at_bound],
    }


def inherited_error(rows: Sequence[dict[str, Any]], level: float = LEVEL) -> dict[str, Any]:
    """Q, its χ²(2k) test and Σ_me from the records' errors and covariances (module
    docstring): the ``diagnosis`` entry of ``model_error`` without its records."""

    k = len(rows)
    if k == 0:
        return {"misfit": False, "records_used": 0, "note": "no record to judge"}
    es = [np.asarray(r["error"], float) for r in rows]
    cs = [np.asarray(r["covariance"], float) for r in rows]
    q = float(sum(e @ np.linalg.pinv(c) @ e for e, c in zip(es, cs, strict=True)))
    dof = 2 * k
    p = float(chi2.sf(q, dof))
    excess = sum(np.outer(e, e) - c for e, c in zip(es, cs, strict=True)) / k
    lam, vec = np.linalg.eigh(0.5 * (excess + excess.T))
    sigma = (vec * np.maximum(lam, 0.0)) @ vec.T
    misfits = sum(bool(r.get("misfit")) for r in rows)
    misfit = bool(p < 1.0 - level and misfits > 0)
    if not misfit:
        sigma = np.zeros_like(sigma)
    std = np.sqrt(np.diag(sigma))
    corr = float(sigma[0, 1] / (std[0] * std[1])) if std.all() else None
    rms = np.sqrt(np.mean([e * e for e in es], axis=0))
    return {
        "names": list(DIAGNOSED_NAMES),
        "records_used": k,
        "misfit_records": misfits,
        "chi2": q,
        "dof": dof,
        "p_value": p,
        "level": level,
        "misfit": misfit,
        "covariance": sigma.tolist(),
        "std": std.tolist(),
        "correlation": corr,
        "rms_error": rms.tolist(),
        "note": (
            f"SOC_0/R_00 refitted on {k} records of known state at the final set: χ² {q:.3g} "
            f"on {dof} degrees of freedom (p {p:.2g}), {misfits} misfit beyond the noise: "
            + (
                f"model error σ(SOC_0) {std[0]:.3g}, σ(R_00 ratio) {std[1]:.3g} for a diagnosis"
                if misfit
                else "no model error declared (both needed)"
            )
        ),
    }


def diagnosis_summary(entry: dict[str, Any]) -> str:
    """One line on the model error a diagnosis inherits (``diagnosis_error``'s entry): declared
    or not, Q against χ²(2k), the misfitting and failed records, σ(SOC_0) and σ(R_00 ratio) —
    what ``crank estimate`` prints and the report's "Model error in a diagnosis" opens with."""
    k = entry.get("records_used", 0)
    failed = sum("failed" in r for r in (entry.get("records") or {}).values())
    lost = f", {failed} not refitted" if failed else ""
    if not k:
        return f"not judged: no record of known state refitted{lost}"
    std = entry["std"]
    verdict = "declared" if entry["misfit"] else "none declared"
    corr = entry.get("correlation")
    corr_text = f", correlation {corr:+.2g}" if entry["misfit"] and corr is not None else ""
    return (
        f"{verdict}: χ² {entry['chi2']:.4g} on {entry['dof']} dof (p {entry['p_value']:.2g}), "
        f"{entry['misfit_records']} of {k} records misfit{lost}; "
        f"σ(SOC_0) {std[0]:.3g}, σ(R_00 ratio) {std[1]:.3g}{corr_text}"
    )


def _record_task(args: tuple[Any, Any, dict[str, Any], Path]) -> dict[str, Any]:
    """``_record_error`` on a worker; a record the refit cannot simulate is left out, and said."""
    try:
        return _record_error(*args)
    except Exception as e:
        return {"failed": f"{type(e).__name__}: {e}"}


def diagnosis_error(
    result: Any, inputs: Sequence[Any], fmu: Path, executor: Any = None
) -> dict[str, Any]:
    """The model error a diagnosis with ``result``'s final set inherits, from every record of
    ``inputs`` (``stage_inputs.RecordInput``, estimation and held out) that the stage fitted
    or verified without error; ``fmu`` the Battery FMU (module docstring).  One refit per
    record, ≈ 15 battery simulations, on ``executor``'s workers."""

    ok = {Path(r["file"]).stem for r in result.records if r.get("status") == "ok"}
    final = result.parameters()
    todo = [rec for rec in inputs if rec.stem in ok]
    tasks = [(rec, result.options, final, Path(fmu)) for rec in todo]
    done = map_interruptible(executor, _record_task, tasks) if tasks else []
    rows = {rec.file.name: row for rec, row in zip(todo, done, strict=True)}
    used = [r for r in rows.values() if "error" in r]
    return {**inherited_error(used), "records": rows}
