"""A virtual fleet through ``crank diagnose --records`` (issue #24): ageing batteries, a season.

    .venv/bin/python benchmarks/fleet.py [--trucks 6] [--cranks 3] [--months 5] [--workers 2]
        [--scheduler local] [--samples N] [--sensors speed] [--ageing uniform] [--out DIR]
        [--compare] [--kill-after N] [--profile] [--write-readme]

The fleet: ``--trucks`` trucks, each cranked ``--cranks`` times on random days over
``--months`` months from 1 October 2026.  Every truck's battery ages at a known rate: the
R_00 ratio grows linearly from its start value (``--ageing bimodal``, the default: every other
truck fast, 0.8–1.6 per year, the others 0–0.05 per year; ``--ageing uniform``: every truck
0–1.6 per year, so that many trucks cross the threshold near the end of the horizon, where
the found/false-alarm split is hardest) and the capacity fades (C_0 ratio −0.05 … −0.2 per
year); each crank starts from a random charge (SOC_0 0.6–0.9) at the season's temperature (+10 °C on
1 October to −12 °C in mid-January, ±3 °C).  Records are the virtual test cell's
(``testcell.cell.make_cranking``: the monolithic reference ODE, 1 kHz, the switch-on at a
random phase between two samples, sensor noise, offsets, quantisation), i.e. not the
co-simulation the diagnosis fits with; they carry ``vehicle`` and ``time`` in their metadata
and are listed in ``manifest.csv``.  The calibration is perfect
(the physical defaults), so what is measured is the diagnosis and the trend.

The batch is the real CLI in a subprocess (``crank diagnose --records manifest.csv``, design
temperature −20 °C, p_start ≥ 0.9, the command's default draws and forecast temperatures
unless ``--samples`` is given).  Each batch starts in an empty folder and is measured from the
outside:

* **CPU**: all processes of the batch (the command, its pool or Dask workers and nannies),
  from ``os.wait4``'s resource usage of the command (its reaped descendants included) and,
  independently, the sum of per-process CPU times sampled with psutil every 0.5 s; records per
  CPU-hour = 3600 × records / that CPU.  Beside it the median of the tasks' own CPU time (the
  worker's ``process_time`` over one record: load, fit, σ budget, profile intervals, forecast).
* **Memory per worker**: the peak RSS of every worker process over the whole batch, sampled
  with psutil, and the workers' own ``getrusage`` peak in their last row.
* **Accuracy**: each record's SOC_0 and R_00 ratio against the truth, and whether the truth
  lies in the reported 2σ intervals.
* **Trend**: per truck the true and estimated ageing, significance, the predicted and true
  days (the true R_00 line and the critical ratio of a start at −20 °C from its true mean
  charge, ``diagnosis.trend.critical_ratio`` on the true battery); the truly crossing trucks
  found and the false alarms.

``--compare`` runs the same fleet three times side by side — a process pool of 1 worker, of 2,
and a Dask ``LocalCluster`` of 2 — and checks that the three tables (diagnoses.jsonl without the
workers' own timing and memory columns, trends.json) are identical.  ``--kill-after N`` kills
the batch's whole process group with SIGKILL once N rows are on disk, starts it again on the
same folder and checks that it ends with every record once and did not repeat the N; the
resumed table is then evaluated like any other (its figures are the two runs together).  The
figures of a run go to ``fleet.json`` in --out (and with ``--write-readme`` to
benchmarks/README.md's ``current:fleet`` block).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as dt
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import psutil  # with the dask extra (distributed needs it)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import (
    DEFAULT_OUT,
    load_note,
    log,
    machine_info,
    markdown_table,
    write_json,
    write_readme_table,
)

# benchmarks/diagnosis.py would shadow the diagnosis package: drop this folder from the path
# again once benchlib is imported.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

REPO = _HERE.parent
START = dt.datetime(2026, 10, 1, tzinfo=dt.timezone.utc)
DESIGN_C, P_MIN = -20.0, 0.9
FAST_AGEING = 0.5
"""R_00 ratio per year from which a truck counts as truly ageing (the fleet's fast ones)."""


def season_temperature(day: float) -> float:
    """Mean ambient [°C] on ``day`` after 1 October: +10 °C then, −12 °C in mid-January."""
    coldest = 106.0  # 15 January
    return -1.0 + 11.0 * math.cos(math.pi * (day / coldest)) if day <= 2 * coldest else 10.0


def trucks(n: int, rng: np.random.Generator, ageing: str = "bimodal") -> list[dict]:
    """The fleet's trucks: start R_00 ratio, ageing rates, charge range (see the module)."""
    out = []
    for k in range(n):
        fast = k % 2 == 0
        R0 = float(rng.uniform(1.0, 1.5))
        if ageing == "uniform":
            rate = rng.uniform(0.0, 1.6)
        else:
            rate = rng.uniform(0.8, 1.6) if fast else rng.uniform(0.0, 0.05)
        out.append({
            "vehicle": f"T{k + 1:03d}",
            "R0": R0,
            "R_per_year": float(rate),
            "C_per_year": float(rng.uniform(0.05, 0.2)),
            "SOC": (0.6, 0.9),
        })  # fmt: skip
    return out


def make_fleet(args: argparse.Namespace, folder: Path) -> list[dict]:
    """The records and manifest.csv of the fleet (made once; a rerun reuses them)."""
    from estimation.formats import save_record
    from estimation.record import RecordMeta
    from fmus.parameters import physical_defaults
    from testcell.cell import CellSettings, make_cranking

    folder.mkdir(parents=True, exist_ok=True)
    truth_file = folder / "truth.json"
    if truth_file.exists():
        return json.loads(truth_file.read_text())
    rng = np.random.default_rng(args.seed)
    new = physical_defaults()["Battery"]
    fleet = trucks(args.trucks, rng, args.ageing)
    period = 30.4 * args.months
    rows = []
    for truck in fleet:
        truck["cranks"] = []
        for day in np.sort(rng.uniform(0.0, period, args.cranks)):
            years = day / 365.0
            R = truck["R0"] + truck["R_per_year"] * years
            C = 1.0 - truck["C_per_year"] * years
            T = float(np.clip(season_temperature(day) + rng.uniform(-3.0, 3.0), -25.0, 15.0))
            soc = float(rng.uniform(*truck["SOC"]))
            when = (START + dt.timedelta(days=float(day))).isoformat(timespec="seconds")
            # the time of day too: two cranks of one truck can fall on one day
            name = f"{truck['vehicle']}_{when[:19].replace(':', '')}.csv"
            # a truck's starter closes between two samples, not on one
            phase = float(rng.uniform(0.0, 1.0))
            made = make_cranking(
                CellSettings(sample_rate=1000.0, switch_phase=phase),
                {"Battery": {"R_00": R * new["R_00"], "C_0": C * new["C_0"]}},
                T, soc, rng, RecordMeta(extra={"vehicle": truck["vehicle"], "time": when}),
            )  # fmt: skip
            save_record(made.record, folder / name, units={"omega": "rpm"})
            truck["cranks"].append({"file": name, "day": float(day), "R_00_ratio": R,
                                    "C_0_ratio": C, "T_C": T, "SOC_0": soc, "switch_phase": phase,
                                    "ignition": made.ignition})  # fmt: skip
            rows.append((name, truck["vehicle"], when))
        log(f"fleet: {truck['vehicle']} made ({args.cranks} cranks)")
    with (folder / "manifest.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("file", "vehicle", "time"))
        w.writerows(rows)
    truth_file.write_text(json.dumps(fleet, indent=1))
    return fleet


def true_trend(truck: dict, cal) -> dict:
    """The truth of a truck's trend: its critical ratio at −20 °C from its mean charge, the day
    its R_00 ratio reaches it (p_start of the true battery drops from 1 to 0 there)."""
    from diagnosis.forecast import soc_when_cooled
    from diagnosis.trend import critical_ratio

    socs = [
        soc_when_cooled(c["SOC_0"], c["T_C"], DESIGN_C, cal.new_battery) for c in truck["cranks"]
    ]
    R_crit = critical_ratio(cal, DESIGN_C, float(np.mean(socs)))
    rate = truck["R_per_year"] / 365.0
    day = (R_crit - truck["R0"]) / rate if math.isfinite(R_crit) and rate > 0 else math.inf
    return {"R_crit": R_crit, "day": day}


STAGES = (
    ("diagnosis.condition", "_grid_start", "fit: start grid"),
    ("diagnosis.condition", "_check_calibration_step", "fit: calibration step check"),
    ("diagnosis.condition", "_local_fit", "fit: least squares (central Jacobians)"),
    ("diagnosis.condition", "fit_condition", "fit: C_0 probe, estimate, half step"),
    ("diagnosis.uncertainty", "budget", "σ budget (offsets, calibration)"),
    ("diagnosis.profile", "profile_intervals", "profile-likelihood intervals"),
    ("diagnosis.forecast", "forecast", "forecast (estimate, half step, axes, draws)"),
)
"""Where a diagnosis's CPU goes: (module, function, label).  A simulation counts to the
innermost of these stages it runs in (``fit_condition`` holds the others)."""


def profile_one(record: Path, calibration: Path, args: argparse.Namespace) -> list[list]:
    """One diagnosis of ``record`` in this process (serial, like a worker's task, at the
    command's defaults unless ``--samples``), counted rather than traced: per stage of
    ``STAGES`` its co-simulations (``Master.start``), communication steps, and the CPU time
    inside ``Master.start``/``advance_to``/``result``.  Counters change nothing that they
    measure (cProfile inflated the Python calls about 8×); the steps do not depend on the
    machine's load, the CPU seconds do."""
    import importlib
    from collections import defaultdict

    from diagnosis.batch import BatchOptions, Task, diagnose_task
    from orchestrator.master import Master

    stack, stats = ["outside the stages"], defaultdict(lambda: defaultdict(float))
    patched: list[tuple[Any, str, Any]] = []

    def wrap(owner: Any, name: str, wrapper: Callable) -> None:
        patched.append((owner, name, getattr(owner, name)))
        setattr(owner, name, wrapper(getattr(owner, name)))

    def staged(label: str) -> Callable:
        def wrapper(f: Callable) -> Callable:
            def run(*a: Any, **k: Any) -> Any:
                stack.append(label)
                try:
                    return f(*a, **k)
                finally:
                    stack.pop()

            return run

        return wrapper

    def counted(method: str) -> Callable:
        def wrapper(f: Callable) -> Callable:
            def run(self: Master, *a: Any, **k: Any) -> Any:
                t0, cpu0 = self.time, time.process_time()
                try:
                    return f(self, *a, **k)
                finally:
                    s = stats[stack[-1]]
                    s[f"{method} CPU"] += time.process_time() - cpu0
                    s[method] += 1
                    if method == "advance_to":
                        s["steps"] += round((self.time - t0) / self.step_size)

            return run

        return wrapper

    for module, name, label in STAGES:
        mod = importlib.import_module(module)
        wrap(mod, name, staged(label))
        original, staged_f = patched[-1][2], getattr(mod, name)
        for user in ("diagnosis.condition", "diagnosis.pipeline"):  # imported by name there
            other = importlib.import_module(user)
            if other is not mod and getattr(other, name, None) is original:
                wrap(other, name, lambda f, w=staged_f: w)
    for method in ("start", "advance_to", "result"):
        wrap(Master, method, counted(method))
    options = BatchOptions(calibrations=(("", str(calibration)),), sensors=args.sensors)
    if args.samples is not None:
        options = dataclasses.replace(options, samples=args.samples)
    try:
        row = diagnose_task(Task(record.name, record), options)
    finally:
        for owner, name, original in reversed(patched):
            setattr(owner, name, original)
    out = []
    for label in [lab for *_, lab in STAGES] + [stack[0]]:
        s = stats.get(label)
        if not s:
            continue
        cpu = s["start CPU"] + s["advance_to CPU"] + s["result CPU"]
        us = 1e6 * s["advance_to CPU"] / s["steps"] if s["steps"] else None
        out.append([label, int(s["start"]), int(s["steps"]), cpu, us])
    sims, steps = sum(r[1] for r in out), sum(r[2] for r in out)
    cpu = sum(r[3] for r in out)
    out.append(["all co-simulations", sims, steps, cpu, 1e6 * cpu / steps if steps else None])
    out.append(["whole task (CPU s)", row.get("simulations"), None, row["cpu_s"], None])
    return out


TIMING_COLUMNS = ("cpu_s", "wall_s", "worker_pid", "rss_mb", "peak_rss_mb")
"""A row's columns about the worker that made it, not about the record: left out when the
tables of two runs are compared."""
SAMPLE_S = 0.5
"""Interval of the psutil sampling of the batch's processes."""


def batch_argv(
    folder: Path,
    calibration: Path,
    out: Path,
    args: argparse.Namespace,
    workers: int,
    scheduler: str | None,
) -> list[str]:
    """The ``crank diagnose --records`` command of one batch."""
    argv = [
        sys.executable,
        "-m",
        "crank",
        "diagnose",
        "--records",
        str(folder / "manifest.csv"),
        "--calibration",
        str(calibration),
        "--sensors",
        args.sensors,
        f"--design-temperature={DESIGN_C:g}",
        "--workers",
        str(workers),
        "--out",
        str(out),
    ]
    if args.samples is not None:
        argv += ["--samples", str(args.samples)]
    if scheduler:
        argv += ["--scheduler", scheduler]
    return argv


class Sampler(threading.Thread):
    """Every ``SAMPLE_S``: RSS and CPU time of the process ``root`` and all its descendants,
    kept per process (peak RSS, last CPU time, what it is)."""

    def __init__(self, root: int) -> None:
        super().__init__(daemon=True)
        self.root = psutil.Process(root)
        self.peak: dict[int, float] = {}
        self.cpu: dict[int, float] = {}
        self.what: dict[int, str] = {}
        self.stop = threading.Event()

    def _sample(self) -> None:
        try:
            procs = [self.root, *self.root.children(recursive=True)]
        except psutil.Error:
            return
        for proc in procs:
            try:
                with proc.oneshot():
                    rss = proc.memory_info().rss / 1e6
                    t = proc.cpu_times()
                    if proc.pid not in self.what:
                        self.what[proc.pid] = " ".join(proc.cmdline()[1:4])[:80]
            except psutil.Error:
                continue
            self.peak[proc.pid] = max(self.peak.get(proc.pid, 0.0), rss)
            self.cpu[proc.pid] = t.user + t.system

    def run(self) -> None:
        while not self.stop.wait(SAMPLE_S):
            self._sample()


def journal_rows(out: Path) -> list[dict]:
    path = out / "diagnoses.jsonl"
    if not path.is_file():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def run_measured(argv: list[str], out: Path, kill_after: int | None = None) -> dict:
    """Run one batch command; its wall time, CPU of all its processes (wait4 and psutil),
    the sampled peak RSS per process and the load.  With ``kill_after``: SIGKILL to the whole
    process group once that many rows are in the journal."""
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    logs = out.parent / f"{out.name}.log"
    with logs.open("a") as log_file:
        p = subprocess.Popen(
            argv, cwd=REPO, stdout=log_file, stderr=log_file, start_new_session=True
        )
        sampler = Sampler(p.pid)
        sampler.start()
        killed = False
        try:
            while True:
                pid, status, usage = os.wait4(p.pid, os.WNOHANG)
                if pid:
                    break
                if kill_after is not None and not killed and len(journal_rows(out)) >= kill_after:
                    os.killpg(p.pid, signal.SIGKILL)  # the command and its workers: a crash
                    killed = True
                time.sleep(0.2)
        finally:
            sampler.stop.set()
            sampler.join()
    p.returncode = os.waitstatus_to_exitcode(status)
    return {
        "returncode": p.returncode,
        "killed": killed,
        "log": str(logs),
        "wall_s": time.perf_counter() - t0,
        "cpu_s_wait4": usage.ru_utime + usage.ru_stime,
        "cpu_s_sampled": sum(sampler.cpu.values()),
        "peak_rss_mb_sampled": sampler.peak,
        "processes": sampler.what,
        "load_start": load0,
        "load_end": os.getloadavg()[0],
    }


def comparable(rows: list[dict]) -> dict[str, dict]:
    """The rows by key without the worker's timing/memory columns (what must not depend on
    where a record ran)."""
    return {r["key"]: {k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows}


def differences(a: dict[str, dict], b: dict[str, dict]) -> list[str]:
    """Where two tables differ (cells compared exactly; NaN equals NaN)."""
    out = [f"key {k} in one table only" for k in sorted(set(a) ^ set(b))]
    for k in sorted(set(a) & set(b)):
        for c in sorted(set(a[k]) | set(b[k])):
            x, y = a[k].get(c), b[k].get(c)
            same = x == y or (isinstance(x, float) and isinstance(y, float) and x != x and y != y)
            if not same:
                out.append(f"{k}: {c}: {x!r} against {y!r}")
    return out


def accuracy(rows: list[dict], fleet: list[dict]) -> dict:
    """Each diagnosed record against its truth: SOC_0 and R_00 ratio errors, 2σ coverage."""
    truth = {c["file"]: c for t in fleet for c in t["cranks"]}
    d_soc, d_R, in_soc, in_R = [], [], [], []
    for r in rows:
        c = truth.get(r["key"])
        if r["status"] != "ok" or c is None:
            continue
        d_soc.append(r["SOC_0"] - c["SOC_0"])
        d_R.append(r["R_00_ratio"] / c["R_00_ratio"] - 1.0)
        for name, hits in (("SOC_0", in_soc), ("R_00_ratio", in_R)):
            lo, hi = r.get(f"{name}_lo"), r.get(f"{name}_hi")
            if lo is not None and hi is not None:
                hits.append(lo <= c[name] <= hi)
    n = len(d_soc)
    return {
        "records": n,
        "SOC_0_abs_error_median": statistics.median(abs(x) for x in d_soc) if n else None,
        "SOC_0_abs_error_max": max(abs(x) for x in d_soc) if n else None,
        "SOC_0_within_0.05": sum(abs(x) <= 0.05 for x in d_soc),
        "R_00_ratio_rel_error_median": statistics.median(abs(x) for x in d_R) if n else None,
        "R_00_ratio_rel_error_max": max(abs(x) for x in d_R) if n else None,
        "SOC_0_truth_in_2sigma": f"{sum(in_soc)}/{len(in_soc)}",
        "R_00_ratio_truth_in_2sigma": f"{sum(in_R)}/{len(in_R)}",
    }


FLEET_HORIZONS_DAYS = (365.0, 730.0, 1095.0)
"""Shorter horizons than the command's own (``diagnosis.trend.HORIZON_DAYS``, 5 years) at which
the found/false-alarm counts are also given: a fleet plans its replacements a winter or two
ahead, and a truck whose true crossing lies just beyond a horizon is the hard case there."""


def trend_check(fleet: list[dict], trends: dict, cal) -> tuple[list[list], dict]:
    """Per truck the trend against its truth; the counts of the acceptance (found, missed,
    false alarms) and of significant slopes among the fast-ageing and flat trucks, and the
    found/false-alarm counts at ``FLEET_HORIZONS_DAYS`` (a truck counts as flagged there when
    its predicted replacement lies within the horizon)."""
    from diagnosis.trend import HORIZON_DAYS

    table, c = (
        [],
        dict.fromkeys(
            (
                "at_risk",
                "at_risk_found",
                "false_alarms",
                "not_at_risk",
                "ageing",
                "ageing_found_significant",
                "flat",
                "flat_found_significant",
            ),
            0,
        ),
    )
    by_horizon = {
        f"{h:.0f}": dict.fromkeys(("at_risk", "at_risk_found", "not_at_risk", "false_alarms"), 0)
        for h in FLEET_HORIZONS_DAYS
    }
    for truck in fleet:
        v = trends.get(truck["vehicle"], {})
        truth = true_trend(truck, cal)
        last = max(x["day"] for x in truck["cranks"])
        for h in FLEET_HORIZONS_DAYS:
            risk = truth["day"] - last <= h
            flag = v.get("replace_within_days") is not None and v["replace_within_days"] <= h
            k = by_horizon[f"{h:.0f}"]
            k["at_risk"] += risk
            k["at_risk_found"] += risk and flag
            k["not_at_risk"] += not risk
            k["false_alarms"] += flag and not risk
        at_risk = truth["day"] - last <= HORIZON_DAYS  # the true battery stops starting
        flagged = v.get("replace_within_days") is not None
        c["at_risk"] += at_risk
        c["at_risk_found"] += at_risk and flagged
        c["not_at_risk"] += not at_risk
        c["false_alarms"] += flagged and not at_risk
        fast = truck["R_per_year"] >= FAST_AGEING
        c["ageing"] += fast
        c["ageing_found_significant"] += fast and bool(v.get("significant"))
        c["flat"] += not fast
        c["flat_found_significant"] += (not fast) and bool(v.get("significant"))
        table.append(
            [
                truck["vehicle"],
                truck["R_per_year"],
                v.get("R_00_ratio_per_year"),
                v.get("R_00_ratio_per_year_std"),
                "yes" if v.get("significant") else "no",
                truth["R_crit"],
                v.get("R_crit"),
                truth["day"] - last,
                v.get("replace_within_days"),
                "yes" if at_risk else "no",
            ]
        )
    c["found_fraction"] = c["at_risk_found"] / c["at_risk"] if c["at_risk"] else None
    c["false_alarm_fraction"] = c["false_alarms"] / c["not_at_risk"] if c["not_at_risk"] else None
    c["by_horizon_days"] = by_horizon
    return table, c


TREND_HEADERS = [
    "truck",
    "true R/yr",
    "est. R/yr",
    "σ",
    "significant",
    "true R_crit",
    "est. R_crit",
    "true days left",
    "replace within [d]",
    "at risk",
]


def batch_figures(label: str, run: dict, rows: list[dict]) -> dict:
    """One batch's throughput and memory figures from its measurement and rows."""
    ok = [r for r in rows if r["status"] == "ok"]
    task_cpu = [r["cpu_s"] for r in ok]
    workers = sorted({r["worker_pid"] for r in rows})
    rows_peak = {}
    for r in rows:
        rows_peak[r["worker_pid"]] = max(rows_peak.get(r["worker_pid"], 0.0), r["peak_rss_mb"])
    sampled = run["peak_rss_mb_sampled"]
    cpu = run["cpu_s_wait4"]
    busy: dict[int, float] = {}  # wall time inside tasks, per worker
    for r in rows:
        busy[r["worker_pid"]] = busy.get(r["worker_pid"], 0.0) + r["wall_s"]
    task_wall = sum(r["wall_s"] for r in ok)
    return {
        "run": label,
        "records": len(rows),
        "diagnosed": len(ok),
        "load_start": run["load_start"],
        "load_end": run["load_end"],
        "wall_s": run["wall_s"],
        "cpu_s_all_processes": cpu,
        "cpu_s_all_processes_sampled": run["cpu_s_sampled"],
        "cpu_s_tasks": sum(task_cpu),
        "cpu_s_per_task_median": statistics.median(task_cpu) if task_cpu else None,
        "records_per_cpu_hour": 3600.0 * len(rows) / cpu if cpu else None,
        "records_per_cpu_hour_tasks": 3600.0 * len(ok) / sum(task_cpu) if task_cpu else None,
        "workers": len(workers),
        "worker_busy_fraction": {str(w): busy[w] / run["wall_s"] for w in workers},
        "task_cpu_per_wall": sum(task_cpu) / task_wall if task_wall else None,
        "peak_rss_mb_per_worker_sampled": {str(w): sampled.get(w) for w in workers},
        "peak_rss_mb_per_worker_getrusage": {str(w): rows_peak[w] for w in workers},
        "peak_rss_mb_all_processes_sampled": {
            f"{pid} {run['processes'].get(pid, '')}": mb for pid, mb in sampled.items()
        },
    }


FIGURE_HEADERS = [
    "run",
    "load start→end",
    "wall [s]",
    "CPU all processes [s]",
    "records / CPU-h",
    "task CPU median [s]",
    "workers busy",
    "CPU / wall in tasks",
    "peak RSS per worker [MB]",
    "speed-up vs 1 worker",
    "table as pool 2",
]


def figure_row(f: dict, base_wall: float | None, same: str) -> list:
    sampled = [v for v in f["peak_rss_mb_per_worker_sampled"].values() if v is not None]
    rusage = list(f["peak_rss_mb_per_worker_getrusage"].values())
    peak = f"{max(sampled):.0f} (getrusage {max(rusage):.0f})" if sampled else "–"
    return [
        f["run"],
        f"{f['load_start']:.1f}→{f['load_end']:.1f}",
        f["wall_s"],
        f["cpu_s_all_processes"],
        f["records_per_cpu_hour"],
        f["cpu_s_per_task_median"],
        " / ".join(f"{b:.0%}" for b in f["worker_busy_fraction"].values()),
        f["task_cpu_per_wall"],
        peak,
        base_wall / f["wall_s"] if base_wall else None,
        same,
    ]


def measure(label: str, argv: list[str], out: Path) -> tuple:
    """A batch from an empty folder: (figures, rows, trends)."""
    shutil.rmtree(out, ignore_errors=True)
    (out.parent / f"{out.name}.log").unlink(missing_ok=True)
    log(f"batch {label}: " + " ".join(argv[3:]))
    run = run_measured(argv, out)
    if run["returncode"] != 0:
        raise SystemExit(f"batch {label} failed ({run['returncode']}): see {out}.log")
    rows = journal_rows(out)
    trends = json.loads((out / "trends.json").read_text())
    figures = batch_figures(label, run, rows)
    log(
        f"batch {label}: {figures['records']} records, wall {figures['wall_s']:.0f} s, "
        f"CPU {figures['cpu_s_all_processes']:.0f} s, "
        f"{figures['records_per_cpu_hour']:.0f} records/CPU-h"
    )
    return figures, rows, trends


def kill_and_resume(argv: list[str], out: Path, kill_after: int) -> tuple[dict, dict]:
    """SIGKILL the batch's process group after ``kill_after`` rows, start it again, check
    that every record is there once and the rows written before the kill are untouched.

    Also the two runs as one measurement, for the batch's figures: wall and CPU summed, the
    killed run's CPU from the samples (its workers die orphaned, so ``wait4`` of the command
    never counts them), peak RSS per process over both."""
    shutil.rmtree(out, ignore_errors=True)
    log(f"kill-resume: SIGKILL after {kill_after} rows")
    first = run_measured(argv, out, kill_after=kill_after)
    before = (out / "diagnoses.jsonl").read_bytes()
    n_before = len(journal_rows(out))
    cut = before[: before.rfind(b"\n") + 1]  # what the resumed batch keeps
    second = run_measured(argv, out)
    rows = journal_rows(out)
    keys = [r["key"] for r in rows]
    after = (out / "diagnoses.jsonl").read_bytes()
    both = {
        **second,
        "wall_s": first["wall_s"] + second["wall_s"],
        "cpu_s_wait4": first["cpu_s_sampled"] + second["cpu_s_wait4"],
        "cpu_s_sampled": first["cpu_s_sampled"] + second["cpu_s_sampled"],
        "peak_rss_mb_sampled": {**first["peak_rss_mb_sampled"], **second["peak_rss_mb_sampled"]},
        "processes": {**first["processes"], **second["processes"]},
        "load_start": first["load_start"],
    }
    check = {
        "killed": first["killed"],
        "returncode_killed": first["returncode"],
        "rows_at_kill": n_before,
        "returncode_resumed": second["returncode"],
        "rows_after_resume": len(rows),
        "distinct_keys": len(set(keys)),
        "rows_before_kill_unchanged": after.startswith(cut),
        "diagnosed_in_resumed_run": len(rows) - len(cut.splitlines()),
        "wall_s_killed_run": first["wall_s"],
        "wall_s_resumed_run": second["wall_s"],
    }
    return check, both


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trucks", type=int, default=6)
    ap.add_argument("--cranks", type=int, default=3)
    ap.add_argument("--months", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", help="'local' (a Dask LocalCluster) or a scheduler address")
    ap.add_argument("--samples", type=int, help="forecast draws (default: the command's)")
    ap.add_argument("--sensors", default="speed")
    ap.add_argument("--seed", type=int, default=24)
    ap.add_argument("--ageing", choices=("bimodal", "uniform"), default="bimodal")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT / "fleet")
    ap.add_argument("--write-readme", action="store_true")
    ap.add_argument(
        "--compare",
        action="store_true",
        help="pool of 1, pool of 2 and Dask LocalCluster of 2 side by side",
    )
    ap.add_argument(
        "--kill-after",
        type=int,
        help="SIGKILL the batch after N rows, resume it, check, then evaluate the resumed table",
    )
    ap.add_argument(
        "--profile",
        action="store_true",
        help="only profile one diagnosis of the fleet's first record",
    )
    args = ap.parse_args()

    # everything this process needs, imported before the batches run: a checkout that moves
    # during a long run must not leave this process mixing two versions of the package
    import diagnosis.forecast
    import diagnosis.trend  # noqa: F401  (trend_check)
    from diagnosis.calibration import load_calibration
    from fmus.parameters import physical_defaults, save

    machine = machine_info()
    ageing = "" if args.ageing == "bimodal" else f"_{args.ageing}"
    folder = args.out / f"records_{args.trucks}x{args.cranks}{ageing}"
    fleet = make_fleet(args, folder)
    calibration = args.out / "calibration.json"
    defaults = physical_defaults()
    save({k: defaults[k] for k in ("Engine2", "StarterMotor2", "Battery")}, calibration)
    if args.profile:
        first = folder / fleet[0]["cranks"][0]["file"]
        rows = profile_one(first, calibration, args)
        md = markdown_table(
            ["stage", "co-simulations", "steps", "CPU s in the master", "µs per step"], rows
        )
        print(md)
        write_json(
            args.out / "profile.json", {"machine": machine, "record": str(first), "rows": rows}
        )
        return 0
    name = f"batch_{args.trucks}x{args.cranks}{ageing}"
    results: dict[str, tuple] = {}
    if args.kill_after is not None:
        out = args.out / f"{name}_kill"
        argv = batch_argv(folder, calibration, out, args, args.workers, args.scheduler)
        check, both = kill_and_resume(argv, out, args.kill_after)
        print(json.dumps(check, indent=1))
        write_json(args.out / "kill_resume.json", {"machine": machine, "check": check})
        good = (
            check["killed"]
            and check["returncode_resumed"] == 0
            and check["rows_after_resume"] == check["distinct_keys"]
            and check["rows_before_kill_unchanged"]
        )
        if not good:
            return 1
        rows = journal_rows(out)
        label = f"pool, {args.workers} worker(s), killed after {args.kill_after} rows and resumed"
        trends = json.loads((out / "trends.json").read_text())
        results["kill"] = (batch_figures(label, both, rows), rows, trends)
        runs = []
    elif args.compare:
        runs = [
            ("pool, 1 worker", 1, None, "pool1"),
            ("pool, 2 workers", 2, None, "pool2"),
            ("Dask LocalCluster, 2 workers", 2, "local", "dask2"),
        ]
    else:
        tag = f"{'dask' if args.scheduler else 'pool'}{args.workers}"
        where = "Dask LocalCluster" if args.scheduler == "local" else args.scheduler or "pool"
        runs = [(f"{where}, {args.workers} worker(s)", args.workers, args.scheduler, tag)]
    for label, workers, scheduler, tag in runs:
        out = args.out / f"{name}_{tag}"
        argv = batch_argv(folder, calibration, out, args, workers, scheduler)
        results[tag] = measure(label, argv, out)
    reference = "pool2" if "pool2" in results else next(iter(results))
    ref_rows, ref_trends = comparable(results[reference][1]), results[reference][2]
    base_wall = results["pool1"][0]["wall_s"] if "pool1" in results else None
    figure_rows, sameness = [], {}
    for tag, (figures, rows, trends) in results.items():
        diff = differences(ref_rows, comparable(rows))
        diff += [
            f"trends.json of {v}"
            for v in sorted(set(trends) | set(ref_trends))
            if trends.get(v) != ref_trends.get(v)
        ]
        sameness[tag] = diff
        same = "–" if tag == reference else ("identical" if not diff else f"{len(diff)} differ")
        figure_rows.append(figure_row(figures, base_wall, same))
    figures, rows, trends = results[reference]
    cal = load_calibration(calibration)
    trend_rows, counts = trend_check(fleet, trends, cal)
    acc = accuracy(rows, fleet)
    summary = {
        "trucks": args.trucks,
        "cranks_per_truck": args.cranks,
        "samples": args.samples or "command default",
        "batches": {tag: r[0] for tag, r in results.items()},
        "differences_from_" + reference: {t: d[:20] for t, d in sameness.items()},
        "refused": [(r["key"], r["reason"]) for r in rows if r["status"] != "ok"],
        "accuracy": acc,
        "trend": counts,
        "load": load_note(machine),
    }
    write_json(
        args.out / "fleet.json", {"machine": machine, "summary": summary, "table": trend_rows}
    )
    md_figures = markdown_table(FIGURE_HEADERS, figure_rows)
    md_trends = markdown_table(TREND_HEADERS, trend_rows)
    print(md_figures)
    print()
    print(md_trends)
    print(json.dumps({k: v for k, v in summary.items() if k != "batches"}, indent=1))
    if args.write_readme:
        text = (
            f"{len(rows)} records ({len(rows) - len(summary['refused'])} diagnosed). "
            f"Accuracy: SOC_0 error median {acc['SOC_0_abs_error_median']:.3f} "
            f"(max {acc['SOC_0_abs_error_max']:.3f}), R_00 ratio median "
            f"{100 * acc['R_00_ratio_rel_error_median']:.1f} % "
            f"(max {100 * acc['R_00_ratio_rel_error_max']:.1f} %), truth inside the 2σ "
            f"interval: SOC_0 {acc['SOC_0_truth_in_2sigma']}, R_00 ratio "
            f"{acc['R_00_ratio_truth_in_2sigma']}. Trend: truly crossing trucks "
            f"{counts['at_risk_found']} of {counts['at_risk']} found, false alarms "
            f"{counts['false_alarms']} of {counts['not_at_risk']}; significant ageing in "
            f"{counts['ageing_found_significant']} of {counts['ageing']} fast-ageing trucks, "
            f"{counts['flat_found_significant']} of {counts['flat']} flat ones."
        )
        write_readme_table(
            "fleet",
            f"Virtual fleet {args.trucks} trucks × {args.cranks} cranks, {args.sensors}, "
            f"draws: {summary['samples']}",
            md_figures + "\n\n" + md_trends + "\n\n" + text,
            machine,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
