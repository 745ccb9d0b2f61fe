"""The forecast's mean cranking speed and its 95 % interval (docs/onboard.md, (N5), (N6)).

* (N6) on a hand-made crank whose speed ripples with the firing interval: the
  firing-interval mean is the mean speed exactly, whatever the end phase, where the mean of
  the instantaneous speed is not.
* (N5) from hand-set ±1σ runs: the first-order, second-order (curvature) and step terms.
* The central-difference Jacobian of the estimation core is exact on a quadratic valley.
* One EEC1 record (J1939, 20 ms, no current or voltage) diagnosed end to end: the fit reaches
  the truth's SOC_0 (the forward-difference fit had stopped 0.03 off), and the monolithic
  reference ODE with the true battery lies inside the forecast's interval at −20 and −25 °C.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cranking.systems import full_parameters
from diagnosis.calibration import Calibration
from diagnosis.condition import prepare_record
from diagnosis.forecast import (
    StartResult,
    _linearised,
    firing_mean_rpm,
    simulate_start,
    soc_when_cooled,
)
from diagnosis.pipeline import diagnose
from estimation.optimiser import Evaluator, fit
from estimation.residuals import Evaluation
from fmus.physics.units import RPM_PER_RAD_S
from testcell.cell import CellSettings, attempt_start, make_cranking


def test_firing_interval_mean_removes_the_ripple_at_any_end_phase() -> None:
    """θ(t) = ω0·t + ε·sin(2π t/T), T = Δθ/ω0: θ(t + T) − θ(t) = Δθ, so every firing-interval
    mean is ω0 exactly; the instantaneous speed ω0 + ε·2π/T·cos(2π t/T) averages to ω0 only
    over whole periods, and the crank's end falls anywhere in one."""
    w0, interval = 16.0, 4.0 * math.pi / 5.0
    T = interval / w0
    eps = 0.3 * T * w0 / (2.0 * math.pi)  # ripple amplitude 30 % of the mean speed
    firing, sample = [], []
    for t_end in 1.2 + T * np.array([0.0, 0.25, 0.5, 0.71]):
        t = np.arange(0.0, t_end + 1e-12, 1e-3)
        theta = w0 * t + eps * np.sin(2.0 * math.pi * t / T)
        omega = w0 + eps * 2.0 * math.pi / T * np.cos(2.0 * math.pi * t / T)
        firing.append(firing_mean_rpm(t, theta, interval))
        sample.append(float(np.mean(omega[t >= 0.5 * t[-1]])) * RPM_PER_RAD_S)
    assert firing == pytest.approx([w0 * RPM_PER_RAD_S] * 4, rel=1e-4)
    assert max(sample) - min(sample) > 1.0  # 152.3 … 153.5 rpm: the end phase's share


def test_simulate_start_cranks_the_test_cell_it_is_given() -> None:
    """A truth that is not the package's uniform engine (here ±3 % compression spread, E2 of
    docs/compression-spread.md): ``simulate_start`` cranks the given cell, and its summary is
    that cell's own start attempt; the spread (mean zero) moves the mean speed a little, not
    by per cents.  A cell of the other model is refused."""
    spread = CellSettings(
        model=2, sample_rate=1000.0, compression_spread=(0.03, -0.02, 0.0, 0.01, -0.02)
    )
    got = simulate_start(2, {}, -20.0, 0.7, "reference", cell=spread)
    a = attempt_start(spread, full_parameters(2), -20.0, 0.7)
    assert got.outcome == a.outcome
    assert got.mean_rpm == firing_mean_rpm(a.t, a.theta, a.firing_interval)
    uniform = simulate_start(2, {}, -20.0, 0.7, "reference")
    assert got.mean_rpm != pytest.approx(uniform.mean_rpm, rel=1e-6)
    assert got.mean_rpm == pytest.approx(uniform.mean_rpm, rel=0.02)
    with pytest.raises(ValueError, match="Model 1 cell for Model 2"):
        simulate_start(2, {}, -20.0, 0.7, cell=CellSettings(model=1))


def _run(mean_rpm: float) -> StartResult:
    return StartResult(-20.0, 0.6, "ignition", mean_rpm, 0.9 * mean_rpm, 1.2, 116.7)


def test_interval_terms_by_hand() -> None:
    """(N5): a = (0.75, 0), b = (0.5, 0.4) → σ_c 0.75, σ_2 = √(½·0.41); σ_h = 2·0.1."""
    axes = [_run(101.0), _run(99.5), _run(100.2), _run(100.2)]
    out = _linearised(_run(100.0), axes, _run(100.1))
    parts = out["mean_rpm_std_parts"]
    assert parts["condition"] == pytest.approx(0.75)
    assert parts["curvature"] == pytest.approx(math.sqrt(0.205))
    assert parts["time_step"] == pytest.approx(0.2)
    std = math.sqrt(0.75**2 + 0.205 + 0.2**2)
    assert out["mean_rpm_std_linear"] == pytest.approx(std)
    assert out["mean_rpm_interval_95"] == pytest.approx([100 - 1.96 * std, 100 + 1.96 * std])


class _Quadratic:
    """r(u) = (10·(u1 − u0²), 1 − u0): a curved valley with a constant second derivative."""

    def evaluate(self, u: np.ndarray) -> Evaluation:
        return Evaluation(np.array([10.0 * (u[1] - u[0] ** 2), 1.0 - u[0]]))


def test_central_jacobian_of_the_estimation_core() -> None:
    u, h = np.array([0.7, 0.5]), 3e-3
    lo, hi = np.full(2, -5.0), np.full(2, 5.0)
    exact = np.array([[-20.0 * u[0], 10.0], [-1.0, 0.0]])
    central = Evaluator(_Quadratic()).jacobian(u, lo, hi, h, central=True)
    forward = Evaluator(_Quadratic()).jacobian(u, lo, hi, h)
    assert np.max(np.abs(central - exact)) < 1e-9
    assert forward[0, 0] - exact[0, 0] == pytest.approx(-10.0 * h, rel=1e-6)  # h·r''/2
    with pytest.raises(ValueError, match="fd_scheme"):
        fit(_Quadratic(), fd_scheme="backward")


@pytest.fixture(scope="module")
def eec1_diagnosis():
    """The fleet's record R × 1.5, SOC 0.7, −20 °C as the cell's on-board record (seed 110)."""
    cal = Calibration(2, full_parameters(2), {"engine": "truth", "starter": "truth"})
    truth = {"Battery": {"R_00": 1.5 * cal.new_battery["R_00"]}}
    cell = CellSettings(sample_rate=1000.0, sensors="on-board", bus_period=0.02)
    made = make_cranking(cell, truth, -20.0, 0.7, np.random.default_rng(110))
    prep = prepare_record(made.record, Path("eec1.csv"), None, "speed", None, 5)
    return cal, truth, diagnose(prep, cal, "speed", (-20.0, -25.0), samples=0)


def test_eec1_fit_reaches_the_truth(eec1_diagnosis) -> None:
    _, _, d = eec1_diagnosis
    soc, r = d["estimates"]["SOC_0"], d["estimates"]["R_00_ratio"]
    assert abs(soc["value"] - 0.7) < 0.015  # the forward-difference fit stopped at 0.732
    lo, hi = soc["interval_2sigma"]
    assert lo <= 0.7 <= hi  # its upper end 0.6987 with the engine at rtol 1e-6
    assert abs(r["value"] / 1.5 - 1.0) < 0.02
    assert d["uncertainty"]["convergence"]["std"]["SOC_0"] < soc["std"]


def test_reference_with_the_true_battery_inside_the_forecast_interval(eec1_diagnosis) -> None:
    """The 95 % interval again (issue 24 had widened it to 99 %): with the engine's substeps
    at ``diagnosis.condition.ENGINE_RTOL`` this record's SOC_0 is 0.6928 ± 0.0046 (1.6σ from
    the truth), not 0.6918 ± 0.0033 (2.5σ), whose σ the substeps' jumps had shrunk; the
    −25 °C reference lies 0.008 rpm inside the interval's upper end (0.012 rpm outside it
    before)."""
    cal, truth, d = eec1_diagnosis
    for f in d["forecast"]:
        soc = soc_when_cooled(0.7, -20.0, f["temperature_C"], cal.new_battery)
        ref = simulate_start(2, truth, f["temperature_C"], soc, simulator="reference")
        lo, hi = f["mean_rpm_interval_95"]
        assert lo <= ref.mean_rpm <= hi, (f["temperature_C"], ref.mean_rpm, lo, hi)
        assert f["starts"] == ref.starts
        assert 0.0 < hi - lo < 2.0  # a tenth of an rpm or so, not a vague band
