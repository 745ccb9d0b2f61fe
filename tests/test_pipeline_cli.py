"""``crank estimate pipeline`` and the report of a real stage run, through the command line.

The bad-input cases run the real command in a subprocess: exit status 2, one line naming the
option and value, no traceback, nothing of the user's changed.  One small real battery run
(two records, a few iterations) checks that the report the command writes agrees with the
estimates.json written beside it.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "data" / "default_campaign"


def crank(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crank", *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def _one_clear_line(done: subprocess.CompletedProcess, *needles: str) -> None:
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    for needle in needles:
        assert needle in lines[0]


def test_pipeline_bad_input_is_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "nothing"
    _one_clear_line(
        crank("estimate", "pipeline", "--data", str(missing), "--out", str(tmp_path / "o")),
        f"--data {missing}: not a folder",
    )
    _one_clear_line(
        crank(
            "estimate",
            "pipeline",
            "--data",
            str(DATA),
            "--cranking-temperatures=-35",
            "--out",
            str(tmp_path / "o"),
        ),
        "no record at --cranking-temperatures -35 °C",
    )
    assert not (tmp_path / "o").exists()  # nothing was started
    # a folder of the user's is neither used nor touched
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    _one_clear_line(
        crank("estimate", "pipeline", "--data", str(DATA), "--out", str(mine)),
        f"--out {mine}: folder is not empty and holds no pipeline run",
    )
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    assert (mine / "notes.txt").read_text() == "keep me"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    _one_clear_line(
        crank("estimate", "pipeline", "--data", str(DATA), "--out", str(a_file)),
        "exists and is not a folder",
    )
    assert a_file.read_text() == "x"


def test_pipeline_refuses_another_runs_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "pipeline.json").write_text(json.dumps({"data": "elsewhere"}))
    (out / "battery").mkdir()
    done = crank("estimate", "pipeline", "--data", str(DATA), "--out", str(out))
    _one_clear_line(done, "holds a pipeline run with other data or options")
    assert json.loads((out / "pipeline.json").read_text()) == {"data": "elsewhere"}


@pytest.fixture(scope="module")
def battery_run(tmp_path_factory) -> Path:
    """A real, small battery stage run (two records at -20 °C: one fitted, one held out)."""
    data = tmp_path_factory.mktemp("records")
    for name in ("crank_-20C_01.csv", "crank_-20C_02.csv"):
        shutil.copy(DATA / name, data / name)
    out = tmp_path_factory.mktemp("battery") / "out"
    done = crank(
        "estimate", "battery", "--data", str(data), "--out", str(out), "--workers", "1",
        "--max-nfev", "4",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"wrote {out / 'report.html'}" in done.stdout
    return out


def test_report_of_a_real_run_matches_its_estimates(battery_run: Path) -> None:
    est = json.loads((battery_run / "estimates.json").read_text())
    with (battery_run / "table_weighted.csv").open() as f:
        rows = {r["parameter"]: r for r in csv.DictReader(f)}
    assert list(rows) == est["free"]
    for name, w in est["weighted"].items():
        cell = rows[name]["value"]
        assert (cell == "") if w["value"] is None else (float(cell) == w["value"])
    page = (battery_run / "report.html").read_text()
    for r in est["records"]:
        assert Path(r["file"]).name in page
    assert "<script" not in page and 'src="http' not in page
    cannot = page.split("What the data cannot tell", 1)[1].split("<h3>", 1)[0]
    for name in est["identifiability"]["undetermined"]:
        assert f"<code>{name}</code>" in cannot
    # the held-out record's fit in the report is the one of estimates.json
    (ver,) = est["verification"]
    assert f"<b>{ver['fit']['U_b']['fit_percent']:.1f} %</b>" in page
