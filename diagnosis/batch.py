"""Many records, one table: the batch of ``crank diagnose --records`` (issue #24 items 1–2).

A fleet's records are diagnosed one task per crank: every crank of every file (CSV, MAT, CAN
logs and MDF 4, each crank of a multi-crank log its own task), each with the calibration of its
vehicle type.  The single-record diagnosis (:func:`diagnosis.pipeline.diagnose`) is used as it
is; this module only plans, runs and records.  Why it is built this way:

* **One row per task, whatever happens.**  A record that cannot be diagnosed (unreadable, no
  temperature, a crank cut off at the log's end, an FMU failure) is a row with ``status``
  ``failed`` and its one-line ``reason``; the batch goes on (a full disk ends it).
* **Resumable.**  Each finished row is appended to ``diagnoses.jsonl`` and flushed to disk
  (fsync) before the next one is counted, so a batch killed at any instant (even SIGKILL)
  restarts with the rows it has and repeats none of them; a half-written last line is
  dropped.  ``diagnoses.csv`` and ``diagnoses.parquet`` are rewritten atomically from the
  journal every ``TABLE_INTERVAL`` seconds and at the end.
* **One record per task, in the worker.**  The task loads and diagnoses its record in the
  worker process, serially there (``executor=None``), so the FMU instances that
  ``estimation.residuals`` and the test cell cache per process are made once per worker and
  reused for every record it gets.  Each row carries the worker's process id, its CPU time and
  its resident memory (current and peak), so the memory per worker is measured, not assumed.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import glob
import hashlib
import io
import json
import math
import os
import resource
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from cranking.outputs import atomic_path
from cranking.systems import system
from estimation.canlog import ONBOARD_SUFFIXES, read_log
from estimation.checks import DataError, require_signals
from estimation.csv_format import read_csv_text
from estimation.execution import completed_interruptibly
from estimation.formats import load_record
from estimation.j1939 import load_dbc
from estimation.onboard import OnboardOptions, find_cranks, log_record
from fmus.parameters.files import InputFileError, regular_file
from orchestrator.console import check_interrupt, disk_full_error, one_line

from . import DEFAULT_SAMPLES, SENSORS
from .calibration import load_calibration
from .condition import prepare_record
from .pipeline import diagnose

MANIFEST_COLUMNS = ("file", "vehicle", "vehicle_type", "time", "temperature_C")
"""Columns a manifest may have; ``file`` is required (relative to the manifest's folder)."""
TABLE_INTERVAL = 30.0
"""Seconds between two rewrites of diagnoses.csv / .parquet while a batch runs."""
DEFAULT_TYPE = ""
"""The vehicle type of ``--calibration PATH`` (without ``TYPE=``): vehicles without a type."""
RECORD_SUFFIXES = (".csv", ".mat", *ONBOARD_SUFFIXES)
"""Files a folder or pattern of --records contributes (estimation.formats.load_record's)."""
TIME_KEYS = ("time", "record_time")
"""Record metadata keys read as the record's time (ISO 8601) when no manifest gives it."""


class BatchError(ValueError):
    """Bad batch input (records, manifest, calibrations, output folder): one line, exit 2."""


@dataclass(frozen=True)
class Task:
    """One crank to diagnose: a file, the crank of a multi-crank log, what a manifest says."""

    key: str
    """Unique within a batch: the file's path relative to the records' root, ``#N`` for the
    N-th crank of a log."""
    path: Path
    crank: int | None = None
    vehicle: str | None = None
    vehicle_type: str | None = None
    time: str | None = None
    temperature_C: float | None = None


@dataclass(frozen=True)
class BatchOptions:
    """What every task of a batch shares (picklable: sent to the workers)."""

    calibrations: tuple[tuple[str, str], ...]
    """(vehicle type, path of parameters.json); type "" for vehicles without one."""
    battery: str | None = None
    model: int | None = None
    sensors: str = "speed"
    forecast_temperatures: tuple[float, ...] = (-20.0, -25.0)
    samples: int = DEFAULT_SAMPLES
    seed: int = 0
    dbc: str | None = None

    def signature(self) -> dict[str, Any]:
        """What must not change between a batch and its resumption (batch.json)."""
        return dataclasses.asdict(self)


# -- planning: which tasks ------------------------------------------------------------------------


def _records_in(paths: Iterable[Path]) -> list[Path]:
    return sorted(p for p in paths if p.is_file() and p.suffix.lower() in RECORD_SUFFIXES)


def plan(records: str, options: BatchOptions) -> list[Task]:
    """The tasks of ``--records`` (a folder, a glob pattern or a manifest .csv): BatchError
    (one line naming the file, column and value) for anything that stops the whole batch."""
    src = Path(records)
    if src.is_dir():
        files = _records_in(src.rglob("*"))
        if not files:
            suffixes = ", ".join(RECORD_SUFFIXES)
            raise BatchError(f"--records {records}: no record files ({suffixes}) in the folder")
        tasks = [Task(str(p.relative_to(src)), p) for p in files]
    elif src.suffix.lower() == ".csv" and src.is_file():
        tasks = _manifest(src, options)
    elif glob.has_magic(records):
        files = _records_in(Path(p) for p in glob.glob(records, recursive=True))
        if not files:
            raise BatchError(f"--records {records}: the pattern matches no record files")
        tasks = [Task(str(p), p) for p in files]
    elif src.exists() and not src.is_file():  # a named pipe or a device: reading would block
        try:
            regular_file(src, "manifest .csv")
        except InputFileError as e:
            raise BatchError(f"--records {e}") from None
    else:
        raise BatchError(
            f"--records {records}: neither a folder, a manifest .csv nor a glob pattern "
            "matching record files"
        )
    return _refuse_duplicates(records, _expand_cranks(tasks, options))


def _refuse_duplicates(records: str, tasks: list[Task]) -> list[Task]:
    """``tasks``, or BatchError naming both files if two of them are the same measured crank:
    it would be diagnosed twice and counted twice in a trend, or, under two vehicles, in the
    trend of a vehicle that did not make it.  Which of the two labels is right no row can
    tell, and a row once in the journal is never redone (a duplicate refused row by row
    would stay refused after the labels are mended), so the whole batch is refused before
    its first diagnosis.  A crank is its samples (:meth:`CrankingRecord.samples_digest`:
    time, current, voltage, speed as loaded, metadata lines not counted) for a CSV or MAT
    record, the file's bytes and the crank's number for an on-board log.  A file that
    cannot be loaded is left to its own row."""
    seen: dict[tuple[str, int | None], tuple[Task, str | None]] = {}
    for task in tasks:
        try:
            digest, vehicle = _crank_digest(task)
        except Exception:  # its row will say what is wrong with the file
            continue
        first, first_vehicle = seen.setdefault((digest, task.crank), (task, vehicle))
        if first is not task:
            labels = (
                f"; vehicles {first_vehicle} and {vehicle}"
                if first_vehicle and vehicle and first_vehicle != vehicle
                else ""
            )
            raise BatchError(
                f"--records {records}: {task.key} is the same crank as {first.key} (the same "
                f"time, current, voltage and speed samples{labels}); give each record once"
            )
    return tasks


def _crank_digest(task: Task) -> tuple[str, str | None]:
    """The digest that identifies a task's crank, and the vehicle its file names."""
    if task.path.suffix.lower() in ONBOARD_SUFFIXES:  # read per crank later; bytes suffice
        return hashlib.sha256(task.path.read_bytes()).hexdigest(), task.vehicle
    with warnings.catch_warnings():  # the task's own row reports them
        warnings.simplefilter("ignore")
        record = load_record(task.path)
    return record.samples_digest(), task.vehicle or record.meta.extra.get("vehicle")


def _manifest(path: Path, options: BatchOptions) -> list[Task]:
    """The rows of a manifest: file[, vehicle, vehicle_type, time, temperature_C]."""
    try:  # the encodings a record may have (a spreadsheet's "Unicode text" is UTF-16)
        rows = list(csv.reader(io.StringIO(read_csv_text(path), newline="")))
    except OSError as e:
        raise BatchError(f"{path}: cannot read the manifest: {e}") from None
    except DataError as e:  # binary or damaged text, named with the file
        raise BatchError(f"{e} (the manifest)") from None
    if not rows:
        raise BatchError(f"{path}: the manifest is empty (a header 'file,vehicle,…' needed)")
    header = [h.strip() for h in rows[0]]
    if "file" not in header:
        raise BatchError(
            f"{path}: no column 'file' in the manifest's header ({', '.join(header) or 'empty'})"
        )
    unknown = [h for h in header if h not in MANIFEST_COLUMNS]
    if unknown:
        raise BatchError(
            f"{path}: unknown column {unknown[0]!r} (columns: {', '.join(MANIFEST_COLUMNS)})"
        )
    types = {t for t, _ in options.calibrations}
    tasks = []
    for line, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise BatchError(
                f"{path}: line {line}: {len(row)} fields, the header has {len(header)}"
            )
        v = {h: c.strip() for h, c in zip(header, row, strict=True)}
        if not v["file"]:
            raise BatchError(f"{path}: line {line}: column 'file' is empty")
        file = Path(v["file"]) if Path(v["file"]).is_absolute() else path.parent / v["file"]
        if not file.is_file():
            raise BatchError(f"{path}: line {line}: file: {v['file']!r} does not exist")
        vtype = v.get("vehicle_type") or None
        if (vtype or DEFAULT_TYPE) not in types:
            known = ", ".join(repr(t) for t in sorted(types) if t) or "none"
            raise BatchError(
                f"{path}: line {line}: vehicle_type {vtype or '(empty)'!r} has no calibration "
                f"(give --calibration {vtype or 'TYPE'}=parameters.json; typed: {known})"
            )
        when = v.get("time") or None
        if when is not None:
            try:
                when = iso_time(when)
            except ValueError:
                raise BatchError(
                    f"{path}: line {line}: time: {v['time']!r} is not an ISO 8601 date/time"
                ) from None
        temperature = None
        if v.get("temperature_C"):
            try:
                temperature = float(v["temperature_C"])
            except ValueError:
                temperature = math.nan
            if not -40.0 < temperature < 80.0:
                raise BatchError(
                    f"{path}: line {line}: temperature_C: {v['temperature_C']!r} is not a "
                    "temperature in the model's range (-40, 80) °C"
                )
        tasks.append(
            Task(v["file"], file, None, v.get("vehicle") or None, vtype, when, temperature)
        )
    if not tasks:
        raise BatchError(f"{path}: the manifest lists no files")
    keys = [t.key for t in tasks]
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup is not None:
        raise BatchError(f"{path}: file {dup!r} is listed twice")
    return tasks


def _expand_cranks(tasks: list[Task], options: BatchOptions) -> list[Task]:
    """An on-board log becomes one task per crank found in it (a log that cannot be read
    stays one task: its row says why)."""
    out = []
    dbc = None
    for task in tasks:
        if task.path.suffix.lower() not in ONBOARD_SUFFIXES:
            out.append(task)
            continue
        try:
            dbc = dbc or load_dbc(Path(options.dbc) if options.dbc else None)
            n = len(find_cranks(log_record(read_log(task.path, dbc), dbc)))
        except (DataError, ImportError, OSError):
            n = 1
        out += [dataclasses.replace(task, key=f"{task.key}#{k}", crank=k) for k in range(1, n + 1)]
    return out


def iso_time(text: str) -> str:
    """An ISO 8601 date/time as UTC ISO text (a time without zone is taken as UTC)."""
    t = dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return t.astimezone(dt.timezone.utc).isoformat(timespec="seconds")


# -- one task (runs in a worker) ------------------------------------------------------------------

_CALIBRATIONS: dict[tuple, Any] = {}
"""Calibrations loaded in this worker, by (path, battery, model): loaded once per worker."""


def _calibration(options: BatchOptions, vehicle_type: str):
    paths = dict(options.calibrations)
    if vehicle_type not in paths:
        known = ", ".join(repr(t) for t in sorted(paths) if t) or "none"
        raise DataError(f"vehicle_type {vehicle_type!r} has no calibration (typed: {known})")
    key = (paths[vehicle_type], options.battery, options.model)
    if key not in _CALIBRATIONS:
        battery = Path(options.battery) if options.battery else None
        _CALIBRATIONS[key] = load_calibration(Path(key[0]), battery, options.model)
    return _CALIBRATIONS[key]


def memory_mb() -> tuple[float, float]:
    """This process's resident memory now and at its peak [MB] (/proc, getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        rss = math.nan
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6  # KiB on Linux
    return rss, max(peak, rss)


def record_time(task: Task, record, prep) -> str | None:
    """The crank's time: the manifest's, the record's metadata, else an on-board log's start
    plus the switch-on (its time base is seconds from the log's first frame)."""
    if task.time:
        return task.time
    extra = record.meta.extra
    for key in TIME_KEYS:
        if extra.get(key):
            try:
                return iso_time(extra[key])
            except ValueError:
                raise DataError(
                    f"{task.path}: {key}: {extra[key]!r} is not an ISO 8601 date/time",
                    file=str(task.path),
                    column=key,
                ) from None
    base = extra.get("time_base", "")
    if "(" in base and base.endswith(")"):
        start = dt.datetime.fromisoformat(base[base.rindex("(") + 1 : -1])
        return iso_time((start + dt.timedelta(seconds=prep.t_switch)).isoformat())
    return None


def diagnose_task(task: Task, options: BatchOptions) -> dict[str, Any]:
    """The row of one task: the diagnosis flattened (:func:`row_of`), or ``status`` failed and
    its reason.  Never raises for a bad record; only an interrupt ends it."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    row: dict[str, Any] = {
        "key": task.key,
        "file": str(task.path),
        "crank": task.crank,
        "vehicle": task.vehicle,
        "vehicle_type": task.vehicle_type,
        "time": task.time,
    }
    try:
        onboard = OnboardOptions(Path(options.dbc) if options.dbc else None, task.crank)
        record = load_record(task.path, onboard=onboard)
        extra = record.meta.extra
        row["vehicle"] = task.vehicle or extra.get("vehicle") or None
        row["vehicle_type"] = task.vehicle_type or extra.get("vehicle_type") or None
        if row["vehicle"] is None:
            raise DataError(
                f"{task.path}: vehicle: neither the manifest nor the record's metadata "
                "('# vehicle: …') names the vehicle",
                file=str(task.path),
                column="vehicle",
            )
        cal = _calibration(options, row["vehicle_type"] or DEFAULT_TYPE)
        needed = tuple("omega" if k == "rpm" else k for k in SENSORS[options.sensors])
        require_signals(
            record, needed, f"crank diagnose --sensors {options.sensors}", file=str(task.path)
        )
        n_cyl = cal.parameters[system(cal.model).engine]["n_cyl"]
        # the speed sensor as the record's metadata says (else the test-cell sensor)
        prep = prepare_record(record, task.path, task.temperature_C, options.sensors, None, n_cyl)
        row["time"] = record_time(task, record, prep)
        result = diagnose(
            prep,
            cal,
            options.sensors,
            options.forecast_temperatures,
            options.samples,
            None,
            options.seed,
        )
        row.update(row_of(result))
        row["status"], row["reason"] = "ok", None
    except KeyboardInterrupt:
        raise
    except Exception as e:  # any failure of one record is its row, never the batch's end ...
        full = disk_full_error(e)
        if full is not None:  # ... but a full disk: every later record would fail too
            reason = full.strerror if full.filename else one_line(e)  # it names the file
            raise OSError(full.errno, reason, full.filename) from None
        row["status"], row["reason"] = "failed", one_line(e)
    rss, peak = memory_mb()
    row.update(
        cpu_s=time.process_time() - cpu0,
        wall_s=time.perf_counter() - wall0,
        worker_pid=os.getpid(),
        rss_mb=rss,
        peak_rss_mb=peak,
    )
    return row


def row_of(result: dict[str, Any]) -> dict[str, Any]:
    """The table's columns of one diagnosis (diagnosis.json flattened): each estimate with σ,
    its interval and whether it is reported, the forecast per temperature, the fit, warnings."""
    row: dict[str, Any] = {"temperature_C": result["temperature_C"], "sensors": result["sensors"]}
    for name, e in result["estimates"].items():
        row[name] = e["value"]
        row[f"{name}_std"] = e["std"]
        lo, hi = e.get("interval_2sigma") or (None, None)
        row[f"{name}_lo"], row[f"{name}_hi"] = lo, hi
        row[f"{name}_identifiable"] = e["identifiable"]
    row["C_0_verdict"] = json.dumps(result["estimates"]["C_0_ratio"].get("verdict"))
    for f in result["forecast"]:
        T = f"{f['temperature_C']:+g}C"
        row[f"p_start_{T}"] = f["p_start"]
        row[f"starts_{T}"] = f["starts"]
        row[f"mean_rpm_{T}"] = f["mean_rpm"]
        row[f"start_speed_rpm_{T}"] = f["start_speed_rpm"]
    for output, figures in result["fit"].items():
        row[f"fit_percent_{output}"] = figures.get("fit_percent")
    row["simulations"] = result["optimiser"]["simulations"]
    row["fit_success"] = result["optimiser"]["success"]
    row["warnings"] = " | ".join(result["warnings"])
    return row


# -- the table ------------------------------------------------------------------------------------

FIRST_COLUMNS = ("vehicle", "vehicle_type", "time", "key", "status", "reason", "temperature_C")


def read_journal(path: Path) -> list[dict[str, Any]]:
    """The rows of diagnoses.jsonl; a half-written last line (a kill mid-write) is cut off."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with path.open("r+b") as f:
            f.truncate(end)
    rows = []
    for number, line in enumerate(data[:end].splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if not isinstance(row, dict) or "key" not in row:
            raise BatchError(
                f"{path}: line {number} is no row of a batch (damaged, or not this tool's "
                "journal): mend or remove the line, or give another --out"
            )
        rows.append(row)
    return rows


def append_row(journal: TextIO, row: dict[str, Any]) -> None:
    """One row into the journal, on disk before it counts as done."""
    journal.write(json.dumps(row, allow_nan=True) + "\n")
    journal.flush()
    os.fsync(journal.fileno())


def columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    seen = dict.fromkeys(FIRST_COLUMNS)
    for r in rows:
        seen.update(dict.fromkeys(r))
    return list(seen)


def write_tables(rows: Sequence[dict[str, Any]], out: Path) -> None:
    """diagnoses.csv and diagnoses.parquet from ``rows`` (sorted by vehicle and time), each
    replaced atomically."""
    pa, pq = pyarrow()

    rows = sorted(rows, key=lambda r: (str(r.get("vehicle")), str(r.get("time")), r["key"]))
    cols = columns(rows)
    with atomic_path(out / "diagnoses.csv") as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: "" if r.get(c) is None else r.get(c) for c in cols})
    table = pa.table({c: _column([r.get(c) for r in rows]) for c in cols})
    with atomic_path(out / "diagnoses.parquet") as tmp:
        pq.write_table(table, tmp)


def pyarrow():
    """pyarrow and pyarrow.parquet, or BatchError naming the extra to install."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise BatchError(
            "diagnoses.parquet needs pyarrow: pip install 'crank-cosim[fleet]'"
        ) from None
    return pa, pq


def _column(values: list[Any]):
    """One parquet column: numbers as float64 (None → null), flags as bool, text as string."""
    pa, _ = pyarrow()

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else str(v) for v in values], pa.string())


# -- the batch ------------------------------------------------------------------------------------


class Eta:
    """``done/total (n failed), elapsed, ETA`` lines on stderr: the rate is that of this run."""

    def __init__(self, total: int, done: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.done, self.failed, self.stream = total, done, 0, stream
        self.start_done, self.t0 = done, time.perf_counter()

    def __call__(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.failed += row["status"] != "ok"
        wall = time.perf_counter() - self.t0
        rate = (self.done - self.start_done) / wall if wall > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        eta = "?" if not math.isfinite(left) else f"{left / 60:.1f} min"
        why = "" if row["status"] == "ok" else f" — failed: {row['reason']}"
        self.stream.write(
            f"diagnose --records: {self.done}/{self.total} ({self.failed} failed this run), "
            f"{wall / 60:.1f} min, ETA {eta}: {row['key']}{why}\n"
        )
        self.stream.flush()


def run_batch(
    tasks: Sequence[Task],
    options: BatchOptions,
    out: Path,
    ex: Executor | None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Diagnose every task not yet in ``out``/diagnoses.jsonl; return all rows."""
    journal_path = out / "diagnoses.jsonl"
    rows = read_journal(journal_path)
    done = {r["key"] for r in rows}
    todo = [t for t in tasks if t.key not in done]
    last_table = time.perf_counter()
    with journal_path.open("a", encoding="utf-8") as journal:

        def finished(row: dict[str, Any]) -> None:
            nonlocal last_table
            append_row(journal, row)
            rows.append(row)
            if progress:
                progress(row)
            if time.perf_counter() - last_table > TABLE_INTERVAL:
                write_tables(rows, out)
                last_table = time.perf_counter()

        if ex is None:
            for task in todo:
                check_interrupt()
                finished(diagnose_task(task, options))
        else:
            futures = [ex.submit(diagnose_task, t, options) for t in todo]
            for fut in completed_interruptibly(futures):
                finished(fut.result())
    write_tables(rows, out)
    return rows


def memory_by_worker(rows: Iterable[dict[str, Any]]) -> dict[int, float]:
    """Peak resident memory [MB] per worker process, over the rows it made."""
    out: dict[int, float] = {}
    for r in rows:
        pid, peak = r.get("worker_pid"), r.get("peak_rss_mb")
        if pid is not None and peak is not None:
            out[pid] = max(out.get(pid, 0.0), float(peak))
    return out
