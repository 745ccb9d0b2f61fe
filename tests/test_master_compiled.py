"""The compiled fixed step (`orchestrator/_step.pyx`) against the Python step it mirrors.

Same FMUs, same options, one master with `compiled_step=False` (the reference) and one with
the default: the recorded signals, the coupling values, the loop statistics, the FMI call
counts and the inverse Jacobians must agree bit for bit, because the compiled step makes the
same FMI calls with the same arguments in the same order and does the same floating-point
operations (no fused multiply-add). Failures must end the same way: the same exception with
the same message, the same state of the master. Where the module is missing or its mirrored
sources changed, the master falls back to Python and says so once.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)
from test_master_errors import DISCARD, FATAL, faulty_system
from test_master_loops import RECORD, loop_system

from cranking.artifacts import write_systems
from cranking.simulate import signal_names
from cranking.systems import full_parameters, operating_point
from orchestrator import FMUError, Master, MasterOptions, compiled_step, read_ssp

ROOT = Path(__file__).resolve().parents[1]

if compiled_step.unavailable() is not None:
    if os.environ.get("CI"):  # CI builds it (build_fmus.py): a missing module is a failure
        raise RuntimeError(f"compiled master step unavailable: {compiled_step.unavailable()}")
    pytest.skip(
        f"compiled master step unavailable: {compiled_step.unavailable()}",
        allow_module_level=True,
    )


@pytest.fixture(scope="module")
def systems(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return write_systems(tmp_path_factory.mktemp("compiled_step"), fmu_dir)


def both(system, stop: float, parameters=None, **options):
    """Run `system` with the Python step and with the compiled step; (python, compiled)."""
    results = []
    for compiled in (False, True):
        with Master(system, MasterOptions(compiled_step=compiled, **options)) as m:
            results.append((m.run(stop, parameters=parameters), dict(m._state.jacobians)))
    (python, j_python), (fast, j_fast) = results
    assert python.summary["hot_path"] == "python: MasterOptions.compiled_step is False"
    assert fast.summary["hot_path"] == "compiled"
    assert j_python.keys() == j_fast.keys()
    for k in j_python:
        assert np.array_equal(j_python[k], j_fast[k])
    return python, fast


def assert_same_run(python, fast) -> None:
    assert np.array_equal(python.time, fast.time)
    assert np.array_equal(python.values, fast.values)
    keys = ("steps", "loop_solves", "loop_iterations", "loop_evaluations", "max_loop_iterations")
    assert {k: python.summary[k] for k in keys} == {k: fast.summary[k] for k in keys}
    for name, fmu in python.summary["fmus"].items():
        assert fast.summary["fmus"][name]["calls"] == fmu["calls"], name


@pytest.mark.parametrize(
    "options",
    [
        {},  # the defaults: Gauss-Seidel, extrapolation 0, Newton
        {"extrapolation": 1},  # cranking.simulate's choice
        {"algorithm": "jacobi", "extrapolation": 1},
        {"loop_solver": "fixed-point"},
        {"algorithm": "jacobi", "loop_solver": "none"},  # the loop closed with a delay
    ],
)
@pytest.mark.parametrize("model", [1, 2])
def test_cranking_runs_are_bit_identical(systems, model, options):
    parameters = full_parameters(model, operating_point(model, -20.0, 0.9))
    record = tuple(signal_names(model).values())
    python, fast = both(
        read_ssp(systems[model - 1]), 0.25, parameters, step=1e-3, record=record, **options
    )
    assert_same_run(python, fast)
    omega = fast[f"Engine{model}.omega"]
    assert omega[-1] > omega[0]  # the starter has accelerated the engine from rest
    if model == 2:  # the battery/starter loop is solved at every point
        assert fast.summary["loop_solves"] == fast.summary["steps"] + 2
        if options.get("loop_solver", "newton") == "newton":
            assert fast.summary["max_loop_iterations"] == 2


def test_a_run_continued_in_pieces_is_the_same_run(systems):
    """State crosses between Python and C at every advance_to: the pieces must not show."""
    model = 2
    parameters = full_parameters(model, operating_point(model, -20.0, 0.9))
    runs = {}
    for compiled in (False, True):
        options = MasterOptions(
            step=1e-3, record=tuple(signal_names(model).values()), compiled_step=compiled
        )
        with Master(read_ssp(systems[1]), options) as m:
            whole = m.run(0.2, parameters=parameters)
            m.start(parameters)
            for stop in (0.05, 0.0505, 0.12, 0.2):  # 0.0505: a short step off the grid
                m.advance_to(stop)
            runs[compiled] = (whole, m.result())
    (whole, pieces), (fast_whole, fast_pieces) = runs[False], runs[True]
    assert_same_run(whole, fast_whole)
    assert_same_run(pieces, fast_pieces)
    assert pieces.time.size == whole.time.size + 1  # the point 0.0505
    before = pieces.time <= 0.05 + 1e-12  # up to the short step: the same run
    assert np.array_equal(fast_pieces.values[before], fast_whole.values[: before.sum()])


@pytest.mark.parametrize("mode", [DISCARD, FATAL])
def test_fmu_failures_end_the_same_way(master_fmus, mode):
    errors, times, paths = [], [], []
    for compiled in (False, True):
        m = Master(
            faulty_system(master_fmus, mode), MasterOptions(step=0.01, compiled_step=compiled)
        )
        try:
            with pytest.raises(FMUError) as info:
                m.run(1.0)
            errors.append(info.value)
            times.append(m.time)
            paths.append(m.summary()["hot_path"])
        finally:
            m.close()
    python, fast = errors
    assert paths == ["python: MasterOptions.compiled_step is False", "compiled"]
    assert str(fast) == str(python)
    assert (fast.component, fast.function, fast.status, fast.time) == (
        python.component,
        python.function,
        python.status,
        python.time,
    )
    assert (fast.terminated, fast.retryable) == (python.terminated, python.retryable)
    assert times[0] == times[1] == pytest.approx(0.5)  # the start of the failed step


@pytest.mark.parametrize("solver", ["newton", "fixed-point"])
def test_a_loop_that_does_not_converge_warns_the_same_way(master_fmus, solver):
    """One iteration allowed, at a tolerance that one iteration cannot reach."""
    events, messages = [], []
    for compiled in (False, True):
        options = MasterOptions(
            step=0.1,
            loop_solver=solver,
            record=RECORD,
            loop_max_iterations=1,
            loop_rtol=1e-17,
            loop_atol=0.0,
            on_nonconvergence="warn",
            compiled_step=compiled,
        )
        with (
            warnings.catch_warnings(record=True) as caught,
            Master(loop_system(master_fmus), options) as m,
        ):
            warnings.simplefilter("always")
            result = m.run(1.0)
        assert result.summary["hot_path"].startswith("compiled" if compiled else "python")
        events.append(result.summary["events"])
        messages.append([str(w.message) for w in caught])
    assert len(events[1]) > 2  # not only at initialization: in the compiled steps, too
    assert events[0] == events[1]
    assert messages[0] == messages[1]


def test_an_interrupted_run_keeps_what_it_recorded(systems):
    """An exception from the progress callback (Ctrl-C) leaves the same master state."""
    model = 2
    parameters = full_parameters(model, operating_point(model, -20.0, 0.9))

    def progress(t: float, _stop: float) -> None:
        if t >= 0.05:
            raise KeyboardInterrupt

    runs = []
    for compiled in (False, True):
        options = MasterOptions(
            step=1e-3, record=tuple(signal_names(model).values()), compiled_step=compiled
        )
        with Master(read_ssp(systems[1]), options) as m:
            m.start(parameters)
            with pytest.raises(KeyboardInterrupt):
                m.advance_to(0.2, progress)
            runs.append((m.time, m.result()))
    (t_python, python), (t_fast, fast) = runs
    assert t_python == t_fast == pytest.approx(0.05)
    assert fast.time[-1] == t_fast
    assert_same_run(python, fast)


def test_options_it_does_not_cover_take_the_python_step(master_fmus):
    with Master(loop_system(master_fmus), MasterOptions(step=0.1, strong_coupling=True)) as m:
        assert m.run(0.3).summary["hot_path"] == "python: strong coupling"


def test_an_edited_mirrored_source_is_not_shadowed(monkeypatch):
    edited = compiled_step.digests() | {"communication_step.py": "0" * 64}
    monkeypatch.setattr(compiled_step, "digests", lambda: edited)
    module, why = compiled_step._load()
    assert module is None
    assert why == "communication_step.py changed since orchestrator._step was built"

    def unreadable() -> dict[str, str]:
        raise FileNotFoundError("_step.pyx")

    monkeypatch.setattr(compiled_step, "digests", unreadable)
    assert compiled_step._load() == (None, "cannot read the mirrored sources (_step.pyx)")


def test_without_the_module_the_python_step_runs_and_says_so_once(systems):
    """A process in which the compiled module cannot be imported (as if never built)."""
    script = f"""
import logging, sys
sys.modules["orchestrator._step"] = None  # import fails as for a missing extension module
logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
from orchestrator import Master, MasterOptions, read_ssp
for _ in range(2):
    with Master(read_ssp({str(systems[1])!r}), MasterOptions(step=1e-3)) as m:
        print(m.run(0.01).summary["hot_path"])
"""
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True
    )
    lines = done.stderr.splitlines()
    said = [line for line in lines if "compiled master step unavailable" in line]
    assert len(said) == 1, done.stderr
    assert said[0].startswith("orchestrator.compiled_step: ")
    assert "orchestrator._step is not built for this Python" in said[0]
    printed = done.stdout.splitlines()
    assert len(printed) == 2 and all(p.startswith("python: orchestrator._step") for p in printed)


def test_a_stale_build_is_a_warning_the_command_line_shows(systems, tmp_path):
    """A build whose mirrored sources changed since (a checkout without `build_fmus.py`).

    The package is copied with its built module and `slave.py` edited by one comment line;
    without any logging set up (as under `crank`), the fallback must reach stderr once,
    naming the file and the remedy. A module never built stays at INFO (tested above).
    """
    copy = tmp_path / "orchestrator"
    shutil.copytree(ROOT / "orchestrator", copy)
    with (copy / "slave.py").open("a", encoding="utf-8") as f:
        f.write("# edited after the build\n")
    script = f"""
from orchestrator import Master, MasterOptions, read_ssp
for _ in range(2):
    with Master(read_ssp({str(systems[1])!r}), MasterOptions(step=1e-3)) as m:
        print(m.run(0.01).summary["hot_path"])
"""
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stderr.splitlines() == [
        "compiled master step out of date (slave.py changed since orchestrator._step was "
        "built): running the Python step, about 2x slower; run build_fmus.py"
    ], done.stderr
    printed = done.stdout.splitlines()
    assert printed == ["python: slave.py changed since orchestrator._step was built"] * 2
