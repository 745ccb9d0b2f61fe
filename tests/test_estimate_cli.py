"""``crank estimate`` through the real command: outputs, resume refusal, bad input.

Every bad input ends before any fitting with one line naming the file/option and value, exit
status 2, no traceback, and nothing in the output folder changed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from estimation_synth import make_records

from estimation.model_error import diagnosis_summary
from fmus.parameters import load, physical_defaults


def crank(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crank", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("cli") / "data"
    make_records(folder, [(-20.0, 1.0), (-20.0, 0.7)], sample_rate=200.0, dwell=0.3)
    return folder


def test_battery_stage_writes_outputs_and_refuses_another_run(records, tmp_path) -> None:
    out = tmp_path / "battery"
    args = ["estimate", "battery", "--data", str(records), "--out", str(out), "--workers", "1"]
    run = crank(*args, "--max-nfev", "2", "--no-report")
    assert run.returncode == 0, run.stderr
    est = json.loads((out / "estimates.json").read_text())
    assert est["stage"] == "battery" and est["free"][0] == "Battery.K_E"
    assert {r["role"] for r in est["records"]} == {"estimation", "verification"}
    assert all(r["status"] == "ok" for r in est["records"])
    assert "estimate battery [thesis]: [1/1]" in run.stderr  # progress on stderr, per structure
    assert "estimate battery [kinetic+E_m0]: [1/1]" in run.stderr
    assert "estimate battery: structure chosen: " in run.stderr
    # the model error a diagnosis inherits, in the printed summary as in estimates.json
    diag = est["model_error"]["diagnosis"]
    assert f"  model error for a diagnosis: {diagnosis_summary(diag)}\n" in run.stdout
    assert f" on {diag['dof']} dof " in run.stdout
    params = load(out / "parameters.json")
    assert set(params) == {"Battery"}
    assert sorted(p.name for p in (out / "signals").iterdir()) == sorted(
        f.stem + ".csv" for f in records.iterdir()
    )
    before = (out / "estimates.json").read_bytes()
    other = crank(*args, "--max-nfev", "3", "--no-report")
    assert other.returncode == 2
    assert "holds a run with other data or options" in other.stderr
    assert (out / "estimates.json").read_bytes() == before


def _bad_cases(records: Path, tmp: Path) -> list[tuple[list[str], str]]:
    empty = tmp / "empty"
    empty.mkdir()
    engine = tmp / "engine.json"
    engine.write_text(json.dumps({"Engine2": {"J": 5.0}}))
    foreign = tmp / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    blocker = tmp / "a-file"
    blocker.write_text("x")
    no_soc = tmp / "no_soc"
    no_soc.mkdir()
    text = next(records.glob("*.csv")).read_text().splitlines()
    (no_soc / "r.csv").write_text("\n".join(t for t in text if not t.startswith("# SOC_0")))
    mixed = tmp / "mixed"
    make_records(mixed, [(0.0, 1.0)], sample_rate=200.0, dwell=0.3)
    make_records(mixed / "x", [(0.0, 0.9)], sample_rate=250.0, dwell=0.3)
    (mixed / "x" / "crank_+0C_01.csv").rename(mixed / "crank_+0C_02.csv")
    battery = ["estimate", "battery", "--data", str(records)]
    out = ["--out", str(tmp / "out")]
    return [
        (["estimate", "battery", "--data", str(empty), *out], "holds no records"),
        (["estimate", "battery", "--data", str(tmp / "nowhere"), *out], "no such file"),
        ([*battery, *out, "--free", "Battery.K_X"], "Battery.K_X"),
        ([*battery, *out, "--free", "Engine2.J"], "not a parameter of the battery stage"),
        ([*battery, *out, "--free", "Battery.T_Kt_1"], "structural"),
        (
            ["estimate", "cranking", "--data", str(records), *out, "--battery", str(engine)],
            "expected the battery stage's parameters",
        ),
        ([*battery, "--out", str(foreign)], "not empty and holds no estimation run"),
        ([*battery, "--out", str(blocker / "sub")], "not writable"),
        (["estimate", "battery", "--data", str(no_soc), *out], "SOC_0"),
        (["estimate", "battery", "--data", str(mixed), *out], "different sample rates"),
        ([*battery, *out, "--scheduler", "tcp://127.0.0.1:9"], "cannot connect"),
    ]


def test_bad_input_is_one_line_exit_2_nothing_written(records, tmp_path) -> None:
    for argv, needle in _bad_cases(records, tmp_path):
        run = crank(*argv)
        lines = [line for line in run.stderr.splitlines() if line.strip()]
        assert run.returncode == 2, (argv, run.stderr)
        assert len(lines) == 1 and needle in lines[0], (argv, run.stderr)
        assert "Traceback" not in run.stderr
        assert not (tmp_path / "out").exists()
    assert (tmp_path / "foreign" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (tmp_path / "foreign").iterdir()) == ["notes.txt"]


def test_thesis_start_is_accepted_for_the_battery(records) -> None:
    from estimation import stage_inputs

    start, label = stage_inputs.start_set("thesis")
    assert start["Battery"]["R_00"] == 0.0005 and "thesis" in label
    assert physical_defaults()["Battery"]["R_00"] == 0.006
