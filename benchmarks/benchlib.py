"""Shared helpers of the benchmark scripts: interleaved timing, progress, machine facts, output.

Benchmarks on a shared, noisy machine compare alternatives measured side by side in one
process: every repetition runs every alternative once (in a rotated order, so that no
alternative always runs first or last), and the reported number is the median over the
repetitions, together with the ratio of medians.  Nothing here asserts a time.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
"""The repository root (benchmarks/ lives directly below it)."""

DEFAULT_OUT = Path("out/benchmarks")

README = REPO / "benchmarks" / "README.md"
"""Where ``--write-readme`` puts a script's table of current figures."""


def log(message: str) -> None:
    """A progress line on stderr (stdout carries the results)."""
    sys.stderr.write(message + "\n")
    sys.stderr.flush()


def median(values: Iterable[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(finite) if finite else math.nan


def ratio(a: float, b: float) -> float:
    return a / b if b and math.isfinite(a) and math.isfinite(b) else math.nan


def interleaved(
    tasks: dict[str, Callable[[], Any]],
    repetitions: int,
    label: str = "",
) -> dict[str, list[Any]]:
    """Run every task once per repetition, rotating the order; collect the return values.

    A task returns whatever it measured (a wall time, a dict ...).  Order rotation: in
    repetition r the task list starts at position r, so every task runs first, middle and
    last equally often when ``repetitions`` is a multiple of the number of tasks.
    """
    names = list(tasks)
    out: dict[str, list[Any]] = {n: [] for n in names}
    for r in range(repetitions):
        k = r % len(names) if names else 0
        for name in names[k:] + names[:k]:
            log(f"{label}repetition {r + 1}/{repetitions}: {name}")
            out[name].append(tasks[name]())
    return out


class Stopwatch:
    """``with Stopwatch() as sw: ...``; then ``sw.elapsed`` in seconds (perf_counter)."""

    def __enter__(self) -> Stopwatch:
        self._t0 = time.perf_counter()
        self.elapsed = math.nan
        return self

    def __exit__(self, *exc: object) -> None:
        self.elapsed = time.perf_counter() - self._t0


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on (they are one machine's, on one day)."""
    return {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "host": platform.node(),
        "cpu": _cpu_model(),
        "cpus_available": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "master_step": master_step(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": {
            p: _version(p)
            for p in ("fmpy", "pythonfmu", "numpy", "scipy", "ecospy", "libcosimpy", "crank-cosim")
        },
    }


def master_step() -> str:
    """Which fixed step the co-simulation master runs: "compiled", or "Python (why)".  The
    Python step costs about twice the CPU (one on-board diagnosis through the CLI, load 14:
    29.5 against 15.0 CPU-s), and it runs whenever ``orchestrator/_step`` is older than the
    sources it mirrors (a checkout or rebase without ``build_fmus.py``), which the master
    only logs: a timing that does not say so cannot be compared."""
    from orchestrator import compiled_step

    why = compiled_step.unavailable()
    return "compiled" if why is None else f"Python ({why})"


def load_note(machine: dict[str, Any]) -> str:
    """One line on how busy the machine was (the numbers are only as quiet as it was), and
    the master's step where it is not the compiled one."""
    start = machine.get("load_average_1_5_15") or [math.nan]
    end = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    step = machine.get("master_step", "compiled")
    return (
        f"load average (1 min) {start[0]:.2f} at start, {end:.2f} at end, "
        f"on {machine.get('cpus_available')} CPUs"
        + ("" if step == "compiled" else f"; master step: {step}")
    )


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no NaN/inf
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, data: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    return path


def jsonl_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a benchmark's JSON-lines checkpoint (none if it does not exist yet); a
    line cut short by a kill is skipped, so a rerun redoes only that row."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def script_module(name: str) -> Any:
    """The benchmark script ``benchmarks/<name>.py`` as a module named ``<name>_benchmark``:
    ``estimation.py`` and ``diagnosis.py`` carry their package's name, so ``import`` would
    find the package (or shadow it), not the script whose helpers another benchmark reuses."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        f"{name}_benchmark", Path(__file__).resolve().parent / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only; CI has no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], floatfmt: str = ".4g") -> str:
    """A plain-text table with right-aligned columns (numbers formatted with ``floatfmt``)."""

    def cell(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else format(v, floatfmt)
        return str(v)

    body = [[cell(v) for v in row] for row in rows]
    widths = [
        max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(headers)
    ]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in body]
    return "\n".join(lines)


def commit() -> str:
    """The checked-out commit, marked ``+changes`` when tracked files differ from it."""

    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True)
        return done.stdout.strip() if done.returncode == 0 else ""

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+changes" if git("status", "--porcelain", "--untracked-files=no") else "")


def markdown_table(
    headers: Sequence[str], rows: Iterable[Sequence[Any]], floatfmt: str = ".3g"
) -> str:
    """The rows as a Markdown table (numbers formatted with ``floatfmt``)."""

    def cell(v: Any) -> str:
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return "–"
        return format(v, floatfmt) if isinstance(v, float) else str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def write_readme_table(
    name: str,
    what: str,
    table_md: str,
    machine: dict[str, Any],
    readme: Path = README,
) -> Path:
    """Replace the block ``<!-- current:NAME -->`` … ``<!-- /current:NAME -->`` of
    benchmarks/README.md by ``table_md`` under one line saying what was measured, when, on
    what machine, at which load and commit: a script's current figures, kept current by
    the script itself (``--write-readme``) instead of by hand."""
    start, end = f"<!-- current:{name} -->", f"<!-- /current:{name} -->"
    text = readme.read_text(encoding="utf-8")
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise SystemExit(f"{readme}: needs exactly one {start} ... {end} block")
    load = machine.get("load_average_1_5_15") or [math.nan]
    end_load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    caption = (
        f"{what} — {machine['date'][:16].replace('T', ' ')}, {machine['cpu']}, "
        f"{machine['cpus_available']} CPUs, load {load[0]:.1f} at start and {end_load:.1f} at "
        f"end, commit `{commit()}`; written by `{name}.py --write-readme`."
    )
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{start}\n{caption}\n\n{table_md}\n{end}{tail}", encoding="utf-8")
    return readme
