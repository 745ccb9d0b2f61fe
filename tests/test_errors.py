"""Issue #9 acceptance: every case of ``tests/error_cases.py`` through the real CLI.

Each case runs ``python -m crank …`` in a subprocess inside an empty folder with its own
TMPDIR and asserts: the exit status, exactly one ``crank <command>:`` line naming the cause,
no traceback, every file the user had is unchanged, no temporary folder is left (the SSP
extraction cache excepted: it is reused on purpose) and no process of the run survives.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from cli_checks import processes_tagged, run_cli_tagged, snapshot
from error_cases import CASES, Case, render_markdown

from cranking import artifacts

ROOT = Path(__file__).resolve().parent.parent
LOG_RECORD = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ - ")
"""The line of a record of Python's logging in its default format with the time."""
KEPT_TMP = {"orchestrator-ssp"}
"""The SSP extraction cache (``orchestrator.ssp.default_cache_dir``), reused across runs."""


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("errors_built")
    artifacts.build(out)
    return out


def cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def run_cli(
    argv: list[str],
    cwd: Path,
    tag: str,
    interrupt_on: str | None = None,
    signum: int = signal.SIGINT,
    program: str = "crank",
    timeout: float = 300.0,
    fsize: int | None = None,
) -> subprocess.CompletedProcess:
    """Run ``crank argv`` in ``cwd`` (`cli_checks.run_cli_tagged`); with ``interrupt_on``,
    send ``signum`` as soon as a line on stderr matches that regular expression (asserted);
    with ``fsize``, no file of the run may grow beyond it (a write fails with EFBIG, as one
    on a full disk with ENOSPC).  A run past ``timeout`` fails the test."""
    env = dict(os.environ, TMPDIR=str(cwd / ".tmp"), CRANK_TEST_TAG=tag)
    (cwd / ".tmp").mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", program, *argv]
    ran = run_cli_tagged(cmd, cwd, env, timeout, interrupt_on, signum, fsize)
    assert ran.returncode is not None, f"still running after {timeout:.0f} s: {ran.stderr}"
    if interrupt_on is not None:
        assert ran.matched, f"no stderr line matched {interrupt_on!r}: {ran.stderr}"
    return subprocess.CompletedProcess(cmd, ran.returncode, ran.stdout, ran.stderr)


def check_clean_failure(case: Case, result: subprocess.CompletedProcess, folder: Path, tag: str):
    prefix = {"crank": "crank", "orchestrator": "python -m orchestrator"}[case.program]
    lines = [line for line in result.stderr.replace("\r", "\n").splitlines() if line.strip()]
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode == case.exit_code, result.stderr
    # "crank estimate: …" or, for an option refused by argparse, "crank estimate battery: …"
    report = re.compile(rf"^{re.escape(prefix)} {case.argv[0]}( [a-z]+)?: ")
    reports = [line for line in lines if report.match(line)]
    assert not [line for line in lines if line.startswith("usage:")], result.stderr
    # A library's own log records (Dask's "2026-12-24 14:11:37,632 - distributed... - WARNING")
    # are no message for the user either.
    assert not [line for line in lines if LOG_RECORD.match(line)], result.stderr
    assert len(reports) == 1, result.stderr
    assert case.message in reports[0], reports[0]
    leftovers = {p.name for p in (folder / ".tmp").iterdir()} - KEPT_TMP
    assert not leftovers, f"temporary files left: {leftovers}"
    deadline = time.monotonic() + 10
    while processes_tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not processes_tagged(tag), "processes of the run survive"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_error_case(case: Case, built: Path, tmp_path: Path) -> None:
    if case.setup is not None:
        case.setup(tmp_path, built)
    before = snapshot(tmp_path)
    argv = [a.replace("{built}", str(built)) for a in case.argv]
    tag = uuid.uuid4().hex
    result = run_cli(
        argv, tmp_path, tag, case.interrupt_on, case.signum, case.program, case.timeout, case.fsize
    )
    check_clean_failure(case, result, tmp_path, tag)
    left = [name for name in case.absent if (tmp_path / name).exists()]
    assert not left, f"left behind: {left}"
    after = snapshot(tmp_path)
    changed = [name for name, digest in before.items() if after.get(name) != digest]
    assert not changed, f"user files changed: {changed}"
    for name in case.kept:
        assert (tmp_path / name).is_file(), f"{name} not kept"
    partial = [p for p in tmp_path.rglob("*.partial*")]
    assert not partial, f"half-written files left: {partial}"


def test_docs_page_is_current() -> None:
    page = ROOT / "docs" / "errors.md"
    assert page.read_text(encoding="utf-8") == render_markdown(), (
        "docs/errors.md is stale: python tests/error_cases.py > docs/errors.md"
    )


def test_master_errors_survive_pickling() -> None:
    """A campaign worker's FMUError must reach the parent with its cause (issue #9, class 7)."""
    import pickle

    from orchestrator.errors import ConvergenceError, FMUError, LogRecord

    error = FMUError("Engine2", "fmi2DoStep", 3, 0.25, [LogRecord("Engine2", 3, "e", "boom")])
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.component, copy.status, copy.time, str(copy)) == ("Engine2", 3, 0.25, str(error))
    loop = pickle.loads(pickle.dumps(ConvergenceError("loop 1 missed", 1.5, 3.2, 50)))
    assert (str(loop), loop.time, loop.error, loop.iterations) == ("loop 1 missed", 1.5, 3.2, 50)


def test_ssp_bindings_are_applied_below_params_and_operating_point(
    built: Path, tmp_path: Path
) -> None:
    """`crank simulate --ssp` uses the SSP's bindings: defaults < SSP < --params < --soc."""
    import json

    from error_cases import edited_system

    edited_system('<ssv:Real value="0.0072" />', '<ssv:Real value="0.0081" />')(tmp_path, built)
    (tmp_path / "p.json").write_text(json.dumps({"Battery": {"R_00": 0.0123}}))
    argv = ["simulate", "--soc", "0.8", "--duration", "0.02", "--ssp", "edited.ssp"]
    result = run_cli([*argv, "--params", "p.json", "--out", "run"], tmp_path, uuid.uuid4().hex)
    assert result.returncode == 0, result.stderr
    used = json.loads((tmp_path / "run" / "parameters.json").read_text())["Battery"]
    assert (used["K_E"], used["R_00"], used["SOC_0"]) == (0.0081, 0.0123, 0.8)


@pytest.mark.parametrize(
    "argv",
    [
        ["campaign", "--temperatures=20,0,-10", "--jobs", "2", "--out", "camp"],
        ["estimate", "battery", "--workers", "2", "--data", "rec.csv", "--out", "est"],
    ],
    ids=["campaign", "estimate"],
)
def test_workers_exit_when_the_parent_is_killed(argv: list[str], tmp_path: Path) -> None:
    """SIGKILL gives the parent no chance to stop its workers: they (and the resource tracker
    they keep alive) must notice and exit."""
    from error_cases import RECORD

    (tmp_path / "rec.csv").write_bytes(RECORD.read_bytes())
    tag = uuid.uuid4().hex
    env = dict(os.environ, TMPDIR=str(tmp_path), CRANK_TEST_TAG=tag)
    parent = subprocess.Popen(
        [sys.executable, "-m", "crank", *argv],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60

    def workers() -> int:
        return sum(b"spawn_main" in cmdline(pid) for pid in processes_tagged(tag))

    while workers() < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert workers() == 2, "the workers did not start"
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    while processes_tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not processes_tagged(tag), "workers outlived their killed parent"


def test_campaign_without_manifest_remakes_a_truncated_record(tmp_path: Path) -> None:
    """Resuming without manifest.json must not keep a record cut short by a crash."""
    argv = ["campaign", "--temperatures=20", "--max-per-temperature", "2", "--out", "camp"]
    assert run_cli(argv, tmp_path, uuid.uuid4().hex).returncode == 0
    camp = tmp_path / "camp"
    complete = (camp / "crank_+20C_02.csv").read_bytes()
    (camp / "manifest.json").unlink()
    (camp / "crank_+20C_02.csv").write_bytes(complete[: len(complete) // 2])
    result = run_cli(argv, tmp_path, uuid.uuid4().hex)
    assert result.returncode == 0, result.stderr
    assert "crank_+20C_02.csv is incomplete or damaged; making it again" in result.stderr
    assert (camp / "crank_+20C_02.csv").read_bytes() == complete


def test_step_warning_is_printed_and_stated_in_the_summary(built: Path, tmp_path: Path) -> None:
    """Model 1 at 5 ms: the inrush is not resolved (peak 1750 A against 1324 A): a warning."""
    import json

    argv = ["simulate", "--model", "1", "--temperature", "-20", "--soc", "0.9"]
    argv += ["--duration", "0.3", "--step", "0.005", "--ssp", f"{built}/Model1.ssp"]
    result = run_cli([*argv, "--out", "run"], tmp_path, uuid.uuid4().hex)
    assert result.returncode == 0, result.stderr
    assert "warning: electrical coupling h·R_0/L_em = 0.63" in result.stderr
    check = json.loads((tmp_path / "run" / "summary.json").read_text())["step_check"]
    assert check["verdict"] == "warning"
    # h·R_0/L_em with R_0 = R_00·(1 + A_0·(1 - SOC)) (B7) by hand from the defaults
    from fmus.parameters import physical_defaults

    b, s = physical_defaults()["Battery"], physical_defaults()["StarterMotor1"]
    R_0 = b["R_00"] * (1 + b["A_0"] * (1 - 0.9))
    assert check["electrical_coupling"] == pytest.approx(0.005 * R_0 / s["L_em"], rel=1e-12)


def test_memory_refusal_bounds_a_run_by_the_free_memory() -> None:
    """The guard of `orchestrator run --stop`/`--step` and `crank simulate --duration`: refused
    above half the free memory, accepted below (tested here, not by running the 1e15 steps)."""
    from orchestrator.results import available_memory, memory_refusal

    free = available_memory()
    assert free is not None and free > 0
    per_point = 640  # ten signals
    assert memory_refusal(0.4 * free / per_point, per_point) is None
    refusal = memory_refusal(0.6 * free / per_point, per_point)
    assert refusal is not None and "communication points" in refusal


@pytest.mark.parametrize(
    "argv",
    [
        ["estimate", "battery", "--data", "r.csv", "--out", "e", "--workers", "1000"],
        ["diagnose", "--record", "r.csv", "--calibration", "c.json", "--out", "d", "--samples"],
        ["campaign", "--out", "c", "--jobs", "1000"],
        [
            "estimate",
            "cranking",
            "--data",
            "r",
            "--out",
            "e",
            "--battery",
            "b",
            "--starts",
            "1001",
        ],
    ],
    ids=["workers", "samples", "jobs", "starts"],
)
def test_counts_are_bounded_before_anything_starts(argv: list[str], capsys) -> None:
    """The bounds of issue #22 class 7 in the parser (the CLI cases would spawn the processes
    or simulations if a bound were missing, so they are checked here without running)."""
    from crank.cli import build_parser
    from crank.options import MAX_WORKERS

    if argv[-1] == "--samples":
        argv = [*argv, "1000000"]
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "at most" in err, err
    ok = [a if a not in ("1000", "1000000", "1001") else str(MAX_WORKERS) for a in argv]
    if argv[-1] in ("1000000", "1001"):
        ok[-1] = "1000"
    build_parser().parse_args(ok)  # the limit itself is accepted


def test_summary_is_strict_json_and_compares_only_the_cranking_window(tmp_path: Path) -> None:
    """Issue #22 class 6: a constant measured speed gives Fit % null with a note (was
    ``-Infinity``, not JSON); ``--duration 5`` compares the same cranking window as the
    default duration (the fit used to run on past ignition)."""
    import dataclasses
    import json

    import numpy as np
    from error_cases import RECORD

    from estimation.formats import load_record, save_record

    record = load_record(RECORD)
    save_record(dataclasses.replace(record, omega=np.zeros_like(record.omega)), tmp_path / "z.csv")
    (tmp_path / "rec.csv").write_bytes(RECORD.read_bytes())

    def summary(argv: list[str], out: str) -> dict:
        result = run_cli(["simulate", *argv, "--out", out], tmp_path, uuid.uuid4().hex)
        assert result.returncode == 0, result.stderr

        def refuse(constant: str) -> None:
            raise AssertionError(f"summary.json holds {constant}")

        text = (tmp_path / out / "summary.json").read_text()
        return json.loads(text, parse_constant=refuse)["comparison"]

    zero = summary(["--compare", "z.csv"], "zero")
    assert zero["rpm"]["fit_percent"] is None and "constant" in zero["rpm"]["note"]
    assert zero["U_b"]["fit_percent"] > 90  # the other signals are still compared
    short = summary(["--compare", "rec.csv"], "short")
    long = summary(["--compare", "rec.csv", "--duration", "5"], "long")
    assert long["compared_s"] == short["compared_s"] == [short["switch_on_s"], short["window_s"][1]]
    for key in ("U_b", "I", "rpm"):
        assert long[key]["samples"] == short[key]["samples"]
        assert long[key]["fit_percent"] == pytest.approx(short[key]["fit_percent"], abs=1e-9)


def test_json_text_writes_non_finite_values_as_null_and_names_them() -> None:
    """The one JSON writer of summary.json (and the cleaner of estimates/diagnosis.json)."""
    import json
    import math

    import numpy as np

    from orchestrator.console import json_text

    doc = {"fit": {"rpm": -math.inf}, "std": [1.0, np.float64("nan")], "n": np.int64(3)}
    parsed = json.loads(json_text(doc), parse_constant=lambda c: pytest.fail(c))
    assert parsed["fit"] == {"rpm": None} and parsed["std"] == [1.0, None] and parsed["n"] == 3
    assert parsed["non_finite_as_null"] == ["fit.rpm = -inf", "std[1] = nan"]
    assert "non_finite_as_null" not in json.loads(json_text({"a": 1.0}))


def test_utf16_record_reads_as_its_utf8_copy(tmp_path: Path) -> None:
    """A spreadsheet's "Unicode text" CSV (UTF-16 with BOM) was reported as a field count."""
    import numpy as np
    from error_cases import RECORD

    from estimation.formats import load_record

    (tmp_path / "r16.csv").write_bytes(RECORD.read_text(encoding="utf-8").encode("utf-16"))
    a, b = load_record(RECORD), load_record(tmp_path / "r16.csv")
    assert np.array_equal(a.t, b.t) and np.array_equal(a.omega, b.omega)
    assert np.array_equal(a.I, b.I) and np.array_equal(a.U_b, b.U_b)


def test_resume_names_what_differs_and_redoes_a_damaged_checkpoint(tmp_path: Path) -> None:
    """A refused resume says which option or record differs (was "other data or options");
    an empty *.result.pkl (a kill, a full disk) is redone, not an internal error."""
    from error_cases import RECORD

    (tmp_path / "rec.csv").write_bytes(RECORD.read_bytes())
    argv = ["estimate", "battery", "--workers", "1", "--no-report", "--data", "rec.csv"]
    first = run_cli([*argv, "--max-nfev", "2", "--out", "est"], tmp_path, uuid.uuid4().hex)
    assert first.returncode == 0, first.stderr
    other = run_cli([*argv, "--max-nfev", "3", "--out", "est"], tmp_path, uuid.uuid4().hex)
    assert other.returncode == 2 and "(max_nfev 2 -> 3)" in other.stderr, other.stderr
    # one per record and battery structure fitted (somewhere under est/)
    done = sorted((tmp_path / "est").rglob("*.result.pkl"))[0]
    done.write_bytes(b"")
    again = run_cli([*argv, "--max-nfev", "2", "--out", "est"], tmp_path, uuid.uuid4().hex)
    assert again.returncode == 0, again.stderr
    assert f"{done.name} is damaged (EOFError); redoing that fit" in again.stderr
    assert done.stat().st_size > 0


def test_warnings_are_one_line(tmp_path: Path) -> None:
    """A DataWarning reaches the user as ``crank <command>: warning: …``, not in Python's
    format with the source file, line number and the code line."""
    from error_cases import RECORD

    text = RECORD.read_text(encoding="utf-8").replace("# fs [Hz]: 1000.0", "# fs [Hz]: 500.0")
    assert text != RECORD.read_text(encoding="utf-8")
    (tmp_path / "rec.csv").write_text(text, encoding="utf-8")
    result = run_cli(
        ["simulate", "--compare", "rec.csv", "--duration", "0.05", "--out", "run"],
        tmp_path,
        uuid.uuid4().hex,
    )
    assert result.returncode == 0, result.stderr
    warned = [line for line in result.stderr.splitlines() if "warning" in line.lower()]
    assert warned and all(line.startswith("crank simulate: warning: ") for line in warned)
    assert "warnings.warn" not in result.stderr and ".py:" not in result.stderr


def test_diagnosis_text_states_no_result_from_failed_forecasts_or_unphysical_fits() -> None:
    """Issue #22 class 3: "SOC -50 % ... will not start, 0 rpm" although every forecast
    simulation failed. A failed forecast says so; an estimate outside 0…100 % is no result."""
    from diagnosis.report import summary_text

    forecast = {
        "temperature_C": -20.0,
        "SOC_0": -0.5,
        "start_speed_rpm": 117.0,
        "mean_rpm": 0.0,
        "mean_rpm_std": None,
        "min_rpm": 0.0,
        "starts": False,
        "outcome": "failed: FMU 'Battery': fmi2GetReal returned error at t = 0 s",
        "p_start": None,
        "samples": 4,
        "failed_simulations": 4,
    }
    diagnosis = {
        "estimates": {
            "SOC_0": {"value": -0.5, "std": 0.3},
            "R_00_ratio": {"value": 1.2, "std": 0.1},
            "C_0_ratio": {"identifiable": False},
        },
        "temperature_C": 30.0,
        "sensors_words": "engine speed only",
        "forecast": [forecast],
    }
    text = summary_text(diagnosis)
    assert "outside the physical range (SOC -50 %)" in text and "% charged" not in text
    assert "At -20 °C no forecast can be given" in text and "4 of 4 draws failed" in text
    assert "will not start" not in text and "0 rpm" not in text
    diagnosis["estimates"]["SOC_0"]["value"] = 0.8  # physical: only the forecast failed
    text = summary_text(diagnosis)
    assert "about 80 % charged" in text and "(failed: FMU 'Battery'" in text
    assert "will not start" not in text


def test_physics_departures_name_reversal_and_chattering() -> None:
    """The two departures of class 1, on hand-made runs: a healthy crank has none."""
    import numpy as np

    from cranking.step_check import physics_departures

    t = np.linspace(0.0, 1.0, 1001)
    healthy = {"time": t, "omega": 20.0 * (1 - np.exp(-t / 0.1)), "T_em": 500.0 + 0 * t}
    assert physics_departures(healthy) == []
    backwards = dict(healthy, omega=healthy["omega"] - 22.0 * np.exp(-((t - 0.5) ** 2) / 1e-3))
    (reason,) = physics_departures(backwards)
    # 20·(1 - e^-5) - 22 = -2.135 rad/s = -20.4 rpm at the dip
    assert "the engine turns backwards (-20.4 rpm at t = 0.5 s)" in reason
    chatter = dict(healthy, T_em=np.where(np.arange(t.size) % 2, 1e4, -1e4))
    (reason,) = physics_departures(chatter)
    assert "changes sign in 1000 of 1001 steps" in reason


def test_step_check_refuses_a_run_that_departs_from_physics() -> None:
    """`check_step` on a finished run whose coupling figures pass (the defaults at 1 ms) but
    whose torque chatters: refused for that reason (the CLI's last guard of class 1)."""
    import numpy as np

    from cranking.simulate import select_parameters
    from cranking.step_check import check_step

    parameters, _ = select_parameters(2, None, -20.0, 0.9)
    t = np.linspace(0.0, 1.0, 1001)
    run = {"time": t, "omega": 18.0 + 0 * t, "I": 500.0 + 0 * t, "SOC": 0.9 + 0 * t}
    assert check_step(2, parameters, {**run, "T_em": 300.0 + 0 * t}, 1e-3).verdict == "ok"
    chatter = {**run, "T_em": np.where(np.arange(t.size) % 2, 1e4, -1e4)}
    check = check_step(2, parameters, chatter, 1e-3)
    assert check.verdict == "refused"
    assert "the starter torque T_em chatters" in check.reasons[0]


def test_full_battery_soc_is_reported_though_at_its_upper_bound() -> None:
    """Issue #22 class 10, a surviving mutant: the diagnosis withholds an estimate for the
    identifiability verdict's reasons, but SOC_0 at its bound (a full battery) is an answer.
    The exemption must match the verdict's own wording (a renamed reason went unnoticed)."""
    import numpy as np

    from diagnosis.condition import _reasons
    from estimation.identifiability import assess
    from estimation.space import ParameterSpace
    from fmus.parameters import physical_defaults

    base = physical_defaults()
    base["Battery"]["SOC_0"] = 1.0
    space = ParameterSpace.from_keys(["Battery.SOC_0", "Battery.R_00"], base)
    u = space.scale([1.0, base["Battery"]["R_00"]])
    cov = np.diag([1e-6, 1e-6])
    verdict = assess(space, u, cov, np.eye(2), np.array([True, True]), np.ones(2), np.ones(2), 1e-3)
    assert verdict.undetermined["Battery.SOC_0"] and verdict.undetermined["Battery.R_00"]
    assert _reasons(verdict, "Battery.SOC_0") == []  # full: reported (with a warning)
    assert _reasons(verdict, "Battery.R_00") == verdict.undetermined["Battery.R_00"]


def test_master_refuses_a_non_integer_value_for_an_integer_parameter(built: Path) -> None:
    """Issue #22 class 10, a surviving mutant: Master.run(parameters=...) truncated 5.5
    cylinders to 5 instead of refusing the value (Engine2.n_cyl is an FMI Integer)."""
    from orchestrator import Master, MasterOptions, read_ssp

    with Master(read_ssp(built / "Model2.ssp"), MasterOptions()) as master:
        with pytest.raises(ValueError, match="n_cyl") as refused:
            master.run(0.002, {"Engine2": {"n_cyl": 5.5}})
        assert "5.5" in str(refused.value), refused.value
        result = master.run(0.002, {"Engine2": {"n_cyl": 5.0}})  # an integral float is fine
        assert result.time[-1] == pytest.approx(0.002)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 400 kB tmpfs at ``tmp_path/disk`` (a real ENOSPC); skipped where mounting is not
    allowed (the disk-full cases of class 17 test the same through RLIMIT_FSIZE anywhere)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(disk)],
        capture_output=True,
        text=True,
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "--lazy", str(disk)], check=False)


@pytest.mark.parametrize(
    "program, argv, written",
    [
        ("crank", ["simulate", "--duration", "10", "--out", "run"], "run/result.csv"),
        ("crank", ["campaign", "--temperatures=20", "--jobs", "1", "--out", "camp"], "camp/"),
        ("orchestrator", ["run", "{ssp}", "--stop", "8", "--out", "r.csv"], "r.csv"),
    ],
    ids=["simulate", "campaign", "orchestrator"],
)
def test_a_full_disk_names_the_file_and_leaves_no_output(
    small_disk: Path, built: Path, tmp_path: Path, program: str, argv: list[str], written: str
) -> None:
    """Issue #22 class 9: "No space left on device" with the path, and no empty or partial
    output folder, on a real full file system (the temporary files of the run elsewhere)."""
    ssp = str(built / "Model2.ssp")
    (tmp_path / "tmp").mkdir()
    env = dict(os.environ, TMPDIR=str(tmp_path / "tmp"))
    done = subprocess.run(
        [sys.executable, "-m", program, *(a.replace("{ssp}", ssp) for a in argv)],
        cwd=small_disk,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = [line for line in done.stderr.splitlines() if ": error: " in line]
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert "No space left on device" in lines[0] and written.split("/")[0] in lines[0], lines[0]
    assert "Traceback" not in done.stderr
    assert not list(small_disk.iterdir()), "output left on the full disk"
