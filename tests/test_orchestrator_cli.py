"""`python -m orchestrator run` through the real command line, in a subprocess.

Good runs are checked against independent paths: the `crank` application's own simulation
of Model 2 (its parameters from `cranking.systems`, not from the SSP's bindings) and
`fmpy.simulate_fmu` on single test FMUs. Bad input must end with exit status 2 and one line
on stderr, without traceback, leaving existing files alone.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from cli_checks import catches, default_signals, numpy_loaded, processes_tagged
from typed_fmus import typed_fmus_fixture  # noqa: F401  (pytest fixture)

from cranking.artifacts import ssp_path
from cranking.simulate import select_parameters, signal_names, simulate

ROOT = Path(__file__).resolve().parent.parent


def orchestrator(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "orchestrator", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def read_csv(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True, deletechars="", dtype=None)


def test_model2_ssp_reproduces_crank_simulate(tmp_path):
    ssp = ssp_path(2, None).resolve()
    done = orchestrator("run", ssp, "--stop", "3", "--out", "r.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Model2: 0 -> 3 s, 3000 steps (h = 0.001 s, gauss-seidel)" in done.stdout
    table = read_csv(tmp_path / "r.csv")
    # crank simulate --model 2 at its default operating point (+20 °C, SOC 0.9), which the
    # SSP's parameter bindings hold.
    parameters, _ = select_parameters(2, None, None, None)
    crank = simulate(2, parameters, 3.0)
    np.testing.assert_allclose(table["time"], crank.columns["time"], rtol=0, atol=1e-12)
    for column, name in signal_names(2).items():
        np.testing.assert_allclose(
            table[name], crank.columns[column], rtol=1e-12, atol=1e-12, err_msg=column
        )


def test_single_fmu_with_default_experiment_like_fmpy(typed_fmus, tmp_path):
    done = orchestrator(
        "run", typed_fmus["counter"], "--out", "r.csv", "--plot", "r.png", cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    assert "ended at t = 0.5 s by TCounter: limit 5 reached: n = 5" in done.stdout
    table = read_csv(tmp_path / "r.csv")
    reference = fmpy.simulate_fmu(str(typed_fmus["counter"]))[:-1]  # its repeated last row
    np.testing.assert_allclose(table["time"], reference["time"], atol=1e-12)
    np.testing.assert_array_equal(table["TCounter.n"], reference["n"])
    assert (tmp_path / "r.png").stat().st_size > 10_000
    assert "run TCounter: 100.0 %" in done.stderr or "run TCounter:" in done.stderr


def test_input_csv_and_params_like_fmpy(typed_fmus, tmp_path):
    (tmp_path / "u.csv").write_text("time,u\n0,0\n0.5,1\n1,1\n")
    done = orchestrator(
        "run", typed_fmus["hiccup"], "--stop", "1", "--step", "0.05", "--extrapolation", "0",
        "--input", "u.csv", "--param", "t_event=-1", "--param", "THiccup.tau=0.25",
        "--out", "r.csv", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    u = np.array([(0.0, 0.0), (0.5, 1.0), (1.0, 1.0)], dtype=[("time", float), ("u", float)])
    reference = fmpy.simulate_fmu(
        str(typed_fmus["hiccup"]),
        stop_time=1.0,
        output_interval=0.05,
        input=u,
        start_values={"t_event": -1.0, "tau": 0.25},
    )
    table = read_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(table["THiccup.x"], reference["x"], rtol=1e-13, atol=1e-16)


def test_input_timing_step_records_feedthrough_like_fmpy(typed_fmus, tmp_path):
    """TSwitch: level = 1 if x < 0.5 else 0, direct feedthrough of the input x = t (0 .. 1 s).
    --input-timing step records at t the output of the input held over the step that ended
    at t, as fmpy does; the default (point) records the output of the input at t."""
    (tmp_path / "x.csv").write_text("time,x\n0,0\n1,1\n")
    reference = fmpy.simulate_fmu(
        str(typed_fmus["switch"]),
        stop_time=1.0,
        output_interval=0.1,
        input=np.array([(0.0, 0.0), (1.0, 1.0)], dtype=[("time", float), ("x", float)]),
    )
    level = {}
    for timing in ("point", "step"):
        done = orchestrator(
            "run", typed_fmus["switch"], "--stop", "1", "--step", "0.1", "--extrapolation",
            "0", "--input", "x.csv", "--input-timing", timing, "--out", f"{timing}.csv",
            cwd=tmp_path,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        level[timing] = read_csv(tmp_path / f"{timing}.csv")["TSwitch.level"]
    np.testing.assert_array_equal(level["step"], reference["level"])
    # x < 0.5 up to t = 0.4 at the point (0.5 is not below); held x = t - 0.1 until t = 0.5
    np.testing.assert_array_equal(level["point"], [1] * 5 + [0] * 6)
    np.testing.assert_array_equal(level["step"], [1] * 6 + [0] * 5)


def test_discard_retried_from_the_command_line(typed_fmus, tmp_path):
    args = ("run", typed_fmus["hiccup"], "--stop", "1", "--step", "0.1", "--param", "u=1")
    failed = orchestrator(*args, cwd=tmp_path)
    assert failed.returncode == 2
    assert failed.stderr.strip().endswith("crosses t_event: retry smaller")
    assert "in the step t = 0.4 -> 0.5 s" in failed.stderr
    retried = orchestrator(*args, "--retry-discards", cwd=tmp_path)
    assert retried.returncode == 0, retried.stderr
    assert "discarded by an FMU: 1" in retried.stdout


def test_invalid_model_description_named_then_run_with_no_validate(typed_fmus, tmp_path):
    """pythonfmu 0.7 declares an Integer input without variability "continuous" (FMI 2.0
    forbids it): one line naming file, variable and rule; --no-validate runs it as fmpy's
    simulate_fmu(validate=False) does."""
    fmu = typed_fmus["loose"]
    refused = orchestrator("run", fmu, cwd=tmp_path)
    assert refused.returncode == 2
    line = refused.stderr.strip()
    assert "\n" not in line and "Traceback" not in line and "internal error" not in line
    assert str(fmu) in line
    assert 'The variable "k" (line ' in line
    assert 'is of type Integer and must have variability != "continuous"' in line
    assert line.endswith("--no-validate (MasterOptions.validate=False) runs it anyway")
    done = orchestrator("run", fmu, "--no-validate", "--out", "r.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    table = read_csv(tmp_path / "r.csv")
    reference = fmpy.simulate_fmu(str(fmu), validate=False)
    np.testing.assert_allclose(table["time"], reference["time"], atol=1e-12)
    np.testing.assert_allclose(table["TLoose.y"], reference["y"], rtol=1e-15)
    np.testing.assert_allclose(table["TLoose.y"][-1], 2.0, rtol=1e-12)  # y' = k = 2 for 1 s


FMI1_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="1.0" modelName="Old" modelIdentifier="Old"
  guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}" numberOfContinuousStates="0"
  numberOfEventIndicators="0">
<ModelVariables><ScalarVariable name="x" valueReference="0" causality="output"><Real/>
</ScalarVariable></ModelVariables>
<Implementation><CoSimulation_StandAlone><Capabilities/></CoSimulation_StandAlone>
</Implementation></fmiModelDescription>
"""


def test_other_fmi_versions_named_in_one_line(tmp_path):
    with zipfile.ZipFile(tmp_path / "Old.fmu", "w") as zf:
        zf.writestr("modelDescription.xml", FMI1_XML)
        zf.writestr("binaries/linux64/Old.so", b"")
    done = orchestrator("run", "Old.fmu", "--stop", "1", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().endswith(
        "'Old' is an FMI 1.0 FMU; FMI 1.0 is not supported (FMI 2.0 and 3.0 Co-Simulation are)"
    ), done.stderr


def test_ctrl_c_keeps_the_result_so_far(tmp_path):
    """SIGINT mid-run: exit 130, "interrupted at t = … s", the rows up to there in --out."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "orchestrator", "run", str(ssp_path(2, None).resolve())]
    proc = subprocess.Popen(
        [*cmd, "--stop", "60", "--out", "r.csv"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,  # a Ctrl-C: not ignored, however pytest was started
    )
    # Wait until it is stepping (its first progress line), then interrupt.
    deadline = time.monotonic() + 120
    first = ""
    while "run Model2:" not in first and time.monotonic() < deadline:
        first += proc.stderr.read(1)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert last.startswith("python -m orchestrator run: interrupted at t = "), last
    assert "the result up to there is in r.csv" in last and "Traceback" not in err
    table = read_csv(tmp_path / "r.csv")
    t_end = float(last.split("t = ")[1].split(" s")[0])
    assert 0 < table["time"][-1] <= t_end + 1e-9 < 60
    np.testing.assert_allclose(np.diff(table["time"]), 1e-3, rtol=1e-6)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("moment", ["imports", "0.2s", "0.6s"])
def test_stop_signal_while_starting_up_is_one_line(tmp_path, moment, signum):
    """Ctrl-C or SIGTERM while ``python -m orchestrator run`` imports (numpy loaded: fmpy,
    scipy and the master still to come) and 0.2 s and 0.6 s after its own code started:
    exit 128 + the signal, one line, no traceback, no process left, no --out.  Before, the
    package's ``__init__`` imported everything before ``__main__`` could install a handler:
    SIGINT was Python's KeyboardInterrupt traceback and SIGTERM ended the process without a
    word (exit -15).

    The sign that its code runs is its SIGTERM handler in place or numpy loaded (the old
    code's first sign): a signal during the interpreter's own start-up (its site imports,
    before any line of the package) is Python's, whatever the package does.  A timed moment
    that falls after the imports on a fast machine meets the run's own handler ("interrupted
    at t = …"): the same exit status and one line, so it cannot fail for speed; the
    "imports" moment waits for numpy and so always lands in the imports."""
    tag = uuid.uuid4().hex
    env = dict(os.environ, PYTHONPATH=str(ROOT), CRANK_TEST_TAG=tag)
    ssp = str(ssp_path(2, None).resolve())
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator", "run", ssp, "--stop", "60", "--out", "r.csv"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=default_signals,
    )  # fmt: skip

    def running() -> bool:
        if moment == "imports":
            return numpy_loaded(proc.pid)
        return catches(proc.pid, signal.SIGTERM) or numpy_loaded(proc.pid)

    deadline = time.monotonic() + 60
    while not running() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    if moment != "imports":
        time.sleep(float(moment[:-1]))
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err
    said = [x for x in err.replace("\r", "\n").splitlines() if "interrupted" in x]
    by = "" if signum == signal.SIGINT else f" by {signal.Signals(signum).name}"
    assert len(said) == 1, err
    if moment == "imports" or not said[0].startswith("python -m orchestrator run:"):
        assert said == [f"python -m orchestrator: interrupted{by}"], err
        assert not (tmp_path / "r.csv").exists()
    else:  # a fast machine: the run had started (its handler; "at t = …" once stepping)
        assert said[0].startswith(f"python -m orchestrator run: interrupted{by}"), err
    deadline = time.monotonic() + 10
    while processes_tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not processes_tagged(tag), "a process of the run survives"


def test_input_csv_with_a_byte_order_mark_reads_as_without(typed_fmus, tmp_path):
    """A spreadsheet's UTF-8 export starts with a BOM: the same run as the plain file, not
    "first column must be 'time', not '\\ufefftime'" (probe round 6)."""
    ssp = str(ssp_path(2, None).resolve())
    battery = Path(ssp).parent / "fmus" / "Battery.fmu"
    table = "time,I\n0,100\n0.02,300\n0.05,50\n"
    (tmp_path / "plain.csv").write_text(table, encoding="utf-8")
    (tmp_path / "bom.csv").write_text(table, encoding="utf-8-sig")
    for name in ("plain", "bom"):
        done = orchestrator("run", battery, "--stop", "0.05", "--input", f"{name}.csv",
                            "--out", f"r_{name}.csv", cwd=tmp_path)  # fmt: skip
        assert done.returncode == 0, done.stderr
    assert (tmp_path / "r_bom.csv").read_text() == (tmp_path / "r_plain.csv").read_text()


def test_a_failed_replace_names_the_target_not_its_temporary(tmp_path):
    """The atomic write's temporary is the user's file for the message: a folder that went
    away names ``…/r.csv``, not ``…/.r.<hex>.partial.csv``."""
    from orchestrator.console import atomic_path

    target = tmp_path / "gone" / "r.csv"
    with pytest.raises(OSError) as e, atomic_path(target) as tmp:
        tmp.write_text("x")
    assert e.value.filename == str(target), e.value


@pytest.mark.parametrize("named", ["temporary", "nothing"])
def test_a_full_disk_names_the_target_not_its_temporary(tmp_path, named):
    """A full disk met while writing the temporary (the error names the hidden
    ``.r.<hex>.partial.csv``, or nothing when it came from a write to an open file) is
    reported as the user's ``r.csv``, and the temporary is gone."""
    import errno

    from orchestrator.console import atomic_path

    target = tmp_path / "r.csv"
    with pytest.raises(OSError) as e, atomic_path(target) as tmp:
        tmp.write_text("x")
        name = str(tmp) if named == "temporary" else None
        raise OSError(errno.ENOSPC, "No space left on device", name)
    assert (e.value.errno, e.value.filename) == (errno.ENOSPC, str(target)), e.value
    assert list(tmp_path.iterdir()) == []


def test_package_exports_load_on_first_use():
    """``import orchestrator`` imports none of its modules but the loader itself,
    ``lazy_exports`` (standard library only), so that ``__main__`` can install its
    stop-signal handlers first; each export still resolves, to the object of its module, and
    an unknown name is an AttributeError."""
    code = (
        "import sys, orchestrator\n"
        "loaded = [m for m in sys.modules if m.startswith('orchestrator.')]\n"
        "assert loaded == ['orchestrator.lazy_exports'], loaded\n"
        "assert 'numpy' not in sys.modules\n"
        "import importlib\n"
        "for name in orchestrator.__all__:\n"
        "    value = getattr(orchestrator, name)\n"
        "    assert value.__module__.startswith('orchestrator.'), name\n"
        "assert set(orchestrator.__all__) <= set(dir(orchestrator))\n"
        "from orchestrator import Master, console\n"
        "assert Master is importlib.import_module('orchestrator.master').Master\n"
        "try:\n"
        "    orchestrator.nope\n"
        "except AttributeError as e:\n"
        "    assert 'nope' in str(e)\n"
        "else:\n"
        "    raise SystemExit('no AttributeError')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr


BAD = [
    (("run", "missing.ssp"), "missing.ssp: no such file"),
    (("run", "notes.txt"), "notes.txt: expected an .ssp or .fmu file"),
    (("run", "{counter}", "--stop", "-1"), "--stop must be > 0, got '-1'"),
    (("run", "{counter}", "--stop", "abc"), "--stop must be a number, got 'abc'"),
    (("run", "{counter}", "--param", "limit"), "--param expects component.variable=value"),
    (("run", "{counter}", "--param", "limit=abc"), "--param limit=abc: not a valid Integer"),
    (("run", "{counter}", "--param", "nope=1"), "TCounter has no variable 'nope'"),
    (("run", "{counter}", "--param", "Other.limit=1"), "TCounter has no variable 'Other.limit'"),
    (("run", "{counter}", "--param", "limit=2147483648"),
     "--param limit=2147483648: TCounter.limit is Integer: 2147483648 does not fit an "
     "fmi2Integer (32 bits: -2147483648 ... 2147483647)"),
    (("run", "{counter}", "--param", "limit=-2147483649"), "-2147483649 does not fit"),
    (("run", "{counter}", "--input", "big.csv"),
     "big.csv: column 'inc': at t = 1 s 3000000000.0 does not fit an fmi2Integer"),
    (("run", "{counter}", "--input", "none.csv"), "--input none.csv: no such file"),
    (("run", "{counter}", "--input", "bad.csv"), "bad.csv: row 3, column 'inc': 'x' is not"),
    (("run", "{counter}", "--input", "col.csv"), "column 'n': TCounter.n is not an input"),
    (("run", "{counter}", "--record", "TCounter.m"), "component 'TCounter' has no variable 'm'"),
    (("run", "{counter}", "--out", "taken.csv"), "--out taken.csv: exists; pass --overwrite"),
    (("run", "{counter}", "--out", "no/r.csv"), "--out no/r.csv: folder no does not exist"),
    (("run", "{sampler}", "--step", "0.15"), "not a whole multiple of the fixed step 0.1 s"),
    (("run", "{sampler}", "--adaptive"), "adaptive steps need canHandleVariableCommunication"),
    (("run", "{tank}", "--param", "unit=km", "--stop", "1"), "unit must be 'm' or 'mm'"),
]  # fmt: skip


@pytest.mark.parametrize(("args", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_input_is_one_line_exit_2(typed_fmus, tmp_path, args, message):
    (tmp_path / "notes.txt").write_text("not a model\n")
    (tmp_path / "bad.csv").write_text("time,inc\n0,1\n1,x\n")
    (tmp_path / "col.csv").write_text("time,n\n0,1\n")
    (tmp_path / "big.csv").write_text("time,inc\n0,1\n1,3e9\n")
    (tmp_path / "taken.csv").write_text("my own data\n")
    argv = [a.format(**{k: str(v) for k, v in typed_fmus.items()}) for a in args]
    done = orchestrator(*argv, cwd=tmp_path)
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert "Traceback" not in done.stderr
    assert (tmp_path / "taken.csv").read_text() == "my own data\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "bad.csv",
        "big.csv",
        "col.csv",
        "notes.txt",
        "taken.csv",
    ]


HALF_BUILT = """
import sys
from orchestrator.console import run_command

class HalfBuilt:
    '''Stands for a ZipFile whose __init__ the stop cut short (CI, 25 Dec): its __del__
    fails on the attribute __init__ never set.'''
    def __init__(self):
        raise KeyboardInterrupt
    def __del__(self):
        self._writing

def command(args):
    HalfBuilt()
    return 0

sys.exit(run_command("demo", command, None, "DEMO_DEBUG"))
"""


def test_a_stop_inside_a_constructor_is_one_line_without_its_del_traceback(tmp_path):
    """A Ctrl-C that lands inside a constructor leaves a half-built object, freed as the stop
    is reported; its failing ``__del__`` printed Python's "Exception ignored … Traceback"
    after the one line (test_stop_signal_while_starting_up_is_one_line, once in CI: a
    ZipFile opening the SSP).  Now: exit 130, the one line, nothing else."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run(
        [sys.executable, "-c", HALF_BUILT], capture_output=True, text=True, env=env, timeout=60
    )
    assert done.returncode == 130, done.stderr
    assert done.stderr.splitlines() == ["demo: interrupted"], done.stderr
