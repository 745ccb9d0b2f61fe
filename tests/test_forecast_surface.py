"""p_start from the start margin's surface (``diagnosis.start_margin``), draws only where it
cannot decide (issue 24: the forecast's draws were 44 % of a record's co-simulation steps).

* The margin of hand-made cranks whose firing-interval mean speed is piecewise constant:
  known to the bit.
* The surface's decision on known surfaces: p = Φ(M_0/‖a‖) of a plane, decided only beyond
  the threshold; a curved surface whose plane would decide is left to the draws.
* Through the FMUs: a healthy battery at −20 °C is decided from the 6 runs the interval makes
  (no draw), p_start 1 as 24 draws say, the mean speed's σ and band as theirs; an estimate on
  the start boundary still draws, and its p_start is the 8 draws' share as before.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np
import pytest
from scipy.stats import norm

from diagnosis.forecast import (
    BatteryCondition,
    _start_args,
    _start_task,
    axes_unclipped,
    draw_conditions,
    forecast,
)
from diagnosis.start_margin import (
    DECIDE_P,
    AxisSurface,
    decided_p_start,
    normal_points,
    start_margin_rpm,
)
from fmus.parameters import physical_defaults
from fmus.physics.units import RPM_PER_RAD_S

INTERVAL = 4.0 * math.pi / 5.0
"""The firing interval of a 5-cylinder engine [rad] (144° of crank angle)."""


def _crank(segments: list[tuple[float, float]], rate: float = 1000.0) -> tuple:
    """t, θ of a crank at constant speeds [rpm] over consecutive spans [s] (from rest)."""
    t_end = sum(d for d, _ in segments)
    t = np.arange(0.0, t_end + 0.5 / rate, 1.0 / rate)
    edges = np.cumsum([0.0] + [d for d, _ in segments])
    speed = np.array([n for _, n in segments]) / RPM_PER_RAD_S
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(segments) - 1)
    theta = np.concatenate(([0.0], np.cumsum(speed[k[1:]] / rate)))
    return t, theta


def test_margin_of_hand_made_cranks() -> None:
    """An ignition that sags from 140 to 130 rpm before its dwell ends: M = 130 − 120 rpm,
    the later half of the held second.  A crank too slow at 112 rpm after 150 rpm for 0.3 s:
    the best full second's lowest firing mean is 112 (every window reaches into the
    plateau), M = −8 rpm.  An exhausted battery has none."""
    n_s = 120.0 / RPM_PER_RAD_S
    t, theta = _crank([(0.3, 140.0), (0.6, 140.0), (0.7, 130.0)])
    assert start_margin_rpm(t, theta, INTERVAL, n_s, "ignition", 1.0, 1000.0) == pytest.approx(
        10.0, abs=1e-6
    )
    t, theta = _crank([(0.3, 150.0), (2.7, 112.0)])
    assert start_margin_rpm(t, theta, INTERVAL, n_s, "too slow", 1.0, 1000.0) == pytest.approx(
        -8.0, abs=1e-6
    )
    assert start_margin_rpm(t, theta, INTERVAL, n_s, "battery exhausted", 1.0, 1000.0) is None


def test_surface_decides_only_far_from_the_boundary() -> None:
    """A plane M = M_0 + a·z, ‖a‖ = 1: p = Φ(M_0) to the points' resolution where it lies
    within ``DECIDE_P`` of 0 or 1 (M_0 = ±3: 0.99865, 0.00135), None at M_0 = 2 (p 0.977).
    A surface curved along its second axis, M = 3 + z_1 − 0.75 z_2², whose plane alone would
    decide (Φ(3)), starts only with p ≈ 0.93: left to the draws."""
    z = normal_points(2, seed=0)
    plane = np.array([0.6, 0.8])
    for m0 in (3.0, -3.0):
        p = decided_p_start(AxisSurface(m0, plane, np.zeros(2)), z)
        assert p == pytest.approx(norm.cdf(m0), abs=1e-3)
    assert norm.cdf(2.0) < 1.0 - DECIDE_P
    assert decided_p_start(AxisSurface(2.0, plane, np.zeros(2)), z) is None
    curved = AxisSurface(3.0, np.array([1.0, 0.0]), np.array([0.0, -1.5]))
    many = np.random.default_rng(1).standard_normal((200_000, 2))
    assert float(np.mean(curved.at(many) > 0.0)) == pytest.approx(0.93, abs=0.01)
    assert decided_p_start(curved, z) is None
    # the surface through the centre and ±1 along each axis is the quadratic itself
    through = AxisSurface.through(3.0, curved.at(np.eye(2)), curved.at(-np.eye(2)))
    assert through.a == pytest.approx(curved.a) and through.b == pytest.approx(curved.b)


class _Counting:
    """A serial executor that counts the start attempts it runs."""

    def __init__(self) -> None:
        self.runs = 0

    def map(self, fn: Callable, *iterables: Iterable) -> list:
        items = list(zip(*iterables, strict=True))
        self.runs += len(items)
        return [fn(*a) for a in items]


BASE = {k: physical_defaults()[k] for k in ("Engine2", "StarterMotor2", "Battery")}
NAMES = ["SOC_0", "R_00_ratio"]
COV = np.array([[0.006**2, 0.995 * 0.006 * 0.007], [0.995 * 0.006 * 0.007, 0.007**2]])
"""A fleet record's covariance: σ 0.006 and 0.007, correlated at 0.995."""


def _draws(estimate: BatteryCondition, samples: int, seed: int) -> list:
    nb = BASE["Battery"]
    return [
        _start_task((*_start_args(2, BASE, nb, c, 0.0, -20.0), False))
        for c in draw_conditions(estimate, NAMES, COV, samples, seed)
    ]


def test_healthy_battery_decided_without_draws_as_draws_say() -> None:
    """SOC_0 0.7 (diagnosed at 0 °C), R_00 ratio 2.0: at −20 °C the margin is ≈ 24 rpm, its σ
    ≈ 0.2 rpm.  The forecast runs the estimate, its half step and the 4 axis runs (the old one
    also 8 draws: 14), says p_start 1 by the surface, and its mean speed's σ and 5–95 % band
    agree with 24 draws of another seed (σ within 15 %, band ends within 0.1 rpm)."""
    estimate = BatteryCondition(0.7, 2.0)
    ex = _Counting()
    (f,) = forecast(2, BASE, BASE["Battery"], estimate, NAMES, COV, 0.0, (-20.0,), 8, ex)
    assert ex.runs == 6
    assert (f["p_start_method"], f["p_start"], f["samples"]) == ("surface", 1.0, 0)
    assert f["start_margin_rpm"] == pytest.approx(24.0, abs=1.5)
    draws = _draws(estimate, 24, seed=1)
    assert all(r.starts for r in draws)
    speeds = np.array([r.mean_rpm for r in draws])
    assert f["mean_rpm_std"] == pytest.approx(np.std(speeds, ddof=1), rel=0.15)
    assert f["mean_rpm_band"] == pytest.approx(np.percentile(speeds, [5.0, 95.0]), abs=0.1)


def test_estimate_on_the_boundary_still_draws() -> None:
    """R_00 ratio 2.9007, where the −20 °C margin is ≈ 0: the surface cannot decide, so the
    forecast cranks its 8 draws (14 attempts in all) and p_start is their share, as before."""
    estimate = BatteryCondition(0.7, 2.9007)
    ex = _Counting()
    (f,) = forecast(2, BASE, BASE["Battery"], estimate, NAMES, COV, 0.0, (-20.0,), 8, ex)
    assert ex.runs == 14
    assert abs(f["start_margin_rpm"]) < 0.3
    assert (f["p_start_method"], f["samples"]) == ("draws", 8)
    assert f["p_start"] == np.mean([r.starts for r in _draws(estimate, 8, seed=0)])
    assert 0.0 < f["p_start"] < 1.0


def test_no_surface_where_an_axis_run_is_clipped() -> None:
    """SOC_0 0.995 with σ 0.006: the +1σ run along the axes would be clipped to SOC 1, which
    flattens the margin's slope, so the forecast draws there; at SOC_0 0.7 the axes are whole."""
    assert axes_unclipped(BatteryCondition(0.7, 2.0), NAMES, COV)
    assert not axes_unclipped(BatteryCondition(0.995, 1.0), NAMES, COV)
    assert not axes_unclipped(BatteryCondition(0.7, 2.0), NAMES, None)
