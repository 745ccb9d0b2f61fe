"""The profile check (``estimation.profile_check``): a flat, curved valley the Jacobian calls
determined, caught; a well-posed problem left alone; through the joint fit, resumed.

The problem, in closed form: y = a·b²·t + ε·w·tanh((b − b₀)/w)·cos(3πt) + noise, with
a = Battery.A_0 (a₀ = 0.8), b = Battery.SOC_0 (b₀ = 0.5), ε = 0.5, w = 1.5·10⁻⁴, and
the noise (σ 10⁻³) made orthogonal to t and cos(3πt), so that the fit ends at (a₀, b₀)
exactly.  The cost's floor is the curved valley a·b² = a₀b₀²; at the estimate the tanh is
in its linear part, so the Jacobian sees b through the cos term (|corr| 0.8, σ_b ≈ 1.6·10⁻⁴,
0.03 %) and calls both determined.  But the tanh saturates within a few w: anywhere on the
valley beyond that, the misfit is at most ε·w·‖P cos‖ (P: the projection orthogonal to t,
which a's refit absorbs), ΔSSR/s² = (ε·w·tanh(Δb/w))²·‖P cos‖²/s² ≈ 0.81 < χ²₁,0.95 = 3.84,
whatever Δb.  Held 10 % off, either parameter's profile is that flat; the twin without the
tanh (ε·(b − b₀)·cos) rises to ΔSSR/s² ≈ 10⁵ there and stays determined.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from curve_problem import CurveProblem

from estimation import joint_fit, progress, stage_inputs
from estimation.identifiability import JACOBIAN, PROFILE
from estimation.joint import JointResiduals
from estimation.optimiser import fit
from estimation.profile_check import profile_check, tolerance
from estimation.space import ParameterSpace

A, S = "Battery.A_0", "Battery.SOC_0"
A0, B0, EPS, W = 0.8, 0.5, 0.5, 1.5e-4


class _Saturating(CurveProblem):
    """The flat curved valley of the module docstring."""

    arguments = ("A_0", "SOC_0")
    evaluations = 0

    def __init__(self, space: ParameterSpace, seed: int) -> None:
        self.space = space
        self.t = np.linspace(0.0, 1.0, 300)
        basis, _ = np.linalg.qr(np.column_stack([self.t, np.cos(3 * np.pi * self.t)]))
        noise = 1e-3 * np.random.default_rng(seed).standard_normal(self.t.size)
        self.y = self.model(A0, B0) + noise - basis @ (basis.T @ noise)

    def bend(self, db: float) -> float:
        return EPS * W * math.tanh(db / W)

    def model(self, a: float, soc: float) -> np.ndarray:
        return a * soc * soc * self.t + self.bend(soc - B0) * np.cos(3 * np.pi * self.t)

    def evaluate(self, u):
        type(self).evaluations += 1
        return super().evaluate(u)


class _Linear(_Saturating):
    """The well-posed twin: the cos term linear in b."""

    def bend(self, db: float) -> float:
        return EPS * db


@pytest.fixture()
def space() -> ParameterSpace:
    return ParameterSpace.from_keys([A, S], {"Battery": {"A_0": 0.7, "SOC_0": 0.45}})


def _expected(problem: _Saturating, res, name: str, side: int) -> float:
    """ΔSSR/s² of the true profile point.  b held: a enters linearly, so the misfit is the
    cos term's part orthogonal to t (closed form).  a held: b is the one free parameter,
    minimised here in one dimension (between b₀ and the valley's b₀/√(1 ± 0.1))."""
    from scipy.optimize import minimize_scalar

    x = dict(zip(res.names, res.x, strict=True))
    assert x[S] == pytest.approx(B0, abs=1e-7)
    s2 = res.ssr / (res.N - res.p)
    if name == S:
        c = np.cos(3 * np.pi * problem.t)
        t = problem.t / np.linalg.norm(problem.t)
        pc = c - (c @ t) * t
        bend = problem.bend(B0 * side * 0.1) - problem.bend(x[S] - B0)
        return bend**2 * float(pc @ pc) / s2
    a = A0 * (1 + side * 0.1)
    valley = B0 / math.sqrt(1 + side * 0.1)

    def ssr(b: float) -> float:
        r = problem.y - problem.model(a, b)
        return float(r @ r)

    span = (min(B0, valley) - 0.05, max(B0, valley) + 0.05)
    best = minimize_scalar(ssr, bounds=span, method="bounded", options={"xatol": 1e-12})
    return (best.fun - res.ssr) / s2


def _fit(problem):
    """The fit from next to the estimate (within w: from farther off it ends anywhere on the
    flat valley, where the saturated tanh leaves b unseen even by the Jacobian)."""
    res = fit(problem, x0=problem.space.scale([A0 + 2e-4, B0 + 3e-5]), max_nfev=60)
    assert res.x == pytest.approx([A0, B0], abs=1e-8)
    # the Jacobian calls both determined, with small σ: the failure the check is for
    assert not res.verdict.undetermined
    assert res.std[1] / B0 < 1e-3
    return res


def test_profile_check_catches_a_flat_curved_valley_the_jacobian_calls_determined(space):
    problem = _Saturating(space, 1)
    res = _fit(problem)
    entry = profile_check(problem, res, None, 1e-4)
    assert set(entry["found"]) == {A, S}
    assert res.verdict.methods == {A: [PROFILE], S: [PROFILE]}
    assert not res.identifiable.any()
    for name in (A, S):
        shown = entry["parameters"][name]
        assert shown["step_rel"] == pytest.approx(0.1)  # 2σ is far below 10 %
        for point in shown["points"]:
            expected = _expected(problem, res, name, point["side"])
            assert expected < 1.0
            # the refit ends at its first point below χ²₁: an upper bound of the profile
            assert expected - 0.02 <= point["delta_ssr_over_s2"] < tolerance()
            assert point["flat"]
    (why,) = res.verdict.undetermined[S]
    assert why.startswith("profile flat: Battery.SOC_0 = 0.45 (-10 %) costs ΔSSR = ")
    assert why.endswith(f"< χ²₁,0.95 = {tolerance():.2f} (σ {res.std[1]:.3g} at the estimate)")


def test_profile_check_leaves_a_well_posed_problem_determined(space):
    problem = _Linear(space, 1)
    res = _fit(problem)
    entry = profile_check(problem, res, None, 1e-4)
    assert entry["found"] == {} and not res.verdict.undetermined and res.identifiable.all()
    for name in (A, S):
        for point in entry["parameters"][name]["points"]:
            expected = _expected(problem, res, name, point["side"])
            assert expected > 1e4
            assert point["delta_ssr_over_s2"] == pytest.approx(expected, rel=1e-3)
            assert not point["flat"]


def _joint(space, tmp_path, **options):
    joint = JointResiduals([_Saturating(space, 1), _Saturating(space, 2)], space)
    opts = stage_inputs.StageOptions(stage="battery", max_nfev=60, **options)
    points = {"one": space.scale([A0 + 2e-4, B0 + 3e-5]), "two": space.scale([0.9, 0.52])}
    records = [type("Rec", (), {"file": f"r{k}.csv"})() for k in (1, 2)]
    reporter = progress.Reporter("test", 1)
    return joint_fit.joint_fit(joint, records, points, opts, tmp_path, None, reporter)


def test_the_joint_fits_verdict_gets_the_profile_and_a_stopped_run_resumes(space, tmp_path):
    entry = _joint(space, tmp_path)
    check = entry["profile_check"]
    assert set(check["found"]) == {A, S}
    assert entry["identifiability"]["methods"] == {A: [PROFILE], S: [PROFILE]}
    assert not entry["parameters"][A]["identifiable"]
    assert check["simulations"] > 0 and entry["nfev"] >= check["simulations"]
    # stopped during the profile check: the joint fit's result and one refit's end lost
    (tmp_path / "joint.result.pkl").unlink()
    (tmp_path / "joint.profile" / "Battery.SOC_0.plus.done").unlink()
    _Saturating.evaluations = 0
    again = _joint(space, tmp_path)
    assert _Saturating.evaluations == 0  # everything replayed from the checkpoints
    assert again["profile_check"] == check


def test_without_the_profile_check_the_jacobians_verdict_stands(space, tmp_path):
    entry = _joint(space, tmp_path, profile_check=False)
    assert entry["profile_check"] is None
    assert all(p["identifiable"] for p in entry["parameters"].values())
    assert JACOBIAN not in str(entry["identifiability"]["methods"])
