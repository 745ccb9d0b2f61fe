"""One diagnosis from record to result: check, fit the condition, forecast, assemble the dict.

``diagnose`` returns the content of diagnosis.json (plus the plotted signals); writing files is
the CLI's job (``crank/diagnose_cli.py``), so the benchmark and the tests run the same path
without touching the disk.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from typing import Any

import numpy as np

from . import DEFAULT_SAMPLES, SENSOR_WORDS
from .calibration import Calibration
from .condition import ConditionFit, PreparedRecord, fit_condition
from .forecast import DEFAULT_TEMPERATURES_C, BatteryCondition, forecast, relative_capacity
from .separability import separability


def condition_of(f: ConditionFit) -> tuple[BatteryCondition, list[str], np.ndarray]:
    """The estimate as a BatteryCondition, the reported names and their covariance."""
    values = dict(zip(f.names, f.value.tolist(), strict=True))
    battery = {"SOC_0", "R_00_ratio", "C_0_ratio"}  # not the switch-on instant
    names = [n for n in f.names if f.reported.get(n, False) and n in battery]
    idx = [f.names.index(n) for n in names]
    cov = f.cov[np.ix_(idx, idx)]
    cond = BatteryCondition(
        SOC_0=values["SOC_0"],
        R_00_ratio=values["R_00_ratio"],
        C_0_ratio=values.get("C_0_ratio", 1.0) if f.reported.get("C_0_ratio") else 1.0,
    )
    return cond, names, cov


def estimates_entry(f: ConditionFit) -> dict[str, Any]:
    """``estimates`` of diagnosis.json: value, std, ±2σ interval, identifiable per quantity."""
    out = {}
    for name in ("SOC_0", "R_00_ratio", "C_0_ratio", "t_0"):
        if name == "t_0" and name not in f.names:
            continue
        value, std = f.estimate(name)
        entry: dict[str, Any] = {
            "value": value,
            "std": std,
            "identifiable": bool(f.reported.get(name, False)),
        }
        if value is not None and std is not None:
            interval = f.intervals[name]
            entry["interval_2sigma"] = interval["interval_2sigma"]
            entry["interval_method"] = interval["interval_method"]
            entry["coverage_factor"] = interval["coverage_factor"]
            entry["effective_dof"] = interval["effective_dof"]
            if "noise_interval_2sigma" in interval:
                entry["noise_interval_2sigma"] = interval["noise_interval_2sigma"]
                entry["profile"] = interval["profile"]
            for key in ("profile_of", "profile_note", "without_model_error"):
                if key in interval:
                    entry[key] = interval[key]
            i = f.names.index(name)
            entry["std_noise"] = float(np.sqrt(f.cov_noise[i, i]))
            entry["std_white_residuals"] = float(np.sqrt(f.cov_white[i, i]))
        if name == "C_0_ratio":
            entry["verdict"] = f.capacity
        out[name] = entry
    return out


def diagnose(
    prep: PreparedRecord,
    cal: Calibration,
    sensors: str = "speed",
    forecast_temperatures: Sequence[float] = DEFAULT_TEMPERATURES_C,
    samples: int = DEFAULT_SAMPLES,
    executor: Executor | None = None,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The whole diagnosis of one record (see the package docstring)."""
    t0 = time.perf_counter()
    f = fit_condition(prep, cal, sensors, executor, progress=progress)
    t_fit = time.perf_counter() - t0
    if progress:
        progress(
            f"forecast at {', '.join(f'{T:+g}' for T in forecast_temperatures)} °C "
            f"with {samples} draws"
        )
    cond, names, cov = condition_of(f)
    fc = forecast(
        cal.model,
        cal.parameters,
        cal.new_battery,
        cond,
        names,
        cov,
        prep.battery_C,  # the charge is kept as the battery cools from its own temperature
        forecast_temperatures,
        samples,
        executor,
        seed,
    )
    corr = f.corr
    return {
        "record": str(prep.path),
        "temperature_C": prep.temperature_C,
        "temperatures": prep.temperatures,
        "sensors": sensors,
        "sensors_words": SENSOR_WORDS[sensors],
        "model": cal.model,
        "estimates": estimates_entry(f),
        "separability": separability(f.names, f.value, f.cov, f.intervals),
        "forecast": fc,
        "capacity_law": {
            "source": cal.sources.get("K_t_table"),
            "temperature_C": [prep.battery_C, *forecast_temperatures],
            "K_t": [
                relative_capacity(T, cal.new_battery)
                for T in (prep.battery_C, *forecast_temperatures)
            ],
            "note": "the forecast keeps the charge drawn and cools the battery by this K_t "
            "table (MODEL.md (B2), (B5)): SOC_f = 1 − (1 − SOC_d)·K_t(T_d)/K_t(T_f)",
        },
        "interval_method": "std: Jacobian (linearised): Newey–West HAC covariance of the noise "
        f"(lag {f.hac_lag} samples, one firing interval) plus GUM type-B terms of the "
        "systematic sources propagated through the Jacobian (see 'uncertainty'); "
        "interval_2sigma: per estimate its interval_method — SOC_0 and R_00_ratio from the "
        "profile likelihood of the noise combined with the systematic terms, else ± 2 std",
        "uncertainty": f.budget,
        "correlation": {
            "names": f.names,
            "matrix": [[float(c) for c in row] for row in corr.tolist()],
        },
        "fit": f.fit,
        "cranking_window_s": [prep.t_switch, prep.t_end],
        "speed_sensor": {
            "name": prep.speed_sensor.name,
            "kind": prep.speed_sensor.kind,
            "period_s": prep.speed_sensor.period,
            "resolution_rpm": prep.speed_sensor.resolution_rpm,
        },
        "switch_on": prep.switch_on,
        "window_end": prep.window_reason,
        "zero_offsets": prep.zero_offsets,
        "calibration": cal.sources,
        "new_battery": {"R_00": cal.new_battery["R_00"], "C_0": cal.new_battery["C_0"]},
        "optimiser": {
            "start_grid": f.grid,
            "simulations": f.nfev,
            "success": f.result.success,
            "message": f.result.message,
            "fmu_parameters": f.result.parameter_table(),
            "identifiability": f.result.verdict.to_dict(),
        },
        "warnings": f.warnings,
        "wall_time_s": {"fit": t_fit, "total": time.perf_counter() - t0},
        "signals": f.signals,
    }
