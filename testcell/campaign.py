"""Virtual measurement campaign: the thesis's series of cold starts, simulated (thesis §2.4, §4.1).

At each test-cell temperature (the thesis's +35, +10, 0, −10, −15, −20 and −25 °C by default) one
*series* starts from a fully charged battery (SOC_0 = 1) and repeats cold starts while the battery
runs down, until a start fails; the failed start is recorded too (no ignition) and ends the series
(thesis §2.4: "a number of cold starts at each temperature have been made until the battery is no
longer able to crank the engine enough to achieve ignition"). Between two starts the SOC falls by
the charge the crank took plus a *drain* (thesis §4.1: "between the engine starts the battery is
drained to a lower SOC"), given in A·h: the same charge is a larger share of the smaller capacity
of a cold battery (K_t of MODEL.md §1.5), so cold series are shorter. The drain never takes the
battery below ``SOC_FLOOR``. Each start is one record made by
:func:`testcell.cell.make_cranking`.

``CellSettings(battery="pybamm")`` (``crank campaign --battery pybamm``) puts PyBaMM's lead-acid
string in the loop instead of the package's battery (docs/foreign-battery.md): SOCs are then
PyBaMM's own, and the drain is taken over PyBaMM's acid capacity.

Files in the output folder (``docs/data-format.md``, section "Virtual campaign"):

* ``crank_<T>C_<lapse>.csv`` — one record per start (``estimation.formats`` CSV, speed in rpm);
  its metadata repeat the record's manifest entry (``campaign`` key, one JSON line) and the
  campaign key (a digest of every setting that shapes the records); with the on-board sensors
  (``CellSettings.sensors``) also ``crank_<T>C_<lapse>.log`` (candump) and ``.mf4`` (MDF 4 bus
  logging) with the same record as J1939 frames (:mod:`testcell.bus`);
* ``manifest.json`` / ``manifest.csv`` — one entry per record (file, temperature, SOC at start
  and end, duration, ignition, series, lapse, the true window start and end, …, the file's
  SHA-256), plus the settings and a per-series summary in the JSON;
* ``truth.json`` — the complete true parameter set (``fmus.parameters`` format; T_amb and SOC_0
  are set per record from the manifest).

Determinism and resumption: every record draws its randomness from a generator seeded by
(seed, temperature, lapse), and its SOC follows from the previous record of its series only, so a
record is the same file whatever the order, the parallelism or the subset of temperatures. Each
record is written (atomically) as soon as it is made and the manifest is rewritten after every
record; a rerun with the same settings keeps every record whose file exists, carries the campaign
key, starts at the expected SOC and matches its manifest entry (if the manifest is readable),
and makes only the rest.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from cranking.outputs import check_output_dir
from cranking.step_check import StepError, refuse_step_before
from cranking.systems import full_parameters, model_sections, system
from estimation.formats import load_record, save_record
from estimation.record import RPM_PER_RAD_S, T_ZERO_CELSIUS, RecordMeta
from fmus.consistency import battery_problems
from fmus.parameters import save
from fmus.physics import battery
from orchestrator.console import Interrupted, disk_full, start_worker, stop_workers

from .bus import write_logs
from .cell import THESIS_TEMPERATURES_C, CellSettings, make_cranking, start_speed
from .pybamm_battery import PreparationError, PybammMissingError, description, require, soc_capacity

FORMAT = "crank-campaign 1"
"""Version of the campaign layout; part of the campaign key."""

SOC_FLOOR = 0.05
"""The drain stops here: a start is never attempted below this SOC."""

MANIFEST_FIELDS = (
    "file",
    "temperature_C",
    "series",
    "lapse",
    "SOC_start",
    "SOC_end",
    "charge_Ah",
    "duration_s",
    "ignition",
    "outcome",
    "t_start_s",
    "t_end_s",
    "crank_time_s",
    "start_speed_rpm",
    "mean_cranking_rpm",
    "peak_current_A",
    "mean_current_A",
    "min_U_b_V",
    "samples",
    "sha256",
)
"""Columns of ``manifest.csv`` (and keys of each entry of ``manifest.json``). Times are record
times [s]; ``t_start_s``/``t_end_s`` are the true cranking window (first sample with the starter
engaged; first sample of ignition or release); SOCs refer to the capacity at the test
temperature; ``mean_cranking_rpm`` and ``mean_current_A`` are true (noise-free) means over the
second half of the crank, ``peak_current_A`` and ``min_U_b_V`` true extremes."""


SERIES_END = "series_end"
"""Key of what `make_record` returns instead of an entry when its series cannot go on (a
PyBaMM battery that cannot be discharged to the next SOC): the series ends there."""


class CampaignError(ValueError):
    """The campaign cannot run as asked (the message names the option, value or file)."""


@dataclass(frozen=True)
class CampaignOptions:
    """A campaign: test-cell settings, the series procedure and what to run."""

    cell: CellSettings = field(default_factory=CellSettings)
    temperatures_C: tuple[float, ...] = THESIS_TEMPERATURES_C
    max_per_temperature: int = 40
    """Upper bound of starts per series (a series normally ends with its failed start)."""
    drain_Ah: float = 20.0
    """Charge drained from the battery between two starts [A·h]."""
    seed: int = 0
    jobs: int = 1
    """Worker processes (1: in this process)."""

    def check(self) -> None:
        """CampaignError naming the option of `crank campaign` and its value if one is out of
        range (the settings' fields are the options' names without the dashes)."""
        try:
            self.cell.check()
        except ValueError as e:
            raise CampaignError(str(e)) from None
        if not self.temperatures_C:
            raise CampaignError("--temperatures: at least one temperature is needed")
        if len(self.temperatures_C) > MAX_TEMPERATURES:
            raise CampaignError(
                f"--temperatures: {len(self.temperatures_C)} given, at most {MAX_TEMPERATURES} "
                "(each is a series of cold starts; the thesis's campaign has 7)"
            )
        if len(set(self.temperatures_C)) != len(self.temperatures_C):
            given = ",".join(f"{T:g}" for T in self.temperatures_C)
            raise CampaignError(f"--temperatures: repeated value in {given}")
        for T in self.temperatures_C:
            if not -40.0 < T < 80.0:
                raise CampaignError(
                    f"--temperatures: {T:g} °C is outside the model's range (-40, 80)"
                )
        if not (isinstance(self.max_per_temperature, int) and self.max_per_temperature >= 1):
            raise CampaignError(f"--max-per-temperature {self.max_per_temperature!r}: must be >= 1")
        if self.max_per_temperature > MAX_STARTS_PER_SERIES:
            raise CampaignError(
                f"--max-per-temperature {self.max_per_temperature}: at most "
                f"{MAX_STARTS_PER_SERIES} starts per series (a series of 2 x 12 V, 167 A·h "
                "drained by 20 A·h ends within 10 starts; with --drain 0 it would run on for "
                "about 900)"
            )
        if not (math.isfinite(self.drain_Ah) and self.drain_Ah >= 0):
            raise CampaignError(f"--drain {self.drain_Ah!r} A·h: must be >= 0")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise CampaignError(f"--seed {self.seed!r}: use an integer 0 … 2**63 - 1")
        if not (isinstance(self.jobs, int) and self.jobs >= 1):
            raise CampaignError(f"--jobs {self.jobs!r}: must be >= 1")


MAX_TEMPERATURES = 50
"""Most temperatures (series) of one campaign: each is a series of cold starts."""
MAX_STARTS_PER_SERIES = 1000
"""Most starts of one series (``max_per_temperature``): a bound on the work of a series whose
battery is hardly drained (``drain_Ah`` 0: each start takes only its crank's 0.18 A·h)."""


@dataclass
class CampaignResult:
    """What a run produced: the manifest entries and how many records were made or kept."""

    out_dir: Path
    entries: list[dict[str, Any]]
    series: list[dict[str, Any]]
    made: int
    reused: int
    wall_time: float


def record_name(temperature_C: float, lapse: int) -> str:
    """File name of start ``lapse`` at ``temperature_C``: ``crank_-20C_03.csv``."""
    return f"crank_{temperature_C:+g}C_{lapse:02d}.csv"


def series_name(temperature_C: float) -> str:
    return f"{temperature_C:+g}C"


def record_seed(seed: int, temperature_C: float, lapse: int) -> np.random.SeedSequence:
    """The per-record seed: (seed, temperature in mK above absolute zero, lapse)."""
    return np.random.SeedSequence([seed, round((temperature_C + T_ZERO_CELSIUS) * 1000), lapse])


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def generation(options: CampaignOptions, truth: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Every setting that shapes the records (not which temperatures or how many, nor jobs)."""
    cell = dataclasses.asdict(options.cell)
    if options.cell.simulator != "cosim" and options.cell.battery == "model":
        cell.pop("cosim_step")
    if not options.cell.compression_spread:
        cell.pop("compression_spread")  # (as battery: keys of earlier campaigns stay valid)
    if options.cell.battery == "model":
        cell.pop("battery")  # the key of every campaign made before the option existed
    else:
        cell["pybamm"] = description()
    if options.cell.sensors == "test cell":  # the keys of campaigns made before on-board records
        cell.pop("sensors")
        cell.pop("bus_period")
    return {
        "format": FORMAT,
        **cell,
        "drain_Ah": options.drain_Ah,
        "seed": options.seed,
        "truth_sha256": hashlib.sha256(_canonical(truth).encode()).hexdigest(),
    }


def campaign_key(gen: dict[str, Any]) -> str:
    return hashlib.sha256(_canonical(gen).encode()).hexdigest()[:16]


def truth_parameters(model: int, overrides: dict[str, dict[str, Any]] | None) -> tuple[dict, list]:
    """Physical defaults of Model ``model`` with ``overrides``; FMUs of the other model are
    ignored and returned (a parameter file may cover both models)."""
    given, ignored = model_sections(model, overrides, "truth parameters")
    return full_parameters(model, given), ignored


def _capacity_As(truth: dict, cell: CellSettings, temperature_C: float) -> float:
    """Charge [A·s] per unit SOC at the test temperature: the package battery's C(0, T) (B2),
    or PyBaMM's acid capacity for its own SOC (`testcell.pybamm_battery.soc_capacity`)."""
    from types import SimpleNamespace

    T = temperature_C + T_ZERO_CELSIUS
    if cell.battery == "pybamm":
        return soc_capacity(T)
    pb = SimpleNamespace(**truth[system(cell.model).battery])
    return battery.capacity(0.0, T, pb)


def next_soc(truth: dict, options: CampaignOptions, temperature_C: float, soc_end: float) -> float:
    """SOC at the next start: the end of this record less the drain, not below ``SOC_FLOOR``."""
    C = _capacity_As(truth, options.cell, temperature_C)
    return max(soc_end - options.drain_Ah * 3600.0 / C, SOC_FLOOR)


# --------------------------------------------------------------------------------------------
# Files


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise _naming(e, path) from e


def _naming(e: OSError, path: Path) -> OSError:
    """``e`` with the file it was writing (a write to an open file names none: a full disk
    said only "[Errno 28] No space left on device")."""
    return OSError(e.errno, e.strerror or str(e), str(path)) if e.filename is None else e


def _read_header(path: Path) -> dict[str, str]:
    """The ``# key: value`` lines at the top of a record file (cheap: stops at the header)."""
    out: dict[str, str] = {}
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            key, sep, value = line[1:].strip().partition(": ")
            if sep:
                out[key] = value
    return out


def _existing_entry(path: Path, key: str) -> dict[str, Any] | None:
    """The entry stored in a record file of campaign ``key`` (None if absent or unreadable).

    CampaignError if the file belongs to a campaign with other settings.
    """
    if not path.is_file():
        return None
    try:
        header = _read_header(path)
        entry = json.loads(header["campaign"])
    except (OSError, UnicodeDecodeError, KeyError, json.JSONDecodeError):
        return None
    if header.get("campaign_key") != key:
        raise CampaignError(
            f"{path} belongs to a campaign with other settings (key "
            f"{header.get('campaign_key')!r}, this run {key!r}); use another --out or remove it"
        )
    entry["sha256"] = _sha256(path)
    return entry


RECORD_NAME = re.compile(r"crank_[+-]?[0-9.e+-]+C_[0-9]+\.csv")
OWN_FILES = ("manifest.json", "manifest.csv", "truth.json", ".partial")


def _check_out_folder(out: Path) -> None:
    """Refuse, before any work, a folder that is not empty and not one of our campaigns.

    Ours: a readable manifest of this format, or at least one record file carrying a campaign
    key.  In our folder, a file with a record's name that is no record of ours would be
    overwritten, so it is refused too.  Other files of the user are never touched.
    """
    check_output_dir(out, (), "--out")  # a file, under a file, unwritable
    if not out.is_dir() or not any(out.iterdir()):
        return
    manifest = _read_manifest(out)
    records = sorted(p.name for p in out.iterdir() if RECORD_NAME.fullmatch(p.name))
    foreign = [n for n in records if "campaign_key" not in _read_header_safely(out / n)]
    ours = (manifest is not None and manifest.get("format") == FORMAT) or len(foreign) < len(
        records
    )
    if not ours:
        shown = sorted(p.name for p in out.iterdir())[:5]
        raise CampaignError(
            f"--out {out}: not empty and not a campaign folder (holds {', '.join(shown)}"
            f"{', …' if len(shown) == 5 else ''}); use a new or empty folder"
        )
    if foreign:
        raise CampaignError(
            f"--out {out}: {foreign[0]} has a record's name but was not written by a campaign; "
            "move it away or use another folder"
        )


def _read_header_safely(path: Path) -> dict[str, str]:
    try:
        return _read_header(path)
    except (OSError, UnicodeDecodeError):
        return {}


def _loads_completely(path: Path, entry: dict[str, Any]) -> bool:
    """Whether a record found without a manifest entry loads and has all its samples."""
    try:
        record = load_record(path)
    except Exception:  # any damage (DataError, OSError, ValueError …): make it again
        return False
    return len(record.t) == entry.get("samples")


def _read_manifest(out_dir: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads((out_dir / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return doc if isinstance(doc, dict) and isinstance(doc.get("records"), list) else None


def _series_summary(entries: list[dict[str, Any]], T: float, complete: str) -> dict[str, Any]:
    mine = [e for e in entries if e["temperature_C"] == T]
    return {
        "series": series_name(T),
        "temperature_C": T,
        "starts": len(mine),
        "ignitions": sum(e["ignition"] for e in mine),
        "SOC_first": mine[0]["SOC_start"] if mine else None,
        "SOC_last": mine[-1]["SOC_start"] if mine else None,
        "mean_cranking_rpm": [e["mean_cranking_rpm"] for e in mine],
        "ended_by": complete,
    }


def _write_manifest(
    out_dir: Path,
    options: CampaignOptions,
    gen: dict[str, Any],
    entries: list[dict[str, Any]],
    series: list[dict[str, Any]],
) -> None:
    doc = {
        "format": FORMAT,
        "campaign_key": campaign_key(gen),
        "generation": gen,
        "temperatures_C": sorted(options.temperatures_C, reverse=True),
        "max_per_temperature": options.max_per_temperature,
        "truth": "truth.json",
        "series": series,
        "records": entries,
    }
    _atomic_write(out_dir / "manifest.json", json.dumps(doc, indent=1) + "\n")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(MANIFEST_FIELDS)
    for e in entries:
        writer.writerow([repr(e[k]) if isinstance(e[k], float) else e[k] for k in MANIFEST_FIELDS])
    _atomic_write(out_dir / "manifest.csv", buf.getvalue())


# --------------------------------------------------------------------------------------------
# One record (runs in a worker process)


def make_record(
    out_dir: str,
    options: CampaignOptions,
    truth: dict[str, dict[str, Any]],
    key: str,
    temperature_C: float,
    lapse: int,
    SOC_0: float,
) -> dict[str, Any]:
    """Simulate start ``lapse`` of the series at ``temperature_C`` from ``SOC_0``, write its file
    (atomically) and return its manifest entry."""
    cell = options.cell
    rng = np.random.default_rng(record_seed(options.seed, temperature_C, lapse))
    how = cell.simulator if cell.battery == "model" else "PyBaMM battery in the loop"
    notes = "synthetic record (testcell.campaign); true parameters in truth.json"
    if cell.battery == "pybamm":
        notes += (
            "; U_b from PyBaMM lead_acid.Full (Sulzer2019, 12 cells, 225 A·h, isothermal: T_amb "
            "enters only its RT/F), SOC is PyBaMM's; battery described in manifest.json"
        )
    meta = RecordMeta(
        engine=f"virtual test cell, Model {cell.model} ({how}), 5-cyl 9.3 L diesel",
        series=series_name(temperature_C),
        lapse=lapse,
        notes=notes,
    )
    name = record_name(temperature_C, lapse)
    try:
        c = make_cranking(cell, truth, temperature_C, SOC_0, rng, meta)
    except PreparationError as e:  # PyBaMM's battery cannot even be made this empty
        return {SERIES_END: f"no {name}: {e}"}
    except RuntimeError as e:  # solver failure or an empty battery: name the record
        raise CampaignError(f"{name} (SOC_0 {SOC_0:.4g}): simulation failed: {e}") from None
    rec, t = c.record, c.truth["t"]
    crank = (t >= c.t_start) & (t <= c.t_end)
    late = crank & (t >= 0.5 * (c.t_start + c.t_end))
    entry = {
        "file": name,
        "temperature_C": temperature_C,
        "series": meta.series,
        "lapse": lapse,
        "SOC_start": c.SOC_start,
        "SOC_end": c.SOC_end,
        "charge_Ah": c.charge / 3600.0,
        "duration_s": rec.duration,
        "ignition": c.ignition,
        "outcome": c.outcome,
        "t_start_s": c.t_start,
        "t_end_s": c.t_end,
        "crank_time_s": c.t_end - c.t_start,
        "start_speed_rpm": start_speed(temperature_C) * RPM_PER_RAD_S,
        "mean_cranking_rpm": float(np.mean(c.truth["omega"][late])) * RPM_PER_RAD_S,
        "peak_current_A": float(np.max(c.truth["I"])),
        "mean_current_A": float(np.mean(c.truth["I"][late])),
        "min_U_b_V": float(np.min(c.truth["U_b"])),
        "samples": len(rec),
    }
    rec.meta.extra = {**rec.meta.extra, "campaign_key": key, "campaign": json.dumps(entry)}
    path = Path(out_dir) / name
    partial = Path(out_dir) / ".partial"
    partial.mkdir(exist_ok=True)
    tmp = partial / name
    try:
        if cell.sensors == "on-board":  # the logs first: a record's CSV means its logs are there
            write_logs(rec, path.with_suffix(""), partial)
        save_record(rec, tmp, units={"omega": "rpm"})
        os.replace(tmp, path)
    except OSError as e:
        raise _naming(e, path) from e
    entry["sha256"] = _sha256(path)
    return entry


# --------------------------------------------------------------------------------------------
# The campaign


@dataclass
class _Series:
    T: float
    lapse: int = 1
    SOC: float = 1.0
    entries: list[dict[str, Any]] = field(default_factory=list)
    ended_by: str = ""
    busy: bool = False


def _progress_line(stream: TextIO) -> Callable[[str], None]:
    def say(text: str) -> None:
        stream.write(text + "\n")
        stream.flush()

    return say


def _check_truth(truth: dict, options: CampaignOptions) -> None:
    """Refuse, before any record, a truth the battery cannot crank with somewhere in the
    campaign: every series runs from SOC 1 down to at most SOC_FLOOR (fmus.consistency)."""
    from types import SimpleNamespace

    spread = options.cell.compression_spread
    engine = truth[f"Engine{options.cell.model}"]
    if spread and len(spread) != engine["n_cyl"]:
        raise CampaignError(
            f"--compression-spread: {len(spread)} values for the truth engine's "
            f"{engine['n_cyl']} cylinders"
        )
    if options.cell.battery == "pybamm":
        return  # PyBaMM's battery: the Battery entry of the truth is not used
    for T in options.temperatures_C:
        p = SimpleNamespace(**{**truth["Battery"], "T_amb": T + T_ZERO_CELSIUS})
        for soc in (1.0, SOC_FLOOR):
            for problem in battery_problems(p, soc):
                raise CampaignError(f"truth parameters, series {T:+g} °C: Battery: {problem}")


def run_campaign(
    out_dir: str | Path,
    options: CampaignOptions,
    truth_overrides: dict[str, dict[str, Any]] | None = None,
    *,
    stream: TextIO | None = None,
    interrupt: Callable[[], None] | None = None,
) -> CampaignResult:
    """``_run_campaign``; a folder this run made is removed again when the run fails before
    its first record (a refused step, a worker's FMU error: truth.json alone is no campaign)
    or when the disk fills up (its records may be cut short).  In an earlier campaign's folder
    the complete records and the manifest stay, the half-written ones go: the same command
    resumes."""
    out = Path(out_dir)
    made = not out.exists()
    try:
        return _run_campaign(out_dir, options, truth_overrides, stream=stream, interrupt=interrupt)
    except Exception as e:
        if isinstance(e, OSError) and disk_full(e):
            shutil.rmtree(out / ".partial", ignore_errors=True)
            if made:
                shutil.rmtree(out, ignore_errors=True)
        elif made and out.is_dir() and not any(out.glob("crank_*.csv")):
            shutil.rmtree(out, ignore_errors=True)
        raise


def _run_campaign(
    out_dir: str | Path,
    options: CampaignOptions,
    truth_overrides: dict[str, dict[str, Any]] | None = None,
    *,
    stream: TextIO | None = None,
    interrupt: Callable[[], None] | None = None,
) -> CampaignResult:
    """Make (or complete) the campaign in ``out_dir``; progress lines go to ``stream`` (stderr).

    ``interrupt()`` is called between records (and every 0.5 s while workers run); if it
    raises ``KeyboardInterrupt`` (``orchestrator.console.InterruptGuard.check`` does after Ctrl-C)
    the workers are stopped, the manifest lists the records made, and `Interrupted` says so.
    """
    options.check()
    if options.cell.battery == "pybamm":
        try:
            require()
        except PybammMissingError as e:
            raise CampaignError(f"battery pybamm: {e}") from None
    say = _progress_line(stream or sys.stderr)
    out = Path(out_dir)
    truth, ignored = truth_parameters(options.cell.model, truth_overrides)
    if ignored:
        say(f"campaign: note: truth FMUs not in Model {options.cell.model} ignored: {ignored}")
    _check_truth(truth, options)
    if options.cell.simulator == "cosim":  # the step check of crank simulate, before any record
        try:
            refuse_step_before(options.cell.model, truth, options.cell.cosim_step)
        except StepError as e:
            raise CampaignError(str(e).replace("--step", "--cosim-step")) from None
    _check_out_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    gen = generation(options, truth)
    key = campaign_key(gen)
    old = _read_manifest(out)
    if old is not None and old.get("campaign_key") not in (None, key):
        diff = [
            f"{k} {old['generation'].get(k)!r} -> {v!r}"
            for k, v in gen.items()
            if isinstance(old.get("generation"), dict) and old["generation"].get(k) != v
        ]
        raise CampaignError(
            f"{out}: holds a campaign with other settings ({', '.join(diff) or 'different key'}); "
            "use another --out or empty the folder"
        )
    if old is None and (out / "manifest.json").exists():
        say(f"campaign: {out / 'manifest.json'} is unreadable; rebuilding it from the records")
    listed = {e.get("file"): e for e in (old or {}).get("records", []) if isinstance(e, dict)}
    partial = out / ".partial"
    for stale in partial.glob("*") if partial.is_dir() else ():
        stale.unlink()  # half-written records of an interrupted run
    t0 = time.perf_counter()
    # Warm to cold as in the thesis, whatever order the temperatures were given in.
    series = [_Series(T) for T in sorted(options.temperatures_C, reverse=True)]
    counts = {"made": 0, "reused": 0}

    def accept(s: _Series, entry: dict[str, Any]) -> None:
        s.entries.append(entry)
        if not entry["ignition"]:
            s.ended_by = "failed start"
        elif s.lapse >= options.max_per_temperature:
            s.ended_by = "max_per_temperature"
        else:
            s.lapse += 1
            s.SOC = next_soc(truth, options, s.T, entry["SOC_end"])

    def skip_existing(s: _Series) -> None:
        """Take over the valid records of ``s`` that are already on disk."""
        while not s.ended_by:
            name = record_name(s.T, s.lapse)
            entry = _existing_entry(out / name, key)
            if entry is None or entry["SOC_start"] != s.SOC:
                return
            if name in listed and listed[name].get("sha256") != entry["sha256"]:
                return
            if name not in listed and not _loads_completely(out / name, entry):
                say(f"campaign: {name} is incomplete or damaged; making it again")
                return
            counts["reused"] += 1
            accept(s, entry)

    def report(s: _Series, entry: dict[str, Any]) -> None:
        e = entry
        say(
            f"campaign: {s.T:+g} °C start {e['lapse']}: SOC {e['SOC_start']:.3f}, "
            f"{e['outcome']} after {e['crank_time_s']:.2f} s at {e['mean_cranking_rpm']:.0f} rpm "
            f"[{counts['made']} made, {counts['reused']} kept, "
            f"{time.perf_counter() - t0:.1f} s]"
        )

    def write() -> None:
        entries = [e for s in series for e in s.entries]
        summary = [_series_summary(entries, s.T, s.ended_by or "incomplete") for s in series]
        _write_manifest(out, options, gen, entries, summary)

    for s in series:
        skip_existing(s)
    foreign = (
        "; the battery is PyBaMM's (manifest.json: generation.pybamm), the Battery entry is unused"
        if options.cell.battery == "pybamm"
        else ""
    )
    save(
        truth,
        out / "truth.json",
        comment=(
            f"true parameters of the virtual campaign (Model {options.cell.model}); T_amb and "
            f"SOC_0 are set per record (manifest.json: temperature_C, SOC_start){foreign}"
        ),
    )
    if counts["reused"]:
        say(f"campaign: resuming in {out}: {counts['reused']} record(s) already made")
        write()

    def finish(s: _Series, entry: dict[str, Any]) -> None:
        s.busy = False
        if SERIES_END in entry:
            s.ended_by = entry[SERIES_END]
            say(f"campaign: {s.T:+g} °C series ends: {s.ended_by}")
            write()
            return
        counts["made"] += 1
        accept(s, entry)
        report(s, entry)
        skip_existing(s)
        write()

    todo = [s for s in series if not s.ended_by]
    check = interrupt or (lambda: None)
    try:
        if options.jobs == 1 or len(todo) <= 1:
            for s in todo:
                while not s.ended_by:
                    check()
                    finish(s, make_record(str(out), options, truth, key, s.T, s.lapse, s.SOC))
        else:
            _run_parallel(out, options, truth, key, series, finish, check)
    except KeyboardInterrupt:
        write()
        shutil.rmtree(partial, ignore_errors=True)
        done = sum(len(s.entries) for s in series)
        raise Interrupted(
            None, f"{done} record(s) kept in {out}; the same command resumes the campaign"
        ) from None
    write()
    entries = [e for s in series for e in s.entries]
    if partial.is_dir() and not any(partial.iterdir()):
        partial.rmdir()
    wall = time.perf_counter() - t0
    say(
        f"campaign: {len(entries)} records in {out} ({counts['made']} made, "
        f"{counts['reused']} kept) in {wall:.1f} s"
    )
    summary = [_series_summary(entries, s.T, s.ended_by) for s in series]
    return CampaignResult(out, entries, summary, counts["made"], counts["reused"], wall)


def _run_parallel(out: Path, options, truth, key, series: list[_Series], finish, check) -> None:
    """One record in flight per series, ``options.jobs`` processes (FMUs need processes)."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    workers = min(options.jobs, sum(not s.ended_by for s in series))
    context = multiprocessing.get_context("spawn")
    # The workers' temporary files (extracted FMUs) go into one folder the parent removes:
    # a worker that is stopped, or ends without running atexit handlers, leaves nothing.
    scratch = tempfile.mkdtemp(prefix="campaign-workers-")
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_worker_init,
        initargs=(os.getpid(), scratch),
    )
    try:
        pending: dict[Any, _Series] = {}
        while True:
            for s in series:
                if not s.ended_by and not s.busy:
                    s.busy = True
                    future = pool.submit(
                        make_record, str(out), options, truth, key, s.T, s.lapse, s.SOC
                    )
                    pending[future] = s
            if not pending:
                break
            done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            check()
            for future in done:
                s = pending.pop(future)
                finish(s, future.result())
    except BaseException:
        # Records already made stay on disk for a rerun; the ones in flight are abandoned.
        stop_workers(pool)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _worker_init(parent: int, scratch: str) -> None:
    """In each worker (`orchestrator.console.start_worker`): temporary files under
    ``scratch``; the stop signals are the parent's to handle (it stops the workers); a
    watchdog ends the worker when the parent is gone."""
    start_worker(parent, scratch)
