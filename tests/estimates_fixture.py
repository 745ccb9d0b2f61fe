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
        columns["I measured [A]"] = current + rng.normal(0, 3, t.size)
    for key in outputs:
        columns[f"{key} measured [{units[key]}]"] = sim[key] * 1.002 + rng.normal(0, 0.05, t.size)
        columns[f"{key} simulated [{units[key]}]"] = sim[key]
        columns[f"{key} start [{units[key]}]"] = sim[key] * 0.93
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        w.writerows(np.column_stack(list(columns.values())).tolist())


def battery_folder(out: Path) -> dict:
    """Write a battery stage's folder into ``out`` and return its estimates dict."""
    records = []
    i_est = 0
    for k, (file, temp, soc, role) in enumerate(_RECORDS):
        entry = {
            "file": file,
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
            entry["parameters"] = {
                name: {
                    "value": values[i_est][0],
                    "std": values[i_est][1],
                    "at_bound": i_est == 2 and name in ("Battery.tau_1", "Battery.R_10"),
                    "identifiable": name not in ("Battery.tau_1", "Battery.R_10"),
                }
                for name, values in _BATTERY_VALUES.items()
            }
            entry["correlation"] = np.eye(5).tolist()
            i_est += 1
        records.append(entry)
        _signals(out / "signals" / f"{Path(file).stem}.csv", k, ("U_b",))
    records.append(
        {
            "file": FAILED,
            "temperature_C": 35.0,
            "SOC_0": 0.67,
            "role": "estimation",
            "status": "failed",
            "error": "FMUError: Battery: battery empty at t = 0.8 s",
            "samples": 1190,
        }
    )
    estimates = {
        "stage": "battery",
        "model": None,
        "free": BATTERY_FREE,
        "start": BATTERY_START,
        "outputs": ["U_b"],
        "records": records,
        "weighted": {
            "Battery.K_E": {"value": 0.0071782, "std": 1.6e-5, "records_used": 3},
            "Battery.A_0": {"value": 0.5063, "std": 0.029, "records_used": 3},
            "Battery.R_00": {"value": 0.0060133, "std": 6.7e-6, "records_used": 3},
            "Battery.R_10": {"value": 0.0098, "std": 0.0166, "records_used": 2},
        },
        "identifiability": {
            "undetermined": [
                {"name": "Battery.tau_1", "reason": "relative std > 100 % in every record"},
                "Battery.R_10",
            ],
            "combinations": [
                {"expression": "Battery.R_10/Battery.tau_1", "value": 3.9e-4, "rel_std": 0.018}
            ],
            "singular_values": [41.0, 12.0, 3.1, 0.02, 1e-5],
            "high_correlations": [["Battery.R_10", "Battery.tau_1", 0.994]],
            "rel_std": {"Battery.tau_1": 2.7, "Battery.R_10": 1.69},
        },
        "verification": [
            {"file": "crank_+0C_01.csv", "fit": {"U_b": {"fit_percent": 96.4}}},
            {"file": "crank_-25C_02.csv", "fit": {"U_b": {"fit_percent": 95.2}}},
        ],
        "settings": {"workers": 2, "start": "thesis"},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "estimates.json").write_text(json.dumps(estimates, indent=1))
    params = {
        "Battery": {
            "K_E": 0.0071782,
            "A_0": 0.5063,
            "R_00": 0.0060133,
            "R_10": 0.2152,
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
