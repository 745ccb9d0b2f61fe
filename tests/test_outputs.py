"""``crank simulate``'s files against the in-memory result, both models, every master (#13).

The CLI writes ``result.csv``, ``summary.json`` and ``parameters.json``; the same crank is run
in memory with ``cranking.simulate.simulate``.  Checked here: every CSV column by its header name
and unit (typed below, not taken from the writer's table), its values against the in-memory
column of that name, the summary figures recomputed here from the in-memory columns, and the
parameter file against the parameters the run was asked for (and that re-running from it
reproduces the result).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from crank.cli import main
from cranking.simulate import simulate
from cranking.systems import full_parameters, operating_point
from fmus.parameters import load

HEADER = (
    "time [s]",
    "U_b [V]",
    "I [A]",
    "T_em [N.m]",
    "omega [rad/s]",
    "rpm [rpm]",
    "SOC [1]",
    "DOC [1]",
    "theta [rad]",
)
DURATION = 0.3
T_C, SOC = -10.0, 0.8


def read_result(path: Path) -> dict[str, np.ndarray]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    assert tuple(header) == HEADER, header
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return {name.split(" [")[0]: data[:, k] for k, name in enumerate(header)}


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi", "reference"])
def test_result_files_hold_the_in_memory_result(
    systems_dir: Path, tmp_path: Path, model: int, master: str
) -> None:
    ssp = systems_dir / f"Model{model}.ssp"
    out = tmp_path / "run"
    argv = ["simulate", "--model", str(model), "--master", master, "--temperature", str(T_C)]
    argv += ["--soc", str(SOC), "--duration", str(DURATION), "--ssp", str(ssp), "--out", str(out)]
    assert main(argv) == 0

    p = full_parameters(model, operating_point(model, T_C, SOC))
    run = simulate(model, p, DURATION, 1e-3, master, "newton", ssp)
    c = run.columns
    written = read_result(out / "result.csv")
    assert len(written["time"]) == round(DURATION / 1e-3) + 1
    for name, column in written.items():
        # %.10g: ten significant digits
        np.testing.assert_allclose(column, c[name], rtol=1e-9, atol=1e-12, err_msg=name)
    # the columns mean what their names say
    np.testing.assert_allclose(written["rpm"], written["omega"] * 60 / (2 * np.pi), rtol=1e-8)
    assert np.all(np.diff(written["theta"]) >= -1e-12) and np.all(np.diff(written["SOC"]) <= 0)
    assert written["I"].max() > 1000.0 and 10.0 < written["U_b"].min() < 20.0

    summary = json.loads((out / "summary.json").read_text())
    late = c["time"] >= 0.5 * c["time"][-1]
    expected = {
        "peak_current_A": np.max(c["I"]),
        "mean_current_A": np.mean(c["I"][late]),
        "mean_cranking_rpm": np.mean(c["rpm"][late]),
        "min_U_b_V": np.min(c["U_b"]),
        "final_SOC": c["SOC"][-1],
    }
    for key, value in expected.items():
        assert summary[key] == pytest.approx(float(value), rel=1e-12), key
    assert summary["model"] == model and summary["master"] == master

    used = load(out / "parameters.json")
    assert set(used) == {"Battery", f"StarterMotor{model}", f"Engine{model}"}
    assert used == p
    assert used["Battery"]["T_amb"] == pytest.approx(T_C + 273.15, abs=1e-12)
    assert used["Battery"]["SOC_0"] == SOC


def test_parameter_file_reproduces_the_run(systems_dir: Path, tmp_path: Path) -> None:
    """parameters.json is complete: a run from it alone writes the same result.csv."""
    ssp = ["--ssp", str(systems_dir / "Model2.ssp")]
    first = tmp_path / "first"
    argv = ["simulate", "--temperature", "5", "--soc", "0.7", "--duration", "0.2", *ssp]
    assert main([*argv, "--out", str(first)]) == 0
    again = tmp_path / "again"
    params = ["--params", str(first / "parameters.json")]
    assert main(["simulate", "--duration", "0.2", *ssp, *params, "--out", str(again)]) == 0
    assert (again / "result.csv").read_bytes() == (first / "result.csv").read_bytes()
