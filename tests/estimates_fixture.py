"""Hand-made stage output folders (estimates.json, parameters.json, signals/) for report tests.

They follow the shape of docs/estimation.md ("estimates.json") with values chosen by hand, so
that the report can be checked against numbers a test knows, independently of any fit: one
parameter at a bound, one undetermined with its determined combination, a failed record and
held-out records.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

BATTERY_FREE = ["Battery.K_E", "Battery.A_0", "Battery.tau_1", "Battery.R_10", "Battery.R_00"]
BATTERY_START = {
    "Battery.K_E": 0.0024,
    "Battery.A_0": 0.0041,
    "Battery.tau_1": 24.9918,
    "Battery.R_10": 0.2152,
    "Battery.R_00": 0.0005,
}
#: per-record (value, std) of each battery parameter; tau_1's stds are huge (undetermined)
_BATTERY_VALUES = {
    "Battery.K_E": [(0.00712, 2e-5), (0.00725, 3e-5), (0.00731, 4e-5)],
    "Battery.A_0": [(0.52, 0.05), (0.47, 0.08), (0.51, 0.04)],
    "Battery.tau_1": [(31.0, 80.0), (18.0, 55.0), (1e5, 1e-3)],
    "Battery.R_10": [(0.012, 0.03), (0.008, 0.02), (1e-16, 1e-20)],
    "Battery.R_00": [(0.00601, 1e-5), (0.00598, 2e-5), (0.00603, 1e-5)],
}
_RECORDS = [
    ("crank_+10C_01.csv", 10.0, 1.0, "estimation"),
    ("crank_-10C_02.csv", -10.0, 0.55, "estimation"),
    ("crank_-20C_01.csv", -20.0, 1.0, "estimation"),
    ("crank_+0C_01.csv", 0.0, 1.0, "verification"),
    ("crank_-25C_02.csv", -25.0, 0.28, "verification"),
]
FAILED = "crank_+35C_02.csv"


def _refit(role: str, temp: float, soc: float, e: list[float], misfit: bool) -> dict:
    """One record's SOC_0/R_00 refit of ``model_error.diagnosis_error`` (hand-made)."""
    return {
        "role": role,
        "temperature_C": temp,
        "SOC_0": soc,
        "error": e,
        "covariance": [[0.0025**2, 0.0], [0.0, 0.0030**2]],
        "white_sigma_V": 0.020,
        "residual_rms_V": 0.034 if misfit else 0.021,
        "rho1": 0.62 if misfit else 0.05,
        "misfit": misfit,
        "fit_percent": 84.0 if misfit else 93.5,
        "at_bound": [soc == 1.0, False],
    }


#: ``model_error.diagnosis`` of the battery folder: a declared model error (the in-loop PyBaMM
#: campaign's figures of benchmarks/README.md, issue 20, rounded), one record not refitted
DIAGNOSIS_ERROR = {
    "names": ["SOC_0", "R_00_ratio"],
    "records_used": 2,
    "misfit_records": 1,
    "chi2": 1311.0,
    "dof": 4,
    "p_value": 5e-262,
    "level": 0.95,
    "misfit": True,
    "covariance": [[0.0095**2, -2.7e-7], [-2.7e-7, 0.028**2]],
    "std": [0.0095, 0.028],
    "correlation": -0.001,
    "rms_error": [0.0098, 0.028],
    "records": {
        "crank_+10C_01.csv": _refit("estimation", 10.0, 1.0, [0.0, 0.0166], False),
        "crank_-25C_02.csv": _refit("verification", -25.0, 0.28, [0.0345, 0.0766], True),
        "crank_-10C_02.csv": {"failed": "FMUError: Battery: battery empty at t = 0.4 s"},
    },
}


def _signals(path: Path, seed: int, outputs: tuple[str, ...]) -> None:
    """A crank-like measured/simulated/start set of signals, written as the stage writes them."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 1.2, 1e-3)
    current = 400 + 1400 * np.exp(-t / 0.02) + 60 * np.sin(2 * np.pi * 12 * t)
    u_b = 25.0 - 0.006 * current - 0.4 * t
    rpm = 180 * (1 - np.exp(-t / 0.1)) + 25 * np.sin(2 * np.pi * 12 * t)
    sim = {"I": current, "U_b": u_b, "rpm": rpm}
    units = {"I": "A", "U_b": "V", "rpm": "rpm"}
    columns = {"time [s]": t}
    if "I" not in outputs:
        columns["measured I [A]"] = current + rng.normal(0, 3, t.size)
    for key in outputs:
        columns[f"measured {key} [{units[key]}]"] = sim[key] * 1.002 + rng.normal(0, 0.05, t.size)
        columns[f"simulated {key} [{units[key]}]"] = sim[key]
        columns[f"start {key} [{units[key]}]"] = sim[key] * 0.93
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        w.writerows(np.column_stack(list(columns.values())).tolist())


def _record_identifiability(i: int) -> dict:
    """A record's verdict as the optimiser writes it: tau_1 and R_10 never determined, A_0
    correlated with R_00 in the third record."""
    reasons = {
        "Battery.tau_1": ["relative std 270 % > 100 %", "|corr| 0.994 with Battery.R_10"],
        "Battery.R_10": ["relative std 169 % > 100 %", "|corr| 0.994 with Battery.tau_1"],
    }
    pairs = [["Battery.tau_1", "Battery.R_10", 0.994 - 0.002 * i]]
    if i == 2:
        reasons["Battery.tau_1"].insert(0, "at a bound")
        reasons["Battery.R_10"].insert(0, "at a bound")
        reasons["Battery.A_0"] = ["|corr| 0.970 with Battery.R_00"]
        pairs.append(["Battery.A_0", "Battery.R_00", -0.97])
    return {
        "undetermined": sorted(reasons),
        "reasons": reasons,
        "combinations": [
            {"expression": "Battery.R_10/Battery.tau_1", "value": 3.9e-4, "rel_std": 0.02}
        ],
        "singular_values": [41.0, 12.0, 3.1, 0.02, 10.0 ** -(5 + i)],
        "high_correlations": pairs,
        "rel_std": {"Battery.tau_1": 2.7, "Battery.R_10": 1.69},
    }


def battery_folder(out: Path) -> dict:
    """Write a battery stage's folder into ``out`` and return its estimates dict."""
    records = []
    i_est = 0
    for k, (file, temp, soc, role) in enumerate(_RECORDS):
        entry = {
            "file": f"data/campaign/{file}",
            "temperature_C": temp,
            "SOC_0": soc,
            "role": role,
            "status": "ok",
            "error": None,
            "samples": 1180 + 37 * k,
            "duration_s": 1.18 + 0.037 * k,
            "wall_time_s": 4.0 + 1.3 * k,
            "nfev": 30 + k,
            "fit": {"U_b": {"fit_percent": 97.5 - k, "nrmse": 0.025, "mse": 1e-3}},
            "start_fit": {"U_b": {"fit_percent": 12.0 + k}},
            "fpe": 1.1e-3,
            "ssr": 1.2,
        }
        if role == "estimation":
            ident = _record_identifiability(i_est)
            entry["parameters"] = {
                name: {
                    "value": values[i_est][0],
                    "std": values[i_est][1],
                    "at_bound": "at a bound" in ident["reasons"].get(name, []),
                    "identifiable": name not in ident["reasons"],
                }
                for name, values in _BATTERY_VALUES.items()
            }
            entry["correlation"] = np.eye(5).tolist()
            entry["identifiability"] = ident
            i_est += 1
        records.append(entry)
        _signals(out / "signals" / f"{Path(file).stem}.csv", k, ("U_b",))
    records.append(
        {
            "file": f"data/campaign/{FAILED}",
            "temperature_C": 35.0,
            "SOC_0": 0.67,
            "role": "estimation",
            "status": "failed",
            "error": "FMUError: Battery: battery empty at t = 0.8 s",
            "samples": None,
        }
    )

    def weighted(value, std, used, excluded, name):
        final = value if value is not None else BATTERY_START[name]
        source = "weighted (4.1)" if value is not None else "start (undetermined)"
        return {
            "value": value,
            "std": std,
            "records_used": used,
            "records_excluded": excluded,
            "final": final,
            "source": source,
        }

    estimates = {
        "stage": "battery",
        "model": None,
        "free": BATTERY_FREE,
        "start": BATTERY_START,
        "outputs": ["U_b"],
        "records": records,
        "weighted": {
            "Battery.K_E": weighted(0.0071782, 1.6e-5, 3, 0, "Battery.K_E"),
            "Battery.A_0": weighted(0.5063, 0.029, 2, 1, "Battery.A_0"),
            "Battery.tau_1": weighted(None, None, 0, 3, "Battery.tau_1"),
            "Battery.R_10": {
                **weighted(None, None, 0, 3, "Battery.R_10"),
                "final": 0.0098,
                "source": "joint refit (undetermined alone)",
            },
            "Battery.R_00": weighted(0.0060133, 6.7e-6, 3, 0, "Battery.R_00"),
        },
        "identifiability": {
            "undetermined": ["Battery.tau_1", "Battery.R_10"],
            "combinations": [
                {
                    "expression": "Battery.R_10/Battery.tau_1",
                    "value": 3.9e-4,
                    "rel_std": 0.018,
                    "records": 3,
                }
            ],
            "per_record_undetermined": {},
            "singular_values": {},
            "high_correlations": [["Battery.tau_1", "Battery.R_10"]],
            "rel_std": {},
        },
        "verification": [
            {
                "file": "data/campaign/crank_+0C_01.csv",
                "status": "ok",
                "error": None,
                "fit": {"U_b": {"fit_percent": 96.4}},
            },
            {
                "file": "data/campaign/crank_-25C_02.csv",
                "status": "ok",
                "error": None,
                "fit": {"U_b": {"fit_percent": 95.2}},
            },
        ],
        "settings": {"workers": 2, "start_label": "thesis preset (Tables 4.2/4.4)"},
        "model_error": {
            "records": {},
            "misfit": False,
            "note": "residuals at the noise level and uncorrelated: σ are noise-only",
            "diagnosis": DIAGNOSIS_ERROR,
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "estimates.json").write_text(json.dumps(estimates, indent=1))
    params = {
        "Battery": {
            "K_E": 0.0071782,
            "A_0": 0.5063,
            "R_00": 0.0060133,
            "R_10": 0.0098,
            "tau_1": 24.9918,
        }
    }
    (out / "parameters.json").write_text(json.dumps(params, indent=1))
    return estimates


CRANKING_FREE = ["StarterMotor2.kappa_em", "Engine2.J", "Engine2.C_r", "Engine2.K_1"]


def cranking_folder(out: Path) -> dict:
    """Write a Model 2 cranking stage's folder (rpm and I outputs) and return its estimates."""
    start = {
        "StarterMotor2.kappa_em": 0.003,
        "Engine2.J": 17.1965,
        "Engine2.C_r": 0.9708,
        "Engine2.K_1": 0.4963,
    }
    truthish = {
        "StarterMotor2.kappa_em": 1.5e-4,
        "Engine2.J": 5.09,
        "Engine2.C_r": 1.0,
        "Engine2.K_1": 0.0075,
    }
    records = []
    for k, (file, temp, soc, role) in enumerate(_RECORDS):
        entry = {
            "file": file,
            "temperature_C": temp,
            "SOC_0": soc,
            "role": role,
            "status": "ok",
            "error": None,
            "samples": 1200 + 11 * k,
            "duration_s": 1.2,
            "wall_time_s": 60.0 + 7 * k,
            "nfev": 200 + k,
            "fit": {
                "rpm": {"fit_percent": 93.0 - k, "nrmse": 0.07, "mse": 4.0},
                "I": {"fit_percent": 90.0 - k},
            },
            "start_fit": {"rpm": {"fit_percent": -250.0}, "I": {"fit_percent": -40.0}},
            "fpe": 4.2,
            "ssr": 4000.0,
        }
        if role == "estimation":
            entry["parameters"] = {
                n: {
                    "value": v * (1 + 0.01 * k),
                    "std": 0.02 * v,
                    "at_bound": False,
                    "identifiable": True,
                }
                for n, v in truthish.items()
            }
        records.append(entry)
        _signals(out / "signals" / f"{Path(file).stem}.csv", 10 + k, ("rpm", "I"))
    estimates = {
        "stage": "cranking",
        "model": 2,
        "free": CRANKING_FREE,
        "start": start,
        "outputs": ["rpm", "I"],
        "records": records,
        "weighted": {
            n: {"value": v * 1.01, "std": 0.012 * v, "records_used": 3} for n, v in truthish.items()
        },
        "identifiability": {
            "undetermined": [],
            "combinations": [],
            "singular_values": [3, 2, 1, 0.5],
        },
        "verification": [
            {
                "file": "crank_+0C_01.csv",
                "fit": {"rpm": {"fit_percent": 91.5}, "I": {"fit_percent": 88.0}},
            },
            {
                "file": "crank_-25C_02.csv",
                "fit": {"rpm": {"fit_percent": 90.4}, "I": {"fit_percent": 86.0}},
            },
        ],
        "settings": {"model": 2},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "estimates.json").write_text(json.dumps(estimates, indent=1))
    return estimates
