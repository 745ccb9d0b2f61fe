"""The uncertainty budget of ``crank diagnose`` (``diagnosis.uncertainty``): each term checked
against an independent path, and the coverage mechanism on a case where it must matter.

* The central-difference Jacobian is second order (against the analytic derivative of a
  curved valley, where a forward difference of the same step is visibly off).
* The offset sensitivity is what a shifted measured signal really does to the residuals.
* Coverage: a noise-free record of the monolithic reference, fitted through the co-simulation
  at h = 1 ms, is off the truth by the co-simulation's discretisation only.  The noise term
  alone (the residuals are tiny) puts the truth many σ away; with the step-halving term
  propagated, the truth is inside ±2σ.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from cranking.systems import full_parameters
from diagnosis.calibration import Calibration
from diagnosis.condition import condition_space, fit_condition, prepare_record
from diagnosis.uncertainty import _column, calibration_uncertainty, central_jacobian
from estimation.checks import DataError
from estimation.residuals import CrankingResiduals, Evaluation
from testcell.cell import CellSettings, make_cranking


class _Valley:
    """r(u) = (10·(u1 − u0²), 1 − u0): Rosenbrock's curved valley, analytic Jacobian."""

    def evaluate(self, u: np.ndarray) -> Evaluation:
        return Evaluation(np.array([10.0 * (u[1] - u[0] ** 2), 1.0 - u[0]]))

    @staticmethod
    def jac(u: np.ndarray) -> np.ndarray:
        return np.array([[-20.0 * u[0], 10.0], [-1.0, 0.0]])


def test_central_jacobian_is_second_order_where_forward_is_not() -> None:
    u = np.array([0.7, 0.5])
    bounds = (np.full(2, -5.0), np.full(2, 5.0))
    h = 3e-3
    J, n = central_jacobian(_Valley(), u, bounds, h)
    assert n == 4
    exact = _Valley.jac(u)
    # the only second derivative is ∂²r0/∂u0² = −20: central error O(h²) vanishes here,
    # a forward difference is off by h·20/2 = 0.03 in that entry
    assert np.max(np.abs(J - exact)) < 1e-9
    forward = (_Valley().evaluate(u + np.array([h, 0.0])).r - _Valley().evaluate(u).r) / h
    assert abs(forward[0] - exact[0, 0]) == pytest.approx(10.0 * h, rel=1e-6)


def test_central_jacobian_steps_inside_a_bound() -> None:
    u = np.array([1.0, 0.5])  # at the upper bound of u0
    J, _ = central_jacobian(_Valley(), u, (np.zeros(2), np.array([1.0, 5.0])), 1e-3)
    assert J[0, 0] == pytest.approx(-20.0 * 1.0, abs=0.03)  # backward half-step only


@pytest.fixture(scope="module")
def ideal_record():
    """A noise-free crank (fleet record new_-10C: new battery, SOC 0.5, −10 °C)."""
    cal = Calibration(2, full_parameters(2), {"engine": "truth", "starter": "truth"})
    made = make_cranking(
        CellSettings(sample_rate=1000.0, noise=0.0, adc_bits=0), {}, -10.0, 0.5,
        np.random.default_rng(102),
    )  # fmt: skip
    return cal, prepare_record(made.record, Path("ideal.csv"))


def test_offset_column_is_the_change_of_a_shifted_signal(ideal_record) -> None:
    """δr of +0.01 V on the measured U_b and +0.3 rpm on the speed, simulated both ways."""
    cal, prep = ideal_record
    space = condition_space(cal, prep.temperature_C, ("Battery.SOC_0", "Battery.R_00"))
    from cranking import artifacts

    def residuals(record) -> CrankingResiduals:
        return CrankingResiduals(
            record, 2, space.base, space, t_switch=prep.t_switch, t_end=prep.t_end,
            ssp=artifacts.ssp_path(2, None), outputs=("rpm", "U_b"),
        )  # fmt: skip

    res = residuals(prep.record)
    shifted = dataclasses.replace(
        prep.record, U_b=prep.record.U_b + 0.01, omega=prep.record.omega + 0.3 / 9.549296585513721
    )
    u = space.scale([0.5, cal.new_battery["R_00"]])
    # the weights are 1/(std·√n) of the measured signal: a constant shift leaves them alone
    dr = residuals(shifted)(u) - res(u)
    predicted = _column(res, "U_b", 0.01) + _column(res, "rpm", 0.3)
    np.testing.assert_allclose(dr, predicted, rtol=1e-9, atol=1e-15)


def test_discretisation_term_carries_the_cosimulation_error(ideal_record) -> None:
    """Without sensor errors the estimate is off by the co-simulation's error only (a
    fraction of a per cent): outside ±2σ of the noise term (with the switch-on instant
    known; not knowing it is its own term), inside ±2σ of the budget."""
    cal, prep = ideal_record
    f = fit_condition(prep, cal, "speed")
    err = f.value[:2] - np.array([0.5, 1.0])
    noise = np.array([f.budget["noise"]["std"][n] for n in ("SOC_0", "R_00_ratio")])
    switch_on = f.budget["switch-on instant"]["std"]
    assert switch_on["SOC_0"] > 0 and switch_on["t_0"] > 0
    # the two terms hold the fit's whole noise covariance (its positive part: no less)
    both = np.hypot(noise, [switch_on["SOC_0"], switch_on["R_00_ratio"]])
    assert np.all(np.sqrt(np.diag(f.cov_noise))[:2] <= both * (1 + 1e-9))
    assert np.all(np.abs(err) < 0.005)  # accurate ...
    assert np.all(np.abs(err) > 2 * noise)  # ... but far outside the noise σ
    assert np.all(np.abs(err) < 2 * f.std[:2])  # the budget holds the truth
    disc = f.budget["discretisation"]
    assert disc["std"]["SOC_0"] > 2 * noise[0]
    assert 0.0 < disc["rms_signal_error"]["rpm"] < 1.0  # rpm, at h = 1 ms
    assert f.budget["sensor offsets"]["std"]["SOC_0"] == 0.0  # declared 0: ideal sensors
    total = sum(v["std"]["SOC_0"] ** 2 for v in f.budget.values())
    assert f.std[0] ** 2 == pytest.approx(total, rel=1e-9)


def test_calibration_uncertainty_from_estimates_json(tmp_path: Path) -> None:
    """An older estimates.json ("weighted" only): σ per value, independent; what the
    diagnosis does not take from the calibration is left out."""
    params = tmp_path / "parameters.json"
    params.write_text("{}")
    (tmp_path / "estimates.json").write_text(
        json.dumps(
            {
                "weighted": {
                    "Engine2.J": {"std": 0.02, "final": 5.0},
                    "Engine2.K_1": {"std": None, "final": 0.0075},  # undetermined: left out
                    "StarterMotor2.R_em": {"std": 6e-5},
                    "Battery.R_00": {"std": 1e-4},  # the diagnosis estimates the battery
                    "Engine1.J_e": {"std": 0.1},  # another model's FMU
                }
            }
        )
    )
    u = calibration_uncertainty(params, ("Battery", "StarterMotor2", "Engine2"))
    assert u.sigma == {"Engine2.J": 0.02, "StarterMotor2.R_em": 6e-5}
    assert u.correlation is None and u.source == str(tmp_path / "estimates.json")
    assert calibration_uncertainty(tmp_path / "elsewhere" / "p.json", ("Engine2",)).sigma == {}
    (tmp_path / "estimates.json").write_text("[1, 2]")
    with pytest.raises(DataError, match=r"estimates.json: weighted: not the estimates.json"):
        calibration_uncertainty(params, ("Engine2",))


def test_calibration_correlation_of_a_joint_fit(tmp_path: Path) -> None:
    """A final set from the joint fit comes with the joint fit's correlations, re-ordered."""
    params = tmp_path / "parameters.json"
    params.write_text("{}")
    corr = [[1.0, 0.9, -0.5], [0.9, 1.0, 0.1], [-0.5, 0.1, 1.0]]
    names = ["Engine2.C_1", "Engine2.J", "StarterMotor2.R_em"]
    doc = {
        "final": {
            "Engine2.J": {"value": 5.0, "std": 0.02, "source": "joint fit"},
            "Engine2.C_1": {"value": 9e3, "std": 300.0, "source": "joint fit"},
            "StarterMotor2.R_em": {"value": 8e-3, "std": None, "source": "joint fit"},
        },
        "joint": {"status": "ok", "parameters": {n: {} for n in names}, "correlation": corr},
    }
    (tmp_path / "estimates.json").write_text(json.dumps(doc))
    u = calibration_uncertainty(params, ("Battery", "StarterMotor2", "Engine2"))
    assert list(u.sigma) == ["Engine2.J", "Engine2.C_1"]
    np.testing.assert_array_equal(u.correlation, [[1.0, 0.9], [0.9, 1.0]])
    doc["final"]["Engine2.J"]["source"] = "weighted (4.1)"  # a mixed set: no joint matrix
    (tmp_path / "estimates.json").write_text(json.dumps(doc))
    assert calibration_uncertainty(params, ("Engine2", "StarterMotor2")).correlation is None


def test_correlated_calibration_columns_combine_as_j_plus_s_r_s_j_plus() -> None:
    """Two calibration columns that move the residuals oppositely: fully anti-correlated
    values (a well-determined sum) cancel, independent ones add — against J⁺ S R Sᵀ J⁺ᵀ."""
    from diagnosis.uncertainty import _sqrt_psd
    from estimation.uncertainty import offset_covariance

    rng = np.random.default_rng(1)
    J = rng.standard_normal((50, 2))
    s1 = rng.standard_normal(50)
    S = np.column_stack([s1, s1])
    for rho in (-1.0, 0.0, 0.5):
        R = np.array([[1.0, rho], [rho, 1.0]])
        Jp = np.linalg.pinv(J)
        expected = Jp @ S @ R @ S.T @ Jp.T
        got = offset_covariance(J, S @ _sqrt_psd(R), np.ones(2))
        np.testing.assert_allclose(got, expected, atol=1e-12)
    assert np.allclose(offset_covariance(J, S @ _sqrt_psd(np.array([[1, -1], [-1, 1.0]])),
                                         np.ones(2)), 0.0)  # fmt: skip
