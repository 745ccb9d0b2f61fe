"""σ of a diagnosis must not depend on where its fit happened to stop (issue 24).

A diagnosis's σ comes from a central-difference Jacobian at the end point (``diagnosis.
uncertainty``), and with the speed alone SOC_0 and R_00 lie in a valley whose weakest
direction changes the residuals over one finite-difference step by a few 1e-4 only.  With the
engine FMU's substeps at their default tolerance the residuals jump by a tenth of that as the
accepted substeps change with the parameters, and σ moved by ±10 % between end points 0.1σ
apart (``diagnosis.condition.ENGINE_RTOL``; benchmarks/README.md, issue 24, 25 Dec 2026).
Both tests fail with the engine at its default rtol 1e-6 (checked).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cranking import artifacts
from cranking.systems import full_parameters
from diagnosis import condition
from diagnosis.calibration import Calibration
from diagnosis.condition import (
    FD_STEP,
    T0_SHIFT,
    condition_space,
    fit_condition,
    prepare_record,
)
from estimation.optimiser import Evaluator
from estimation.residuals import CrankingResiduals
from testcell.cell import CellSettings, make_cranking


def _record(r_ratio: float, T_C: float, soc: float, seed: int, phase: float | None = None):
    cal = Calibration(2, full_parameters(2), {})
    truth = {"Battery": {"R_00": r_ratio * cal.new_battery["R_00"]}}
    cell = CellSettings(sample_rate=1000.0, **({} if phase is None else {"switch_phase": phase}))
    made = make_cranking(cell, truth, T_C, soc, np.random.default_rng(seed))
    return cal, prepare_record(made.record, Path("r.csv"), sensors="speed")


def test_residuals_are_smooth_along_the_valley_at_the_finite_difference_step() -> None:
    """At the true battery of a fleet-like record (R_00 × 1.5, SOC 0.6, −10 °C, 1 kHz speed),
    21 simulations over SOC_0 ± 0.01: the residuals' component along the valley's weakest
    direction, less a cubic through them, is below 5 % of what one finite-difference step
    changes there (at the engine's default rtol 1e-6: 15 %, 5.2e-5 against 3.4e-4)."""
    cal, prep = _record(1.5, -10.0, 0.6, 7)
    space = condition_space(cal, -10.0, ("Battery.SOC_0", "Battery.R_00"), prep.switch_on)
    res = CrankingResiduals(
        prep.record, 2, space.base, space, t_switch=prep.t_switch, t_end=prep.t_end,
        ssp=artifacts.ssp_path(2), outputs=("rpm",), speed_sensor=prep.speed_sensor,
        t0_shift=T0_SHIFT,
    )  # fmt: skip
    u = space.scale([0.6, 1.5 * cal.new_battery["R_00"], prep.switch_on["start"]])
    ev = Evaluator(res)
    J = ev.jacobian(u, *space.bounds, FD_STEP, central=True)
    weakest = np.linalg.svd(J[:, :2], full_matrices=False)[0][:, -1]
    s = np.linspace(-0.01, 0.01, 21)
    along = np.array([e.r for e in ev.many([u + x * np.eye(space.p)[0] for x in s])]) @ weakest
    smooth = np.polyval(np.polyfit(s, along, 3), s)
    signal = abs(np.polyfit(s, along, 3)[-2]) * FD_STEP
    assert np.std(along - smooth) < 0.05 * signal, (np.std(along - smooth), signal)


@pytest.fixture(scope="module")
def two_end_points():
    """The on-board fleet's 1 kHz record R_00 × 1.5, SOC 0.5, −25 °C switched on between
    samples (benchmarks/diagnosis.py --onboard, "1 kHz sub-sample, speed"), diagnosed from
    the start grid's best point and from a start 0.03 higher in SOC_0."""
    cal, prep = _record(1.5, -25.0, 0.5, 111, phase=0.45328039622983696)
    plain = fit_condition(prep, cal, "speed")
    local = condition._local_fit

    def shifted(res, space, u0, executor):
        return local(res, space, np.asarray(u0, float) + 0.03 * np.eye(space.p)[0], executor)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(condition, "_local_fit", shifted)
        moved = fit_condition(prep, cal, "speed")
    return plain, moved


def test_sigma_agrees_between_two_end_points(two_end_points) -> None:
    """The two fits end 0.05σ or less apart; σ of SOC_0 and R_00 agree within 3 % (at the
    engine's default rtol: 8.2 against 9.0 e-3, 10 %), the noise term and the switch-on term
    within 3 % each."""
    plain, moved = two_end_points
    assert np.all(np.abs(plain.value - moved.value)[:2] < 0.1 * plain.std[:2])
    assert moved.std[:2] == pytest.approx(plain.std[:2], rel=0.03)
    for term in ("noise", "switch-on instant"):
        a, b = plain.budget[term]["std"], moved.budget[term]["std"]
        assert b["SOC_0"] == pytest.approx(a["SOC_0"], rel=0.03), term
        assert b["R_00_ratio"] == pytest.approx(a["R_00_ratio"], rel=0.03), term
