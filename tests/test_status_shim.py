"""The FMI 2.0 status shim turns logged errors into fmi2Error and keeps the instance alive.

Each test builds a tiny pythonfmu FMU from a slave script written into a temporary
directory, installs the shim (``fmus.packaging.shim``) and drives it through fmpy's
low-level ``FMU2Slave``.  Every slave script has its own module name: the Python
interpreter is shared by all FMUs of the process, so two slaves with the same module
name would silently share one module.

Log capture (one process-wide fmpy logger proxy, one long-lived ctypes callback) is in
``fmi_support``; the ``log`` fixture is in ``conftest``.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from ctypes import byref, c_int
from dataclasses import dataclass
from pathlib import Path

import pytest
from fmi_support import (
    CALLBACKS,
    FMI2_DISCARD,
    FMI2_ERROR,
    FMI2_FATAL,
    FMI2_OK,
    LogCapture,
    install_log_proxy,
)
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException  # not re-exported by fmpy.fmi2 in fmpy 0.3.32
from fmpy.fmi2 import FMU2Slave
from pythonfmu import FmuBuilder

from fmus.packaging.shim import compile_shim, install_shim

ERROR_STATE_TEXT = "instance is in error state; call fmi2Reset or fmi2SetFMUstate"

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None,
    reason="the status shim needs a C compiler",
)


# --------------------------------------------------------------------------------------
# slave scripts (class must read ``class X(Fmi2Slave):`` -- pythonfmu finds it by regex)
# --------------------------------------------------------------------------------------

PARAM_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class ShimParamSlave(Fmi2Slave):
    """Rejects a negative parameter p in exit_initialization_mode (logs, never raises)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = 1.0
        self.y = 0.0
        self.register_variable(
            Real("p", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        if self.p < 0:
            # '%' on purpose: the shim must pass the text through a "%s" format.
            self.log(f"parameter p = {self.p} must be >= 0 (100 % sure, not %s %d)",
                     Fmi2Status.error)

    def do_step(self, current_time, step_size):
        self.y = self.p * (current_time + step_size)
        return True
'''

DIVERGE_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real
from pythonfmu.enums import Fmi2Status


class ShimDivergeSlave(Fmi2Slave):
    """Integrates dx/dt = 1 and reports divergence once a step starts at t >= 0.5."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.t = 0.0
        # Both are registered, so both are part of the pythonfmu FMU state.
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        self.register_variable(Real("t", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time >= 0.5 - 1e-9:
            self.log(f"state x diverged at t = {current_time:.3f}", Fmi2Status.error)
            return False
        self.x += step_size
        self.t = current_time + step_size
        return True
'''

NORMAL_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class ShimNormalSlave(Fmi2Slave):
    """A well-behaved slave that chats with status OK on every step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 2.0
        self.y = 0.0
        self.register_variable(
            Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        )
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = self.k * (current_time + step_size)
        self.log(f"normal step to t = {current_time + step_size:.2f}", Fmi2Status.ok)
        return True
'''


# --------------------------------------------------------------------------------------
# building and loading
# --------------------------------------------------------------------------------------


@dataclass
class ShimmedFmu:
    path: Path
    unzip_dir: Path
    guid: str
    model_identifier: str
    vrs: dict[str, int]

    def slave(self, instance_name: str) -> FMU2Slave:
        return FMU2Slave(
            guid=self.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=self.model_identifier,
            instanceName=instance_name,
        )


@pytest.fixture(scope="module")
def shim_so(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return compile_shim(tmp_path_factory.mktemp("shim") / "fmi2_status_shim.so")


def _build_shimmed(root: Path, module_name: str, source: str, shim_so: Path) -> ShimmedFmu:
    src_dir = root / "src"
    src_dir.mkdir()
    script = src_dir / f"{module_name}.py"
    script.write_text(textwrap.dedent(source))
    fmu_path = FmuBuilder.build_FMU(
        script,
        dest=root,
        project_files=[],
        canGetAndSetFMUstate=True,
        canSerializeFMUstate=True,
    )
    md = read_model_description(str(fmu_path))
    model_identifier = md.coSimulation.modelIdentifier
    install_shim(fmu_path, model_identifier, shim_so)
    unzip_dir = Path(extract(str(fmu_path), unzipdir=str(root / "unzipped")))
    return ShimmedFmu(
        path=fmu_path,
        unzip_dir=unzip_dir,
        guid=md.guid,
        model_identifier=model_identifier,
        vrs={v.name: v.valueReference for v in md.modelVariables},
    )


@pytest.fixture(scope="module")
def param_fmu(tmp_path_factory: pytest.TempPathFactory, shim_so: Path) -> ShimmedFmu:
    root = tmp_path_factory.mktemp("param")
    return _build_shimmed(root, "shim_test_param_slave", PARAM_SLAVE, shim_so)


@pytest.fixture(scope="module")
def diverge_fmu(tmp_path_factory: pytest.TempPathFactory, shim_so: Path) -> ShimmedFmu:
    root = tmp_path_factory.mktemp("diverge")
    return _build_shimmed(root, "shim_test_diverge_slave", DIVERGE_SLAVE, shim_so)


@pytest.fixture(scope="module")
def normal_fmu(tmp_path_factory: pytest.TempPathFactory, shim_so: Path) -> ShimmedFmu:
    root = tmp_path_factory.mktemp("normal")
    return _build_shimmed(root, "shim_test_normal_slave", NORMAL_SLAVE, shim_so)


def _start(fmu: FMU2Slave, logging_on: bool = False) -> None:
    install_log_proxy()
    fmu.instantiate(loggingOn=logging_on, callbacks=CALLBACKS)


def _initialize(fmu: FMU2Slave) -> None:
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


# --------------------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------------------


def test_install_shim_layout(normal_fmu: ShimmedFmu, shim_so: Path) -> None:
    mi = normal_fmu.model_identifier
    with zipfile.ZipFile(normal_fmu.path) as z:
        names = set(z.namelist())
        assert z.read(f"binaries/linux64/{mi}.so") == shim_so.read_bytes()
        core = z.read(f"binaries/linux64/{mi}_pythonfmu.so")
    assert f"binaries/win64/{mi}.dll" in names  # untouched
    assert b"PySlaveInstance" in core  # the original pythonfmu wrapper

    # Installing twice keeps the wrapper (idempotent).
    install_shim(normal_fmu.path, mi, shim_so)
    with zipfile.ZipFile(normal_fmu.path) as z:
        assert z.read(f"binaries/linux64/{mi}_pythonfmu.so") == core
        assert z.read(f"binaries/linux64/{mi}.so") == shim_so.read_bytes()


def test_bad_parameter_gives_fmi2error_and_reset_recovers(
    param_fmu: ShimmedFmu, log: LogCapture
) -> None:
    vr_p, vr_y = param_fmu.vrs["p"], param_fmu.vrs["y"]
    fmu = param_fmu.slave("param1")
    _start(fmu, logging_on=False)
    try:
        fmu.setReal([vr_p], [-2.5])
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        with pytest.raises(FMICallException) as exc:
            fmu.exitInitializationMode()
        assert exc.value.status == FMI2_ERROR

        errors = log.with_status(FMI2_ERROR)
        assert len(errors) == 1, log.records
        assert errors[0].instance == "param1"
        assert errors[0].category == "logStatusError"
        assert errors[0].message == "parameter p = -2.5 must be >= 0 (100 % sure, not %s %d)"

        # The error is sticky: stepping is refused without running the slave.
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.0, 0.1)
        assert exc.value.status == FMI2_ERROR
        assert ERROR_STATE_TEXT in log.records[-1].message
        assert fmu.getReal([vr_p]) == [-2.5]  # Get* still works after fmi2Error

        # fmi2Reset brings back a fresh slave (p back to its default) ...
        fmu.reset()
        assert fmu.getReal([vr_p]) == [1.0]
        # ... which accepts a good parameter.
        log.records.clear()
        fmu.setReal([vr_p], [3.0])
        _initialize(fmu)
        fmu.doStep(0.0, 0.5)
        assert fmu.getReal([vr_y]) == [pytest.approx(1.5)]
        assert log.with_status(FMI2_ERROR) == []
        fmu.terminate()
    finally:
        fmu.freeInstance()


def test_diverging_step_gives_fmi2error_and_rollback_recovers(
    diverge_fmu: ShimmedFmu, log: LogCapture
) -> None:
    vr_x, vr_t = diverge_fmu.vrs["x"], diverge_fmu.vrs["t"]
    fmu = diverge_fmu.slave("diverge1")
    _start(fmu, logging_on=False)
    try:
        _initialize(fmu)
        h = 0.1
        t = 0.0
        for _ in range(3):
            fmu.doStep(t, h)
            t = round(t + h, 10)
        assert fmu.getReal([vr_t]) == [pytest.approx(0.3)]
        state = fmu.getFMUstate()

        fmu.doStep(0.3, h)
        fmu.doStep(0.4, h)
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.5, h)
        assert exc.value.status == FMI2_ERROR  # not fmi2Discard as with bare pythonfmu
        assert [r.message for r in log.with_status(FMI2_ERROR)] == ["state x diverged at t = 0.500"]

        # Still errored: fmi2DoStep is refused until the state is restored.
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.5, h)
        assert exc.value.status == FMI2_ERROR
        assert ERROR_STATE_TEXT in log.records[-1].message

        # Roll back to t = 0.3: the slave is alive and continues from there.
        fmu.setFMUstate(state)
        assert fmu.getReal([vr_t, vr_x]) == [pytest.approx(0.3), pytest.approx(0.3)]
        fmu.doStep(0.3, h)
        assert fmu.getReal([vr_t, vr_x]) == [pytest.approx(0.4), pytest.approx(0.4)]
        fmu.freeFMUstate(state)
        fmu.terminate()
    finally:
        fmu.freeInstance()


def test_refused_status_inquiry_does_not_lock_instance(
    diverge_fmu: ShimmedFmu, log: LogCapture
) -> None:
    fmu = diverge_fmu.slave("inquiry1")
    _start(fmu, logging_on=False)
    try:
        _initialize(fmu)
        # pythonfmu 0.7.0 answers fmi2GetStatus with "not supported" + fmi2Error; a
        # refused status inquiry must not put the instance into the error state.
        with pytest.raises(FMICallException) as exc:
            fmu.fmi2GetStatus(fmu.component, 0, byref(c_int()))  # fmi2DoStepStatus
        assert exc.value.status == FMI2_ERROR
        # Core statuses other than "success + logged error" pass through unchanged.
        with pytest.raises(FMICallException) as exc:
            fmu.fmi2GetIntegerStatus(fmu.component, 0, byref(c_int()))
        assert exc.value.status == FMI2_DISCARD
        assert fmu.getBooleanStatus(3) is False  # fmi2Terminated is supported
        fmu.doStep(0.0, 0.1)
        assert fmu.getRealStatus(2) == pytest.approx(0.1)  # fmi2LastSuccessfulTime
        fmu.terminate()
    finally:
        fmu.freeInstance()


def test_normal_slave_with_simulate_fmu(normal_fmu: ShimmedFmu, log: LogCapture) -> None:
    for logging_on in (False, True):
        captured = LogCapture()
        result = simulate_fmu(
            str(normal_fmu.path),
            stop_time=1.0,
            output_interval=0.25,
            debug_logging=logging_on,
            logger=captured,
        )
        install_log_proxy()  # simulate_fmu re-pointed the process-wide proxy
        assert result["y"][-1] == pytest.approx(2.0)
        assert result["time"][-1] == pytest.approx(1.0)
        assert all(r.status == FMI2_OK for r in captured.records), captured.records
        ok_messages = [m for m in captured.messages() if m.startswith("normal step")]
        if logging_on:
            assert ok_messages[-1] == "normal step to t = 1.00"
            assert len(ok_messages) == 4
        else:
            assert ok_messages == []


def test_debug_logging_categories(normal_fmu: ShimmedFmu, log: LogCapture) -> None:
    fmu = normal_fmu.slave("cat1")
    _start(fmu, logging_on=False)
    try:
        _initialize(fmu)
        fmu.doStep(0.0, 0.5)
        assert log.records == []
        fmu.setDebugLogging(True, ["logStatusWarning"])  # OK messages are "logAll"
        fmu.doStep(0.5, 0.25)
        assert log.records == []
        fmu.setDebugLogging(True, ["logAll"])
        fmu.doStep(0.75, 0.25)
        assert log.messages() == ["normal step to t = 1.00"]
        fmu.terminate()
    finally:
        fmu.freeInstance()


def test_two_fmus_and_two_instances_in_one_process(
    param_fmu: ShimmedFmu, diverge_fmu: ShimmedFmu, log: LogCapture
) -> None:
    good = param_fmu.slave("paramA")
    bad = param_fmu.slave("paramB")
    other = diverge_fmu.slave("divergeA")
    slaves = [good, bad, other]
    for s in slaves:
        _start(s)
    try:
        bad.setReal([param_fmu.vrs["p"]], [-1.0])
        for s in (good, other):
            _initialize(s)
        bad.setupExperiment(startTime=0.0)
        bad.enterInitializationMode()
        with pytest.raises(FMICallException) as exc:
            bad.exitInitializationMode()
        assert exc.value.status == FMI2_ERROR
        # The error belongs to instance paramB only ...
        assert [r.instance for r in log.with_status(FMI2_ERROR)] == ["paramB"]

        # ... its sibling and the other FMU keep stepping.
        for i in range(5):
            good.doStep(i * 0.1, 0.1)
            other.doStep(i * 0.1, 0.1)
        assert good.getReal([param_fmu.vrs["y"]]) == [pytest.approx(0.5)]
        assert other.getReal([diverge_fmu.vrs["x"]]) == [pytest.approx(0.5)]
        with pytest.raises(FMICallException) as exc:
            other.doStep(0.5, 0.1)
        assert exc.value.status == FMI2_ERROR
        with pytest.raises(FMICallException):
            bad.doStep(0.0, 0.1)
        good.doStep(0.5, 0.1)  # unaffected by both errors
        assert good.getReal([param_fmu.vrs["y"]]) == [pytest.approx(0.6)]
        assert {r.instance for r in log.with_status(FMI2_ERROR)} == {"paramB", "divergeA"}
    finally:
        for s in slaves:
            s.freeInstance()


def test_missing_pythonfmu_library_is_fatal_with_message(
    normal_fmu: ShimmedFmu, tmp_path: Path, log: LogCapture
) -> None:
    unzip_dir = Path(extract(str(normal_fmu.path), unzipdir=str(tmp_path / "broken")))
    core = unzip_dir / "binaries" / "linux64" / f"{normal_fmu.model_identifier}_pythonfmu.so"
    core.unlink()
    fmu = FMU2Slave(
        guid=normal_fmu.guid,
        unzipDirectory=str(unzip_dir),
        modelIdentifier=normal_fmu.model_identifier,
        instanceName="broken1",
    )
    install_log_proxy()
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(loggingOn=False, callbacks=CALLBACKS)
    fatal = log.with_status(FMI2_FATAL)
    assert len(fatal) == 1
    assert str(core) in fatal[0].message
    assert "No such file" in fatal[0].message  # dlerror() text
    fmu.freeLibrary()


def test_compile_error_is_reported(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import fmus.packaging.shim as shim

    bad = tmp_path / "bad.c"
    bad.write_text("int broken(void) { return }\n")
    monkeypatch.setattr(shim, "SHIM_SOURCE", bad)
    with pytest.raises(RuntimeError, match=r"compiling the FMI status shim failed") as exc:
        compile_shim(tmp_path / "bad.so")
    assert "bad.c" in str(exc.value)  # the compiler's diagnostics are included
    assert "-std=c99" in str(exc.value)  # ... and the command line


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        ("resources", "slavemodule.txt is missing"),
        ("slavemodule", "slavemodule.txt is missing"),
        ("module", "(named in slavemodule.txt) is not in"),
    ],
)
def test_slave_that_cannot_be_imported_is_an_error_not_a_crash(
    normal_fmu: ShimmedFmu, tmp_path: Path, log: LogCapture, damage: str, named: str
) -> None:
    """pythonfmu's core segfaults when resources/ lacks slavemodule.txt or the module it
    names; the shim checks both first and fails the instantiation with an fmi2Error log."""
    unzip_dir = Path(extract(str(normal_fmu.path), unzipdir=str(tmp_path / "broken")))
    resources = unzip_dir / "resources"
    if damage == "resources":
        shutil.rmtree(resources)
    elif damage == "slavemodule":
        (resources / "slavemodule.txt").unlink()
    else:
        (resources / "shim_test_normal_slave.py").unlink()
    fmu = FMU2Slave(
        guid=normal_fmu.guid,
        unzipDirectory=str(unzip_dir),
        modelIdentifier=normal_fmu.model_identifier,
        instanceName="unimportable",
    )
    install_log_proxy()
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(loggingOn=False, callbacks=CALLBACKS)
    errors = log.with_status(FMI2_ERROR)
    assert len(errors) == 1, log.records
    assert "cannot import the Python slave" in errors[0].message
    assert named in errors[0].message
    fmu.freeLibrary()


FRESH_COPIES = """
import sys, tempfile
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
folders = []
for k in range(3):  # as fmpy.simulate_fmu does: a fresh folder per run
    folder = extract(sys.argv[1], unzipdir=tempfile.mkdtemp(dir=sys.argv[2]))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="copy")
    fmu.instantiate()
    fmu.freeInstance()
    folders.append(str(folder) + "/")
loaded = {line.split()[-1] for line in open("/proc/self/maps") if "/binaries/linux64/" in line}
for folder in folders:
    print(sorted(p.rsplit("/", 1)[1] for p in loaded if p.startswith(folder)))
"""


def test_only_the_first_pythonfmu_core_keeps_its_shim_loaded(
    normal_fmu: ShimmedFmu, tmp_path: Path
) -> None:
    """The shim stays loaded (for its exit handler) only as long as its core does: the first
    pythonfmu core of a process can never be unloaded, later copies can, and then so can
    their shims, so an importer that unpacks the FMU afresh for every run does not pile up
    libraries."""
    result = subprocess.run(
        [sys.executable, "-c", FRESH_COPIES, str(normal_fmu.path), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )
    assert result.returncode == 0, result.stderr
    identifier = normal_fmu.model_identifier
    first, *later = [ast.literal_eval(line) for line in result.stdout.splitlines()]
    assert first == [f"{identifier}.so", f"{identifier}_pythonfmu.so"]
    assert later == [[], []]
