"""``--write-readme``: a benchmark script's current figures replace its own block of
benchmarks/README.md and nothing else."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _benchlib():
    spec = importlib.util.spec_from_file_location("benchlib", ROOT / "benchmarks" / "benchlib.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MACHINE = {
    "date": "2026-12-24T08:30:00+00:00",
    "cpu": "Test CPU",
    "cpus_available": 2,
    "load_average_1_5_15": [0.5, 0.4, 0.3],
}


def test_table_replaces_its_block_only(tmp_path: Path) -> None:
    lib = _benchlib()
    readme = tmp_path / "README.md"
    readme.write_text(
        "# B\n\nbefore\n<!-- current:a -->\nold a\n<!-- /current:a -->\nmiddle\n"
        "<!-- current:b -->\nold b\n<!-- /current:b -->\nafter\n"
    )
    md = lib.markdown_table(("system", "µs", "note"), [("Model 2", 68.149, "x|y"), ("M1", None, 1)])
    assert md.splitlines() == [
        "| system | µs | note |",
        "|---|---|---|",
        "| Model 2 | 68.1 | x\\|y |",
        "| M1 | – | 1 |",
    ]
    for _ in range(2):  # a second run replaces the first one's table, not appends to it
        lib.write_readme_table("a", "what was timed", md, MACHINE, readme=readme)
    text = readme.read_text()
    assert "old a" not in text and text.count("| Model 2 | 68.1 |") == 1
    assert "old b" in text and text.startswith("# B\n\nbefore\n") and text.endswith("after\n")
    (caption,) = [line for line in text.splitlines() if line.startswith("what was timed")]
    assert "2026-12-24 08:30, Test CPU, 2 CPUs, load 0.5 at start" in caption
    assert re.search(r"commit `[0-9a-f]{7,}(\+changes)?`", caption), caption
    assert "`a.py --write-readme`" in caption


def test_missing_block_is_one_line(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("no block\n")
    with pytest.raises(SystemExit, match="needs exactly one <!-- current:a -->"):
        _benchlib().write_readme_table("a", "x", "| t |", MACHINE, readme=readme)
    assert readme.read_text() == "no block\n"


def test_benchmarks_readme_has_each_block_once() -> None:
    text = (ROOT / "benchmarks" / "README.md").read_text(encoding="utf-8")
    names = re.findall(r"<!-- current:(\w+) -->", text)
    assert names, "no --write-readme block"
    for name in names:
        assert text.count(f"<!-- current:{name} -->") == 1
        assert text.count(f"<!-- /current:{name} -->") == 1
        assert (ROOT / "benchmarks" / f"{name}.py").exists(), name


def test_main_job_benchmark_times_the_readme_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """benchmarks/main_job.py runs exactly the README's main job, only into another folder."""
    # main_job.py puts benchmarks/ first on sys.path (for benchlib): kept, it would make
    # benchmarks/estimation.py the ``estimation`` of every worker process spawned later
    # (test_campaign's workers then die with "'estimation' is not a package").
    monkeypatch.setattr(sys, "path", list(sys.path))
    spec = importlib.util.spec_from_file_location("main_job", ROOT / "benchmarks" / "main_job.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    command = module.main_command()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert " ".join(["crank", *command[1:]]) in readme.replace(".venv/bin/crank", "crank")
    moved = module.with_out(command, tmp_path)
    assert moved[moved.index("--out") + 1] == str(tmp_path) and len(moved) == len(command)
    other = tmp_path / "README.md"
    other.write_text("```bash\npip install x && pytest -q\n```\n", encoding="utf-8")
    with pytest.raises(SystemExit, match="does not end with a crank command"):
        module.main_command(other)
    # the table's wall: whole minutes and the seconds left (829.4 s once read "14 min 49 s")
    figures = {
        "battery_structure": "thesis",
        "battery_held_out_U_b_fit": {"a.csv": 97.5},
        "cranking_held_out_rpm_fit": {"b.csv": 98.1},
    }
    for wall, shown in ((829.4, "13 min 49 s"), (59.6, "1 min 0 s"), (61.0, "1 min 1 s")):
        timing = {"wall_s": wall, "cpu_s": 698.2, "max_rss_mb": 241.4}
        table = module.readme_table({"figures": figures, "timing": timing})
        assert f"| wall | {shown} |" in table, table
