"""The forecast's draws (``diagnosis.forecast.draw_conditions``): scrambled Sobol points of the
estimate's normal distribution, with the Monte-Carlo error of twice as many independent draws.

The start outcome of a draw is modelled as a half-plane of the condition (the boundary
between start and no-start is smooth and, over the few σ the draws span, nearly straight),
the mean cranking speed as a linear function of it; the errors of p_start and of the spread
over many seeds are compared with those of independent draws (``DEFAULT_SAMPLES``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from diagnosis import DEFAULT_SAMPLES
from diagnosis.batch import BatchOptions
from diagnosis.forecast import BatteryCondition, draw_conditions

MEAN = BatteryCondition(SOC_0=0.7, R_00_ratio=1.5)
NAMES = ("SOC_0", "R_00_ratio")
COV = np.array([[0.013**2, 0.999 * 0.013 * 0.017], [0.999 * 0.013 * 0.017, 0.017**2]])
"""A fleet record's (T001, 21 Jan): σ 0.013 and 0.017, correlated at 0.999."""


def _points(draws: list[BatteryCondition]) -> np.ndarray:
    return np.array([[d.SOC_0, d.R_00_ratio] for d in draws])


def test_draws_have_the_estimates_mean_and_covariance() -> None:
    x = _points(draw_conditions(MEAN, NAMES, COV, 1024, seed=5))
    assert x.mean(axis=0) == pytest.approx([0.7, 1.5], abs=1e-4)  # a quarter of σ/√1024
    assert np.cov(x.T) == pytest.approx(COV, rel=0.03)
    again = _points(draw_conditions(MEAN, NAMES, COV, 8, seed=5))
    assert np.array_equal(again, _points(draw_conditions(MEAN, NAMES, COV, 8, seed=5)))
    assert not np.array_equal(again, _points(draw_conditions(MEAN, NAMES, COV, 8, seed=6)))


@pytest.mark.parametrize("p", [0.5, 0.7, 0.9])
def test_eight_sobol_draws_err_less_than_sixteen_independent(p: float) -> None:
    """p_start and the σ of a linear speed over 400 seeds: the default 8 draws' RMS errors are
    below those of 16 independent draws (the default before)."""
    assert DEFAULT_SAMPLES == 8 and BatchOptions(calibrations=()).samples == 8
    sd = np.sqrt(np.diag(COV))
    # the start boundary across the valley's short axis, placed so that P(start) = p
    lam, vec = np.linalg.eigh(COV)
    a = vec[:, 0] / math.sqrt(lam[0])  # a·(x − mean) ~ N(0, 1)
    c = norm.ppf(1.0 - p)
    speed = np.array([1.0 / sd[0], 0.3 / sd[1]])  # a linear mean speed of the condition
    true_sd = math.sqrt(speed @ COV @ speed)
    rng = np.random.default_rng(0)
    err_p, err_s, iid_p, iid_s = [], [], [], []
    for seed in range(400):
        x = _points(draw_conditions(MEAN, NAMES, COV, DEFAULT_SAMPLES, seed)) - [0.7, 1.5]
        err_p.append(np.mean(x @ a > c) - p)
        err_s.append(np.std(x @ speed, ddof=1) / true_sd - 1.0)
        y = rng.multivariate_normal(np.zeros(2), COV, size=16)
        iid_p.append(np.mean(y @ a > c) - p)
        iid_s.append(np.std(y @ speed, ddof=1) / true_sd - 1.0)

    def rms(e: list[float]) -> float:
        return math.sqrt(float(np.mean(np.square(e))))

    assert rms(err_p) < rms(iid_p)
    assert rms(err_s) < rms(iid_s)
    assert abs(np.mean(err_p)) < 0.02  # unbiased
