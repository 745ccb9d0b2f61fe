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
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

RMS_RATIO = 1.5
"""Residual RMS above this multiple of the white noise σ_w is misfit (a right model's residual
has RMS ≈ σ_w; the test cell's constant sensor offsets add ≈ 10 % to it)."""

RHO_LIMIT = 0.5
"""Lag-1 autocorrelation of the residuals above this is misfit (white: |ρ₁| ≲ 2/√N)."""

RHO_CAP = 0.999
"""ρ̄ is capped here so that the inflation stays finite (√1999 ≈ 45)."""

MIN_REST = 8
"""Fewest rest samples for a noise level; below it the record's noise is not judged."""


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
