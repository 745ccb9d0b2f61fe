"""An engine truth with cylinder-to-cylinder compression spread (issue 20, item 4; (E2)).

r_c,k = r_c·(1 + δ_k) per cylinder, only in the test cell's truth (the FMUs have none).
Checked against closed forms written out here (adiabatic compression work), the uniform
engine's bits, the gas torque's symmetry, and the CLI's refusals.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from fmus.parameters import physical_defaults
from fmus.physics import engine, geometry
from testcell.cell import CellSettings, attempt_start

ROOT = Path(__file__).resolve().parents[1]
SPREAD = (0.03, -0.02, 0.0, 0.01, -0.02)


def params(**overrides) -> SimpleNamespace:
    p = SimpleNamespace(**physical_defaults()["Engine2"])
    for k, v in overrides.items():
        setattr(p, k, v)
    return p


def test_zero_spread_is_the_uniform_engine_bit_for_bit() -> None:
    p = params()
    uniform = engine.EngineConstants(p, engine.FRICTION_MODEL2)
    zero = engine.EngineConstants(p, engine.FRICTION_MODEL2, (0.0,) * 5)
    assert not zero.spread
    for theta in np.linspace(0.0, 4 * math.pi, 97):
        a = engine.EngineTerms(float(theta), 25.0, uniform)
        b = engine.EngineTerms(float(theta), 25.0, zero)
        assert (a.T_p, a.T_f) == (b.T_p, b.T_f)


def test_compression_work_of_each_cylinder_is_the_adiabatic_closed_form() -> None:
    """One cylinder at a time (n_cyl = 1): the work the crank does from IVC to firing TDC,
    −∫ T_p dθ, equals the adiabatic work on the gas minus the ambient's, in closed form with
    V_cl,k = V_d/(r_c(1 + δ) − 1) (E2)."""
    for delta in (-0.05, 0.0, 0.04):
        p = params(n_cyl=1)
        c = engine.EngineConstants(p, engine.FRICTION_MODEL2, (delta,))
        theta = np.linspace(p.theta_ivc, 2 * math.pi, 20001)
        T_p = np.array([engine.EngineTerms(float(t), 20.0, c).T_p for t in theta])
        work = -np.trapezoid(T_p, theta)
        g = geometry.CrankGeometry(p)
        V_cl = g.V_d / (p.r_c * (1 + delta) - 1)
        y_ivc = geometry.kinematics(p.theta_ivc, g)[3]
        V_ivc = V_cl + g.A_p * y_ivc
        k = p.k_c
        adiabatic = p.p_amb * V_ivc / (k - 1) * ((V_ivc / V_cl) ** (k - 1) - 1)
        expected = adiabatic - p.p_amb * (V_ivc - V_cl)
        assert work == pytest.approx(expected, rel=1e-6), delta
    # 3 % more compression ratio: ≈ 4.5 % more compression work (k_c = 1.3, r_c = 17.3)


def test_spread_breaks_the_firing_symmetry_and_keeps_the_cycle_conservative() -> None:
    """Uniform: T_p repeats every 4π/5; with spread it does not, and over a cycle the gas
    torque still does no net work (adiabatic, reversible compression and expansion)."""
    p = params()
    n = 7200
    theta = np.arange(n) * 4 * math.pi / n
    shift = n // 5
    for spread, symmetric in (((), True), (SPREAD, False)):
        c = engine.EngineConstants(p, engine.FRICTION_MODEL2, spread)
        T_p = np.array([engine.EngineTerms(float(t), 20.0, c).T_p for t in theta])
        asym = np.max(np.abs(T_p - np.roll(T_p, shift))) / np.max(np.abs(T_p))
        assert (asym < 1e-9) == symmetric, asym
        assert abs(np.mean(T_p)) < 1e-6 * np.max(np.abs(T_p))
        if not symmetric:
            assert asym > 0.02  # a few per cent of the compression torque


def test_spread_crank_differs_from_the_uniform_crank_by_firing() -> None:
    """Same truth, same start: the speed dips of the five cylinders differ with spread (the
    stronger cylinder brakes more), not without."""

    def dips(spread: tuple[float, ...]) -> np.ndarray:
        cell = CellSettings(max_crank=2.0, dwell=1.9, compression_spread=spread)
        a = attempt_start(cell, {}, 0.0, 0.9)
        late = a.t > 0.4
        w = a.omega[late]
        minima = (w[1:-1] < w[:-2]) & (w[1:-1] <= w[2:])
        return w[1:-1][minima]

    def roughness(w: np.ndarray) -> float:
        """RMS of the last ten dips about a quadratic trend (the crank still accelerates)."""
        w = w[-10:]
        k = np.arange(w.size)
        return float(np.std(w - np.polyval(np.polyfit(k, w, 2), k)))

    uniform, spread = dips(()), dips(SPREAD)
    assert len(uniform) >= 10 and len(spread) >= 10
    assert roughness(uniform) < 0.2 * roughness(spread)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--compression-spread=0.03,x"], "--compression-spread must be comma-separated"),
        (["--compression-spread=0.5,0,0,0,0"], "'0.5' is outside [-0.2, 0.2]"),
        (
            ["--compression-spread=0.03,0"],
            "--compression-spread: 2 values for the truth engine's 5",
        ),
        (
            ["--compression-spread=0.03,0,0,0,0", "--simulator", "cosim"],
            "the FMUs have no per-cylinder compression",
        ),
    ],
)
def test_bad_spread_options_are_one_line(argv: list[str], message: str, tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "crank", "campaign", *argv, "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert run.returncode == 2
    assert message in run.stderr.strip().splitlines()[-1], run.stderr
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "o").exists()
