"""The README's main job, timed: wall, CPU of the command and its workers, peak memory, and
the figures it produces (held-out Fit of both stages, the battery structure chosen).

The command is read from the README itself (its first ``bash`` block, the part after the
set-up), so the benchmark times exactly what a newcomer runs; only ``--out`` is replaced by a
fresh folder.  The set-up (venv, install, FMU build) is not timed: it depends on the network
and pip's cache, not on the package.

CPU time comes from ``getrusage(RUSAGE_CHILDREN)`` after the command has ended: it counts the
command and every worker process it waited for, which is what the machine spent; on a shared
machine the wall time is inflated by the others' load, the CPU time much less (both are in
the table, with the load average at start and end).

    .venv/bin/python benchmarks/main_job.py [--out DIR] [--keep JOB_OUT] [--write-readme]
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib

README_MAIN = benchlib.REPO / "README.md"


def main_command(readme: Path = README_MAIN) -> list[str]:
    """The README's main-job command (the last ``&&`` part of its first ``bash`` block) as an
    argument list, its ``crank`` taken from this interpreter's environment."""
    blocks = re.findall(r"```bash\n(.*?)\n```", readme.read_text(encoding="utf-8"), flags=re.S)
    if not blocks:
        raise SystemExit(f"{readme}: no ```bash block with the main job")
    job = shlex.split(blocks[0].split("&&")[-1])
    if not job or not job[0].endswith("crank"):
        raise SystemExit(f"{readme}: the main job does not end with a crank command: {blocks[0]}")
    job[0] = str(Path(sys.executable).with_name("crank"))
    return job


def with_out(command: list[str], out: Path) -> list[str]:
    """``command`` writing into ``out`` instead of the README's folder."""
    if "--out" not in command:
        raise SystemExit(f"the main job has no --out: {shlex.join(command)}")
    i = command.index("--out")
    return [*command[: i + 1], str(out), *command[i + 2 :]]


def _fits(estimates: Path, signal: str) -> dict[str, float]:
    """Held-out Fit of ``signal`` per verification record of one stage's estimates.json."""
    data = json.loads(estimates.read_text(encoding="utf-8"))
    fits = {}
    for v in data.get("verification") or []:
        fit = (v.get("fit") or {}).get(signal) or {}
        fits[Path(v["file"]).name] = fit.get("fit_percent", float("nan"))
    return fits


def figures(out: Path) -> dict[str, Any]:
    """What the main job produced: the battery structure it chose and both stages' held-out
    fits (the report's headline figures)."""
    battery = json.loads((out / "battery" / "estimates.json").read_text(encoding="utf-8"))
    selection = battery.get("structure_selection") or {}
    return {
        "battery_structure": selection.get("structure"),
        "battery_held_out_U_b_fit": _fits(out / "battery" / "estimates.json", "U_b"),
        "cranking_held_out_rpm_fit": _fits(out / "cranking" / "estimates.json", "rpm"),
    }


def run(command: list[str], log: Path) -> dict[str, float]:
    """Run ``command`` once; wall, CPU (user + system of it and its reaped workers), peak
    RSS of the largest of them."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with log.open("w", encoding="utf-8") as stderr:
        done = subprocess.run(
            command, cwd=benchlib.REPO, stdout=subprocess.DEVNULL, stderr=stderr, check=False
        )
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        tail = log.read_text(encoding="utf-8").strip().splitlines()[-1:]
        raise SystemExit(f"the main job failed (exit {done.returncode}): {' '.join(tail)}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "max_rss_mb": after.ru_maxrss / 1024}


def _span(values: dict[str, float]) -> str:
    finite = [v for v in values.values() if v == v]
    return f"{min(finite):.1f}–{max(finite):.1f} %" if finite else "–"


def readme_table(result: dict[str, Any]) -> str:
    f, t = result["figures"], result["timing"]
    minutes, seconds = divmod(round(t["wall_s"]), 60)
    rows = [
        ("wall", f"{minutes} min {seconds} s"),
        ("CPU (command and its workers)", f"{t['cpu_s']:.0f} s"),
        ("peak memory (max RSS of one process)", f"{t['max_rss_mb']:.0f} MB"),
        ("battery structure chosen", f["battery_structure"] or "–"),
        (
            f"held-out U_b Fit, battery stage ({len(f['battery_held_out_U_b_fit'])} records)",
            _span(f["battery_held_out_U_b_fit"]),
        ),
        (
            "held-out rpm Fit, cranking stage",
            ", ".join(f"{k}: {v:.1f} %" for k, v in f["cranking_held_out_rpm_fit"].items()),
        ),
    ]
    return benchlib.markdown_table(("quantity", "measured"), rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=benchlib.DEFAULT_OUT / "main_job")
    parser.add_argument("--write-readme", action="store_true", help="update benchmarks/README.md")
    parser.add_argument(
        "--keep",
        type=Path,
        help="write the job's output into this new folder and keep it (its checkpoints give "
        "the simulation counts of benchmarks/work_counts.py); default: a deleted temporary one",
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.keep is not None and args.keep.exists():
        raise SystemExit(f"--keep {args.keep}: exists (the job must start from nothing)")
    machine = benchlib.machine_info()
    with tempfile.TemporaryDirectory(prefix="main-job-") as tmp:
        job_out = args.keep if args.keep is not None else Path(tmp) / "estimate"
        command = with_out(main_command(), job_out)
        benchlib.log(f"running {shlex.join(command)}")
        timing = run(command, args.out / "main_job.stderr")
        result = {
            "machine": machine,
            "command": command,
            "timing": timing,
            "figures": figures(job_out),
        }
    benchlib.write_json(args.out / "main_job.json", result)
    table_md = readme_table(result)
    print(table_md)
    print(benchlib.load_note(machine))
    if args.write_readme:
        what = "The README's main job on the bundled campaign, after installation"
        benchlib.write_readme_table("main_job", what, table_md, machine)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
