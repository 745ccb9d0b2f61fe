"""The critical R_00 ratio of a vehicle's design start (``diagnosis.trend.critical_ratio``) by
Brent's method on the start margin (issue 24: the bisection on the outcome took 10 start
attempts per vehicle, about 1.3 CPU-s per record of a fleet with 3 cranks per truck).

The answer is checked by the test cell's own rule: the battery starts the engine 0.01 below
the returned ratio and does not 0.01 above it (tol/2 of ``RATIO_TOLERANCE``), in 6 attempts.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

import diagnosis.trend as trend
from diagnosis.calibration import load_calibration
from diagnosis.forecast import BatteryCondition, simulate_start
from fmus.parameters import merge, physical_defaults, save


@pytest.fixture(scope="module")
def calibration(tmp_path_factory: pytest.TempPathFactory):
    path = Path(tmp_path_factory.mktemp("cal")) / "calibration.json"
    defaults = physical_defaults()
    save({k: defaults[k] for k in ("Engine2", "StarterMotor2", "Battery")}, path)
    return load_calibration(path)


def _starts(cal, ratio: float, soc: float) -> bool:
    cond = BatteryCondition(SOC_0=soc, R_00_ratio=ratio)
    params = merge(cal.parameters, {"Battery": cond.parameters(cal.new_battery)})
    return simulate_start(cal.model, params, -20.0, soc).starts


def test_critical_ratio_within_half_its_tolerance_in_six_attempts(
    calibration, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SOC 0.62 at −20 °C: the crossing near 2.95 (bisection said 2.952), found in 6 start
    attempts (the two ends and 4 of Brent's method; the bisection took 10)."""
    runs = []

    def counting(*args: Any, **kwargs: Any) -> Any:
        runs.append(args)
        return simulate_start(*args, **kwargs)

    monkeypatch.setattr(trend, "simulate_start", counting)
    r_crit = trend.critical_ratio(calibration, -20.0, 0.62)
    assert len(runs) <= 6
    assert r_crit == pytest.approx(2.95, abs=0.02)
    half = 0.5 * trend.RATIO_TOLERANCE
    assert _starts(calibration, r_crit - half, 0.62)
    assert not _starts(calibration, r_crit + half, 0.62)


def test_critical_ratio_at_the_ends_of_the_range(calibration) -> None:
    """Starts even at the top of the range: inf; not even at its bottom: the bottom."""
    assert trend.critical_ratio(calibration, 20.0, 0.9) == math.inf
    assert trend.critical_ratio(calibration, -25.0, 0.05) == trend.R_RATIO_BOUNDS[0]
