"""The step criterion on the starter-engine coupling, from the parameters before the run
(`cranking.step_check.coupling_before`, docs/step-check.md C1-C3).

The verdicts of hand-picked cases of docs/step-check.md's validation table (measured there
against the monolithic reference: every refused case is wrong, every accepted one agrees),
the quasi-steady crank speed against the reference, the gain against a finite difference of
the starter's own torque function, and the refusal of `kappa_em` = 10 H through the CLI
before any simulation.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cranking.reference import simulate_reference
from cranking.simulate import select_parameters
from cranking.step_check import coupling_before, coupling_reasons
from fmus.parameters import load
from fmus.physics import battery, starter
from fmus.physics.units import RPM_PER_RAD_S

PRESET = load(Path(__file__).resolve().parent.parent / "fmus" / "parameters" / "thesis_preset.json")


def _source(p: dict) -> tuple[float, float]:
    """E = E_m − V_c and R_0 of the battery at the start (B10 with I = 0), by the FMUs' own
    battery functions."""
    b = SimpleNamespace(**p["Battery"])
    b.Kt_table = battery.kt_table(b)
    cell = battery.BatteryState(battery.initial_charge(b), 0.0, 0.0, b.T_amb, 0.0, 0.0, b)
    return cell.E_m - cell.V_c, cell.R_0


def _verdict(model: int, overrides: dict, step: float = 1e-3) -> str:
    p, _ = select_parameters(model, overrides, -20.0, 0.9)
    refusals, warnings = coupling_reasons(model, coupling_before(model, p, step), step)
    return "refused" if refusals else "warning" if warnings else "ok"


@pytest.mark.parametrize(
    ("model", "overrides", "step", "verdict"),
    [
        # agree with the reference (round 3's peak criterion refused the first three)
        (2, {"StarterMotor2": {"R_em": 1e-5}}, 1e-3, "ok"),
        (2, {"StarterMotor2": {"K_g": 100.0}}, 1e-3, "ok"),
        (2, PRESET, 1e-3, "ok"),
        (1, {"Engine1": {"J_e": 1e-3}}, 1e-3, "ok"),  # ε_s = 41: Model 1 has no such limit
        (2, {"Engine2": {"J": 0.05}}, 1e-3, "warning"),  # mean agrees, ripple off by 26 %
        # wrong against the reference
        (1, PRESET, 1e-3, "refused"),  # a crawl: 16.9 rpm against 12.9
        (2, {"StarterMotor2": {"T_fric_em": 300.0}}, 1e-3, "ok"),  # a crawl, agrees
        (2, {"StarterMotor2": {"T_fric_em": 1000.0}}, 1e-3, "refused"),  # chattered
        (2, {"Engine2": {"J": 0.04}}, 1e-3, "refused"),  # ε_s = 0.975, ρ = 8.5: RMS 29 rpm
        (1, {"StarterMotor1": {"kappa_em": 10.0}}, 1e-3, "refused"),  # 448.7 rpm against 3.9
        (2, {"StarterMotor2": {"kappa_em": 0.03}}, 1e-3, "refused"),  # 63.3 rpm against 33.9
        # at the step the refusals advise, they agree (0.28 and 0.01 rpm after 0.2 s)
        (1, PRESET, 5e-4, "ok"),
        (1, {"StarterMotor1": {"kappa_em": 10.0}}, 1e-4, "ok"),
    ],
    ids=[
        "R_em-1e-5",
        "K_g-100",
        "preset-model2",
        "model1-J_e-1e-3",
        "J-0.05",
        "preset-model1",
        "T_fric_em-300",
        "T_fric_em-1000",
        "J-0.04",
        "kappa-10-model1",
        "kappa-0.03-model2",
        "preset-model1-advised-step",
        "kappa-10-advised-step",
    ],
)
def test_verdicts_of_the_validation_table(
    model: int, overrides: dict, step: float, verdict: str
) -> None:
    assert _verdict(model, overrides, step) == verdict


@pytest.mark.parametrize("model", [1, 2])
def test_quasi_steady_crank_speed_is_the_references_mean(model: int) -> None:
    """(C1) against the reference's mean speed over the second half of a 1 s crank:
    175 against 172.5 rpm (Model 2), 171 against 168.2 rpm (Model 1) at −20 °C."""
    p, _ = select_parameters(model, {}, -20.0, 0.9)
    omega_c = coupling_before(model, p, 1e-3).crank_speed_rad_s
    ref = simulate_reference(model, p, 1.0, 1e-3)
    mean = float(np.mean(ref["omega"][ref.time >= 0.5]))
    assert omega_c == pytest.approx(mean, rel=0.03)


def test_sustained_gain_is_the_slope_of_the_starters_torque() -> None:
    """(C2): k equals −∂T_em/∂ω of the FMUs' own Model 2 functions (S2-S4, eq. 3.20) at ω_c
    with the battery's source E and R_0 (B10), by central difference; ε_s = h·k/J is
    proportional to h and to 1/J."""
    p, _ = select_parameters(2, {}, -20.0, 0.9)
    c = coupling_before(2, p, 1e-3)
    E, R_0 = _source(p)
    s = SimpleNamespace(**p["StarterMotor2"])

    def T_em(w: float) -> float:
        I = E / (R_0 + starter.circuit_resistance_model2(w, s))
        return starter.torque_model2(I, w, s)

    w, dw = c.crank_speed_rad_s, 1e-4 * c.crank_speed_rad_s
    slope = (T_em(w + dw) - T_em(w - dw)) / (2 * dw)
    assert c.gain == pytest.approx(-slope, rel=1e-5)
    assert c.sustained == pytest.approx(1e-3 * c.gain / p["Engine2"]["J"], rel=1e-12)
    assert coupling_before(2, p, 2e-3).sustained == pytest.approx(2 * c.sustained, rel=1e-12)


def test_kappa_10_is_refused_through_the_cli_before_any_simulation(tmp_path: Path) -> None:
    """Round 3 refused it only after the stiff run (31 s); now from the parameters: one line,
    exit 2, no progress line of a simulation, no output folder."""
    (tmp_path / "p.json").write_text(json.dumps({"StarterMotor1": {"kappa_em": 10.0}}))
    argv = ["simulate", "--model", "1", "--temperature", "-20", "--soc", "0.9"]
    argv += ["--duration", "1", "--params", "p.json", "--out", "run"]
    run = subprocess.run(
        [sys.executable, "-m", "crank", *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("crank simulate: error: --step 0.001 s: "), lines
    assert "641 times its quasi-steady crawl of 5.72 rpm" in lines[0]
    assert "use --step <= 0.0001 s" in lines[0]
    assert "simulate Model1:" not in run.stderr and not (tmp_path / "run").exists()


def test_first_step_of_model2_by_hand() -> None:
    """(C3) for the thesis preset's Model 2, where the load does not cap the first step:
    ω_1 = h·κ₁·E²/(R_s²·J) from the battery's source E and R_s = R_0 + R_em."""
    p, _ = select_parameters(2, PRESET, -20.0, 0.9)
    c = coupling_before(2, p, 1e-3)
    E, R_0 = _source(p)
    s = SimpleNamespace(**p["StarterMotor2"])
    kappa, R_s = s.kappa_em * s.K_g, R_0 + s.R_em
    omega_1 = 1e-3 * kappa * E**2 / R_s**2 / p["Engine2"]["J"]
    assert c.first_step_rad_s == pytest.approx(omega_1, rel=1e-12)
    assert c.first_step_rad_s * RPM_PER_RAD_S == pytest.approx(91.6, abs=0.1)  # the table's
