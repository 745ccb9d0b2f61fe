"""A probe of bad inputs through the real CLI, as a new user would try them (issue #22).

Every probe makes its files in an empty folder, runs one command (``python -m crank …``,
``python -m orchestrator run …`` or ``build_fmus.py``) in a subprocess with its own TMPDIR, a
per-case timeout and an environment tag, and is classified by what happened:

    refusal       exit 2, exactly one ``<command>: error:`` line naming what the probe
                  expects it to name (the file, option or value), no usage block
    correct       a result where one is right (checked where a check is given: against the
                  reference, a strict JSON, a plausible diagnosis), or a signal that ended
                  the run cleanly (exit 128 + signal, one line, no process left)
    traceback     a Python traceback on stderr
    crash         killed by a signal, or an exit status a CLI never returns
    silent-wrong  exit 0 where the input should have been refused, a result that fails its
                  check, or a file of the user's changed
    unbounded     still running at the case's timeout (killed then)
    unclear       exit 1 (internal error), a refusal without the one line, with a usage
                  block, or not naming what it should
    stray         a process of the run still alive after it ended (killed by the probe)

The instances are new ones of the ten defect classes of issue #22 (other values, commands and
files than the issue and ``tests/error_cases.py`` list).  Run it on a quiet machine::

    nice -n 10 python scripts/probe_bad_inputs.py --out probe.json      # all cases
    python scripts/probe_bad_inputs.py --only 'disk-full|dup-'          # a selection

It prints one line per case and the tally as a markdown table (benchmarks/README.md, issue 22).
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from cli_checks import processes_tagged, run_cli_tagged, snapshot  # noqa: E402
from error_cases import (  # noqa: E402  (the shared fixture builders of the CLI tests)
    CALIBRATION,
    RECORD,
    Setup,
    _rewrite_member,
    all_of,
    edited_system,
    fifo,
    make_dir,
    symlink,
    write_file,
)

CAMPAIGN = RECORD.parent
REC_M10 = CAMPAIGN / "crank_-10C_01.csv"
REC_P35 = CAMPAIGN / "crank_+35C_01.csv"

OUTCOMES = (
    "refusal",
    "correct",
    "traceback",
    "crash",
    "silent-wrong",
    "unbounded",
    "unclear",
    "stray",
)

Check = Callable[[Path, "Run"], str | None]
"""``check(folder, run)``: why a result (exit 0) is wrong, or None if it is right."""


@dataclass(frozen=True)
class Probe:
    id: str
    cls: int
    """Defect class of issue #22 (1 unstable co-simulation … 9 unclear refusals; 10, the
    mutants, is not probed here; 11 is the disk-full part of class 9)."""
    argv: tuple[str, ...]
    expect: str = "refuse"
    """``refuse`` (one-line exit 2), ``ok`` (a result), ``either`` (a refusal or a result
    that passes ``check``), ``signal`` (a clean stop by ``signum``)."""
    names: str = ""
    """What the refusal line must contain (a file, option or value)."""
    setup: Setup | None = None
    program: str = "crank"
    timeout: float = 90.0
    check: Check | None = None
    signal_on: str | None = None
    """For ``expect="signal"``: send ``signum`` when a stderr line matches this regex."""
    signum: int = signal.SIGTERM
    fsize: int | None = None
    """RLIMIT_FSIZE [bytes] of the run with SIGXFSZ ignored: writes beyond it fail (EFBIG),
    as on a full disk (the SSPs are then extracted beforehand into a shared TMPDIR)."""
    absent: tuple[str, ...] = ()
    """Paths that must not exist after a refusal (no empty or partial output folder)."""
    owned: tuple[str, ...] = ()
    """Folders the command itself wrote before (a run it resumes): changes in them are not
    changes to the user's files."""


@dataclass
class Run:
    returncode: int | None
    stdout: str
    stderr: str
    seconds: float
    stray: int = 0


# --------------------------------------------------------------------------------------------
# Record edits


def record_text(src: Path = RECORD) -> str:
    return src.read_text(encoding="utf-8")


def rows_edited(
    name: str,
    row: Callable[[list[float]], list[float] | None] | None = None,
    meta: Callable[[str], str | None] | None = None,
    header: Callable[[str], str] | None = None,
    src: Path = RECORD,
) -> Setup:
    """A bundled record with each data row, metadata line or the header transformed (a row
    or metadata line mapped to None is dropped)."""

    def setup(folder: Path, built: Path) -> None:
        out = []
        for line in record_text(src).splitlines():
            if line.startswith("#"):
                line = meta(line) if meta else line
            elif line.startswith("time"):
                line = header(line) if header else line
            elif line and row is not None:
                cells = row([float(c) for c in line.split(",")])
                line = None if cells is None else ",".join(repr(c) for c in cells)
            if line is not None:
                out.append(line)
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(out) + "\n", encoding="utf-8")

    return setup


def scaled(name: str, column: int, factor: float, drop_fs: bool = True, src: Path = RECORD):
    def row(cells: list[float]) -> list[float]:
        cells[column] *= factor
        return cells

    return rows_edited(
        name, row, meta=(lambda m: None if drop_fs and m.startswith("# fs") else m), src=src
    )


def copy(name: str, src: Path = RECORD) -> Setup:
    """A bundled record as ``name``; in a fleet folder with the vehicle metadata that
    ``crank diagnose --records`` needs (one vehicle per file)."""
    if not name.startswith("fleet/"):
        return write_file(name, src.read_bytes())
    lines = record_text(src).splitlines(keepends=True)
    vehicle = f"# vehicle: T{Path(name).stem}\n"
    return write_file(name, "".join([lines[0], vehicle, *lines[1:]]).encode("utf-8"))


def text_record(name: str, transform: Callable[[str], str], src: Path = RECORD) -> Setup:
    return write_file(name, transform(record_text(src)).encode("utf-8"))


def cal(doc: dict | None = None, name: str = "cal.json") -> Setup:
    return write_file(name, CALIBRATION if doc is None else json.dumps(doc))


def merged(doc: dict, overrides: dict) -> dict:
    """``doc`` (a parameter file's sections) with the values of ``overrides`` replaced."""
    return {**doc, **{k: {**doc.get(k, {}), **v} for k, v in overrides.items()}}


def params(doc: dict, name: str = "p.json") -> Setup:
    return write_file(name, json.dumps(doc))


DIAG = ("diagnose", "--samples", "0", "--workers", "1", "--calibration", "cal.json")
"""`crank diagnose` without forecast draws, one process (the probe's cost bound)."""
EST = ("estimate", "battery", "--structure", "thesis", "--starts", "1", "--max-nfev", "3")
EST = (*EST, "--no-report", "--workers", "1")
SIM = ("simulate", "--temperature", "-20", "--soc", "0.9", "--duration", "1")
CAMP1 = ("campaign", "--temperatures=20", "--max-per-temperature", "1", "--jobs", "1")
ORCH = ("run", "{built}/Model2.ssp")


# --------------------------------------------------------------------------------------------
# Checks of results


def _python() -> str:
    return str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv").exists() else sys.executable


def strict_json(path: Path) -> dict:
    def refuse(constant: str) -> None:
        raise ValueError(f"{path.name} holds {constant} (not JSON)")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


def agrees_with_reference(folder: Path, run: Run) -> str | None:
    """A co-simulation result must crank like ``--master reference`` with the same input."""
    summary = strict_json(folder / "out" / "summary.json")
    argv = list(json.loads((folder / ".argv").read_text()))
    if "--ssp" in argv:  # the reference simulates the model itself, without an SSP
        i = argv.index("--ssp")
        del argv[i : i + 2]
    k = argv.index("--out")
    argv[k + 1] = "ref"
    for opt in ("--master", "--extrapolation", "--loop-solver", "--step"):
        if opt in argv:
            i = argv.index(opt)
            del argv[i : i + 2]
    ref = subprocess.run(
        [_python(), "-m", "crank", *argv, "--master", "reference"],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=120,
    )
    if ref.returncode != 0:
        return f"cosim gave a result, the reference refused: {ref.stderr.strip()[-200:]}"
    a = summary["mean_cranking_rpm"]
    b = strict_json(folder / "ref" / "summary.json")["mean_cranking_rpm"]
    if abs(a - b) > max(5.0, 0.1 * abs(b)):
        return f"mean speed {a:.1f} rpm against the reference's {b:.1f} rpm"
    return None


def campaign_agrees_with_reference(folder: Path, run: Run) -> str | None:
    """A co-simulated campaign record must crank like the reference campaign's."""
    argv = list(json.loads((folder / ".argv").read_text()))
    k = argv.index("--out")
    argv[k + 1] = "ref"
    for opt in ("--simulator", "--cosim-step"):
        if opt in argv:
            i = argv.index(opt)
            del argv[i : i + 2]
    ref = subprocess.run(
        [_python(), "-m", "crank", *argv], cwd=folder, capture_output=True, text=True, timeout=300
    )
    if ref.returncode != 0:
        return f"reference campaign failed: {ref.stderr.strip()[-200:]}"

    def speeds(out: str) -> list[float]:
        doc = strict_json(folder / out / "manifest.json")
        records = doc.get("records", doc)
        return [r["mean_cranking_rpm"] for r in records if "mean_cranking_rpm" in r]

    a, b = speeds("out"), speeds("ref")
    if len(a) != len(b):
        return f"{len(a)} records against the reference's {len(b)}"
    for x, y in zip(a, b, strict=True):
        if abs(x - y) > max(5.0, 0.1 * y):
            return f"record cranks at {x:.0f} rpm against the reference's {y:.0f} rpm"
    return None


def plausible_diagnosis(folder: Path, run: Run) -> str | None:
    """A diagnosis printed from the input must fit the record and stay in physical ranges."""
    doc = strict_json(folder / "out" / "diagnosis.json")
    fits = [f.get("fit_percent") for f in doc.get("fit", {}).values()]
    if any(f is None or f < 80.0 for f in fits):
        return f"a diagnosis from a record it fits to {fits} %"
    soc = doc["estimates"].get("SOC_0", {}).get("value")
    if soc is not None and not 0.0 <= soc <= 1.0:
        return f"SOC_0 {soc} printed"
    failed = [f["temperature_C"] for f in doc.get("forecast", []) if "fail" in str(f["outcome"])]
    if failed and "no forecast" not in run.stderr + run.stdout:
        return f"forecast at {failed} failed without saying so"
    return None


def json_outputs_strict(folder: Path, run: Run) -> str | None:
    for path in (folder / "out").rglob("*.json"):
        try:
            strict_json(path)
        except ValueError as e:
            return str(e)
    return None


def files_written(*names: str) -> Check:
    def check(folder: Path, run: Run) -> str | None:
        missing = [n for n in names if not (folder / n).is_file()]
        return f"missing {missing}" if missing else None

    return check


# --------------------------------------------------------------------------------------------
# The probes

P: list[Probe] = []


def probe(*args, **kwargs) -> None:
    P.append(Probe(*args, **kwargs))


# 1 -- unstable co-simulation inside the declared ranges: a result must agree with the reference
for pid, model, section, values in (
    ("range-starter2-R_em-tiny", 2, "StarterMotor2", {"R_em": 1e-5}),
    ("range-starter2-kappa-max", 2, "StarterMotor2", {"kappa_em": 10.0}),
    ("range-starter2-Kg-max", 2, "StarterMotor2", {"K_g": 100.0}),
    ("range-starter2-omega_s-tiny", 2, "StarterMotor2", {"omega_s": 1e-4}),
    ("range-starter2-friction-half-max", 2, "StarterMotor2", {"T_fric_em": 500.0}),
    ("range-engine2-J-max", 2, "Engine2", {"J": 1000.0}),
    ("range-engine2-J-3e-3", 2, "Engine2", {"J": 3e-3}),
    ("range-engine2-rc-max", 2, "Engine2", {"r_c": 100.0}),
    ("range-engine2-Cr-max", 2, "Engine2", {"C_r": 10.0}),
    ("range-engine2-16-cyl", 2, "Engine2", {"n_cyl": 16}),
    ("range-battery-R00-tiny", 2, "Battery", {"R_00": 1e-5}),
    ("range-starter1-Lem-1e-7", 1, "StarterMotor1", {"L_em": 1e-7}),
    ("range-starter1-kappa-max", 1, "StarterMotor1", {"kappa_em": 10.0}),
    ("range-engine1-J-1e-2", 1, "Engine1", {"J_e": 0.01}),
):
    probe(
        pid,
        1,
        (*SIM, "--model", str(model), "--params", "p.json", "--out", "out"),
        "either",
        "",
        params({section: values}),
        check=agrees_with_reference,
        timeout=150,
    )
probe(
    "range-jacobi-no-loop-friction",
    1,
    (*SIM, "--master", "jacobi", "--loop-solver", "none", "--params", "p.json", "--out", "out"),
    "either",
    "",
    params({"StarterMotor2": {"T_fric_em": 300.0}}),
    check=agrees_with_reference,
    timeout=150,
)
probe(
    "range-extrapolation0-light-engine",
    1,
    (*SIM, "--extrapolation", "0", "--params", "p.json", "--out", "out"),
    "either",
    "",
    params({"Engine2": {"J": 0.05}}),
    check=agrees_with_reference,
    timeout=150,
)

# 2 -- everything that simulates applies the step check
for pid, extra in (
    ("campaign-cosim-step-0.02-model1", ("--model", "1", "--cosim-step", "0.02")),
    ("campaign-cosim-step-0.1-model2", ("--cosim-step", "0.1")),
    ("campaign-cosim-step-0.03-hot", ("--cosim-step", "0.03", "--temperatures=35")),
):
    probe(
        pid,
        2,
        (*CAMP1, "--simulator", "cosim", *extra, "--out", "out"),
        "either",
        "--cosim-step",
        check=campaign_agrees_with_reference,
        timeout=200,
    )
probe(
    "campaign-cosim-stiff-truth",
    2,
    (*CAMP1, "--simulator", "cosim", "--truth", "p.json", "--out", "out"),
    "either",
    "",
    params({"Engine2": {"J": 0.01}}),
    check=campaign_agrees_with_reference,
    timeout=200,
)
probe(
    "compare-step-0.05",
    2,
    ("simulate", "--compare", "rec.csv", "--step", "0.05", "--out", "out"),
    "refuse",
    "--step",
    copy("rec.csv"),
)
probe(
    "diagnose-stiff-calibration",
    2,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "either",
    "",
    all_of(copy("rec.csv"), cal({"Engine2": {"J": 0.01}})),
    check=plausible_diagnosis,
    timeout=150,
)

# 3 -- confident diagnosis from bad input
for pid, record, extra in (
    ("diagnose-temperature-35-on-minus20", RECORD, ("--temperature", "35")),
    ("diagnose-temperature-minus40-on-plus35", REC_P35, ("--temperature=-40",)),
    ("diagnose-temperature-plus10-on-minus10", REC_M10, ("--temperature", "10")),
):
    probe(
        pid,
        3,
        (*DIAG, "--record", "rec.csv", *extra, "--out", "out"),
        "either",
        "temperature",
        all_of(copy("rec.csv", record), cal()),
        check=plausible_diagnosis,
        timeout=150,
    )
probe(
    "diagnose-engine-never-turns",
    3,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "refuse",
    "rec.csv",
    all_of(rows_edited("rec.csv", lambda c: [*c[:3], 0.0]), cal()),
)
probe(
    "diagnose-no-current-flows",
    3,
    (*DIAG, "--sensors", "speed+voltage+current", "--record", "rec.csv", "--out", "out"),
    "refuse",
    "rec.csv",
    all_of(rows_edited("rec.csv", lambda c: [c[0], 0.0, *c[2:]]), cal()),
)
probe(
    "diagnose-voltage-never-sags",
    3,
    (*DIAG, "--sensors", "speed+voltage", "--record", "rec.csv", "--out", "out"),
    "either",
    "rec.csv",
    all_of(rows_edited("rec.csv", lambda c: [c[0], c[1], 25.6, c[3]]), cal()),
    check=plausible_diagnosis,
    timeout=150,
)
probe(
    "diagnose-record-ends-mid-crank",
    3,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "either",
    "rec.csv",
    all_of(rows_edited("rec.csv", lambda c: c if c[0] < 0.6 else None), cal()),
    check=plausible_diagnosis,
    timeout=150,
)
probe(
    "diagnose-speed-negated",
    3,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "refuse",
    "rec.csv",
    all_of(rows_edited("rec.csv", lambda c: [*c[:3], -c[3]]), cal()),
)
probe(
    "diagnose-temperature-frozen",
    3,
    (*DIAG, "--record", "rec.csv", "--temperature=-60", "--out", "out"),
    "refuse",
    "-60",
    all_of(copy("rec.csv"), cal()),
)
probe(
    "diagnose-forecast-frozen",
    3,
    (*DIAG, "--record", "rec.csv", "--forecast-temperatures=-60", "--out", "out"),
    "either",
    "-60",
    all_of(copy("rec.csv"), cal()),
    check=plausible_diagnosis,
    timeout=150,
)
probe(
    "diagnose-calibration-of-battery-only",
    3,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "refuse",
    "cal.json",
    all_of(copy("rec.csv"), cal({"Battery": {"R_00": 0.006}})),
)
probe(
    "diagnose-model1-with-model2-calibration",
    3,
    (*DIAG, "--model", "1", "--record", "rec.csv", "--out", "out"),
    "refuse",
    "cal.json",
    all_of(copy("rec.csv"), cal()),
)
probe(
    "diagnose-time-reversed",
    3,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "refuse",
    "rec.csv",
    all_of(rows_edited("rec.csv", lambda c: [-c[0], *c[1:]]), cal()),
)

# 4 -- magnitude and unit plausibility
for pid, cmd, column, factor, names in (
    ("voltage-mV-as-V-estimate", EST, 2, 1e3, "U_b"),
    ("current-kA-as-A-estimate", EST, 1, 1e-3, "I [A]"),
    ("current-mA-values-as-A-estimate", EST, 1, 1e3, "I [A]"),
    ("time-minutes-as-s-estimate", EST, 0, 1 / 60, "time"),
    ("time-us-as-s-estimate", EST, 0, 1e6, "time"),
    ("speed-rpm-x1000-estimate", EST, 3, 1e3, "speed"),
    ("speed-hz-as-rpm-diagnose", DIAG, 3, 1 / 60, "speed"),
    ("voltage-kV-as-V-diagnose", (*DIAG, "--sensors", "speed+voltage"), 2, 1e-3, "U_b"),
    ("voltage-negative-estimate", EST, 2, -1.0, "U_b"),
    ("current-negative-estimate", EST, 1, -1.0, "I [A]"),
):
    opt = "--data" if cmd is EST else "--record"
    probe(
        pid,
        4,
        (*cmd, opt, "rec.csv", "--out", "out"),
        "refuse",
        names,
        all_of(scaled("rec.csv", column, factor), cal()),
    )
probe(
    "compare-speed-rad-as-rpm",
    4,
    ("simulate", "--compare", "rec.csv", "--out", "out"),
    "refuse",
    "speed",
    scaled("rec.csv", 3, 3.141592653589793 / 30),
)
probe(
    "t-amb-celsius-as-kelvin",
    4,
    (*EST, "--data", "rec.csv", "--out", "out"),
    "refuse",
    "T_amb",
    rows_edited("rec.csv", meta=lambda m: "# T_amb [K]: -20" if m.startswith("# T_amb") else m),
)
probe(
    "t-amb-2530-kelvin",
    4,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "refuse",
    "T_amb",
    all_of(
        rows_edited("rec.csv", meta=lambda m: "# T_amb [K]: 2531.5" if "T_amb" in m else m), cal()
    ),
)
probe(
    "fs-metadata-1-hz",
    4,
    (*EST, "--data", "rec.csv", "--out", "out"),
    "either",
    "fs",
    rows_edited("rec.csv", meta=lambda m: "# fs [Hz]: 1.0" if m.startswith("# fs") else m),
    check=files_written("out/parameters.json"),
)
probe("simulate-temperature-kelvin", 4, ("simulate", "--temperature", "253", "--out", "out"),
      "refuse", "--temperature")  # fmt: skip
probe("simulate-soc-percent", 4, ("simulate", "--soc", "90", "--out", "out"), "refuse", "--soc")
probe(
    "campaign-temperature-kelvin",
    4,
    ("campaign", "--temperatures=253", "--out", "out"),
    "refuse",
    "253",
)
probe(
    "diagnose-temperature-kelvin",
    4,
    (*DIAG, "--record", "rec.csv", "--temperature", "253", "--out", "out"),
    "refuse",
    "253",
    all_of(copy("rec.csv"), cal()),
)
probe(
    "params-resistance-in-mohm",
    4,
    (*SIM, "--params", "p.json", "--out", "out"),
    "either",
    "R_00",
    params({"Battery": {"R_00": 6.0}}),
    check=agrees_with_reference,
    timeout=150,
)

# 5 -- duplicates
probe(
    "dup-fmu-section",
    5,
    (*SIM, "--params", "p.json", "--out", "out"),
    "refuse",
    "Battery",
    write_file("p.json", '{"Battery": {"R_00": 0.006}, "Battery": {"K_E": 0.007}}'),
)
probe(
    "dup-key-calibration",
    5,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "refuse",
    "J",
    all_of(
        copy("rec.csv"),
        write_file("cal.json", CALIBRATION.replace('"J": ', '"J": 5.0, "J": ', 1)),
    ),
)
probe(
    "dup-key-truth",
    5,
    ("campaign", "--truth", "t.json", "--out", "out"),
    "refuse",
    "K_E",
    write_file("t.json", '{"Battery": {"K_E": 0.007, "K_E": 0.008}}'),
)
probe(
    "dup-key-start",
    5,
    (*EST, "--data", "rec.csv", "--start", "s.json", "--out", "out"),
    "refuse",
    "R_00",
    all_of(copy("rec.csv"), write_file("s.json", '{"Battery": {"R_00": 0.006, "R_00": 0.01}}')),
)
probe(
    "dup-record-symlink",
    5,
    (*EST, "--data", "a.csv", "b.csv", "--out", "out"),
    "refuse",
    "b.csv",
    all_of(copy("a.csv"), symlink("b.csv", "a.csv")),
)
probe(
    "dup-same-path-twice",
    5,
    (*EST, "--data", "a.csv", "a.csv", "--out", "out"),
    "refuse",
    "a.csv",
    copy("a.csv"),
)
probe(
    "dup-folder-and-its-file",
    5,
    (*EST, "--data", "recs", "recs/a.csv", "--out", "out"),
    "refuse",
    "a.csv",
    all_of(copy("recs/a.csv"), copy("recs/b.csv", REC_M10)),
)
probe(
    "dup-record-crlf-copy",
    5,
    (*EST, "--data", "a.csv", "b.csv", "--out", "out"),
    "refuse",
    "b.csv",
    all_of(copy("a.csv"), text_record("b.csv", lambda t: t.replace("\n", "\r\n"))),
)
probe(
    "dup-fleet-records",
    5,
    ("diagnose", "--records", "fleet", "--calibration", "cal.json", "--samples", "0", "--out", "o"),
    "refuse",
    "fleet",
    all_of(copy("fleet/a.csv"), copy("fleet/b.csv"), cal()),
)
probe(
    "dup-campaign-temperatures",
    5,
    (*CAMP1[:1], "--temperatures=20,20", "--max-per-temperature", "1", "--out", "out"),
    "refuse",
    "20",
)
probe(
    "dup-forecast-temperatures",
    5,
    (*DIAG, "--record", "rec.csv", "--forecast-temperatures=-20,-20", "--out", "out"),
    "refuse",
    "-20",
    all_of(copy("rec.csv"), cal()),
)
probe(
    "dup-orchestrator-param",
    5,
    (*ORCH, "--stop", "0.01", "--param", "Battery.R_00=0.006", "--param", "Battery.R_00=0.007"),
    "refuse",
    "Battery.R_00",
    program="orchestrator",
)
probe(
    "dup-free-parameter",
    5,
    (*EST, "--data", "rec.csv", "--free", "Battery.R_00,Battery.R_00", "--out", "out"),
    "refuse",
    "Battery.R_00",
    copy("rec.csv"),
)
probe(
    "dup-record-column",
    5,
    (*EST, "--data", "rec.csv", "--out", "out"),
    "refuse",
    "I",
    rows_edited("rec.csv", lambda c: [*c, c[1]], header=lambda h: h + ",I [A]"),
)
probe(
    "dup-metadata-line",
    5,
    (*EST, "--data", "rec.csv", "--out", "out"),
    "refuse",
    "T_amb",
    rows_edited(
        "rec.csv", meta=lambda m: m + "\n# T_amb [K]: 293.15" if m.startswith("# T_amb") else m
    ),
)
probe(
    "dup-timestamps",
    5,
    (*EST, "--data", "rec.csv", "--out", "out"),
    "refuse",
    "time",
    rows_edited("rec.csv", lambda c: [c[0] if c[0] != 0.5 else 0.499, *c[1:]]),
)
probe(
    "dup-orchestrator-input-column",
    5,
    (*ORCH, "--stop", "0.01", "--input", "in.csv"),
    "refuse",
    "in.csv",
    write_file("in.csv", "time,Battery.I,Battery.I\n0,1,2\n1,1,2\n"),
    program="orchestrator",
)

# 6 -- outputs that destroy inputs or are not what they say
probe(
    "campaign-truth-inside-out",
    6,
    ("campaign", "--truth", "out/mytruth.json", "--out", "out"),
    "refuse",
    "mytruth.json",
    write_file("out/mytruth.json", "{}"),
)
probe(
    "campaign-truth-is-out-truth",
    6,
    (*CAMP1, "--truth", "out/truth.json", "--out", "out"),
    "refuse",
    "",
    lambda f, b: shutil.copytree(CAMPAIGN, f / "out"),
)
probe(
    "pipeline-out-is-data",
    6,
    ("estimate", "pipeline", "--data", "camp", "--out", "camp"),
    "refuse",
    "camp",
    lambda f, b: shutil.copytree(CAMPAIGN, f / "camp"),
)
probe(
    "pipeline-out-inside-data",
    6,
    ("estimate", "pipeline", "--data", "camp", "--out", "camp/est"),
    "refuse",
    "camp",
    lambda f, b: shutil.copytree(CAMPAIGN, f / "camp"),
)
probe(
    "diagnose-out-holds-record",
    6,
    (*DIAG, "--record", "out/diagnosis.json", "--out", "out"),
    "refuse",
    "diagnosis.json",
    all_of(write_file("out/diagnosis.json", RECORD.read_bytes()), cal()),
)
probe(
    "diagnose-out-holds-calibration",
    6,
    ("diagnose", "--record", "rec.csv", "--calibration", "out/diagnosis.json", "--out", "out"),
    "refuse",
    "diagnosis.json",
    all_of(copy("rec.csv"), write_file("out/diagnosis.json", CALIBRATION)),
)
probe(
    "cranking-battery-in-out",
    6,
    (
        "estimate",
        "cranking",
        "--battery",
        "out/parameters.json",
        "--data",
        "rec.csv",
        "--out",
        "out",
    ),
    "refuse",
    "parameters.json",
    all_of(copy("rec.csv"), write_file("out/parameters.json", CALIBRATION)),
)
probe(
    "estimate-start-in-out",
    6,
    (*EST, "--data", "rec.csv", "--start", "out/parameters.json", "--out", "out"),
    "refuse",
    "parameters.json",
    all_of(copy("rec.csv"), write_file("out/parameters.json", '{"Battery": {"R_00": 0.006}}')),
)
probe(
    "orchestrator-plot-is-input",
    6,
    (*ORCH, "--stop", "0.01", "--input", "in.csv", "--plot", "in.csv", "--overwrite"),
    "refuse",
    "in.csv",
    write_file("in.csv", "time\n0\n1\n"),
    program="orchestrator",
)
probe(
    "orchestrator-out-is-model",
    6,
    ("run", "m.ssp", "--stop", "0.01", "--out", "m.ssp", "--overwrite"),
    "refuse",
    "m.ssp",
    lambda f, b: shutil.copy(b / "Model2.ssp", f / "m.ssp"),
    program="orchestrator",
)
probe(
    "orchestrator-out-link-to-input",
    6,
    (*ORCH, "--stop", "0.01", "--input", "in.csv", "--out", "link.csv", "--overwrite"),
    "refuse",
    "--input",
    all_of(write_file("in.csv", "time\n0\n1\n"), symlink("link.csv", "in.csv")),
    program="orchestrator",
)
probe(
    "simulate-compare-in-out",
    6,
    ("simulate", "--compare", "out/result.csv", "--out", "out"),
    "refuse",
    "result.csv",
    all_of(copy("out/result.csv"), write_file("out/summary.json", '{"command": "crank simulate"}')),
)
probe(
    "simulate-ssp-in-out",
    6,
    ("simulate", "--duration", "0.05", "--ssp", "out/result.png", "--out", "out"),
    "refuse",
    "result.png",
    all_of(
        lambda f, b: (f / "out").mkdir() or shutil.copy(b / "Model2.ssp", f / "out/result.png"),
        write_file("out/summary.json", '{"command": "crank simulate"}'),
    ),
)
probe(
    "fleet-out-is-records",
    6,
    ("diagnose", "--records", "fleet", "--calibration", "cal.json", "--out", "fleet"),
    "refuse",
    "fleet",
    all_of(copy("fleet/a.csv"), cal()),
)
probe(
    "estimate-out-is-record-file",
    6,
    (*EST, "--data", "rec.csv", "--out", "rec.csv"),
    "refuse",
    "rec.csv",
    copy("rec.csv"),
)
probe(
    "summary-strict-json-tiny-soc",
    6,
    ("simulate", "--soc", "0.001", "--duration", "0.2", "--out", "out"),
    "either",
    "battery empty",
    check=json_outputs_strict,
)

# 7 -- unbounded work
for pid, argv, names, setup in (
    ("fifo-calibration", (*DIAG[:-1], "c.json", "--record", "rec.csv", "--out", "out"),
     "c.json", all_of(copy("rec.csv"), fifo("c.json"))),
    ("fifo-truth", ("campaign", "--truth", "t.json", "--out", "out"), "t.json", fifo("t.json")),
    ("fifo-start", (*EST, "--data", "rec.csv", "--start", "s.json", "--out", "out"), "s.json",
     all_of(copy("rec.csv"), fifo("s.json"))),
    ("fifo-compare", ("simulate", "--compare", "r.csv", "--out", "out"), "r.csv", fifo("r.csv")),
    ("fifo-battery", ("estimate", "cranking", "--battery", "b.json", "--data", "rec.csv",
                      "--out", "out"), "b.json", all_of(copy("rec.csv"), fifo("b.json"))),
    ("fifo-ssp", ("simulate", "--ssp", "m.ssp", "--out", "out"), "m.ssp", fifo("m.ssp")),
    ("fifo-fleet-manifest", ("diagnose", "--records", "m.csv", "--calibration", "cal.json",
                             "--out", "out"), "m.csv", all_of(fifo("m.csv"), cal())),
    ("fifo-record-mat", ("simulate", "--compare", "r.mat", "--out", "out"), "r.mat",
     fifo("r.mat")),
    ("fifo-dbc", ("diagnose", "--record", "rec.csv", "--dbc", "x.dbc", "--calibration",
                  "cal.json", "--out", "out"), "x.dbc",
     all_of(copy("rec.csv"), fifo("x.dbc"), cal())),
    ("dev-zero-params", (*SIM, "--params", "p.json", "--out", "out"), "p.json",
     symlink("p.json", "/dev/zero")),
    ("dev-urandom-ssp", ("simulate", "--ssp", "u.ssp", "--out", "out"), "u.ssp",
     symlink("u.ssp", "/dev/urandom")),
    ("dev-zero-calibration", (*DIAG[:-1], "c.json", "--record", "rec.csv", "--out", "out"),
     "c.json", all_of(copy("rec.csv"), symlink("c.json", "/dev/zero"))),
):  # fmt: skip
    # a DBC is read only for a CAN log: with a CSV record the FIFO is never opened
    expect, timeout = ("either", 150) if pid == "fifo-dbc" else ("refuse", 40)
    probe(pid, 7, argv, expect, names, setup, timeout=timeout)
probe(
    "fifo-orchestrator-input",
    7,
    (*ORCH, "--stop", "0.01", "--input", "in.csv"),
    "refuse",
    "in.csv",
    fifo("in.csv"),
    program="orchestrator",
    timeout=40,
)
probe(
    "fifo-orchestrator-model",
    7,
    ("run", "m.ssp", "--stop", "0.01"),
    "refuse",
    "m.ssp",
    fifo("m.ssp"),
    program="orchestrator",
    timeout=40,
)
for pid, opt, value, expect, timeout in (
    # a huge --max-crank is legitimate: a crank ends by ignition or an empty battery
    ("campaign-max-crank-huge", "--max-crank", "1e9", "either", 120),
    ("campaign-max-per-temperature-huge", "--max-per-temperature", "1000000", "refuse", 60),
    ("campaign-sample-rate-huge", "--sample-rate", "1e9", "refuse", 60),
    ("campaign-dwell-huge", "--dwell", "1e9", "refuse", 60),
    # no drain: 40 starts (the default --max-per-temperature) of about 1.5 s each
    ("campaign-drain-zero", "--drain", "0", "either", 400),
    ("campaign-drain-tiny", "--drain", "1e-9", "either", 400),
):
    probe(
        pid,
        7,
        ("campaign", "--temperatures=20", "--jobs", "1", opt, value, "--out", "out"),
        expect,
        opt,
        timeout=timeout,
    )
probe(
    "orchestrator-stop-1e6",
    7,
    (*ORCH, "--stop", "1e6"),
    "refuse",
    "--stop",
    program="orchestrator",
    timeout=60,
)
probe(
    "orchestrator-step-1e-7",
    7,
    (*ORCH, "--stop", "3", "--step", "1e-7"),
    "refuse",
    "--step",
    program="orchestrator",
    timeout=60,
)
probe(
    "orchestrator-adaptive-tolerance-tiny",
    7,
    (*ORCH, "--stop", "1", "--adaptive", "--tolerance", "1e-300"),
    "either",
    "--tolerance",
    program="orchestrator",
    timeout=60,
)
probe(
    "orchestrator-inner-h_max-tiny",
    7,
    (*ORCH, "--stop", "1", "--param", "Battery.h_max=1e-12"),
    "either",
    "integration failed",
    program="orchestrator",
    timeout=60,
)
probe(
    "simulate-rtol-tiny",
    7,
    (*SIM, "--params", "p.json", "--out", "out"),
    "either",
    "rtol",
    params({"Battery": {"rtol": 1e-300}, "Engine2": {"rtol": 1e-300}}),
    check=agrees_with_reference,
    timeout=60,
)
probe(
    "simulate-dtheta-max-tiny",
    7,
    (*SIM, "--params", "p.json", "--out", "out"),
    "either",
    "integration failed",
    params({"Engine2": {"dtheta_max": 1e-12}}),
    check=agrees_with_reference,
    timeout=60,
)
probe(
    "diagnose-forecast-1000-temperatures",
    7,
    (*DIAG, "--record", "rec.csv", "--out", "out", "--forecast-temperatures",
     ",".join(str(-20 - i * 0.01) for i in range(1000)).replace("-", "=-", 1)),
    "refuse",
    "--forecast-temperatures",
    all_of(copy("rec.csv"), cal()),
    timeout=60,
)  # fmt: skip
probe(
    "campaign-1000-temperatures",
    7,
    ("campaign", "--temperatures=" + ",".join(str(i * 0.01) for i in range(1000)), "--out", "o"),
    "refuse",
    "--temperatures",
    timeout=60,
)
for pid, argv, names in (
    ("workers-zero", (*EST[:-1], "0", "--data", "rec.csv", "--out", "out"), "--workers"),
    ("workers-negative", (*DIAG[:3], "--workers", "-1", *DIAG[5:], "--record", "rec.csv",
                          "--out", "out"), "--workers"),
    ("jobs-zero", ("campaign", "--jobs", "0", "--out", "out"), "--jobs"),
    ("starts-zero", (*EST[:5], "0", *EST[6:], "--data", "rec.csv", "--out", "out"), "--starts"),
    ("max-nfev-zero", (*EST[:7], "0", *EST[8:], "--data", "rec.csv", "--out", "out"),
     "--max-nfev"),
    ("budget-negative", (*EST, "--budget-s", "-5", "--data", "rec.csv", "--out", "out"),
     "--budget-s"),
):  # fmt: skip
    probe(pid, 7, argv, "refuse", names, all_of(copy("rec.csv"), cal()), timeout=60)
probe(
    "scheduler-unreachable",
    7,
    (*EST[:-2], "--scheduler", "tcp://127.0.0.1:9", "--data", "rec.csv", "--out", "out"),
    "refuse",
    "127.0.0.1:9",
    copy("rec.csv"),
    timeout=90,
)
probe(
    "data-folder-of-2000-files",
    7,
    (*EST, "--data", "recs", "--out", "out"),
    "refuse",
    "recs",
    lambda f, b: (
        [
            (f / "recs").mkdir(exist_ok=True) or (f / "recs" / f"r{i:04d}.csv").write_text("x\n")
            for i in range(2000)
        ]
        and None
    ),
    timeout=90,
)

# 8 -- SIGTERM / SIGHUP / SIGINT end the whole run
for pid, argv, on, sig, setup in (
    ("sigterm-campaign-jobs2", ("campaign", "--temperatures=20,0,-10", "--jobs", "2", "--out",
                                "out"), r"^campaign: .* start 1: ", signal.SIGTERM, None),
    ("sighup-campaign-jobs2", ("campaign", "--temperatures=20,0,-10", "--jobs", "2", "--out",
                               "out"), r"^campaign: .* start 1: ", signal.SIGHUP, None),
    ("sigterm-fleet-workers2", ("diagnose", "--records", "fleet", "--calibration", "cal.json",
                                "--workers", "2", "--samples", "0", "--out", "out"),
     r"diagnose", signal.SIGTERM, all_of(copy("fleet/a.csv"), copy("fleet/b.csv", REC_M10),
                                         copy("fleet/c.csv", REC_P35), cal())),
    ("sigint-fleet-workers2", ("diagnose", "--records", "fleet", "--calibration", "cal.json",
                               "--workers", "2", "--samples", "0", "--out", "out"),
     r"diagnose", signal.SIGINT, all_of(copy("fleet/a.csv"), copy("fleet/b.csv", REC_M10),
                                        copy("fleet/c.csv", REC_P35), cal())),
    ("sigterm-cranking-workers2", ("estimate", "cranking", "--battery", "b.json", "--data",
                                   "rec.csv", "--workers", "2", "--starts", "2", "--out", "out"),
     r"rec", signal.SIGTERM, all_of(copy("rec.csv"), write_file("b.json", json.dumps(
         {"Battery": json.loads((ROOT / "fmus/parameters/physical_defaults.json").read_text())[
             "Battery"]})))),
    ("sigterm-pipeline", ("estimate", "pipeline", "--data", "camp", "--workers", "2", "--out",
                          "out"), r"estimate battery", signal.SIGTERM,
     lambda f, b: shutil.copytree(CAMPAIGN, f / "camp")),
    ("sigterm-orchestrator", ("run", "{built}/Model2.ssp", "--stop", "60"), r".", signal.SIGTERM,
     None),
    ("sighup-simulate", ("simulate", "--duration", "30", "--out", "out"), r"^simulate Model2: ",
     signal.SIGHUP, None),
    ("sigterm-dask-local", (*EST[:-2], "--workers", "2", "--scheduler", "local", "--data",
                            "rec.csv", "--out", "out"), r"rec: ", signal.SIGTERM, copy("rec.csv")),
):  # fmt: skip
    prog = "orchestrator" if pid == "sigterm-orchestrator" else "crank"
    probe(pid, 8, argv, "signal", "", setup, prog, 200.0, signal_on=on, signum=sig)

# 9 -- unclear refusals (and inputs that must be taken)
probe("record-header-only", 9, (*EST, "--data", "r.csv", "--out", "out"), "refuse", "r.csv",
      write_file("r.csv", "time [s],I [A],U_b [V],speed [rpm]\n"))  # fmt: skip
probe("record-empty-file", 9, (*EST, "--data", "r.csv", "--out", "out"), "refuse", "r.csv",
      write_file("r.csv", b""))  # fmt: skip
probe("record-metadata-only", 9, (*EST, "--data", "r.csv", "--out", "out"), "refuse", "r.csv",
      write_file("r.csv", "# T_amb [K]: 253.15\n# SOC_0: 1.0\n"))  # fmt: skip
probe(
    "record-nan-speed",
    9,
    ("simulate", "--compare", "r.csv", "--out", "out"),
    "refuse",
    "r.csv",
    rows_edited("r.csv", lambda c: [*c[:3], float("nan") if c[0] == 0.5 else c[3]]),
)
probe(
    "record-nan-value",
    9,
    (*EST, "--data", "r.csv", "--out", "out"),
    "refuse",
    "r.csv",
    rows_edited("r.csv", lambda c: [*c[:2], float("nan") if c[0] == 0.6 else c[2], c[3]]),
)
probe(
    "record-text-cell",
    9,
    (*DIAG, "--record", "r.csv", "--out", "out"),
    "refuse",
    "r.csv",
    all_of(text_record("r.csv", lambda t: t.replace("\n0.7,", "\nabc,", 1)), cal()),
)
probe(
    "record-utf8-bom",
    9,
    ("simulate", "--compare", "r.csv", "--duration", "0.3", "--out", "out"),
    "ok",
    "",
    write_file("r.csv", b"\xef\xbb\xbf" + RECORD.read_bytes()),
)
probe(
    "record-crlf",
    9,
    ("simulate", "--compare", "r.csv", "--duration", "0.3", "--out", "out"),
    "ok",
    "",
    text_record("r.csv", lambda t: t.replace("\n", "\r\n")),
)
probe(
    "record-semicolons",
    9,
    ("simulate", "--compare", "r.csv", "--duration", "0.3", "--out", "out"),
    "ok",
    "",
    text_record(
        "r.csv",
        lambda t: "\n".join(
            line if line.startswith("#") else line.replace(",", ";") for line in t.splitlines()
        ),
    ),
)
probe(
    "record-three-rows",
    9,
    (*EST, "--data", "r.csv", "--out", "out"),
    "refuse",
    "r.csv",
    rows_edited("r.csv", lambda c: c if c[0] < 0.003 else None),
)
probe(
    "mat-v73-hdf5",
    9,
    ("simulate", "--compare", "r.mat", "--out", "out"),
    "refuse",
    "r.mat",
    write_file("r.mat", b"MATLAB 7.3 MAT-file" + bytes(109) + b"\x89HDF\r\n\x1a\n" + bytes(512)),
)
probe("record-xlsx", 9, (*EST, "--data", "r.xlsx", "--out", "out"), "refuse", "r.xlsx",
      write_file("r.xlsx", b"PK\x03\x04" + bytes(200)))  # fmt: skip
for pid, content, names in (
    ("params-top-level-list", "[1, 2]", "p.json"),
    ("params-string-value", '{"Battery": {"R_00": "0.006"}}', "R_00"),
    ("params-typo-variable", '{"Battery": {"R00": 0.006}}', "R00"),
    ("params-typo-fmu", '{"Batery": {"R_00": 0.006}}', "Batery"),
    ("params-null-value", '{"Battery": {"R_00": null}}', "R_00"),
    ("params-bool-for-real", '{"Battery": {"R_00": true}}', "R_00"),
    ("params-empty-file", "", "p.json"),
    ("params-trailing-comma", '{"Battery": {"R_00": 0.006,}}', "p.json"),
    ("params-integer-real", '{"Engine2": {"n_cyl": 5.5}}', "n_cyl"),
    ("params-nan-literal", '{"Battery": {"R_00": NaN}}', "R_00"),
):
    probe(pid, 9, (*SIM, "--params", "p.json", "--out", "out"), "refuse", names,
          write_file("p.json", content))  # fmt: skip
probe("calibration-is-record", 9, (*DIAG, "--record", "rec.csv", "--out", "out"), "refuse",
      "cal.json", all_of(copy("rec.csv"), copy("cal.json")))  # fmt: skip
probe("calibration-is-diagnosis", 9, (*DIAG, "--record", "rec.csv", "--out", "out"), "refuse",
      "cal.json", all_of(copy("rec.csv"), write_file("cal.json", json.dumps(
          {"tool": "crank diagnose", "estimates": {}}))))  # fmt: skip
probe("ssp-is-fmu", 9, ("simulate", "--duration", "0.05", "--ssp", "{built}/fmus/Engine2.fmu",
                        "--out", "out"), "refuse", "Engine2.fmu")  # fmt: skip
probe("ssp-missing", 9, ("simulate", "--ssp", "nope.ssp", "--out", "out"), "refuse", "nope.ssp")
probe("orchestrator-missing-model", 9, ("run", "nope.ssp"), "refuse", "nope.ssp",
      program="orchestrator")  # fmt: skip
probe("orchestrator-param-malformed", 9, (*ORCH, "--param", "Battery.R_00"), "refuse",
      "Battery.R_00", program="orchestrator")  # fmt: skip
probe("orchestrator-param-unknown", 9, (*ORCH, "--stop", "0.01", "--param", "Battery.foo=1"),
      "refuse", "foo", program="orchestrator")  # fmt: skip
probe("orchestrator-record-unknown", 9, (*ORCH, "--stop", "0.01", "--record", "Engine2.nope"),
      "refuse", "nope", program="orchestrator")  # fmt: skip
probe("orchestrator-input-no-time", 9, (*ORCH, "--stop", "0.01", "--input", "in.csv"), "refuse",
      "in.csv", write_file("in.csv", "a,b\n0,1\n"), program="orchestrator")  # fmt: skip
probe("orchestrator-input-time-backwards", 9, (*ORCH, "--stop", "0.01", "--input", "in.csv"),
      "refuse", "in.csv", write_file("in.csv", "time,Battery.I\n1,0\n0,0\n"),
      program="orchestrator")  # fmt: skip
probe("orchestrator-step-negative", 9, (*ORCH, "--step", "-0.001"), "refuse", "--step",
      program="orchestrator")  # fmt: skip
probe("orchestrator-stop-before-start", 9, (*ORCH, "--start", "1", "--stop", "0.5"), "refuse",
      "--stop", program="orchestrator")  # fmt: skip
for pid, opt, value in (
    ("simulate-temperature-nan", "--temperature", "nan"),
    ("simulate-soc-inf", "--soc", "inf"),
    ("simulate-duration-negative", "--duration", "-1"),
    ("simulate-step-zero", "--step", "0"),
    ("simulate-step-negative", "--step", "-0.001"),
):
    probe(pid, 9, ("simulate", opt, value, "--out", "out"), "refuse", opt)
for pid, opt, value in (
    ("campaign-temperatures-text", "--temperatures", "abc"),
    ("campaign-noise-negative", "--noise", "-1"),
    ("campaign-adc-bits-100", "--adc-bits", "100"),
    ("campaign-sample-rate-zero", "--sample-rate", "0"),
    ("campaign-spread-count", "--compression-spread", "=0.01,0.02"),
    ("campaign-seed-negative", "--seed", "-1"),
):
    probe(pid, 9, ("campaign", opt, value, "--out", "out"), "refuse", opt)
for pid, extra, names in (
    ("verify-share-1.5", ("--verify-share", "1.5"), "--verify-share"),
    ("free-unknown", ("--free", "Battery.nope"), "nope"),
    ("free-wrong-stage", ("--free", "Engine2.J"), "Engine2.J"),
):
    probe(pid, 9, (*EST, "--data", "rec.csv", *extra, "--out", "out"), "refuse", names,
          copy("rec.csv"))  # fmt: skip
probe("cranking-battery-missing", 9, ("estimate", "cranking", "--battery", "nope.json", "--data",
      "rec.csv", "--out", "out"), "refuse", "nope.json", copy("rec.csv"))  # fmt: skip
probe("cranking-outputs-torque", 9, ("estimate", "cranking", "--battery", "b.json", "--outputs",
      "torque", "--data", "rec.csv", "--out", "out"), "refuse", "torque",
      all_of(copy("rec.csv"), write_file("b.json", "{}")))  # fmt: skip
probe(
    "checkpoint-run-json-truncated",
    9,
    (*EST, "--data", "rec.csv", "--out", "out"),
    "either",
    "run.json",
    all_of(copy("rec.csv"), write_file("out/checkpoints/run.json", '{"options": {"max_n')),
    check=files_written("out/parameters.json"),
)
probe(
    "campaign-manifest-truncated",
    9,
    (*CAMP1, "--out", "out"),
    "either",
    "",
    all_of(copy("out/crank_+20C_01.csv"), write_file("out/manifest.json", '{"options": {')),
)
probe("fleet-manifest-missing-column", 9, ("diagnose", "--records", "m.csv", "--calibration",
      "cal.json", "--out", "out"), "refuse", "m.csv",
      all_of(write_file("m.csv", "vehicle,time\nT1,2026-01-01\n"), cal()))  # fmt: skip
probe("dbc-empty", 9, ("diagnose", "--record", "rec.csv", "--dbc", "x.dbc", "--calibration",
      "cal.json", "--out", "out"), "either", "x.dbc",
      all_of(copy("rec.csv"), write_file("x.dbc", ""), cal()), check=plausible_diagnosis,
      timeout=150)  # fmt: skip
probe("asc-empty", 9, (*DIAG, "--record", "t.asc", "--out", "out"), "refuse", "t.asc",
      all_of(write_file("t.asc", ""), cal()))  # fmt: skip
probe("blf-garbage", 9, (*DIAG, "--record", "t.blf", "--out", "out"), "refuse", "t.blf",
      all_of(write_file("t.blf", b"LOGG" + bytes(300)), cal()))  # fmt: skip
probe("build-only-unknown", 9, ("--only", "Nope", "--out", "b"), "refuse", "Nope",
      program="build_fmus.py")  # fmt: skip
probe("build-out-proc", 9, ("--out", "/proc/x", "--only", "Battery"), "refuse", "/proc/x",
      program="build_fmus.py")  # fmt: skip
probe("data-empty-folder", 9, (*EST, "--data", "recs", "--out", "out"), "refuse", "recs",
      make_dir("recs"))  # fmt: skip
probe("data-folder-of-txt", 9, (*EST, "--data", "recs", "--out", "out"), "refuse", "recs",
      write_file("recs/notes.txt", "hi\n"))  # fmt: skip
probe(
    "ssp-missing-fmu-resource",
    9,
    ("simulate", "--duration", "0.05", "--ssp", "edited.ssp", "--out", "out"),
    "refuse",
    "Engine9.fmu",
    edited_system("resources/Engine2.fmu", "resources/Engine9.fmu"),
)
probe(
    "ssp-connection-unknown-variable",
    9,
    ("simulate", "--duration", "0.05", "--ssp", "edited.ssp", "--out", "out"),
    "refuse",
    "T_nope",
    edited_system('endConnector="T_em"', 'endConnector="T_nope"'),
)
probe(
    "record-time-offset-100s",
    9,
    ("simulate", "--compare", "r.csv", "--out", "out"),
    "ok",
    "",
    rows_edited("r.csv", lambda c: [c[0] + 100.0, *c[1:]]),
)

# 11 -- disk full: the write fails (EFBIG under RLIMIT_FSIZE, as ENOSPC on a full disk)
for pid, argv, setup, prog, size in (
    ("disk-full-simulate", ("simulate", "--duration", "10", "--out", "out"), None, "crank",
     800_000),
    ("disk-full-campaign", (*CAMP1, "--out", "out"), None, "crank", 50_000),
    ("disk-full-estimate", (*EST, "--data", "rec.csv", "--out", "out"), copy("rec.csv"),
     "crank", 20_000),
    ("disk-full-diagnose", (*DIAG, "--record", "rec.csv", "--out", "out"),
     all_of(copy("rec.csv"), cal()), "crank", 64_000),
    ("disk-full-fleet", ("diagnose", "--records", "fleet", "--calibration", "cal.json",
                         "--samples", "0", "--workers", "1", "--out", "out"),
     all_of(copy("fleet/a.csv"), cal()), "crank", 64_000),
    ("disk-full-orchestrator", (*ORCH, "--stop", "8", "--out", "out/r.csv"), make_dir("out"),
     "orchestrator", 800_000),
    ("disk-full-build", ("--out", "out", "--only", "Battery"), None, "build_fmus.py", 64_000),
):  # fmt: skip
    absent = ("out/r.csv",) if prog == "orchestrator" else ("out",)
    probe(pid, 11, argv, "refuse", "", setup, prog, 240.0, fsize=size, absent=absent)


# --------------------------------------------------------------------------------------------
# Round 4 (24 Dec 2026): new instances of the same classes, after the sustained-gain step
# criterion (docs/step-check.md), Dask's quiet SIGTERM, the campaign's option names and the
# fleet's --out checks.  Run them alone with ``--only '^r4-'``.

# 1 -- the step criterion near its limits and at other operating points, masters and steps
for pid, extra, section, values in (
    ("r4-starter2-kappa-1e-5", (), "StarterMotor2", {"kappa_em": 1e-5}),
    ("r4-starter2-R_em-max", (), "StarterMotor2", {"R_em": 10.0}),
    ("r4-starter2-Kg-1", (), "StarterMotor2", {"K_g": 1.0}),
    ("r4-starter2-friction-100", (), "StarterMotor2", {"T_fric_em": 100.0}),
    ("r4-starter2-omega_s-max", (), "StarterMotor2", {"omega_s": 100.0}),
    ("r4-engine2-J-0.045", (), "Engine2", {"J": 0.045}),
    ("r4-engine2-J-0.06", (), "Engine2", {"J": 0.06}),
    ("r4-engine2-J-0.2-step-2ms", ("--step", "0.002"), "Engine2", {"J": 0.2}),
    ("r4-engine2-J-0.1-hot", ("--temperature", "40"), "Engine2", {"J": 0.1}),
    ("r4-engine2-J-0.1-jacobi", ("--master", "jacobi"), "Engine2", {"J": 0.1}),
    ("r4-engine2-J-0.1-extrapolation0", ("--extrapolation", "0"), "Engine2", {"J": 0.1}),
    ("r4-starter1-R_em-1e-5", ("--model", "1"), "StarterMotor1", {"R_em": 1e-5}),
    ("r4-starter1-kappa-0.5", ("--model", "1"), "StarterMotor1", {"kappa_em": 0.5}),
    ("r4-starter1-Lem-max", ("--model", "1"), "StarterMotor1", {"L_em": 1.0}),
    ("r4-engine1-J-0.03", ("--model", "1"), "Engine1", {"J_e": 0.03}),
):
    argv = list(SIM)
    if "--temperature" in extra:  # replaces the -20 °C of SIM
        argv[argv.index("--temperature") + 1] = extra[extra.index("--temperature") + 1]
        extra = ()
    probe(
        pid,
        1,
        (*argv, *extra, "--params", "p.json", "--out", "out"),
        "either",
        "--step",
        params({section: values}),
        check=agrees_with_reference,
        timeout=150,
    )

# 2 -- every simulating command applies the new criterion
probe(
    "r4-campaign-cosim-light-engine",
    2,
    (*CAMP1, "--simulator", "cosim", "--truth", "p.json", "--out", "out"),
    "either",
    "--cosim-step",
    params({"Engine2": {"J": 0.04}}),
    check=campaign_agrees_with_reference,
    timeout=200,
)
probe(
    "r4-diagnose-calibration-kappa-0.03",
    2,
    (*DIAG, "--record", "rec.csv", "--out", "out"),
    "either",
    "calibration",
    all_of(
        copy("rec.csv"), cal(merged(json.loads(CALIBRATION), {"StarterMotor2": {"kappa_em": 0.03}}))
    ),
    check=plausible_diagnosis,
    timeout=150,
)
probe(
    "r4-compare-light-engine",
    2,
    ("simulate", "--compare", "rec.csv", "--params", "p.json", "--out", "out"),
    "refuse",
    "--step",
    all_of(copy("rec.csv"), params({"Engine2": {"J": 0.03}})),
)

# 7 -- unbounded work, other options
for pid, argv, names, prog in (
    ("r4-simulate-step-1e-9", ("simulate", "--step", "1e-9", "--out", "out"), "--step", "crank"),
    ("r4-orchestrator-stop-1e9", (*ORCH, "--stop", "1e9"), "--stop", "orchestrator"),
    ("r4-campaign-starts-5000", (*CAMP1[:2], "--max-per-temperature", "5000", "--out", "out"),
     "--max-per-temperature 5000", "crank"),
    ("r4-campaign-temperatures-51",
     ("campaign", "--temperatures=" + ",".join(str(t) for t in range(-30, 21)), "--out", "out"),
     "--temperatures: 51 given", "crank"),
    ("r4-diagnose-samples-5000", ("diagnose", "--samples", "5000", "--calibration", "cal.json",
                                  "--record", "rec.csv", "--out", "out"), "--samples", "crank"),
):  # fmt: skip
    setup = all_of(copy("rec.csv"), cal()) if "diagnose" in argv else None
    probe(pid, 7, argv, "refuse", names, setup, prog, 60.0, absent=("out",))

# 8 -- signals to the Dask runs
FLEET3 = all_of(copy("fleet/a.csv"), copy("fleet/b.csv", REC_M10), cal())
for pid, argv, on, sig, setup in (
    ("r4-sigterm-fleet-dask-local", ("diagnose", "--records", "fleet", "--calibration",
     "cal.json", "--workers", "2", "--scheduler", "local", "--samples", "0", "--out", "out"),
     r"diagnose", signal.SIGTERM, FLEET3),
    ("r4-sighup-estimate-dask-local", (*EST[:-2], "--workers", "2", "--scheduler", "local",
     "--data", "rec.csv", "--out", "out"), r"rec: ", signal.SIGHUP, copy("rec.csv")),
    ("r4-sigint-estimate-dask-local", (*EST[:-2], "--workers", "2", "--scheduler", "local",
     "--data", "rec.csv", "--out", "out"), r"rec: ", signal.SIGINT, copy("rec.csv")),
):  # fmt: skip
    probe(pid, 8, argv, "signal", "", setup, "crank", 200.0, signal_on=on, signum=sig)

# 6 -- outputs in or around inputs
for pid, argv, names, setup in (
    ("r4-fleet-out-is-records", ("diagnose", "--records", "fleet", "--calibration", "cal.json",
     "--out", "fleet"), "--records", FLEET3),
    ("r4-fleet-out-in-glob-folder", ("diagnose", "--records", "fleet/*.csv", "--calibration",
     "cal.json", "--out", "fleet/x"), "fleet", FLEET3),
    ("r4-campaign-out-is-truth-folder", ("campaign", "--truth", "t/p.json", "--out", "t"),
     "--truth", params({"Engine2": {"J": 5.0}}, "t/p.json")),
    ("r4-estimate-out-is-data-folder", ("estimate", "pipeline", "--data", "camp", "--out",
     "camp"), "camp", lambda f, b: shutil.copytree(CAMPAIGN, f / "camp")),
):  # fmt: skip
    probe(pid, 6, argv, "refuse", names, setup, timeout=60.0)

# 9 -- refusals naming the option typed
for pid, extra, names in (
    ("r4-campaign-bus-period-0.2", ("--sensors", "on-board", "--bus-period", "0.2"),
     "--bus-period 0.2"),
    ("r4-campaign-bus-period-below-sample", ("--sensors", "on-board", "--bus-period", "0.001",
     "--sample-rate", "100"), "--sample-rate"),
    ("r4-campaign-spread-cosim", ("--compression-spread=0.01,0,0,0,0", "--simulator", "cosim"),
     "--compression-spread"),
    ("r4-campaign-pybamm-cosim", ("--battery", "pybamm", "--simulator", "cosim"), "--battery"),
    ("r4-campaign-temperature-repeated", ("--temperatures=5,5",), "--temperatures"),
    ("r4-campaign-dwell-long", ("--dwell", "5"), "--dwell 5"),
):  # fmt: skip
    probe(pid, 9, ("campaign", *extra, "--out", "out"), "refuse", names, absent=("out",))

# --------------------------------------------------------------------------------------------
# Round 5: what came since round 4 -- FMI 3.0 FMUs through `python -m orchestrator`, the fleet
# options of `crank diagnose --records`, on-board CAN / MDF logs, --structure, --starts and
# --budget-s

F3 = "{built}/fmi3/Model2.ssp"
F3_BATTERY = "{built}/fmi3/fmus/Battery.fmu"
FLEET2 = all_of(copy("fleet/a.csv"), copy("fleet/b.csv", REC_M10), cal())
FLEET = ("diagnose", "--records", "fleet", "--calibration", "cal.json", "--samples", "0")


def fmi3_built(name: str, transform: Callable[[bytes], bytes | None], member: str) -> Setup:
    """The FMI 3.0 build's ``name`` (under build/fmi3/) with one zip member transformed
    (None: left out), saved under its own file name."""

    def setup(folder: Path, built: Path) -> None:
        src = built / "fmi3" / name
        _rewrite_member(src, folder / src.name, member, transform)

    return setup


def truncated(name: str, src: str, share: float = 0.5) -> Setup:
    """``src`` (under the build folder) cut to ``share`` of its bytes, as ``name``."""

    def setup(folder: Path, built: Path) -> None:
        data = (built / src).read_bytes()
        (folder / name).write_bytes(data[: int(len(data) * share)])

    return setup


def candump(name: str, **frames: float) -> Setup:
    """A candump log of one J1939 crank (tests/j1939_frames.py) and the calibration."""

    def setup(folder: Path, built: Path) -> None:
        from j1939_frames import crank_frames, write_candump

        write_candump(folder / name, crank_frames(**frames))
        (folder / "cal.json").write_text(CALIBRATION)

    return setup


def mdf_speed(name: str, cut: float | None = None) -> Setup:
    """An MDF 4 log with an engine speed and an ambient temperature (cut to ``cut`` of its
    bytes if given) and the calibration."""

    def setup(folder: Path, built: Path) -> None:
        import numpy as np
        from asammdf import MDF, Signal

        t = np.arange(0.0, 8.0, 0.01)
        rpm = np.where((t > 3.0) & (t < 4.5), 150.0, np.where(t >= 4.5, 700.0, 0.0))
        mdf = MDF(version="4.10")
        ambient = Signal(np.full(t.size, -10.0), t, name="AmbientAirTemp", unit="degC")
        mdf.append([Signal(rpm, t, name="EngSpeed", unit="rpm"), ambient])
        mdf.save(folder / name, overwrite=True)
        if cut is not None:
            data = (folder / name).read_bytes()
            (folder / name).write_bytes(data[: int(len(data) * cut)])
        (folder / "cal.json").write_text(CALIBRATION)

    return setup


def record_as_mat(name: str, src: Path = RECORD) -> Setup:
    """A bundled record saved as MATLAB .mat (the same samples as the CSV)."""

    def setup(folder: Path, built: Path) -> None:
        sys.path.insert(0, str(ROOT))
        from estimation.formats import load_record, save_record

        record = load_record(src)
        record.meta.extra["vehicle"] = "Tmat"
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        save_record(record, path)

    return setup


def journal_damaged(folder: Path, built: Path) -> None:
    """A finished fleet batch of one unreadable record, its journal's line then garbled."""
    (folder / "fleet").mkdir()
    (folder / "fleet" / "x.csv").write_text("not a record\n")
    (folder / "cal.json").write_text(CALIBRATION)
    subprocess.run([_python(), "-m", "crank", *FLEET, "--workers", "1", "--out", "out"],
                   cwd=folder, capture_output=True, check=True, timeout=120)  # fmt: skip
    copy("fleet/a.csv")(folder, built)
    journal = folder / "out" / "diagnoses.jsonl"
    journal.write_text("{not json at all\n" + journal.read_text())


# FMI 3.0 FMUs and systems through `python -m orchestrator run`
for pid, argv, names, setup in (
    ("r5-fmi3-param-negative", (F3, "--stop", "0.05", "--param", "Battery.R_00=-1"), "R_00",
     None),
    ("r5-fmi3-param-nan", (F3, "--stop", "0.05", "--param", "Battery.R_00=nan"), "R_00", None),
    ("r5-fmi3-param-inf", (F3, "--stop", "0.05", "--param", "Engine2.J=inf"), "J", None),
    ("r5-fmi3-param-int-fraction", (F3, "--stop", "0.05", "--param", "Engine2.n_cyl=5.5"),
     "n_cyl", None),
    ("r5-fmi3-param-int32-overflow", (F3, "--stop", "0.05", "--param",
     "Engine2.n_cyl=99999999999"), "n_cyl", None),
    ("r5-fmi3-param-n-cyl-zero", (F3, "--stop", "0.05", "--param", "Engine2.n_cyl=0"), "n_cyl",
     None),
    ("r5-fmi3-param-unknown", (F3, "--stop", "0.05", "--param", "Battery.nope=1"), "nope",
     None),
    ("r5-fmi3-param-output", (F3, "--stop", "0.05", "--param", "Battery.U_b=12"), "U_b", None),
    ("r5-fmi3-record-unknown", (F3, "--stop", "0.05", "--record", "Engine2.nope"), "nope",
     None),
    ("r5-fmi3-stop-1e12", (F3, "--stop", "1e12"), "--stop", None),
    ("r5-fmi3-step-1e-15", (F3, "--stop", "0.05", "--step", "1e-15"), "--step", None),
    ("r5-fmi3-step-above-stop", (F3, "--stop", "0.05", "--step", "1"), "--step", None),
    ("r5-fmi3-tolerance-negative", (F3, "--stop", "0.05", "--tolerance", "-1"), "--tolerance",
     None),
    ("r5-fmi3-input-unknown-column", (F3_BATTERY, "--stop", "0.05", "--input", "in.csv"),
     "nope", write_file("in.csv", "time,nope\n0,1\n1,1\n")),
    ("r5-fmi3-input-nan", (F3_BATTERY, "--stop", "0.05", "--input", "in.csv"), "in.csv",
     write_file("in.csv", "time,I\n0,nan\n1,0\n")),
    ("r5-fmi3-input-fifo", (F3_BATTERY, "--stop", "0.05", "--input", "in.csv"), "in.csv",
     fifo("in.csv")),
    ("r5-fmi3-out-is-input", (F3_BATTERY, "--stop", "0.05", "--input", "in.csv", "--out",
     "in.csv", "--overwrite"), "in.csv", write_file("in.csv", "time,I\n0,100\n1,100\n")),
    ("r5-fmi3-fmu-truncated", ("Battery.fmu", "--stop", "0.05"), "Battery.fmu",
     truncated("Battery.fmu", "fmi3/fmus/Battery.fmu")),
    ("r5-fmi3-fmu-no-binaries", ("Battery.fmu", "--stop", "0.05"), "Battery",
     lambda f, b: _without_binaries(f, b)),
    ("r5-fmi3-md-not-xml", ("Battery.fmu", "--stop", "0.05"), "Battery.fmu",
     fmi3_built("fmus/Battery.fmu", lambda d: b"<fmiModelDescription", "modelDescription.xml")),
    ("r5-fmi3-ssp-missing-resource", ("Model2.ssp", "--stop", "0.05"), "Engine2.fmu",
     fmi3_built("Model2.ssp", lambda d: None, "resources/Engine2.fmu")),
    ("r5-fmi3-ssp-unknown-connector", ("Model2.ssp", "--stop", "0.05"), "T_nope",
     fmi3_built("Model2.ssp", lambda d: d.replace(b'endConnector="T_em"',
                b'endConnector="T_nope"', 1), "SystemStructure.ssd")),
):  # fmt: skip
    probe(pid, 9, ("run", *argv), "refuse", names, setup, "orchestrator", 60.0)


def _without_binaries(folder: Path, built: Path) -> None:
    fmi3_built("fmus/Battery.fmu", lambda d: d, "")(folder, built)
    import zipfile

    path = folder / "Battery.fmu"
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    with zipfile.ZipFile(path, "w") as z:
        for n, d in members.items():
            if not n.startswith("binaries/") and not n.startswith("resources/"):
                z.writestr(n, d)


probe("r5-fmi3-simulate-ssp", 1, (*SIM, "--duration", "1", "--ssp", F3, "--out", "out"),
      "either", "", check=agrees_with_reference, timeout=150)  # fmt: skip
probe(
    "r5-sigint-fmi3-orchestrator",
    8,
    ("run", F3, "--stop", "60"),
    "signal",
    program="orchestrator",
    timeout=120,
    signal_on=r"run Model2: ",
    signum=signal.SIGINT,
)

# The fleet options of `crank diagnose --records`
for pid, extra, names, setup in (
    ("r5-fleet-design-temperature-nan", ("--design-temperature", "nan"),
     "--design-temperature", FLEET2),
    ("r5-fleet-design-temperature-200", ("--design-temperature", "200"),
     "--design-temperature", FLEET2),
    ("r5-fleet-p-start-min-1", ("--p-start-min", "1"), "--p-start-min", FLEET2),
    ("r5-fleet-p-start-min-text", ("--p-start-min", "high"), "--p-start-min", FLEET2),
    ("r5-fleet-scheduler-unreachable", ("--scheduler", "tcp://127.0.0.1:9"), "127.0.0.1:9",
     FLEET2),
    ("r5-fleet-scheduler-with-workers-0", ("--scheduler", "local", "--workers", "0"),
     "--workers", FLEET2),
    ("r5-fleet-forecast-none", ("--forecast-temperatures=",), "--forecast-temperatures",
     FLEET2),
    ("r5-fleet-calibration-twice", ("--calibration", "cal.json"), "--calibration",
     FLEET2),
    ("r5-fleet-same-crank-csv-and-mat", (), "fleet", all_of(copy("fleet/a.csv"),
     record_as_mat("fleet/b.mat"), cal())),
    ("r5-fleet-same-crank-relabelled", (), "fleet", all_of(copy("fleet/a.csv"),
     text_record("fleet/b.csv", lambda t: t.replace("# series: -20C", "# vehicle: Tb"))),
     ),
):  # fmt: skip
    probe(pid, 9 if "same" not in pid else 5, (*FLEET, *extra, "--out", "out"), "refuse",
          names, setup if "relabelled" not in pid else all_of(setup, cal()), timeout=90.0,
          absent=("out",))  # fmt: skip

for pid, manifest, names in (
    ("r5-manifest-time-words", "file,vehicle,time\nfleet/a.csv,T1,yesterday\n", "time"),
    ("r5-manifest-temperature-200", "file,vehicle,temperature_C\nfleet/a.csv,T1,200\n",
     "temperature_C"),
    ("r5-manifest-temperature-text", "file,vehicle,temperature_C\nfleet/a.csv,T1,cold\n",
     "temperature_C"),
    ("r5-manifest-file-missing", "file,vehicle\nfleet/nope.csv,T1\n", "nope.csv"),
    ("r5-manifest-file-twice", "file,vehicle\nfleet/a.csv,T1\nfleet/a.csv,T2\n", "fleet/a.csv"),
    ("r5-manifest-unknown-column", "file,vehicel\nfleet/a.csv,T1\n", "vehicel"),
    ("r5-manifest-header-only", "file,vehicle\n", "m.csv"),
    ("r5-manifest-short-row", "file,vehicle,time\nfleet/a.csv,T1\n", "m.csv"),
    ("r5-manifest-type-uncalibrated", "file,vehicle,vehicle_type\nfleet/a.csv,T1,bus\n",
     "bus"),
):  # fmt: skip
    probe(pid, 9, ("diagnose", "--records", "m.csv", "--calibration", "cal.json", "--samples",
          "0", "--out", "out"), "refuse", names, all_of(copy("fleet/a.csv"),
          write_file("m.csv", manifest), cal()), timeout=90.0, absent=("out",))  # fmt: skip
probe("r5-manifest-utf16", 9, ("diagnose", "--records", "m.csv", "--calibration", "cal.json",
      "--samples", "0", "--out", "out"), "ok", "", all_of(copy("fleet/a.csv"),
      write_file("m.csv", "file,vehicle\nfleet/a.csv,T1\n".encode("utf-16")), cal()),
      timeout=300.0)  # read as its UTF-8 copy since 3531f2c  # fmt: skip
probe("r5-manifest-fifo", 9, ("diagnose", "--records", "m.csv", "--calibration", "cal.json",
      "--out", "out"), "refuse", "m.csv", all_of(fifo("m.csv"), cal()), timeout=60.0,
      absent=("out",))  # fmt: skip
probe("r5-fleet-journal-damaged", 9, (*FLEET, "--workers", "1", "--out", "out"), "either",
      "diagnoses.jsonl", journal_damaged, timeout=150.0,
      check=files_written("out/fleet.html"))  # fmt: skip
probe(
    "r5-sigint-fleet-planned",
    8,
    (*FLEET, "--workers", "2", "--out", "out"),
    "signal",
    setup=FLEET2,
    timeout=120,
    signal_on=r"cranks, 0 done before",
    signum=signal.SIGINT,
)

# On-board logs (candump, MDF 4)
ONBOARD = ("diagnose", "--samples", "0", "--calibration", "cal.json", "--out", "out")
for pid, extra, names, setup in (
    ("r5-onboard-log-empty", ("--record", "truck.log"), "truck.log",
     all_of(write_file("truck.log", ""), cal())),
    ("r5-onboard-log-binary", ("--record", "truck.log"), "truck.log",
     all_of(write_file("truck.log", bytes(range(256)) * 40), cal())),
    ("r5-onboard-log-fifo", ("--record", "truck.log"), "truck.log",
     all_of(fifo("truck.log"), cal())),
    ("r5-onboard-mf4-empty", ("--record", "truck.mf4"), "truck.mf4",
     all_of(write_file("truck.mf4", ""), cal())),
    ("r5-onboard-mf4-truncated", ("--record", "truck.mf4"), "truck.mf4",
     mdf_speed("truck.mf4", cut=0.4)),
    ("r5-onboard-dbc-garbage", ("--record", "truck.log", "--dbc", "x.dbc"), "x.dbc",
     all_of(candump("truck.log", t_on=3.0, t_off=4.5, t_end=6.0),
            write_file("x.dbc", "hello, this is no DBC\n"))),
    ("r5-onboard-dbc-fifo", ("--record", "truck.log", "--dbc", "x.dbc"), "x.dbc",
     all_of(candump("truck.log", t_on=3.0, t_off=4.5, t_end=6.0), fifo("x.dbc"))),
    ("r5-onboard-crank-text", ("--record", "truck.log", "--crank", "two"), "--crank",
     candump("truck.log", t_on=3.0, t_off=4.5, t_end=6.0)),
    ("r5-onboard-crank-negative", ("--record", "truck.log", "--crank", "-1"), "--crank",
     candump("truck.log", t_on=3.0, t_off=4.5, t_end=6.0)),
    ("r5-onboard-suffix-upper", ("--record", "TRUCK.LOG"), "TRUCK.LOG",
     all_of(write_file("TRUCK.LOG", "garbage\n"), cal())),
):  # fmt: skip
    probe(pid, 9, (*ONBOARD, *extra), "refuse", names, setup, timeout=90.0, absent=("out",))
probe(
    "r5-estimate-onboard-log",
    9,
    (*EST, "--data", "truck.log", "--out", "out"),
    "refuse",
    "truck.log",
    candump("truck.log", t_on=3.0, t_off=4.5, t_end=6.0),
    absent=("out",),
)
probe("r5-fleet-onboard-dbc-garbage", 9, (*FLEET, "--dbc", "x.dbc", "--out", "out"), "refuse",
      "x.dbc", all_of(copy("fleet/a.csv"), write_file("x.dbc", "no DBC\n"), cal()),
      timeout=90.0, absent=("out",))  # fmt: skip

# --structure, --starts, --budget-s
EST_BASE = ("estimate", "battery", "--max-nfev", "3", "--no-report", "--workers", "1")
for pid, extra, names in (
    ("r5-structure-unknown", ("--structure", "randles"), "--structure"),
    ("r5-structure-empty", ("--structure", ""), "--structure"),
    ("r5-starts-negative", ("--starts", "-1"), "--starts"),
    ("r5-starts-fraction", ("--starts", "2.5"), "--starts"),
    ("r5-starts-huge", ("--starts", "10000000"), "--starts"),
    ("r5-budget-zero", ("--budget-s", "0"), "--budget-s"),
    ("r5-budget-negative", ("--budget-s", "-5"), "--budget-s"),
    ("r5-budget-nan", ("--budget-s", "nan"), "--budget-s"),
    ("r5-budget-text", ("--budget-s", "1min"), "--budget-s"),
    ("r5-seed-negative", ("--seed", "-1"), "--seed"),
):  # fmt: skip
    probe(pid, 7 if pid in ("r5-starts-huge",) else 9, (*EST_BASE, *extra, "--data",
          "rec.csv", "--out", "out"), "refuse", names, copy("rec.csv"), timeout=90.0,
          absent=("out",))  # fmt: skip
probe("r5-seed-huge", 9, (*EST_BASE, "--structure", "thesis", "--starts", "2", "--seed",
      str(2**70), "--data", "rec.csv", "--out", "out"), "either", "--seed", copy("rec.csv"),
      timeout=150.0, check=files_written("out/parameters.json"))  # fmt: skip
probe("r5-structure-on-cranking", 9, ("estimate", "cranking", "--structure", "thesis",
      "--battery", "b.json", "--data", "rec.csv", "--out", "out"), "refuse", "--structure",
      all_of(copy("rec.csv"), write_file("b.json", "{}")), absent=("out",))  # fmt: skip
probe("r5-budget-inf", 7, (*EST_BASE, "--structure", "thesis", "--starts", "1", "--budget-s",
      "inf", "--data", "rec.csv", "--out", "out"), "either", "--budget-s", copy("rec.csv"),
      timeout=150.0, check=files_written("out/parameters.json"))  # fmt: skip
probe("r5-budget-tiny", 7, (*EST_BASE, "--structure", "thesis", "--starts", "8", "--budget-s",
      "0.001", "--data", "rec.csv", "--out", "out"), "either", "--budget-s", copy("rec.csv"),
      timeout=150.0, check=files_written("out/parameters.json"))  # fmt: skip
probe("r5-structure-select-one-record", 3, (*EST_BASE, "--structure", "select", "--starts",
      "1", "--data", "rec.csv", "--out", "out"), "either", "rec.csv", copy("rec.csv"),
      timeout=200.0, check=files_written("out/parameters.json"))  # fmt: skip
probe("r5-sigterm-estimate-budget", 8, (*EST_BASE[:-2], "--workers", "2", "--structure",
      "thesis", "--starts", "8", "--budget-s", "300", "--data", "rec.csv", "--out", "out"),
      "signal", setup=copy("rec.csv"), timeout=150, signal_on=r"rec",
      signum=signal.SIGTERM)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Round 6 (24 Dec 2026): a fresh probe of the ten classes with other instances than
# rounds 1-5 and tests/error_cases.py, as a new user would try them.  ``--only '^r6-'``.


def raw(name: str, text: str | bytes) -> Setup:
    """A file of exactly ``text`` (JSON with duplicates, comments or 1e400 as typed)."""
    return write_file(name, text if isinstance(text, bytes) else text.encode("utf-8"))


def warned(option: str) -> Check:
    """A capped value must say so: a warning line naming ``option``."""

    def check(folder: Path, run: Run) -> str | None:
        ok = any("warning" in x and option in x for x in run.stderr.splitlines())
        return None if ok else f"exit 0 without a warning naming {option}"

    return check


def _delimited(text: str, sep: str, decimal: str = ".", bom: bool = False) -> str:
    out = []
    for line in text.splitlines():
        if not line.startswith("#"):
            line = sep.join(c.replace(".", decimal) for c in line.split(","))
        out.append(line)
    return ("\ufeff" if bom else "") + "\n".join(out) + "\n"


def _twice(text: str) -> str:
    """The record's crank followed by itself again, the time continued (two cranks)."""
    head = next(x for x in text.splitlines() if x.startswith("time"))
    meta = [x for x in text.splitlines() if x.startswith("#")]
    rows = [[float(c) for c in x.split(",")] for x in text.splitlines()
            if x and not x.startswith(("#", "time"))]  # fmt: skip
    t_end = rows[-1][0] + (rows[1][0] - rows[0][0])
    again = [[r[0] + t_end, *r[1:]] for r in rows]
    return "\n".join([*meta, head, *(",".join(repr(c) for c in r) for r in rows + again)]) + "\n"


def _swap_rows(k: int) -> Callable[[str], str]:
    def transform(text: str) -> str:
        lines = text.splitlines()
        first = next(i for i, x in enumerate(lines) if x.startswith("time"))
        i = first + 1 + k
        lines[i], lines[i + 1] = lines[i + 1], lines[i]
        return "\n".join(lines) + "\n"

    return transform


def _column_emptied(column: int) -> Callable[[str], str]:
    def transform(text: str) -> str:
        out = []
        for line in text.splitlines():
            if line and not line.startswith(("#", "time")):
                cells = line.split(",")
                cells[column] = ""
                line = ",".join(cells)
            out.append(line)
        return "\n".join(out) + "\n"

    return transform


def _column_dropped(column: int) -> Callable[[str], str]:
    def transform(text: str) -> str:
        out = []
        for line in text.splitlines():
            if line and not line.startswith("#"):
                cells = line.split(",")
                del cells[column]
                line = ",".join(cells)
            out.append(line)
        return "\n".join(out) + "\n"

    return transform


def _gzipped(name: str) -> Setup:
    import gzip

    return write_file(name, gzip.compress(RECORD.read_bytes()))


def _model1_calibration() -> str:
    doc = json.loads(CALIBRATION)
    renamed = {"StarterMotor2": "StarterMotor1", "Engine2": "Engine1"}
    return json.dumps({renamed.get(k, k): v for k, v in doc.items()})


_ESTIMATED: dict[str, Path] = {}
"""The one finished estimate the checkpoint probes tamper with (made once per probe run)."""


def estimated(tamper: Callable[[Path], None]) -> Setup:
    """A finished ``crank estimate battery`` run on the bundled record in ``out/`` (the probe's
    EST options), its checkpoints then changed by ``tamper(out/checkpoints)``."""

    def setup(folder: Path, built: Path) -> None:
        if "out" not in _ESTIMATED:
            home = Path(tempfile.mkdtemp(prefix="probe-estimate-"))
            atexit.register(shutil.rmtree, home, True)
            shutil.copy(RECORD, home / "rec.csv")
            subprocess.run([_python(), "-m", "crank", *EST, "--data", "rec.csv", "--out", "out"],
                           cwd=home, capture_output=True, check=True, timeout=300)  # fmt: skip
            _ESTIMATED["out"] = home / "out"
        shutil.copytree(_ESTIMATED["out"], folder / "out")
        shutil.copy(RECORD, folder / "rec.csv")
        tamper(folder / "out" / "checkpoints")

    return setup


def _write(name: str, data: bytes) -> Callable[[Path], None]:
    return lambda d: (d / name).write_bytes(data)


def _run_json_key(value: str) -> Callable[[Path], None]:
    def tamper(d: Path) -> None:
        doc = json.loads((d / "run.json").read_text())
        doc["key"] = value
        (d / "run.json").write_text(json.dumps(doc))

    return tamper


# 1 -- the step criterion at other corners of the declared ranges
for pid, model, section, values in (
    ("r6-engine2-C_r-min", 2, "Engine2", {"C_r": -10.0}),
    ("r6-engine2-K_2-max", 2, "Engine2", {"K_2": 1e9}),
    ("r6-engine2-omega_floor-max", 2, "Engine2", {"omega_floor": 10.0}),
    ("r6-battery-C_theta-tiny", 2, "Battery", {"C_theta": 1e-3}),
    ("r6-starter2-Kg-50-friction-800", 2, "StarterMotor2", {"K_g": 50.0, "T_fric_em": 800.0}),
    ("r6-starter1-I_0-max", 1, "StarterMotor1", {"I_0": 1e5}),
):
    probe(pid, 1, (*SIM, "--model", str(model), "--params", "p.json", "--out", "out"), "either",
          "", params({section: values}), check=agrees_with_reference, timeout=150)  # fmt: skip

# 2 -- the campaign's co-simulation at other steps and temperatures
probe("r6-campaign-cosim-step-0.01-cold", 2, ("campaign", "--temperatures=-30",
      "--max-per-temperature", "1", "--jobs", "1", "--simulator", "cosim", "--cosim-step",
      "0.01", "--out", "out"), "either", "--cosim-step", check=campaign_agrees_with_reference,
      timeout=240)  # fmt: skip
probe("r6-campaign-cosim-model1-step-0.005", 2, (*CAMP1, "--model", "1", "--simulator",
      "cosim", "--cosim-step", "0.005", "--out", "out"), "either", "--cosim-step",
      check=campaign_agrees_with_reference, timeout=240)  # fmt: skip

# 3 -- confident diagnosis from a record that is no cold crank
for pid, setup in (
    (
        "r6-diagnose-engine-running-only",
        rows_edited("rec.csv", lambda r: r if r[0] > 1.6 else None),
    ),
    ("r6-diagnose-speed-constant", rows_edited("rec.csv", lambda r: [*r[:3], 150.0])),
    ("r6-diagnose-current-constant", rows_edited("rec.csv", lambda r: [r[0], 500.0, *r[2:]])),
    ("r6-diagnose-current-negated", rows_edited("rec.csv", lambda r: [r[0], -r[1], *r[2:]])),
    ("r6-diagnose-two-cranks", text_record("rec.csv", _twice)),
):
    probe(
        pid,
        3,
        (*DIAG, "--record", "rec.csv", "--out", "out"),
        "either",
        "rec.csv",
        all_of(setup, cal()),
        check=plausible_diagnosis,
        timeout=400,  # a whole diagnosis: 150 s at load 15 was not enough for two cranks
        absent=("out",),
    )

# 4 -- units: other mix-ups, other commands
for pid, cmd, names, setup in (
    ("r6-speed-deg-s-as-rpm-diagnose", "diag", "speed", scaled("rec.csv", 3, 6.0, False)),
    ("r6-speed-rad-s-as-rpm-estimate", "est", "speed", scaled("rec.csv", 3, math.pi / 30)),
    ("r6-header-speed-rad-s-values-rpm", "diag", "speed",
     rows_edited("rec.csv", header=lambda h: h.replace("speed [rpm]", "speed [rad/s]"))),
    ("r6-header-current-kA-values-A", "diag", "I",
     rows_edited("rec.csv", header=lambda h: h.replace("I [A]", "I [kA]"))),
    ("r6-current-kA-as-A-diagnose", "diag", "I", scaled("rec.csv", 1, 1e-3)),
    ("r6-voltage-mV-as-V-diagnose", "diag", "U_b", scaled("rec.csv", 2, 1e3)),
    ("r6-time-ms-as-s-diagnose", "diag", "time", scaled("rec.csv", 0, 1e3)),
    ("r6-meta-T_amb-celsius-in-kelvin-field", "diag", "T_amb",
     rows_edited("rec.csv", meta=lambda m: "# T_amb [K]: -20" if m.startswith("# T_amb") else m)),
    ("r6-meta-T_amb-kelvin-in-celsius-field", "diag", "T_amb",
     rows_edited("rec.csv", meta=lambda m: "# T_amb [°C]: 253.15" if m.startswith("# T_amb")
                 else m)),
):  # fmt: skip
    argv = (*DIAG, "--record", "rec.csv") if cmd == "diag" else (*EST, "--data", "rec.csv")
    probe(
        pid,
        4,
        (*argv, "--out", "out"),
        "refuse",
        names,
        all_of(setup, cal()),
        timeout=150,
        absent=("out",),
    )
for pid, argv, names, setup in (
    ("r6-forecast-temperatures-kelvin", (*DIAG, "--record", "rec.csv",
     "--forecast-temperatures=253,263"), "--forecast-temperatures", all_of(copy("rec.csv"), cal())),
    ("r6-design-temperature-kelvin", (*FLEET, "--design-temperature", "243"),
     "--design-temperature", FLEET2),
    ("r6-campaign-sample-rate-1", (*CAMP1, "--sample-rate", "1"), "--sample-rate", None),
    ("r6-params-T_amb-celsius", (*SIM, "--params", "p.json"), "T_amb",
     params({"Engine2": {"T_amb": -20.0}})),
):  # fmt: skip
    probe(pid, 4, (*argv, "--out", "out"), "refuse", names, setup, timeout=90, absent=("out",))

# metadata fs is informational (the time column rules): a wrong one must be warned of and the
# diagnosis stay right (the first run expected a refusal: the probe's mistake)
probe("r6-meta-fs-1MHz", 4, (*DIAG, "--record", "rec.csv", "--out", "out"), "either", "fs",
      all_of(rows_edited("rec.csv", meta=lambda m: "# fs [Hz]: 1000000" if m.startswith("# fs")
      else m), cal()), timeout=300, check=lambda f, r: plausible_diagnosis(f, r) or (
      None if "metadata fs = " in r.stderr else "no warning of the wrong fs"))  # fmt: skip

# 5 -- duplicates of other kinds
probe("r6-dup-params-variable-key", 5, (*SIM, "--params", "p.json", "--out", "out"), "refuse",
      "J", raw("p.json", '{"Engine2": {"J": 5.0, "J": 6.0}}'), absent=("out",))  # fmt: skip
probe("r6-dup-record-notes-differ", 5, (*EST, "--data", "a.csv", "--data", "b.csv", "--out",
      "out"), "refuse", "a.csv", all_of(copy("a.csv"), text_record("b.csv", lambda t:
      t.replace("# notes: synthetic", "# notes: copied"))), absent=("out",))  # fmt: skip
probe("r6-dup-manifest-dot-slash", 5, ("diagnose", "--records", "m.csv", "--calibration",
      "cal.json", "--samples", "0", "--out", "out"), "refuse", "fleet/a.csv",
      all_of(copy("fleet/a.csv"), write_file("m.csv", "file,vehicle\nfleet/a.csv,T1\n"
      "./fleet/a.csv,T1\n"), cal()), absent=("out",))  # fmt: skip
probe("r6-dup-orchestrator-record", 5, (*ORCH, "--stop", "0.05", "--record", "Engine2.omega",
      "Engine2.omega", "--out", "r.csv"), "either", "Engine2.omega", program="orchestrator",
      timeout=60)  # fmt: skip
probe("r6-dup-sensor-accuracy-channel", 5, (*EST, "--sensor-accuracy", "I=2,I=3", "--data",
      "rec.csv", "--out", "out"), "refuse", "I", copy("rec.csv"), absent=("out",))  # fmt: skip
probe("r6-dup-ssp-component-name", 5, ("run", "edited.ssp", "--stop", "0.05"), "refuse",
      "Battery", edited_system('name="Engine2" type=', 'name="Battery" type='),
      program="orchestrator", timeout=60)  # fmt: skip

# 6 -- outputs onto inputs, into places that cannot be written
for pid, argv, names, setup, prog in (
    ("r6-diagnose-out-is-calibration", (*DIAG, "--record", "rec.csv", "--out", "cal.json"),
     "cal.json", all_of(copy("rec.csv"), cal()), "crank"),
    ("r6-simulate-out-is-params", (*SIM, "--params", "p.json", "--out", "p.json"), "p.json",
     params({"Engine2": {"J": 5.0}}), "crank"),
    ("r6-estimate-out-is-start", (*EST, "--start", "s.json", "--data", "rec.csv", "--out",
     "s.json"), "s.json", all_of(copy("rec.csv"), params({"Battery": {"R_00": 0.006}},
     "s.json")), "crank"),
    ("r6-orch-out-equals-plot", (*ORCH, "--stop", "0.05", "--out", "r.png", "--plot", "r.png"),
     "r.png", None, "orchestrator"),
    ("r6-orch-out-in-proc", (*ORCH, "--stop", "0.05", "--out", "/proc/self/r.csv"), "/proc",
     None, "orchestrator"),
    ("r6-simulate-out-in-sysfs", ("simulate", "--duration", "0.1", "--out",
     "/sys/kernel/crank-out"), "/sys/kernel", None, "crank"),
    ("r6-campaign-out-is-a-file", (*CAMP1, "--out", "notes.txt"), "notes.txt",
     write_file("notes.txt", "my notes\n"), "crank"),
    ("r6-orch-plot-is-a-folder", (*ORCH, "--stop", "0.05", "--plot", "figs"), "figs",
     make_dir("figs"), "orchestrator"),
):  # fmt: skip
    probe(pid, 6, argv, "refuse", names, setup, prog, 90.0)

# 7 -- unbounded: infinities, NaN, devices
for pid, argv, names, setup, prog in (
    ("r6-simulate-duration-1e9", ("simulate", "--duration", "1e9", "--out", "out"),
     "--duration", None, "crank"),
    ("r6-simulate-duration-inf", ("simulate", "--duration", "inf", "--out", "out"),
     "--duration", None, "crank"),
    ("r6-orch-stop-inf", (*ORCH, "--stop", "inf"), "--stop", None, "orchestrator"),
    ("r6-orch-stop-nan", (*ORCH, "--stop", "nan"), "--stop", None, "orchestrator"),
    ("r6-orch-step-nan", (*ORCH, "--stop", "1", "--step", "nan"), "--step", None,
     "orchestrator"),
    ("r6-diagnose-workers-inf", (*DIAG[:3], "--workers", "inf", *DIAG[5:], "--record",
     "rec.csv", "--out", "out"), "--workers", all_of(copy("rec.csv"), cal()), "crank"),
    ("r6-diagnose-record-dev-zero", (*DIAG, "--record", "/dev/zero", "--out", "out"),
     "/dev/zero", cal(), "crank"),
    ("r6-estimate-data-dev-stdin", (*EST, "--data", "/dev/stdin", "--out", "out"),
     "/dev/stdin", None, "crank"),
    ("r6-compare-dev-urandom", ("simulate", "--compare", "/dev/urandom", "--out", "out"),
     "/dev/urandom", None, "crank"),
    ("r6-orch-input-dev-zero", ("run", "{built}/fmus/Battery.fmu", "--stop", "0.05",
     "--input", "/dev/zero"), "/dev/zero", None, "orchestrator"),
):  # fmt: skip
    probe(pid, 7, argv, "refuse", names, setup, prog, 60.0, absent=("out",))
probe("r6-campaign-jobs-500", 7, (*CAMP1[:-2], "--jobs", "500", "--out", "out"), "either",
      "--jobs", timeout=150, check=warned("--jobs"))  # fmt: skip

# 8 -- SIGTERM / SIGHUP / SIGINT to other long commands
for pid, argv, on, sig, setup, prog in (
    ("r6-sighup-diagnose-workers2", ("diagnose", "--samples", "4", "--workers", "2",
     "--calibration", "cal.json", "--record", "rec.csv", "--out", "out"), r"\S",
     signal.SIGHUP, all_of(copy("rec.csv"), cal()), "crank"),
    ("r6-sigterm-campaign-cosim", (*CAMP1, "--simulator", "cosim", "--out", "out"), r"\S",
     signal.SIGTERM, None, "crank"),
    ("r6-sighup-orchestrator-run", (*ORCH, "--stop", "60"), r"run Model2: ", signal.SIGHUP,
     None, "orchestrator"),
    ("r6-sigint-estimate-workers2-joint", (*EST[:-2], "--workers", "2", "--joint", "--data",
     "rec.csv", "--out", "out"), r"rec", signal.SIGINT, copy("rec.csv"), "crank"),
    ("r6-sigterm-build-fmus", ("--out", "b"), r"\S", signal.SIGTERM, None, "build_fmus.py"),
    ("r6-sighup-simulate-compare", ("simulate", "--compare", "rec.csv", "--out", "out"), r"\S",
     signal.SIGHUP, copy("rec.csv"), "crank"),
):  # fmt: skip
    probe(pid, 8, argv, "signal", "", setup, prog, 200.0, signal_on=on, signum=sig)

# 9 -- malformed records, parameter files, checkpoints and systems
for pid, names, setup in (
    ("r6-record-bom-semicolon-decimal-comma", "rec.csv",
     text_record("rec.csv", lambda t: _delimited(t, ";", ",", bom=True))),
    ("r6-record-tab-separated", "rec.csv", text_record("rec.csv", lambda t: _delimited(t, "\t"))),
    ("r6-record-gzipped", "rec.csv.gz", _gzipped("rec.csv.gz")),
):  # fmt: skip
    name = "rec.csv.gz" if "gz" in pid else "rec.csv"
    probe(
        pid,
        9,
        (*DIAG, "--record", name, "--out", "out"),
        "either",
        names,
        all_of(setup, cal()),
        check=plausible_diagnosis,
        timeout=150,
        absent=("out",),
    )
for pid, names, setup in (
    ("r6-record-speed-cells-empty", "speed", text_record("rec.csv", _column_emptied(3))),
    ("r6-record-current-inf", "I", rows_edited("rec.csv", lambda r: [r[0], math.inf, *r[2:]]
     if 0.5 < r[0] < 0.502 else r)),
    ("r6-record-two-rows-swapped", "time", text_record("rec.csv", _swap_rows(400))),
    ("r6-record-one-row", "rec.csv", rows_edited("rec.csv", lambda r: r if r[0] == 0 else None)),
    ("r6-record-no-speed-column", "speed", text_record("rec.csv", _column_dropped(3))),
    ("r6-calibration-of-model1", "cal.json", all_of(copy("rec.csv"),
     write_file("cal.json", _model1_calibration()))),
):  # fmt: skip
    probe(pid, 9, (*DIAG, "--record", "rec.csv", "--out", "out"), "refuse", names,
          all_of(setup, cal()) if "calibration" not in pid else setup, timeout=150,
          absent=("out",))  # fmt: skip
for pid, text, names in (
    ("r6-params-huge-number", '{"Engine2": {"J": 1e400}}', "J"),
    ("r6-params-nested-object", '{"Engine2": {"J": {"value": 5.0}}}', "J"),
    ("r6-params-list-value", '{"Battery": {"R_00": [0.006]}}', "R_00"),
    ("r6-params-section-number", '{"Engine2": 5}', "Engine2"),
    ("r6-params-comments", '// my engine\n{"Engine2": {"J": 5.0}}', "p.json"),
    ("r6-params-n_cyl-fraction", '{"Engine2": {"n_cyl": 5.5}}', "n_cyl"),
    ("r6-params-n_cyl-bool", '{"Engine2": {"n_cyl": true}}', "n_cyl"),
    ("r6-params-model1-fmu-on-model2", '{"StarterMotor1": {"L_em": 5e-5}}', "StarterMotor1"),
    ("r6-params-fmu-lowercase", '{"engine2": {"J": 5.0}}', "engine2"),
):
    probe(
        pid,
        9,
        (*SIM, "--params", "p.json", "--out", "out"),
        "refuse",
        names,
        raw("p.json", text),
        timeout=60,
        absent=("out",),
    )
for pid, tamper, names in (
    ("r6-ckpt-result-pkl-garbage", _write("rec.result.pkl", os.urandom(4096)), "rec.result.pkl"),
    ("r6-ckpt-result-pkl-foreign", _write("rec.result.pkl", b"\x80\x04\x95\x0b\x00\x00\x00\x00"
     b"\x00\x00\x00}\x94\x8c\x01x\x94K\x01s."), "rec.result.pkl"),
    ("r6-ckpt-run-json-empty-object", _write("run.json", b"{}"), "run.json"),
    ("r6-ckpt-evals-garbage", _write("rec.evals", os.urandom(4096)), "rec.evals"),
    ("r6-ckpt-run-json-other-key", _run_json_key("0000000000000000"), "out"),
):  # fmt: skip
    probe(
        pid,
        9,
        (*EST, "--data", "rec.csv", "--out", "out"),
        "either",
        names,
        estimated(tamper),
        timeout=150,
        check=files_written("out/parameters.json"),
        owned=("out",),
    )
for pid, argv, names, setup in (
    ("r6-ssp-not-a-zip", ("x.ssp", "--stop", "0.05"), "x.ssp", write_file("x.ssp", "hello\n")),
    ("r6-ssp-ssd-missing", ("edited.ssp", "--stop", "0.05"), "SystemStructure.ssd",
     lambda f, b: _rewrite_member(b / "Model2.ssp", f / "edited.ssp", "SystemStructure.ssd",
                                  lambda d: None)),
    ("r6-ssp-ssd-truncated", ("edited.ssp", "--stop", "0.05"), "edited.ssp",
     lambda f, b: _rewrite_member(b / "Model2.ssp", f / "edited.ssp", "SystemStructure.ssd",
                                  lambda d: d[: len(d) // 2])),
    ("r6-ssp-connection-unknown-component", ("edited.ssp", "--stop", "0.05"), "Engine3",
     edited_system('endElement="Engine2"', 'endElement="Engine3"')),
    ("r6-ssp-binding-not-a-number", ("edited.ssp", "--stop", "0.05"), "abc",
     edited_system('<ssv:Real value="25.6" />', '<ssv:Real value="abc" />')),
    ("r6-orch-param-unknown-fmu", (*ORCH, "--stop", "0.05", "--param", "Engine3.J=1"),
     "Engine3", None),
    ("r6-orch-param-int-bool", (*ORCH, "--stop", "0.05", "--param", "Engine2.n_cyl=true"),
     "n_cyl", None),
    ("r6-orch-input-semicolons", ("{built}/fmus/Battery.fmu", "--stop", "0.05", "--input",
     "in.csv"), "in.csv", write_file("in.csv", "time;I\n0;100\n1;100\n")),
    ("r6-orch-input-inf", ("{built}/fmus/Battery.fmu", "--stop", "0.05", "--input", "in.csv"),
     "in.csv", write_file("in.csv", "time,I\n0,inf\n1,0\n")),
    ("r6-orch-stop-equals-start", (*ORCH, "--start", "1", "--stop", "1"), "--stop", None),
):  # fmt: skip
    probe(pid, 9, ("run", *(a for a in argv if a != "run")), "refuse", names, setup,
          "orchestrator", 60.0)  # fmt: skip
for pid, text in (
    ("r6-orch-input-bom", "\ufefftime,I\n0,100\n1,100\n"),
    ("r6-orch-input-one-row", "time,I\n0,100\n"),
    ("r6-orch-input-duplicate-time", "time,I\n0,100\n0.5,100\n0.5,200\n1,0\n"),
):
    probe(pid, 9, ("run", "{built}/fmus/Battery.fmu", "--stop", "0.05", "--input", "in.csv",
          "--out", "r.csv"), "either", "in.csv", write_file("in.csv", text), "orchestrator",
          60.0, check=files_written("r.csv"))  # fmt: skip

# 10 -- the kinds of bug the surviving mutants were, through the command line
probe("r6-orch-param-int-exponent", 10, (*ORCH, "--stop", "0.05", "--param", "Engine2.n_cyl=4e0",
      "--out", "r.csv"), "either", "n_cyl", program="orchestrator", timeout=60,
      check=files_written("r.csv"))  # fmt: skip
probe("r6-orch-plot-exists-fmi3", 10, ("run", F3, "--stop", "0.05", "--plot", "mine.png"),
      "refuse", "mine.png", write_file("mine.png", b"\x89PNG my figure"), "orchestrator",
      60.0)  # fmt: skip
probe("r6-simulate-out-folder-holds-a-result", 10, ("simulate", "--duration", "0.1", "--out",
      "out"), "refuse", "out", write_file("out/summary.json", "{}"), timeout=60)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Running and classifying


def warm_tmp(tmp: Path, built: Path) -> None:
    """Extract both SSPs into ``tmp`` (the master's cache), so that a run under a file-size
    limit fails writing its results, not extracting the FMUs."""
    tmp.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmp))
    for model in (1, 2):
        ssp = str(built / f"Model{model}.ssp")
        for cmd in (
            ["orchestrator", "run", ssp, "--stop", "0.001"],
            ["crank", "simulate", "--model", str(model), "--duration", "0.01", "--out"],
        ):
            if cmd[0] == "crank":
                cmd.append(str(tmp / f"warm{model}"))
            subprocess.run([_python(), "-m", *cmd], env=env, capture_output=True, check=True)


def execute(p: Probe, folder: Path, built: Path, shared_tmp: Path) -> Run:
    tag = uuid.uuid4().hex
    (folder / ".tmp").mkdir(exist_ok=True)
    tmp = shared_tmp if p.fsize is not None else folder / ".tmp"
    env = dict(os.environ, TMPDIR=str(tmp), CRANK_TEST_TAG=tag)
    argv = [a.replace("{built}", str(built)) for a in p.argv]
    if p.program == "build_fmus.py":
        cmd = [_python(), str(ROOT / "build_fmus.py"), *argv]
    else:
        cmd = [_python(), "-m", p.program, *argv]

    ran = run_cli_tagged(cmd, folder, env, p.timeout, p.signal_on, p.signum, p.fsize)
    deadline = time.monotonic() + 10
    while processes_tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.2)
    stray = processes_tagged(tag)
    for pid in stray:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    return Run(ran.returncode, ran.stdout, ran.stderr, ran.seconds, len(stray))


def classify(p: Probe, run: Run, folder: Path, before: dict[str, str]) -> tuple[str, str]:
    """(outcome, note) of one probe."""
    prefix = {"crank": "crank", "orchestrator": "python -m orchestrator"}.get(p.program)
    lines = [x for x in run.stderr.replace("\r", "\n").splitlines() if x.strip()]
    last = lines[-1] if lines else ""
    if run.returncode is None:
        return "unbounded", f"killed after {p.timeout:.0f} s; last line: {last[:160]}"
    if "Traceback (most recent call last)" in run.stderr:
        k = run.stderr.rfind("Traceback")
        tail = run.stderr[k:].strip().splitlines()[-1]
        return "traceback", tail[:200]
    if run.stray:
        return "stray", f"{run.stray} process(es) alive after the run"
    after = snapshot(folder, hidden=False)
    changed = [n for n, d in before.items() if after.get(n) != d]
    changed = [n for n in changed if not any(n.startswith(f"{o}/") for o in p.owned)]
    if changed:
        return "silent-wrong", f"user files changed: {changed}"
    if p.expect == "signal":
        want = 128 + p.signum
        if run.returncode != want:
            return "crash" if run.returncode < 0 else "unclear", f"exit {run.returncode}: {last}"
        return "correct", last[:160]
    if run.returncode < 0 or run.returncode not in (0, 1, 2):
        return "crash", f"exit {run.returncode}: {last[:160]}"
    if run.returncode == 1:
        return "unclear", last[:200]
    if run.returncode == 2:
        errors = [x for x in lines if re.search(r": error: ", x)]
        if prefix is not None:
            errors = [x for x in errors if x.startswith(prefix)]
        if any(x.startswith("usage:") for x in lines):
            return "unclear", f"usage block; {last[:160]}"
        if len(errors) != 1:
            return "unclear", f"{len(errors)} error lines; {last[:160]}"
        if p.names and p.names not in errors[0]:
            return "unclear", f"does not name {p.names!r}: {errors[0][:200]}"
        if p.expect == "ok":
            return "silent-wrong", f"refused a valid input: {errors[0][:200]}"
        leftovers = [q.name for q in folder.rglob("*.partial*")]
        leftovers += [a for a in p.absent if (folder / a).exists() and a not in before]
        if leftovers:
            return "silent-wrong", f"left behind: {leftovers[:3]}; {errors[0][:160]}"
        return "refusal", errors[0][:200]
    # exit 0
    if p.expect == "refuse":
        return "silent-wrong", f"exit 0 (expected a refusal); last line: {last[:160]}"
    if p.check is not None:
        try:
            why = p.check(folder, run)
        except (OSError, ValueError, KeyError, subprocess.TimeoutExpired) as e:
            why = f"check failed: {type(e).__name__}: {e}"
        if why:
            return "silent-wrong", why[:240]
    return "correct", last[:160]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="regular expression of probe ids")
    parser.add_argument("--out", type=Path, help="JSON file of the results")
    parser.add_argument("--list", action="store_true", help="list the probes and exit")
    args = parser.parse_args()
    chosen = [p for p in P if not args.only or re.search(args.only, p.id)]
    ids = Counter(p.id for p in P)
    assert all(n == 1 for n in ids.values()), [i for i, n in ids.items() if n > 1]
    if args.list:
        for p in chosen:
            print(f"{p.cls:2d} {p.id}")
        print(f"{len(chosen)} probes")
        return 0
    built = ROOT / "build"
    results = []
    scratch = Path(tempfile.mkdtemp(prefix="probe-bad-inputs-"))
    shared_tmp = scratch / ".shared-tmp"
    try:
        if any(p.fsize is not None for p in chosen):
            warm_tmp(shared_tmp, built)
        for i, p in enumerate(chosen, 1):
            folder = scratch / p.id
            folder.mkdir()
            if p.setup is not None:
                p.setup(folder, built)
            (folder / ".argv").write_text(json.dumps(p.argv))
            before = snapshot(folder, hidden=False)
            run = execute(p, folder, built, shared_tmp)
            outcome, note = classify(p, run, folder, before)
            results.append(
                {"id": p.id, "class": p.cls, "outcome": outcome, "note": note,
                 "exit": run.returncode, "seconds": round(run.seconds, 1)}
            )  # fmt: skip
            print(f"[{i}/{len(chosen)}] {p.id}: {outcome} ({run.seconds:.1f} s) {note}", flush=True)
            shutil.rmtree(folder, ignore_errors=True)
            if args.out:
                args.out.write_text(json.dumps(results, indent=1))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print()
    print(tally(results))
    return 0


def tally(results: list[dict]) -> str:
    classes = sorted({r["class"] for r in results})
    head = "| class | " + " | ".join(OUTCOMES) + " | cases |"
    lines = [head, "|" + "---|" * (len(OUTCOMES) + 2)]
    for c in [*classes, "all"]:
        rows = [r for r in results if c == "all" or r["class"] == c]
        counts = Counter(r["outcome"] for r in rows)
        cells = " | ".join(str(counts.get(o, 0)) for o in OUTCOMES)
        lines.append(f"| {c} | {cells} | {len(rows)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
