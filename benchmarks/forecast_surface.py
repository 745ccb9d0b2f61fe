"""The forecast's p_start from the start margin's surface against many draws (issue 24).

    .venv/bin/python benchmarks/forecast_surface.py [--reference 64] [--out out/benchmarks]

Battery conditions placed around the −20 °C start boundary of the physical defaults' Model 2
(diagnosed at 0 °C with SOC_0 0.7; the margin is linear in R_00 there, ≈ −27 rpm per unit of
the ratio), each with a diagnosis-like covariance of (SOC_0, R_00 ratio): a fleet record's
(σ 0.006 / 0.007, correlation 0.995), a wider one (0.011 / 0.013, 0.98) and one four times
that (0.044 / 0.052, 0.95: a curved response over the draws' reach).  Per case and forecast
temperature (``--temperatures``, −20 °C by default: at −25 °C these batteries fail by
40 rpm, decided by any method):

* ``forecast(samples=8)`` as a diagnosis calls it: p_start, how (``surface`` or ``draws``), the
  mean speed's σ and 5–95 % band, and its start attempts;
* the 8 scrambled-Sobol draws of the forecast's seed alone (what ``forecast`` reported before
  the surface: p_start, σ, band; where it still draws, its own);
* the reference: ``--reference`` draws of another seed (p_start, σ, band).

Serial, in this process.  Writes ``forecast_surface.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# benchmarks/diagnosis.py would shadow the diagnosis package: drop this folder from the path
# (the package is imported in ``main``, after this)
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

BOUNDARY_R = 2.9007
"""R_00 ratio of the −20 °C boundary at SOC_0 0.7 diagnosed at 0 °C (margin 0; probed)."""
SLOPE_RPM = 27.0
"""|∂M/∂R_00 ratio| [rpm] there, to place the cases at chosen margins in σ."""
GRAD = np.array([67.0, -27.0])
"""∂M/∂(SOC_0, R_00 ratio) [rpm] at the boundary, for each case's σ_M."""
COVARIANCES = {
    "fleet": (0.006, 0.007, 0.995),
    "wide": (0.011, 0.013, 0.98),
    "4x wide": (0.044, 0.052, 0.95),
}
K_SIGMA = (-3.0, -1.0, 0.0, 1.0, 2.0, 3.0, 5.0)
"""Where the cases sit: the estimate's margin in σ_M of the linear model."""


def cov_of(s_soc: float, s_r: float, rho: float) -> np.ndarray:
    return np.array([[s_soc**2, rho * s_soc * s_r], [rho * s_soc * s_r, s_r**2]])


def share(results: list) -> float:
    return float(np.mean([r.starts for r in results]))


def spread(results: list) -> tuple[float, list[float]]:
    v = np.array([r.mean_rpm for r in results])
    return float(np.std(v, ddof=1)), [float(x) for x in np.percentile(v, [5.0, 95.0])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=int, default=64, help="reference draws per case")
    ap.add_argument("--out", type=Path, default=Path("out/benchmarks"))
    ap.add_argument("--covariances", default=",".join(COVARIANCES))
    ap.add_argument("--k-sigma", default=",".join(f"{k:g}" for k in K_SIGMA))
    ap.add_argument(
        "--temperatures", default="-20", help="forecast temperatures [°C], e.g. -20,-25"
    )
    args = ap.parse_args()
    from diagnosis.forecast import (
        BatteryCondition,
        _start_args,
        _start_task,
        draw_conditions,
        forecast,
    )
    from fmus.parameters import physical_defaults

    d = physical_defaults()
    base = {k: d[k] for k in ("Engine2", "StarterMotor2", "Battery")}
    nb = base["Battery"]
    names = ["SOC_0", "R_00_ratio"]
    rows = []
    for label in args.covariances.split(","):
        cov = cov_of(*COVARIANCES[label])
        sigma_m = float(np.sqrt(GRAD @ cov @ GRAD))
        for k in [float(x) for x in args.k_sigma.split(",")]:
            est = BatteryCondition(0.7, BOUNDARY_R - k * sigma_m / SLOPE_RPM)
            t0 = time.process_time()
            temps = [float(x) for x in args.temperatures.split(",")]
            new = forecast(2, base, nb, est, names, cov, 0.0, temps, samples=8)
            cpu_new = time.process_time() - t0
            for seed, n_draws, key in ((0, 8, "old8"), (1, args.reference, "ref")):
                draws = draw_conditions(est, names, cov, n_draws, seed)
                for f in new:
                    T = f["temperature_C"]
                    if key == "old8" and f["p_start_method"] == "draws":  # the same 8 draws
                        f[key] = {"p_start": f["p_start"], "std_band": (f["mean_rpm_std"], None)}
                        continue
                    res = [
                        _start_task((*_start_args(2, base, nb, c, 0.0, T), False)) for c in draws
                    ]
                    f[key] = {"p_start": share(res), "std_band": spread(res)}
            for f in new:
                row = {
                    "covariance": label,
                    "k_sigma": k,
                    "R_00_ratio": est.R_00_ratio,
                    "sigma_margin_rpm": sigma_m,
                    "T": f["temperature_C"],
                    "margin_rpm": f["start_margin_rpm"],
                    "method": f["p_start_method"],
                    "p_new": f["p_start"],
                    "p_old8": f["old8"]["p_start"],
                    "p_ref": f["ref"]["p_start"],
                    "std_new": f["mean_rpm_std"],
                    "band_new": f["mean_rpm_band"],
                    "std_old8": f["old8"]["std_band"][0],
                    "band_old8": f["old8"]["std_band"][1],
                    "std_ref": f["ref"]["std_band"][0],
                    "band_ref": f["ref"]["std_band"][1],
                    "attempts_new": 6 + (8 if f["p_start_method"] == "draws" else 0),
                    "cpu_new_s": cpu_new,
                }
                rows.append(row)
                print(
                    f"{label:8s} k {k:+.0f} T {row['T']:+.0f} M {row['margin_rpm']} "
                    f"{row['method']:7s} p new {row['p_new']:.4f} old8 {row['p_old8']:.3f} "
                    f"ref {row['p_ref']:.3f} std new {row['std_new']:.3f} "
                    f"old8 {row['std_old8']:.3f} ref {row['std_ref']:.3f} "
                    f"band new {row['band_new']} ref {row['band_ref']}",
                    flush=True,
                )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "forecast_surface.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
