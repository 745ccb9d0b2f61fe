"""A process that used pythonfmu FMUs exits without writing into freed memory (valgrind).

pythonfmu 0.7.0's wrapper, if still loaded at exit (always so for the first one a process
loads), releases its interpreter state a second time after its C++ destructor freed it (see
`orchestrator.pythonfmu_exit` and "At process exit" in fmus/shim/fmi2_status_shim.c). On 18
Dec 2026 that aborted two of four full test runs after every test had passed ("corrupted
double-linked list", exit 134); most runs it goes unnoticed, so the tests watch the invalid
access itself: each runs a short script under valgrind's memcheck and counts the errors that
involve freed memory.

* the control: a bare pythonfmu FMU, instantiated and freed by plain fmpy, shows the defect
  (if it ever stops doing so, pythonfmu was fixed and the workarounds can go);
* this project's FMUs, in plain fmpy (any importer): their shim releases the state itself;
* a bare pythonfmu FMU through the master's `Slave`: released by `orchestrator.pythonfmu_exit`.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)

ROOT = Path(__file__).resolve().parents[1]
VALGRIND = shutil.which("valgrind")

if VALGRIND is None:
    if os.environ.get("CRANK_REQUIRE_VALGRIND") == "1":  # CI installs it (.ci/run)
        raise RuntimeError("CRANK_REQUIRE_VALGRIND=1 but valgrind is not installed")
    pytest.skip("valgrind is not installed (apt-get install valgrind)", allow_module_level=True)

PLAIN_FMPY = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="exit")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.doStep(0.0, 1e-3)
fmu.terminate()
fmu.freeInstance()
"""

THROUGH_SLAVE = """
import sys
from pathlib import Path
from fmpy import extract
from orchestrator.slave import Slave
slave = Slave("exit", Path(extract(sys.argv[1])), False)
slave.setup_experiment(0.0)
slave.enter_initialization_mode()
slave.exit_initialization_mode()
slave.do_step(0.0, 1e-3)
slave.close()
"""


def freed_memory_errors(script: str, fmu: Path, tmp_path: Path) -> list[str]:
    """valgrind's error reports of `script fmu` that involve freed memory (use after free,
    invalid free), each as its text; the script must run to its end."""
    log = tmp_path / "valgrind.log"
    memcheck = [VALGRIND, "-q", "--num-callers=12", f"--log-file={log}"]
    result = subprocess.run(
        [*memcheck, sys.executable, "-c", script, str(fmu)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert result.returncode == 0, result.stderr[-2000:]
    # Lines read "==<pid>== <text>"; an empty text ends one error report.
    blocks: list[str] = []
    current: list[str] = []
    for line in log.read_text().splitlines():
        text = line.partition("== ")[2] if line.startswith("==") else line
        if text.strip():
            current.append(text)
        elif current:
            blocks.append("\n".join(current))
            current = []
    if current:
        blocks.append("\n".join(current))
    return [b for b in blocks if "free'd" in b or "Invalid free" in b]


def test_bare_pythonfmu_fmu_writes_freed_memory_at_exit(master_fmus, tmp_path: Path) -> None:
    errors = freed_memory_errors(PLAIN_FMPY, master_fmus["lag"], tmp_path)
    assert len(errors) == 1, errors
    assert "finalizePythonInterpreter" in errors[0]  # the wrapper's library destructor
    assert "inside a block of size 128 free'd" in errors[0]  # its std::shared_ptr<PyState>


def test_our_fmus_exit_cleanly_in_any_importer(fmu_dir: Path, tmp_path: Path) -> None:
    assert freed_memory_errors(PLAIN_FMPY, fmu_dir / "Battery.fmu", tmp_path) == []


def test_master_makes_bare_pythonfmu_fmus_exit_cleanly(master_fmus, tmp_path: Path) -> None:
    assert freed_memory_errors(THROUGH_SLAVE, master_fmus["lag"], tmp_path) == []
