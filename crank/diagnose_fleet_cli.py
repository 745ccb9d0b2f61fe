"""``crank diagnose --records``: a fleet's records, one table, the trends and fleet.html.

    crank diagnose --records DIR|GLOB|MANIFEST.csv --calibration [TYPE=]parameters.json … \\
        [--workers N | --scheduler ADDRESS|local] [--design-temperature=-20] \\
        [--p-start-min 0.9] --out DIR

Everything that would stop the whole batch (no records, a manifest's missing column, a vehicle
type without calibration, a bad calibration file, a foreign --out) is refused before the first
diagnosis with one line (exit 2); a record that cannot be diagnosed is a row with its reason.
The work is in ``diagnosis.batch`` (tasks, rows, table), ``diagnosis.trend`` and
``diagnosis.fleet_report``.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from cranking.outputs import OutputError, check_output_dir, owned_by, write_text_atomic
from diagnosis import batch, trend
from diagnosis.calibration import load_calibration
from diagnosis.fleet_report import write_fleet_report
from estimation.execution import executor, map_interruptible
from orchestrator.console import refuse_nesting

from .cli_errors import InterruptGuard
from .options import number, temperature

TOOL = "crank diagnose --records"
"""batch.json's "tool": marks a folder this command may resume and replace files in."""
_owned = owned_by("batch.json", "tool", TOOL)
OUTPUTS = (
    "batch.json",
    "diagnoses.jsonl",
    "diagnoses.csv",
    "diagnoses.parquet",
    "trends.json",
    "fleet.html",
)


def add_fleet_options(p: argparse.ArgumentParser) -> None:
    """The options only --records uses (``crank diagnose`` keeps one parser)."""
    p.add_argument(
        "--scheduler",
        help="with --records: Dask scheduler address, or 'local' for a LocalCluster of "
        "--workers processes (default: a process pool of --workers)",
    )
    p.add_argument(
        "--design-temperature",
        type=temperature("--design-temperature"),
        help="with --records: the fleet's design start [°C] (default: the first forecast "
        "temperature); forecast there too",
    )
    p.add_argument(
        "--p-start-min",
        type=number("--p-start-min", lambda v: 0.0 < v < 1.0, "in (0, 1)"),
        default=0.9,
        help="with --records: a battery needs this start probability at the design "
        "temperature (default 0.9)",
    )


def _refuse_single_record_options(args: argparse.Namespace) -> None:
    for option, value in (
        ("--temperature", args.temperature),
        ("--crank", args.crank),
        ("--speed-sensor", args.speed_sensor),
    ):
        if value is not None:
            raise ValueError(
                f"{option} is for --record; with --records every crank is diagnosed, the "
                "temperature comes from each record (or the manifest's temperature_C) and the "
                "speed sensor from its metadata"
            )


def _options(args: argparse.Namespace):
    calibrations: dict[str, Path] = {}
    for vtype, path in args.calibration:
        if vtype in calibrations:
            raise ValueError(f"--calibration {vtype or '(untyped)'}: given twice")
        load_calibration(path, args.battery, args.model)  # a bad file: one line, before work
        calibrations[vtype] = path
    design = args.design_temperature
    temperatures = tuple(args.forecast_temperatures)
    if design is None:
        if not temperatures:
            raise ValueError("--design-temperature: none given and no --forecast-temperatures")
        design = temperatures[0]
    if design not in temperatures:
        temperatures = (*temperatures, design)
    options = batch.BatchOptions(
        calibrations=tuple((t, str(p.resolve())) for t, p in sorted(calibrations.items())),
        battery=str(args.battery.resolve()) if args.battery else None,
        model=args.model,
        sensors=args.sensors,
        forecast_temperatures=temperatures,
        samples=args.samples,
        seed=args.seed,
        dbc=str(args.dbc.resolve()) if args.dbc else None,
    )
    return options, float(design)


def _check_resumable(out: Path, options) -> None:
    """A batch resumes only with the options it was started with."""
    if not _owned(out):
        return
    doc = json.loads((out / "batch.json").read_text(encoding="utf-8"))
    before = doc.get("options")
    now = json.loads(json.dumps(options.signature()))
    if before != now:
        changed = sorted(k for k in now if (before or {}).get(k) != now[k])
        raise ValueError(
            f"--out {out}: holds a batch started with other options ({', '.join(changed)}); "
            "resume it with the same options or give another --out"
        )


def trends_of(
    rows: list[dict[str, Any]], options, design_C: float, p_min: float, ex
) -> dict[str, dict[str, Any]]:
    """Per vehicle: its trend (``diagnosis.trend.vehicle_trend``); the critical ratios of all
    vehicles simulated in parallel on ``ex``."""
    by_vehicle: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("vehicle"):
            by_vehicle.setdefault(r["vehicle"], []).append(r)
    cals = dict(options.calibrations)
    jobs = []
    for vehicle, vrows in sorted(by_vehicle.items()):
        good = trend.usable(vrows)
        vtype = next((r.get("vehicle_type") for r in vrows if r.get("vehicle_type")), None)
        key = vtype or batch.DEFAULT_TYPE
        cal = None
        if key in cals:
            cal = load_calibration(Path(cals[key]), _path(options.battery), options.model)
        soc = trend.design_soc(good, cal, design_C) if good and cal is not None else None
        jobs.append((vehicle, vtype, good, cal, soc))
    # a trend needs 3 usable records; a vehicle type without calibration has none (its
    # records failed with that reason)
    todo = [(c, design_C, s) for _, _, good, c, s in jobs if len(good) >= 3 and c is not None]
    crit = iter(
        map_interruptible(ex, trend.critical_ratio, *zip(*todo, strict=True)) if todo else []
    )
    out = {}
    for vehicle, vtype, good, cal, soc in jobs:
        R_crit = next(crit) if len(good) >= 3 and cal is not None else math.nan
        t = trend.vehicle_trend(good, R_crit, p_min, design_C, soc)
        t["vehicle_type"] = vtype
        t["refused_records"] = len(by_vehicle[vehicle]) - len(good)
        out[vehicle] = t
    return out


def _path(text: str | None) -> Path | None:
    return Path(text) if text else None


def _records_folder(records: str) -> Path | None:
    """The folder ``--records`` reads: the folder itself, or a glob pattern's folder up to
    its first wildcard (``fleet/**/*.csv``: ``fleet``); None for a manifest, whose rows name
    their files (the manifest itself is guarded as an input file)."""
    path = Path(records)
    if glob.has_magic(records):
        first = next(i for i, part in enumerate(path.parts) if glob.has_magic(part))
        return Path(*path.parts[:first])
    return path if path.is_dir() else None


def run_fleet(args: argparse.Namespace) -> int:
    _refuse_single_record_options(args)
    options, design_C = _options(args)
    batch.pyarrow()
    records = Path(args.records)
    given = {"--records": records if records.is_file() else None}
    given |= {f"--calibration {t}".strip(): p for t, p in args.calibration}
    # --out in (or equal to) the records' folder: the next run's --records would take the
    # results for records (diagnoses.csv is one by its name); --records in --out: the batch
    # would write amid the fleet's data.  Refused before anything is written.
    refuse_nesting(args.out, "--out", {"--records": _records_folder(args.records)}, OutputError)
    check_output_dir(args.out, OUTPUTS, "--out", _owned, given)
    tasks = batch.plan(args.records, options)
    _check_resumable(args.out, options)
    done = len(batch.read_journal(args.out / "diagnoses.jsonl"))
    t0 = time.perf_counter()
    # The executor first: a scheduler that cannot be reached leaves no --out folder behind.
    with InterruptGuard(), executor(args.workers, args.scheduler) as ex:
        args.out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(
            args.out / "batch.json",
            json.dumps({"tool": TOOL, "records": args.records, "options": options.signature()})
            + "\n",
        )
        where = f"scheduler {args.scheduler}" if args.scheduler else f"{args.workers} worker(s)"
        print(
            f"diagnose --records: {len(tasks)} cranks, {done} done before, on {where}",
            file=sys.stderr,
        )
        progress = batch.Eta(len(tasks), min(done, len(tasks)))
        rows = batch.run_batch(tasks, options, args.out, ex, progress)
        keys = {t.key for t in tasks}
        rows = [r for r in rows if r["key"] in keys]
        trends = trends_of(rows, options, design_C, args.p_start_min, ex)
    write_text_atomic(args.out / "trends.json", json.dumps(trends, indent=1, default=str) + "\n")
    battery = _path(options.battery)
    laws = [
        (t, p, load_calibration(Path(p), battery, options.model).sources["K_t_table"])
        for t, p in options.calibrations
    ]
    write_fleet_report(
        rows, trends, design_C, args.p_start_min, args.records, args.out / "fleet.html", laws
    )
    ok = [r for r in rows if r["status"] == "ok"]
    cpu = [r["cpu_s"] for r in ok]
    memory = batch.memory_by_worker(rows)
    print(
        f"{len(rows)} cranks: {len(ok)} diagnosed, {len(rows) - len(ok)} refused; "
        f"{len(trends)} vehicles, "
        f"{sum(t.get('replace_within_days') is not None for t in trends.values())} to replace"
    )
    if cpu:
        print(f"  CPU per diagnosed record: median {statistics.median(cpu):.1f} s")
    if memory:
        print(
            f"  memory per worker: peak RSS {max(memory.values()):.0f} MB "
            f"(max over {len(memory)} worker process(es))"
        )
    print(f"  wall time this run: {time.perf_counter() - t0:.0f} s")
    for name in OUTPUTS:
        print(f"  wrote {args.out / name}")
    return 0
