"""Sensor offsets in the covariance: closed forms on linear models, Monte Carlo, the data layer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.checks import DataError
from estimation.record import CrankingRecord, RecordMeta
from estimation.sensors import (
    DEFAULT_ACCURACY,
    parse_accuracy,
    remaining_accuracy,
    remove_zero_offsets,
    sensor_accuracy,
)
from estimation.uncertainty import offset_covariance


def test_output_offset_on_a_line_goes_wholly_into_the_intercept():
    """y = a + b·t measured with a constant offset δ: least squares absorbs δ into a exactly
    (Δa = δ, Δb = 0), so the offset term is diag(σ², 0) whatever the times."""
    t = np.linspace(0.0, 3.0, 50)
    J = -np.column_stack([np.ones_like(t), t])  # r = y − (a + b t)
    cov = offset_covariance(J, np.ones(t.size), np.array([0.01]))
    assert cov == pytest.approx(np.array([[1e-4, 0.0], [0.0, 0.0]]), abs=1e-15)


def test_input_offset_on_a_gain_model_matches_its_closed_form():
    """ŷ = k·x with the input read as x + δ: ∂r/∂δ = −k, J = −x, so g = k Σx/Σx² and the
    variance of k is σ² k² (Σx/Σx²)² — checked by hand for x = 1, 2, 3 (Σx = 6, Σx² = 14)."""
    x = np.array([1.0, 2.0, 3.0])
    k, sigma = 2.0, 0.5
    cov = offset_covariance(-x[:, None], np.full(3, -k), np.array([sigma]))
    assert cov[0, 0] == pytest.approx(sigma**2 * k**2 * (6 / 14) ** 2, rel=1e-12)


def test_two_offsets_add_and_the_covariance_is_symmetric_positive_semidefinite():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((40, 3))
    S = rng.standard_normal((40, 2))
    sig = np.array([0.3, 2.0])
    both = offset_covariance(J, S, sig)
    apart = offset_covariance(J, S[:, 0], sig[:1]) + offset_covariance(J, S[:, 1], sig[1:])
    assert both == pytest.approx(apart, rel=1e-12, abs=1e-14)
    assert both == pytest.approx(both.T, abs=1e-15)
    assert np.linalg.eigvalsh(both).min() > -1e-12


def test_monte_carlo_spread_of_a_linear_fit_equals_noise_plus_offset_terms():
    """Refit y = a + b·t + c·t² many times with fresh noise and a fresh offset of an input
    (t read as t + δ): the sample covariance of the estimates is s²(JᵀJ)⁻¹ + the offset term
    (the offset term alone is far from it, so the check discriminates)."""
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 2.0, 200)
    a, b, c = 1.0, -0.5, 0.8
    noise, sig_dt = 0.02, 0.01
    X = np.column_stack([np.ones_like(t), t, t**2])
    estimates = []
    for _ in range(4000):
        y = X @ [a, b, c] + noise * rng.standard_normal(t.size)
        dt = sig_dt * rng.standard_normal()
        tm = t + dt  # the model is evaluated at the measured input
        Xm = np.column_stack([np.ones_like(tm), tm, tm**2])
        estimates.append(np.linalg.lstsq(Xm, y, rcond=None)[0])
    empirical = np.cov(np.array(estimates).T)
    J = -X
    dr_ddt = -(b + 2 * c * t)  # r = y − ŷ(t + δ)
    off = offset_covariance(J, dr_ddt, np.array([sig_dt]))
    white = noise**2 * np.linalg.inv(J.T @ J)
    assert np.sqrt(np.diag(empirical)) == pytest.approx(np.sqrt(np.diag(white + off)), rel=0.05)
    assert not np.allclose(np.sqrt(np.diag(empirical)), np.sqrt(np.diag(white)), rtol=0.2)


def test_a_direction_the_data_do_not_see_gets_no_offset_share():
    """A zero column (rank deficiency) is left to the noise part's infinite variance."""
    J = np.column_stack([np.ones(10), np.zeros(10)])
    cov = offset_covariance(J, np.ones(10), np.array([2.0]))
    assert cov == pytest.approx(np.array([[4.0, 0.0], [0.0, 0.0]]))


def test_mismatched_sigma_is_refused():
    with pytest.raises(ValueError, match="2 sensitivity columns but 1 sigmas"):
        offset_covariance(np.ones((5, 1)), np.ones((5, 2)), np.array([1.0]))


def _record(extra=None, I_offset=0.0, noise=0.0, n_pre=200):
    rng = np.random.default_rng(3)
    t = np.arange(1000) * 1e-3
    I = np.where(t >= n_pre * 1e-3, 800.0, 0.0) + I_offset + noise * rng.standard_normal(t.size)
    return CrankingRecord(
        t=t,
        I=I,
        U_b=np.full(t.size, 24.0),
        omega=np.where(t >= n_pre * 1e-3, 20.0, 0.0) + 0.05,
        meta=RecordMeta(source="rec.csv", extra=extra or {}),
    )


def test_accuracy_comes_from_option_then_record_then_default():
    rec = _record({"sensor_accuracy": "U_b=0.01,I=2"})
    acc = sensor_accuracy(rec, {"I": 3.0})
    assert acc.sigma == {"U_b": 0.01, "I": 3.0, "omega": DEFAULT_ACCURACY["omega"]}
    assert acc.source == {"U_b": "record", "I": "option", "omega": "default"}
    assert acc.assumed == ["omega"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("U_b=-1", "U_b = '-1' is not a finite number ≥ 0"),
        ("U_b=abc", "U_b = 'abc' is not a finite number ≥ 0"),
        ("T=1", "'T=1' is not 'channel=value'"),
        ("U_b", "'U_b' is not 'channel=value'"),
        ("I=1,I=2", "I is given twice"),
        ("U_b=inf", "not a finite number"),
    ],
)
def test_bad_accuracy_names_file_field_and_value(text, message):
    with pytest.raises(DataError, match=r"rec\.csv: metadata 'sensor_accuracy'") as e:
        sensor_accuracy(_record({"sensor_accuracy": text}))
    assert message in str(e.value)
    assert parse_accuracy("U_b=0.01, omega=0", "x") == {"U_b": 0.01, "omega": 0.0}


def test_zero_reading_removes_the_clamp_offset_and_leaves_its_standard_error():
    rec = _record(I_offset=4.0, noise=3.0)
    fixed, zero = remove_zero_offsets(rec, t_switch=0.2)
    n = zero["samples"]
    assert n in (180, 181)  # 0.2 s − 0.02 s guard at 1 kHz (the edge sample by rounding)
    assert zero["I_A"] == pytest.approx(4.0, abs=4 * 3.0 / math.sqrt(n))
    assert zero["omega_rpm"] == pytest.approx(0.05 * 60 / (2 * math.pi))
    assert zero["residual_sigma"]["I"] == pytest.approx(3.0 / math.sqrt(n), rel=0.15)
    assert float(np.mean(fixed.I[:n])) == pytest.approx(0.0, abs=1e-12)
    left = remaining_accuracy(sensor_accuracy(rec, {"I": 2.0}), zero)
    assert left.sigma["I"] == zero["residual_sigma"]["I"]
    assert left.source["I"] == "zero reading"
    assert left.sigma["U_b"] == DEFAULT_ACCURACY["U_b"]


def test_too_short_a_standstill_removes_nothing():
    rec = _record(I_offset=4.0, n_pre=30)
    fixed, zero = remove_zero_offsets(rec, t_switch=0.03)
    assert zero["I_A"] is None and fixed is rec
    assert remaining_accuracy(sensor_accuracy(rec), zero).sigma["I"] == DEFAULT_ACCURACY["I"]


class _Part:
    """A residual stand-in with one output offset (a column of ones) of its own σ."""

    def __init__(self, n: int, sigma: float) -> None:
        self.n, self.sigma, self.outputs = n, sigma, ("U_b",)

    def offset_sensitivities(self, u):
        desc = {"U_b": {"sigma": self.sigma, "unit": "V", "source": "record", "role": "output"}}
        return np.ones((self.n, 1)), np.array([self.sigma]), desc


def test_a_joint_fit_keeps_each_records_offset_to_its_own_samples():
    """Two records of a shared mean: the joint estimate is the sample-weighted mean of the
    records, so an offset δ_i of record i moves it by n_i δ_i/(n_1 + n_2) and the variance is
    Σ (n_i σ_i/N)² — not (σ_1 + σ_2)², which a shared offset would give."""
    from estimation.joint import JointResiduals

    joint = JointResiduals([_Part(30, 0.01), _Part(10, 0.04)], space=None)
    S, sigma, described = joint.offset_sensitivities(np.zeros(1))
    assert S.shape == (40, 2) and S[:30, 0].sum() == 30 and S[30:, 0].sum() == 0
    assert described["U_b"]["sigma"] == 0.04 and described["U_b"]["records"] == 2
    cov = offset_covariance(-np.ones((40, 1)), S, sigma)
    assert cov[0, 0] == pytest.approx((30 * 0.01 / 40) ** 2 + (10 * 0.04 / 40) ** 2, rel=1e-12)
