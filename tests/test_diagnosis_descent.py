"""A diagnosis's cost per record (issue 24, item 5): the local fit's Gauss–Newton path, the start
grid's early stops, the co-simulations kept per process.

The record is the fleet's kind: the virtual test cell at 1 kHz with its sensor noise, offsets
and quantisation, speed only, a battery at R_00 × 1.5 and SOC 0.6 at −10 °C.  Each change
must leave what the diagnosis reports where it was (the grid's choice and the co-simulations
to the bit; the fit to a fraction of its σ) and do less work.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cranking import artifacts
from cranking.systems import full_parameters
from diagnosis import condition, descent
from diagnosis.calibration import Calibration
from diagnosis.condition import (
    FD_SCHEME,
    FD_STEP,
    T0_SHIFT,
    TOLERANCE,
    _grid_start,
    _local_fit,
    condition_space,
    prepare_record,
)
from estimation.optimiser import fit
from estimation.residuals import CrankingResiduals
from orchestrator.master import Master
from testcell.cell import CellSettings, make_cranking

SOC, R_RATIO, T_C = 0.6, 1.5, -10.0


@pytest.fixture(scope="module")
def fleet_crank():
    cal = Calibration(2, full_parameters(2), {})
    truth = {"Battery": {"R_00": R_RATIO * cal.new_battery["R_00"]}}
    made = make_cranking(
        CellSettings(sample_rate=1000.0), truth, T_C, SOC, np.random.default_rng(7)
    )
    prep = prepare_record(made.record, Path("r.csv"), sensors="speed")
    space = condition_space(cal, T_C, ("Battery.SOC_0", "Battery.R_00"), prep.switch_on)
    return cal, space, _residuals(prep, space), prep


def _residuals(prep, space) -> CrankingResiduals:
    return CrankingResiduals(
        prep.record, 2, space.base, space, t_switch=prep.t_switch, t_end=prep.t_end,
        ssp=artifacts.ssp_path(2), outputs=("rpm",), speed_sensor=prep.speed_sensor,
        t0_shift=T0_SHIFT,
    )  # fmt: skip


class _Steps:
    """Counts the co-simulations (``Master.start``) and communication steps of a block."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.runs = self.seconds = 0
        start, advance = Master.start, Master.advance_to

        def counted_start(master, *a, **k):
            self.runs += 1
            return start(master, *a, **k)

        def counted_advance(master, stop, *a, **k):
            t0 = master.time
            try:
                return advance(master, stop, *a, **k)
            finally:
                self.seconds += master.time - t0

        monkeypatch.setattr(Master, "start", counted_start)
        monkeypatch.setattr(Master, "advance_to", counted_advance)


def _trf(res, space, u0):
    """The diagnosis's least squares before: scipy's TRF with the same Jacobians and tolerances."""
    return fit(
        res, space, u0, max_nfev=60, fd_step=FD_STEP, ftol=TOLERANCE, xtol=TOLERANCE,
        fd_scheme=FD_SCHEME, start_fit=False,
    )  # fmt: skip


def test_local_fit_reaches_the_floor_in_fewer_simulations(fleet_crank) -> None:
    """From the start grid's best point, as a diagnosis starts, the Gauss–Newton path ends
    where scipy's TRF ended, within 0.2 of each estimate's noise σ and at a cost no more than
    2e-4 of itself above TRF's, in at most 0.8 of TRF's simulations (here 23 against 30, the
    cost 5e-5 of itself lower, 0.07σ apart; with the engine's substeps at their default rtol,
    before ``condition.ENGINE_RTOL``, 23 against 44 and 0.34σ: the jumps of the residuals
    along the valley made TRF creep and both stop further apart);
    the result is the core's closing at that point: its central Jacobian, success and the
    simulations of both parts.  (From a start far off in
    the valley, SOC 0.55 and R_00 × 1.0 here, at 800 times the minimum's cost, the two took
    57 and 58 simulations at the default rtol: the gain is where TRF creeps, near the floor.)"""
    cal, space, res, _prep = fleet_crank
    u0, _ = _grid_start(res, space, cal, None)
    new, old = _local_fit(res, space, u0, None), _trf(res, space, u0)
    sigma = np.sqrt(np.diag(old.cov_noise))
    assert np.all(np.abs(new.x - old.x)[:2] <= 0.2 * sigma[:2]), (new.x - old.x) / sigma
    assert new.ssr <= old.ssr * (1 + 2e-4), (new.ssr, old.ssr)
    assert new.nfev <= 0.8 * old.nfev, (new.nfev, old.nfev)
    assert new.success and new.message.startswith("Gauss–Newton")
    assert new.jac.shape == old.jac.shape and np.all(np.isfinite(new.std))


def test_closing_reads_the_loops_last_simulations(fleet_crank, monkeypatch) -> None:
    """The loop ends on a point it simulated with its central Jacobian (or one it stepped to,
    kept strictly inside the bounds as scipy keeps a start): the core's closing there starts at
    that point unmoved and runs no co-simulation of its own, for its evaluation, Jacobian and
    Fit % alike (they are the loop's last runs, kept per process)."""
    cal, space, res, _prep = fleet_crank
    u0, _ = _grid_start(res, space, cal, None)
    gn = descent.gauss_newton(
        res, space, u0, fd_step=FD_STEP, tol=TOLERANCE, max_nfev=condition.GN_NFEV
    )
    assert gn.converged and gn.iterations >= 1
    assert np.array_equal(descent.strictly_inside(gn.u, *space.bounds), gn.u)
    steps = _Steps(monkeypatch)
    closing = fit(
        res, space, gn.u, max_nfev=1, fd_step=FD_STEP, fd_scheme=FD_SCHEME, start_fit=False
    )
    assert np.array_equal(closing.u, gn.u)
    if gn.reason in ("predicted decrease below ftol", "no step length lowers the cost"):
        assert steps.runs == 0, (steps.runs, gn.reason)
    else:  # the last accepted point's Jacobian is the closing's to measure
        assert steps.runs == 2 * (space.p - 1), steps.runs


def test_start_grid_stops_runs_that_cost_more_than_the_best(fleet_crank, monkeypatch) -> None:
    """Serially the grid stops each run once its samples so far cost more than the best whole
    window before it: the same best point and cost, to the bit, as the 12 whole runs, with at
    most 60 % of their steps; a run that goes to the end is ``evaluate``'s, to the bit."""
    cal, space, res, _prep = fleet_crank
    R_new, rest = cal.new_battery["R_00"], space.start[2:].tolist()
    points = [
        np.clip(space.scale([s, q * R_new, *rest]), *space.bounds)
        for s in condition.GRID_SOC
        for q in condition.GRID_R_RATIO
    ]
    full = [0.5 * float(e.r @ e.r) for e in map(res.evaluate, points)]
    steps = _Steps(monkeypatch)
    u, info = _grid_start(res, space, cal, None)
    best = int(np.argmin(full))
    assert np.array_equal(u, points[best]) and info["best_cost"] == full[best]
    window = res.t[-1] - res.t[0]
    assert steps.runs == 12 and steps.seconds <= 0.6 * 12 * window, steps.seconds / window
    assert res.cost_within(points[best], np.inf) == full[best]
    worst = int(np.argmax(full))
    assert full[best] < res.cost_within(points[worst], full[best]) <= full[worst]


def test_a_repeated_cosimulation_is_read_not_run(fleet_crank, monkeypatch) -> None:
    """The same FMU parameters and window through another residuals object (as the closing
    Fit %, the C_0 verdict's point and the report's signals simulate the fit's estimate) run
    no second co-simulation and give the same signals, to the bit; other parameters run."""
    _cal, space, res, prep = fleet_crank
    u = space.x0()
    first = res.simulate(u)
    steps = _Steps(monkeypatch)
    again = _residuals(prep, space).simulate(u.copy())
    assert steps.runs == 0
    assert first.keys() == again.keys()
    assert all(np.array_equal(first[k], again[k]) for k in first)
    moved = u.copy()
    moved[0] *= 1.01
    res.simulate(moved)
    assert steps.runs == 1
