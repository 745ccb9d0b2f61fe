"""The switch-on instant t_0 as a fitted unknown (docs/onboard.md, (N3)).

Records from the virtual test cell (monolithic reference, ideal sensors) with the switch-on at
a known instant between two samples; with the battery at its truth only t_0 is fitted through
the co-simulation, from its start half-way between the samples that bound it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cranking import artifacts
from cranking.systems import full_parameters
from diagnosis.calibration import Calibration
from diagnosis.condition import (
    FD_STEP,
    T0_SHIFT,
    T0_UNIT,
    _local_fit,
    condition_space,
    prepare_record,
)
from estimation.optimiser import Evaluator, fit
from estimation.residuals import RECORD, CrankingResiduals
from estimation.space import FreeParameter, ParameterSpace
from fmus.parameters import merge
from testcell.cell import CellSettings, make_cranking

SOC, R_RATIO, T_C = 0.6, 1.5, -10.0


def _crank(model: int = 2, **settings):
    cal = Calibration(model, full_parameters(model), {})
    truth = {"Battery": {"R_00": R_RATIO * cal.new_battery["R_00"]}}
    made = make_cranking(
        CellSettings(model=model, sample_rate=1000.0, noise=0.0, adc_bits=0, **settings),
        truth, T_C, SOC, np.random.default_rng(5),
    )  # fmt: skip
    engine = f"Engine{model}"
    base = merge(full_parameters(model, truth), {"Battery": {"SOC_0": SOC, "T_amb": 273.15 + T_C},
                                                  engine: {"T_amb": 273.15 + T_C}})  # fmt: skip
    return made, base


@pytest.fixture(scope="module")
def cell_crank():
    """Switched on 0.15 ms before a sample."""
    made, base = _crank(switch_phase=0.15)
    assert made.t_start - made.t_switch_on == pytest.approx(0.15e-3, abs=1e-12)
    return made, base


@pytest.fixture(scope="module")
def onboard_crank():
    """The same crank as the cell's on-board record: J1939 EEC1 every 20 ms (the bus clock at
    a random phase), starter mode; no current, no voltage."""
    return _crank(sensors="on-board", bus_period=0.02)


def _t0_only(prep, base, outputs, model: int = 2) -> tuple[CrankingResiduals, ParameterSpace]:
    lo, hi = prep.switch_on["bounds"]
    free = [FreeParameter(RECORD, "t_0", lo, hi, False, unit=T0_UNIT)]
    space = ParameterSpace(free, merge(base, {RECORD: {"t_0": prep.switch_on["start"]}}))
    res = CrankingResiduals(
        prep.record, model, space.base, space, t_switch=prep.t_switch, t_end=prep.t_end,
        ssp=artifacts.ssp_path(model), outputs=outputs, speed_sensor=prep.speed_sensor,
    )  # fmt: skip
    return res, space


def test_subsample_switch_on_recovered_at_1khz(cell_crank) -> None:
    """Switch-on 0.15 ms before the first sample on the current's edge: the bounds are the
    sample before it and that sample, the fit starts 0.35 ms from the truth and ends within
    0.02 ms of it.  The cost is smooth and has its minimum there: over the admissible interval
    it falls towards the truth from both sides."""
    made, base = cell_crank
    prep = prepare_record(made.record, Path("cell.csv"), sensors="speed+voltage+current")
    lo, hi = prep.switch_on["bounds"]
    assert lo < made.t_switch_on < hi == made.t_start == prep.t_switch
    assert abs(prep.switch_on["start"] - made.t_switch_on) == pytest.approx(0.35e-3, abs=1e-9)
    res, space = _t0_only(prep, base, ("rpm", "U_b", "I"))
    result = fit(res, space, space.x0(), max_nfev=20, fd_step=1e-3, ftol=1e-10, xtol=1e-10)
    assert result.x[0] == pytest.approx(made.t_switch_on, abs=2e-5)
    grid = np.linspace(lo, hi, 7)
    cost = [float(np.sum(res(space.scale([t])) ** 2)) for t in grid]
    best = int(np.argmin(cost))
    assert abs(grid[best] - made.t_switch_on) <= (hi - lo) / 6
    assert all(np.diff(cost[: best + 1]) < 0) and all(np.diff(cost[best:]) > 0)


def test_model1_switch_on_inside_the_bounds_of_its_slower_rise() -> None:
    """Model 1's starter inductance (S3) spreads the inrush over milliseconds: the sample
    half-way to the peak comes 2 ms after the switch-on at 1 kHz, not within one period as
    Model 2's step.  The bounds reach back to the last sample at rest, so the truth lies
    inside them, and the fit of t_0 alone through Model 1's co-simulation recovers it within
    0.1 ms (with one period's bounds it ended at the bound, 0.05 low in a diagnosis's SOC)."""
    made, base = _crank(model=1, switch_phase=0.15)
    prep = prepare_record(made.record, Path("cell.csv"), sensors="speed+voltage+current")
    lo, hi = prep.switch_on["bounds"]
    assert hi == prep.t_switch and hi - made.t_switch_on > 1e-3  # more than one period late
    assert lo < made.t_switch_on < hi
    assert "samples long" in prep.switch_on["from"]
    res, space = _t0_only(prep, base, ("rpm", "U_b", "I"), model=1)
    result = fit(res, space, space.x0(), max_nfev=20, fd_step=1e-3, ftol=1e-10, xtol=1e-10)
    assert result.x[0] == pytest.approx(made.t_switch_on, abs=1e-4)
    assert lo - 0.25e-3 < result.x[0] < hi  # inside, not at a bound


def test_model2_step_keeps_one_period(cell_crank) -> None:
    """Model 2's inrush is a step: the sample before the edge is at rest, the range one
    period plus the margin, as before the rise was measured."""
    made, _ = cell_crank
    prep = prepare_record(made.record, Path("cell.csv"), sensors="speed+voltage+current")
    lo, hi = prep.switch_on["bounds"]
    assert hi - lo == pytest.approx(1.25e-3, abs=1e-12)
    assert prep.switch_on["from"] == "first sample on the current's edge"


def test_switch_on_recovered_from_eec1_speed_alone(onboard_crank) -> None:
    """From the EEC1 speed alone (0 until the crank has turned one firing interval, then
    the mean over the last one) the switch-on lies between the last reading without the
    starter engaged and the first with it (20 ms apart); from half-way the fit recovers the
    switch-on within 0.1 ms."""
    made, base = onboard_crank
    onboard = made.record
    assert onboard.I is None and onboard.U_b is None
    prep = prepare_record(onboard, Path("eec1.csv"), sensors="speed", n_cyl=5)
    assert prep.speed_sensor.name == "J1939 EEC1"
    lo, hi = prep.switch_on["bounds"]
    assert lo < made.t_switch_on <= hi and hi - lo == pytest.approx(0.025, abs=1e-5)
    assert prep.switch_on["start"] == pytest.approx(0.5 * (lo + hi + 0.005), abs=1e-9)
    assert prep.t_switch > made.t_switch_on + 0.05  # the first whole-window reading
    assert prep.t_end < made.t_end
    res, space = _t0_only(prep, base, ("rpm",))
    result = fit(res, space, space.x0(), max_nfev=20, fd_step=1e-3, ftol=1e-10, xtol=1e-10)
    assert result.x[0] == pytest.approx(made.t_switch_on, abs=1e-4)
    assert result.fit["rpm"]["fit_percent"] > 99.0


def _condition_residuals(prep, base, outputs, t0_shift):
    """SOC_0, R_00 and t_0 free, as a diagnosis fits them (``condition_space``)."""
    space = condition_space(
        Calibration(2, full_parameters(2), {}), T_C, ("Battery.SOC_0", "Battery.R_00"),
        prep.switch_on,
    )  # fmt: skip
    space = ParameterSpace(space.free, merge(base, {RECORD: {"t_0": prep.switch_on["start"]}}))
    res = CrankingResiduals(
        prep.record, 2, space.base, space, t_switch=prep.t_switch, t_end=prep.t_end,
        ssp=artifacts.ssp_path(2), outputs=outputs, speed_sensor=prep.speed_sensor,
        t0_shift=t0_shift,
    )  # fmt: skip
    return res, space


@pytest.mark.parametrize(
    ("crank", "sensors", "outputs"),
    [("cell_crank", "speed+voltage+current", ("rpm", "U_b", "I")),
     ("onboard_crank", "speed", ("rpm",))],
)  # fmt: skip
def test_t0_column_from_the_simulation_is_the_central_difference(
    crank, sensors, outputs, request
) -> None:
    """t_0's Jacobian column taken from the simulation at the point itself (the time
    derivative of its readings, ``t0_shift``) is the column a central finite difference
    measures with two simulations: equal to 1e-9 of its size on every sample but the last
    (where the shifted trajectory ends early and the column is one-sided), 1e-2 over all;
    inside t_0's bounds and at its upper bound (one-sided there, as the difference is), on
    the 1 kHz cell record (its voltage step at the switch-on) and the EEC1 angle-window
    speed.  The other columns are the same differences as before, bit for bit; the Jacobian
    costs 4 simulations instead of 6."""
    made, base = request.getfixturevalue(crank)
    prep = prepare_record(made.record, Path("r.csv"), sensors=sensors, n_cyl=5)
    new, space = _condition_residuals(prep, base, outputs, T0_SHIFT)
    old, _ = _condition_residuals(prep, base, outputs, None)
    lo, hi = space.bounds
    u = space.scale([0.55, 1.3 * base["Battery"]["R_00"] / R_RATIO, prep.switch_on["start"]])
    assert lo[2] + FD_STEP < u[2] < hi[2] - FD_STEP  # both sides of the difference inside
    n = new.t.size
    inner = np.delete(np.arange(n * len(outputs)), [k * n + n - 1 for k in range(len(outputs))])
    for t_0, simulations in ((u[2], (5, 7)), (hi[2], (5, 6))):  # (6: u is the upper side)
        u[2] = t_0
        ev_new, ev_old = Evaluator(new), Evaluator(old)
        ev_new.one(u), ev_old.one(u)  # the fit's current point, simulated before its Jacobian
        J_new = ev_new.jacobian(u, lo, hi, FD_STEP, central=True)
        J_old = ev_old.jacobian(u, lo, hi, FD_STEP, central=True)
        assert (ev_new.nfev, ev_old.nfev) == simulations
        assert np.array_equal(J_new[:, :2], J_old[:, :2])
        a, b = J_old[:, 2], J_new[:, 2]
        assert np.linalg.norm(a) > 0
        assert np.max(np.abs(a - b)[inner]) <= 1e-9 * np.linalg.norm(a)
        assert np.linalg.norm(a - b) <= 1e-2 * np.linalg.norm(a)


@pytest.fixture(scope="module")
def noisy_crank():
    """The fleet's kind of record: the test cell's sensor noise, offsets and quantisation."""
    cal = Calibration(2, full_parameters(2), {})
    truth = {"Battery": {"R_00": R_RATIO * cal.new_battery["R_00"]}}
    made = make_cranking(
        CellSettings(sample_rate=1000.0), truth, T_C, SOC, np.random.default_rng(7)
    )
    base = merge(full_parameters(2, truth), {"Battery": {"SOC_0": SOC, "T_amb": 273.15 + T_C},
                                              "Engine2": {"T_amb": 273.15 + T_C}})  # fmt: skip
    return made, base


def test_diagnosis_fit_with_the_t0_column_takes_fewer_simulations(noisy_crank) -> None:
    """The diagnosis's least squares (SOC_0, R_00, t_0; central differences, its step and
    tolerances) on a noisy 1 kHz record with t_0's column from the simulations themselves
    ends where the one with three differenced columns ends — within 0.1 of the noise σ of
    each estimate — with fewer simulations (each Jacobian 4 instead of 6)."""
    made, base = noisy_crank
    prep = prepare_record(made.record, Path("r.csv"), sensors="speed")
    fits = []
    for shift in (T0_SHIFT, None):
        res, space = _condition_residuals(prep, base, ("rpm",), shift)
        u0 = space.scale([0.55, 1.3 * base["Battery"]["R_00"] / R_RATIO, prep.switch_on["start"]])
        fits.append(_local_fit(res, space, u0, None))
    new, old = fits
    assert new.nfev < old.nfev, (new.nfev, old.nfev)
    sigma = np.sqrt(np.diag(old.cov_noise))
    assert np.all(np.abs(new.x - old.x) <= 0.1 * sigma), (
        (new.x - old.x) / sigma,
        new.nfev,
        old.nfev,
    )
