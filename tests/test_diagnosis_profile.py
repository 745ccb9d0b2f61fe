"""The profile-likelihood interval of ``diagnosis.profile`` on a problem whose profile is known.

r(u) = e − A·φ(u) with φ(u) = (g(u₀), u₁ − β u₀), g(u₀) = u₀ + α u₀² and e orthogonal to A's
columns: the minimum is at u = 0, and refitting u₁ for a fixed u₀ leaves the profile
SSR_p(u₀) = |e|² + g(u₀)² / [(AᵀA)⁻¹]₀₀, so D(u₀) = g(u₀)²/σ²: the 2σ interval of u₀ is
where g(u₀) = ±2σ, asymmetric, while the Jacobian at u = 0 sees only g'(0) = 1 and gives ±2σ.
A truth between the two lower ends is covered by the profile and not by the linearisation —
the case of the speed-only SOC_0–R_00 valley (flatter on one side), in closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from diagnosis import profile as diagnosis_profile
from diagnosis.condition import hac_dof
from diagnosis.profile import METHOD_LINEAR, METHOD_PROFILE, coverage_factor, profile_intervals
from estimation import profile_refit
from estimation.residuals import Evaluation

ALPHA, BETA = 1.0, 0.7


class _Curved:
    def __init__(self, sigma: float, n: int = 40, seed: int = 3) -> None:
        rng = np.random.default_rng(seed)
        A = rng.standard_normal((n, 2))
        e = rng.standard_normal(n)
        e -= A @ np.linalg.lstsq(A, e, rcond=None)[0]  # orthogonal to A's columns
        # scale A so that σ(u₀) = s·√[(AᵀA)⁻¹]₀₀ is the wanted sigma, s² = |e|²/(n − 2)
        s = math.sqrt(e @ e / (n - 2))
        A *= s * math.sqrt(np.linalg.inv(A.T @ A)[0, 0]) / sigma
        self.A, self.e = A, e

    def phi(self, u: np.ndarray) -> np.ndarray:
        return np.array([u[0] + ALPHA * u[0] ** 2, u[1] - BETA * u[0]])

    def evaluate(self, u: np.ndarray) -> Evaluation:
        return Evaluation(self.e - self.A @ self.phi(u))

    def jac(self) -> np.ndarray:
        return -self.A @ np.array([[1.0, 0.0], [-BETA, 1.0]])


class _Counted(_Curved):
    """_Curved that counts its evaluations (the simulations of a real record)."""

    calls = 0

    def evaluate(self, u: np.ndarray) -> Evaluation:
        self.calls += 1
        return super().evaluate(u)


def _intervals(
    sigma: float, noise_dof: float = math.inf, with_jac: bool = False
) -> tuple[dict, float]:
    res = _Counted(sigma)
    J = res.jac()
    u = np.zeros(2)
    r = res.evaluate(u).r
    cov = (r @ r) / (r.size - 2) * np.linalg.inv(J.T @ J)
    std = np.sqrt(np.diag(cov))
    assert std[0] == pytest.approx(sigma, rel=1e-9)
    bounds = (np.full(2, -5.0), np.full(2, 5.0))
    out = profile_intervals(
        res, u, r, bounds, cov, cov, lambda x: np.asarray(x, float), ["SOC_0", "R_00_ratio"],
        std, std, 1e-6, noise_dof, None, J if with_jac else None,
    )  # fmt: skip
    out["calls"], out["std"] = res.calls, std
    return out, sigma


def test_profile_interval_follows_the_curved_valley() -> None:
    out, sigma = _intervals(0.1)
    soc = out["SOC_0"]
    assert soc["interval_method"] == METHOD_PROFILE
    assert soc["coverage_factor"] == pytest.approx(2.0, abs=1e-3)  # exact noise σ
    # exact ends: u₀ + α u₀² = ±2σ
    lower = (-1.0 + math.sqrt(1.0 - 8.0 * ALPHA * sigma)) / (2.0 * ALPHA)  # −0.276
    upper = (-1.0 + math.sqrt(1.0 + 8.0 * ALPHA * sigma)) / (2.0 * ALPHA)  # +0.171
    lo, hi = soc["interval_2sigma"]
    assert lo == pytest.approx(lower, abs=0.006)  # linear interpolation of √D between points
    assert hi == pytest.approx(upper, abs=0.003)
    truth = -0.25  # inside the profile interval, outside the linearised 0 ± 2σ = ±0.2
    assert lo < truth < hi
    assert lo < truth < -2 * sigma  # (std[0] == sigma is asserted in _intervals)
    # R_00 correlates with SOC_0 at 0.64 here, below VALLEY_CORR: it has its own profile
    r00 = out["R_00_ratio"]
    assert r00["profile_of"] == "R_00_ratio" and r00["simulations"] > 0


def test_parabola_gives_the_linear_interval() -> None:
    """Where the cost is a parabola (tiny σ: α u₀² negligible) profile = value ± 2σ."""
    out, sigma = _intervals(1e-4)
    lo, hi = out["SOC_0"]["interval_2sigma"]
    assert lo == pytest.approx(-2 * sigma, rel=2e-3) and hi == pytest.approx(2 * sigma, rel=2e-3)


def test_coverage_factor_of_an_estimated_noise_term() -> None:
    """GUM G.4: t quantile at the Welch–Satterthwaite degrees of freedom; a systematic part
    known exactly raises ν_eff by (σ_total/σ_noise)⁴; an exact σ gives 2."""
    from scipy.stats import t

    nu, k = coverage_factor(1.0, 1.0, 14.0)
    level = 0.5 + math.erf(math.sqrt(2.0)) / 2  # one-sided level of a normal ±2σ
    assert nu == 14.0 and k == pytest.approx(t.ppf(level, 14), rel=1e-9) and k > 2.19
    nu, k = coverage_factor(math.sqrt(2.0), 1.0, 14.0)
    assert nu == pytest.approx(56.0) and 2.0 < k < 2.1
    assert coverage_factor(1.0, 0.0, 14.0)[1] == pytest.approx(2.0, abs=1e-3)
    # Bartlett HAC over 1255 samples with a 136-sample lag (fleet record R × 2.0, −10 °C)
    assert hac_dof(1255, 136) == pytest.approx(13.7, abs=0.1)


def test_linear_interval_where_the_profile_cannot_be_made() -> None:
    """One parameter: nothing to refit, the linearised interval ± kσ, and it says so."""

    class _Line:
        def evaluate(self, u: np.ndarray) -> Evaluation:
            return Evaluation(np.array([1.0 - u[0], -1.0 - u[0], 0.5 - u[0]]))

    u, r = np.array([1.0 / 6.0]), _Line().evaluate(np.array([1.0 / 6.0])).r
    cov = np.array([[(r @ r) / 2 / 3]])
    s = np.sqrt(np.diag(cov))
    out = profile_intervals(
        _Line(), u, r, (np.array([-5.0]), np.array([5.0])), cov, cov, lambda x: x, ["SOC_0"],
        s, s, 1e-6, math.inf,
    )  # fmt: skip
    assert out["SOC_0"]["interval_method"] == METHOD_LINEAR
    assert out["SOC_0"]["interval_2sigma"] == pytest.approx([u[0] - 2 * s[0], u[0] + 2 * s[0]])


FULL_RESOLUTION = profile_refit.REFIT_TOL * 38
"""``REFIT_D`` at which the refits of the 40 residuals here (38 degrees of freedom, white
noise) end as the estimation core's ``REFIT_TOL`` ends them: 1e-5 of the SSR."""


def test_secant_refits_reach_the_true_profile_with_fewer_evaluations(monkeypatch) -> None:
    """The refits start from the fit's Jacobian and update it by secants: on the curved
    valley, refitted to the estimation core's resolution, they reach the closed-form profile
    D(u₀) = g(u₀)²/σ² at every point to 0.01 of a unit of D, with 61 evaluations for both
    quantities' profiles where the forward-difference refits of least_squares took 105, and
    28 for SOC_0's (38)."""
    monkeypatch.setattr(diagnosis_profile, "REFIT_D", FULL_RESOLUTION)
    out, sigma = _intervals(0.1, with_jac=True)
    assert out["calls"] <= 64
    assert out["SOC_0"]["simulations"] <= 30
    profile = out["SOC_0"]["profile"]
    for v, deviance in zip(profile["values"], profile["deviance"], strict=True):
        assert deviance == pytest.approx((v + ALPHA * v * v) ** 2 / sigma**2, abs=0.01)
    without, _ = _intervals(0.1)  # no Jacobian given: measured at the first points, same ends
    assert without["SOC_0"]["interval_2sigma"] == pytest.approx(
        out["SOC_0"]["interval_2sigma"], abs=1e-3 * sigma
    )


def test_refits_end_at_the_profiles_resolution(monkeypatch) -> None:
    """At the diagnosis's ``REFIT_D`` the refits of the curved valley end once a step gains
    less than that much D: each point within REFIT_D of the closed-form D, every interval end
    within REFIT_D/(2k) of the noise σ (0.05σ: the bound the constant states) of the
    full-resolution ends, in at most 0.6 of the evaluations (here 28 against 61)."""
    resolution = diagnosis_profile.REFIT_D
    out, sigma = _intervals(0.1, with_jac=True)
    monkeypatch.setattr(diagnosis_profile, "REFIT_D", FULL_RESOLUTION)
    full, _ = _intervals(0.1, with_jac=True)
    assert out["calls"] <= 0.6 * full["calls"], (out["calls"], full["calls"])
    soc = out["SOC_0"]["profile"]
    for v, deviance in zip(soc["values"], soc["deviance"], strict=True):
        assert deviance == pytest.approx((v + ALPHA * v * v) ** 2 / sigma**2, abs=resolution)
    for k, name in enumerate(("SOC_0", "R_00_ratio")):
        bound = resolution / (2 * out[name]["coverage_factor"]) * out["std"][k]
        assert out[name]["interval_2sigma"] == pytest.approx(
            full[name]["interval_2sigma"], abs=bound
        ), name


def test_straight_side_skips_its_3_sigma_point() -> None:
    """A parabola's sides are straight: 1σ and 2σ points only (5 of the 7), the interval
    still ± 2σ; the curved valley keeps all three points on its curved lower side."""
    straight, sigma = _intervals(1e-4, with_jac=True)
    assert len(straight["SOC_0"]["profile"]["values"]) == 5
    lo, hi = straight["SOC_0"]["interval_2sigma"]
    assert lo == pytest.approx(-2 * sigma, rel=2e-3) and hi == pytest.approx(2 * sigma, rel=2e-3)
    curved, sigma = _intervals(0.1, with_jac=True)
    values = curved["SOC_0"]["profile"]["values"]
    assert min(values) == pytest.approx(-3 * sigma, rel=1e-6)


def test_secant_update_keeps_a_column_the_residuals_give() -> None:
    """A column the new point's evaluation gives (t_0's, from its own simulation) replaces
    the secant Jacobian's, and the rank-one update spreads the step's misfit over the other
    columns only: J·du = dr holds, the given column is the one given, and without it the
    update is Broyden's of before (bit for bit)."""
    rng = np.random.default_rng(3)
    J0, du, dr, col = (
        rng.normal(size=(6, 3)),
        rng.normal(size=3),
        rng.normal(size=6),
        rng.normal(size=6),
    )
    J = J0.copy()
    profile_refit.secant(J, du, dr, {2: col})
    assert np.array_equal(J[:, 2], col)
    np.testing.assert_allclose(J @ du, dr, rtol=0, atol=1e-12)
    plain, broyden = J0.copy(), J0 + np.outer(dr - J0 @ du, du / float(du @ du))
    profile_refit.secant(plain, du, dr)
    assert np.array_equal(plain, broyden)
