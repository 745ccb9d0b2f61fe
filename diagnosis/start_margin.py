"""The start margin and its response surface: p_start without draws where the answer is clear.

The test cell ignites when the firing-interval mean speed n(t) (N1) has held the start speed
n_s for the dwell time (``testcell.cell``).  The yes/no of one start attempt hides a continuous
margin M [rpm], zero exactly on the boundary between starting and not starting:

* an **ignition**: M = min n(t) − n_s over the later half of the held dwell window, which ends
  at the run's last sample.  The speed rises through n_s at the window's start and then
  plateaus and sags as the battery tires, so M is the plateau's lead over n_s at the end of the
  dwell; it falls to 0 as a weaker battery's plateau sags onto n_s within the dwell.
* a **too slow** crank (no ignition within ``max_crank``): M = max over all full dwell windows
  of min n(t) − n_s < 0, the speed the best window lacked; it rises to 0 where that window just
  holds n_s, i.e. where the crank would ignite.
* an exhausted battery or a failed simulation: no margin (the surrogate then cannot decide).

**The surface.** The forecast already cranks the estimate x̂ and x̂ ± √λ_i e_i along each
principal axis of the covariance (``forecast.axis_conditions``).  In the standard coordinates
z of those axes (x = x̂ + Σ_i z_i √λ_i e_i, z ~ N(0, I)) the margin is taken as the quadratic
through these 1 + 2k runs, without cross terms (GUM 5.1.2's second-order model along the axes,
the same a_i and b_i as the mean speed's interval (N5), docs/onboard.md):

    M(z) ≈ M_0 + Σ_i a_i z_i + ½ Σ_i b_i z_i²,   a_i = (M_i⁺ − M_i⁻)/2,  b_i = M_i⁺ + M_i⁻ − 2 M_0

and p_start = P(M(z) > 0), evaluated on ``SURFACE_POINTS`` scrambled-Sobol normal points (no
simulation).  It **decides** only where the boundary lies far out: all runs with one outcome and
a margin, none of them clipped to the physical range (``forecast.axes_unclipped``), and both
the linear p = Φ(M_0/‖a‖) and the quadratic's p within ``DECIDE_P`` of 0 or 1 (a boundary
beyond ≈ 2.6σ).  A strongly curved response makes the two disagree and the forecast draws; so
does any p in between, where the draws' own estimate is what it was.  The mean and lowest
speeds' spread (σ and the 5–95 % band) then come from the same quadratic surfaces through the
same runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimation.multistart import sobol_points
from estimation.speed_sensor import angle_window_mean
from fmus.physics.units import RPM_PER_RAD_S

SURFACE_POINTS = 4096
"""Normal points (scrambled Sobol) on which the quadratic surfaces are evaluated: p_start to
1/4096, the 5–95 % band's ends to a few hundredths of σ.  No simulation, ≈ 1 ms."""
DECIDE_P = 0.005
"""The surface decides p_start when it lies within this of 0 or 1 (linear and quadratic
alike): the boundary ≥ 2.58σ from the estimate.  Eight draws resolve p only in steps of 1/8
(their RMS error 0.05 at p = 0.97, benchmarks/README.md), so a decided p is the more exact."""


def start_margin_rpm(
    t: np.ndarray,
    theta: np.ndarray,
    interval: float,
    omega_start: float,
    outcome: str,
    dwell: float,
    sample_rate: float,
) -> float | None:
    """The start margin M [rpm] of one start attempt (the module's docstring), None where an
    exhausted battery or a failed run leaves none.  ``t``, ``theta``: the crank's samples up to
    its end; ``interval`` the firing interval [rad]; ``omega_start`` [rad/s]."""
    m = round(dwell * sample_rate)
    n = angle_window_mean(t, theta, interval) * RPM_PER_RAD_S
    n_s = omega_start * RPM_PER_RAD_S
    if outcome == "ignition" and len(n) > m:
        return float(np.min(n[len(n) - 1 - m // 2 :]) - n_s)
    if outcome == "too slow" and len(n) > m:
        # the minimum over each full window [i − m, i], i = m … len − 1, and the best of them
        lowest = np.lib.stride_tricks.sliding_window_view(n, m + 1).min(axis=1)
        return float(np.max(lowest) - n_s)
    return None


@dataclass(frozen=True)
class AxisSurface:
    """A quadratic in the standard axis coordinates z: value + a·z + ½ Σ b_i z_i²."""

    value: float
    a: np.ndarray
    b: np.ndarray

    @classmethod
    def through(cls, centre: float, plus: np.ndarray, minus: np.ndarray) -> AxisSurface:
        """The surface through the estimate's run and the ±1σ runs along each axis."""
        plus, minus = np.asarray(plus, float), np.asarray(minus, float)
        return cls(centre, (plus - minus) / 2.0, plus + minus - 2.0 * centre)

    def at(self, z: np.ndarray) -> np.ndarray:
        return self.value + z @ self.a + 0.5 * (z**2) @ self.b

    @property
    def std(self) -> float:
        """σ of the surface under z ~ N(0, I): √(Σ a_i² + ½ Σ b_i²) (GUM 5.1.2)."""
        return math.sqrt(float(np.sum(self.a**2) + 0.5 * np.sum(self.b**2)))


def normal_points(dimensions: int, seed: int = 0) -> np.ndarray:
    """``SURFACE_POINTS`` standard normal points in ``dimensions`` (scrambled Sobol)."""
    from scipy.stats import norm  # here: scipy.stats takes ~1 s to import

    return norm.ppf(sobol_points(dimensions, SURFACE_POINTS, seed))


def decided_p_start(margin: AxisSurface, z: np.ndarray) -> float | None:
    """p_start = P(M(z) > 0) on the surface, or None where it cannot decide (see above)."""
    from scipy.stats import norm

    if not (np.all(np.isfinite(margin.a)) and np.all(np.isfinite(margin.b))):
        return None
    norm_a = float(np.linalg.norm(margin.a))
    linear = (
        (1.0 if margin.value > 0 else 0.0) if norm_a == 0.0 else norm.cdf(margin.value / norm_a)
    )
    quadratic = float(np.mean(margin.at(z) > 0.0))
    for p in (linear, quadratic):
        if DECIDE_P < p < 1.0 - DECIDE_P:
            return None
    if (linear > 0.5) != (quadratic > 0.5):
        return None
    return quadratic


def band(values: np.ndarray) -> list[float]:
    """The central 90 % (5th and 95th percentile) of a surface's values on the points."""
    lo, hi = np.percentile(values, [5.0, 95.0])
    return [float(lo), float(hi)]
