"""The foreign battery in the test cell (issue 20, item 3): PyBaMM's lead-acid string in the loop.

Physics, not existence: at every communication point the voltage is PyBaMM's at the current the
starter draws (the loop closed); PyBaMM's delivered charge is the recorded ∫I dt; PyBaMM driven
offline by the recorded current gives the recorded voltage and energy; the prepared cell has
PyBaMM's SOC_0. Short cranks only (0.3 s, ~10 ms of wall time per 1 ms step). Without PyBaMM
these tests skip, unless CRANK_REQUIRE_PYBAMM=1 (CI) makes a missing PyBaMM a failure; the CLI's
refusals are checked without it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cranking.systems import full_parameters, operating_point
from fmus.physics import starter
from testcell.cell import CellSettings

ROOT = Path(__file__).resolve().parents[1]


def _pybamm():
    if os.environ.get("CRANK_REQUIRE_PYBAMM") == "1":
        import pybamm

        return pybamm
    return pytest.importorskip("pybamm")


def _crank_cli(argv: list[str], *, hide_pybamm: bool = False) -> subprocess.CompletedProcess:
    """``crank campaign ...`` in a subprocess; ``hide_pybamm`` runs it as if PyBaMM were absent."""
    hide = "import sys; sys.modules['pybamm'] = None; " if hide_pybamm else "import sys; "
    code = hide + "from crank.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, "campaign", *argv],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )


# --------------------------------------------------------------------------------------------
# Bad options through the real CLI (no PyBaMM needed)


def test_missing_pybamm_is_one_line_and_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "campaign"
    run = _crank_cli(["--battery", "pybamm", "--out", str(out)], hide_pybamm=True)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert "battery pybamm" in lines[0] and "pip install" in lines[0]
    assert "Traceback" not in run.stderr
    assert not out.exists()  # refused before anything was written


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--battery", "lithium"], "invalid choice: 'lithium'"),
        (["--battery", "pybamm", "--simulator", "cosim"], "battery pybamm has its own coupling"),
    ],
)
def test_bad_battery_options_name_option_and_value(
    argv: list[str], message: str, tmp_path: Path
) -> None:
    run = _crank_cli([*argv, "--out", str(tmp_path / "o")], hide_pybamm=True)
    assert run.returncode == 2
    # one line with the message (argparse puts its usage lines before it), no traceback
    assert message in run.stderr.strip().splitlines()[-1]
    assert "Traceback" not in run.stderr


# --------------------------------------------------------------------------------------------
# The coupled crank


@pytest.fixture(scope="module")
def crank2():
    """Model 2 at −10 °C from PyBaMM SOC 0.7: 0.3 s of crank at 1 ms communication steps."""
    _pybamm()
    from testcell.foreign_crank import PybammCrank

    params = full_parameters(2, operating_point(2, -10.0, 0.7))
    c = PybammCrank(CellSettings(model=2, battery="pybamm"), params)
    rested = c.battery.state
    c.run_to(0.3)
    return c, rested, params


def _signals(c) -> dict[str, np.ndarray]:
    return {k: np.array([getattr(p, k) for p in c.points]) for k in ("t", "I", "U_b", "omega")}


def test_prepared_cell_has_the_requested_pybamm_soc(crank2) -> None:
    from testcell.pybamm_battery import SOC_TOLERANCE

    c, rested, _ = crank2
    assert abs(c.battery.SOC_0 - 0.7) <= SOC_TOLERANCE
    assert float(rested["State of Charge"].entries[-1]) / 100 == pytest.approx(0.7, abs=1e-6)
    # a rested lead-acid string at 70 %: below the full 12 x 2.165 V, well above 12 x 1.9 V
    assert 24.0 < c.battery.rest_voltage < 25.9


def test_loop_is_closed_at_every_communication_point(crank2) -> None:
    """U_b is PyBaMM's voltage at the very current the starter draws at that U_b and ω."""
    from testcell.foreign_crank import LOOP_TOLERANCE

    c, _, params = crank2
    s = _signals(c)
    ps = type("P", (), params["StarterMotor2"])
    pairs = zip(s["U_b"], s["omega"], strict=True)
    I_starter = np.array([starter.current_model2(u, w, ps) for u, w in pairs])
    R = s["U_b"] / I_starter
    assert np.max(np.abs(s["I"] - I_starter) * R) <= 1.01 * LOOP_TOLERANCE
    assert all(p.residual <= LOOP_TOLERANCE for p in c.points)
    # and it is a crank: inrush above 2 kA, the engine turning, the voltage sagging
    assert s["I"].max() > 2000.0 and s["omega"][-1] > 10.0
    assert 15.0 < s["U_b"].min() < c.battery.rest_voltage - 3.0


def test_pybamm_delivers_the_charge_the_starter_drew(crank2) -> None:
    c, _, _ = crank2
    s = _signals(c)
    drawn = np.trapezoid(s["I"], s["t"])  # A·s, trapezoid on the communication points
    assert c.points[-1].charge == pytest.approx(drawn, rel=2e-3)
    assert c.points[-1].charge > 50.0


def test_offline_pybamm_driven_by_the_recorded_current_agrees(crank2) -> None:
    """An independent PyBaMM run (current as an interpolant of the recorded points, solved in
    one go from the same rested state) gives the in-loop voltage and the same energy."""
    pybamm = _pybamm()
    from testcell import pybamm_battery as pbm

    c, rested, params = crank2
    s = _signals(c)
    T = params["Battery"]["T_amb"]
    t0 = float(rested.t[-1])
    values = pybamm.ParameterValues(pbm.PARAMETER_SET)
    values.update(
        {
            "Number of cells connected in series to make a battery": 12,
            "Number of electrodes connected in parallel to make a cell": 8 * 225 / 17,
            "Nominal cell capacity [A.h]": 225.0,
            "Lower voltage cut-off [V]": 1.0,
            "Ambient temperature [K]": T,
            "Initial temperature [K]": T,
            "Current function [A]": pybamm.Interpolant(s["t"] + t0, s["I"], pybamm.t),
        }
    )
    solver = pybamm.IDAKLUSolver(rtol=1e-8, atol=1e-10, output_variables=["Battery voltage [V]"])
    sim = pybamm.Simulation(pybamm.lead_acid.Full(), parameter_values=values, solver=solver)
    sim.build()
    sol = solver.step(rested, sim.built_model, s["t"][-1], save=False, t_interp=s["t"])
    V = np.asarray(sol["Battery voltage [V]"].entries) - pbm.CONNECTOR_RESISTANCE * s["I"]
    assert np.max(np.abs(V - s["U_b"])) < 1e-3  # V; measured 2e-6 V
    E_loop = np.trapezoid(s["U_b"] * s["I"], s["t"])
    E_offline = np.trapezoid(V * s["I"], s["t"])
    assert E_loop == pytest.approx(E_offline, rel=1e-5)
    assert E_loop > 1000.0  # J: ~20 V x ~700 A x 0.3 s


def test_model1_couples_through_the_starter_state() -> None:
    """Model 1: the current is the starter's state; U_b is PyBaMM's voltage at it."""
    _pybamm()
    from testcell.foreign_crank import PybammCrank

    params = full_parameters(1, operating_point(1, 0.0, 0.9))
    c = PybammCrank(CellSettings(model=1, battery="pybamm"), params)
    c.run_to(0.05)
    s = _signals(c)
    assert s["I"][0] == params["StarterMotor1"]["I_0"]
    assert s["I"].max() > 1500.0  # L_em/R ≈ 4 ms rise
    U_again = c.battery.voltage(c.points[-1].I)
    assert U_again == pytest.approx(c.points[-1].U_b, abs=1e-6)


# --------------------------------------------------------------------------------------------
# The campaign


def test_pybamm_campaign_is_deterministic_and_resumes(tmp_path: Path) -> None:
    _pybamm()
    argv = [
        "--battery",
        "pybamm",
        "--sample-rate",
        "1000",
        "--temperatures=-20",
        "--max-per-temperature",
        "1",
        "--dwell",
        "0.2",
        "--max-crank",
        "0.5",
        "--seed",
        "3",
        "--jobs",
        "1",
    ]
    a, b = tmp_path / "a", tmp_path / "b"
    first = _crank_cli([*argv, "--out", str(a)])
    assert first.returncode == 0, first.stderr
    again = _crank_cli([*argv, "--out", str(a)])
    assert again.returncode == 0 and "1 record(s) already made" in again.stderr
    other = _crank_cli([*argv, "--out", str(b)])
    assert other.returncode == 0
    name = "crank_-20C_01.csv"
    assert (a / name).read_bytes() == (b / name).read_bytes()
    m = json.loads((a / "manifest.json").read_text())
    assert m["generation"]["battery"] == "pybamm"
    assert m["generation"]["pybamm"]["parameter_set"] == "Sulzer2019"
    e = m["records"][0]
    assert e["SOC_start"] == 1.0 and 0.99 < e["SOC_end"] < 1.0
    assert e["peak_current_A"] > 2000.0

    from estimation import load_record

    rec = load_record(a / name)
    assert "PyBaMM" in rec.meta.notes and rec.meta.SOC_0 == 1.0
    rest = rec.t < e["t_start_s"] - 0.01
    assert np.median(rec.U_b[rest]) == pytest.approx(25.98, abs=0.05)  # 12 x 2.165 V, full


def test_series_ends_where_pybamm_cannot_be_discharged_further(tmp_path: Path) -> None:
    """Near SOC 0.05 PyBaMM cannot make the cell or start the crank: the series ends there
    with the reason, instead of the campaign failing."""
    _pybamm()
    out = tmp_path / "c"
    argv = [
        "--battery", "pybamm", "--sample-rate", "1000", "--temperatures=0", "--drain", "290",
        "--dwell", "0.2", "--max-crank", "0.5", "--jobs", "1", "--out", str(out),
    ]  # fmt: skip
    run = _crank_cli(argv)
    assert run.returncode == 0, run.stderr
    m = json.loads((out / "manifest.json").read_text())
    assert [e["file"] for e in m["records"]] == ["crank_+0C_01.csv"]
    (series,) = m["series"]
    assert "SOC 0.05" in series["ended_by"] and "PyBaMM" in series["ended_by"]
