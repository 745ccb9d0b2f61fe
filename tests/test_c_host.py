"""The FMUs in a non-Python host: a small C program loads them with dlopen (issue Interoperability).

``tests/c_host/fmi2_host.c`` is compiled with gcc and runs Battery, StarterMotor2 and Engine2
from extracted FMU folders.  The pythonfmu wrapper inside each FMU does not link libpython and
starts an embedded interpreter itself (``Py_Initialize``) when none is running, so the C host
needs the environment recipe of docs/using-fmus.md (:func:`embedded_python_env`):

* ``LD_PRELOAD=<LIBDIR>/<INSTSONAME>`` (e.g. ``.../lib/libpython3.11.so.1.0``): provides the
  Python C API symbols the wrapper was linked against.  Without it the shim cannot load the
  wrapper: ``undefined symbol: _Py_NoneStruct`` (tested below).
* ``PYTHONHOME=<sys.base_prefix>`` (``prefix:exec_prefix`` if they differ): the embedded
  interpreter is configured with program name ``python3`` and would otherwise derive its
  prefix from the first ``python3`` on PATH.  If that is a *different* Python (here Debian's
  /usr/bin/python3 3.11.2 versus the pyenv 3.11.7 libpython) it loads a foreign stdlib and
  fails (``ModuleNotFoundError: No module named 'math'``).  PYTHONHOME pins the stdlib to the
  preloaded library's own installation, whatever PATH says.
* ``PYTHONPATH`` is not needed: the FMUs import only the stdlib, their own code and
  pythonfmu's .py files, all under ``resources/``, which the wrapper puts on ``sys.path``.

The printed values are compared with the same FMU run in-process through fmpy's
``FMU2Slave`` (same inputs, same steps).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

pytest.importorskip("fmpy")

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmus.packaging.build import build_all

HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi2_host.c"
MODELS = ("Battery", "StarterMotor2", "Engine2")
H = 1e-3
REL_TOL = 1e-12


def find_libpython() -> Path | None:
    """The shared libpython of the running interpreter (runtime soname first), or None."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    multiarch = sysconfig.get_config_var("MULTIARCH") or ""
    for name in ("INSTSONAME", "LDLIBRARY"):
        lib = sysconfig.get_config_var(name)
        if not lib or ".so" not in lib:  # e.g. "libpython3.11.a" of a static build
            continue
        for folder in (libdir, os.path.join(libdir, multiarch)):
            path = Path(folder, lib)
            if path.is_file():
                return path
    return None


def python_home() -> str:
    """PYTHONHOME for the embedded interpreter: the *base* installation, never a venv."""
    if sys.base_prefix == sys.base_exec_prefix:
        return sys.base_prefix
    return f"{sys.base_prefix}{os.pathsep}{sys.base_exec_prefix}"


def embedded_python_env(libpython: Path | None, base: dict[str, str] | None = None) -> dict:
    """The documented recipe: LD_PRELOAD of libpython plus PYTHONHOME (no PYTHONPATH needed).

    Inherited ``PYTHON*`` variables and ``LD_PRELOAD`` are dropped so that the test does not
    depend on the developer's shell.  ``libpython=None`` gives the same environment without
    LD_PRELOAD (the failure case).
    """
    env = {
        k: v
        for k, v in (os.environ if base is None else base).items()
        if not k.startswith("PYTHON") and k != "LD_PRELOAD"
    }
    env["PYTHONHOME"] = python_home()
    if libpython is not None:
        env["LD_PRELOAD"] = str(libpython)
    return env


LIBPYTHON = find_libpython()
COMPILER = shutil.which("gcc") or shutil.which("cc")

pytestmark = [
    pytest.mark.skipif(
        not sys.platform.startswith("linux"), reason="the C host test uses binaries/linux64"
    ),
    pytest.mark.skipif(
        COMPILER is None, reason="no C compiler (gcc or cc) on PATH (Debian: gcc libc6-dev)"
    ),
    pytest.mark.skipif(
        LIBPYTHON is None,
        reason=f"no shared libpython for {sys.executable}: Py_ENABLE_SHARED="
        f"{sysconfig.get_config_var('Py_ENABLE_SHARED')}, no "
        f"{sysconfig.get_config_var('INSTSONAME')} in {sysconfig.get_config_var('LIBDIR')} "
        f"(Debian: apt-get install libpython{sys.version_info[0]}.{sys.version_info[1]}); "
        "a non-Python host cannot preload one",
    ),
]


class Fmu:
    def __init__(self, fmu_path: Path, unzip_dir: Path) -> None:
        md = read_model_description(str(fmu_path))
        self.name = md.modelName
        self.dir = unzip_dir
        self.guid = md.guid
        self.model_identifier = md.coSimulation.modelIdentifier
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("c_host") / "fmi2_host"
    cmd = [COMPILER, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2"]
    cmd += ["-o", str(exe), str(HOST_SOURCE), "-ldl"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert result.returncode == 0, f"$ {' '.join(cmd)}\n{result.stdout}{result.stderr}"
    return exe


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Fmu]:
    root = tmp_path_factory.mktemp("c_host_fmus")
    out = {}
    for path in build_all(root / "fmus", list(MODELS)):
        unzip_dir = Path(extract(str(path), unzipdir=str(root / path.stem)))
        fmu = Fmu(path, unzip_dir)
        out[fmu.name] = fmu
    return out


def run_host(
    host: Path,
    fmu: Fmu,
    n_steps: int,
    outputs: list[str],
    settings: dict[str, float],
    env: dict[str, str],
) -> subprocess.CompletedProcess:
    args = [str(host), str(fmu.dir), fmu.model_identifier, fmu.guid, str(n_steps), repr(H)]
    args.append(",".join(str(fmu.vr[n]) for n in outputs))
    args += [f"{fmu.vr[name]}={value!r}" for name, value in settings.items()]
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=120, check=False)


def run_fmpy(fmu: Fmu, n_steps: int, outputs: list[str], settings: dict[str, float]):
    """The same call sequence in-process through fmpy's FMU2Slave."""
    slave = FMU2Slave(
        guid=fmu.guid,
        unzipDirectory=str(fmu.dir),
        modelIdentifier=fmu.model_identifier,
        instanceName=fmu.model_identifier,
    )
    out_vrs = [fmu.vr[n] for n in outputs]
    rows = []
    slave.instantiate(loggingOn=False)
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        if settings:
            slave.setReal([fmu.vr[n] for n in settings], list(settings.values()))
        slave.exitInitializationMode()
        rows.append([0.0, *slave.getReal(out_vrs)])
        for i in range(n_steps):
            t, t_next = i * H, (i + 1) * H
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=t_next - t)
            rows.append([t_next, *slave.getReal(out_vrs)])
        slave.terminate()
    finally:
        slave.freeInstance()
    return rows


def parse_csv(stdout: str) -> list[list[float]]:
    return [[float(x) for x in line.split(",")] for line in stdout.splitlines() if line]


def max_rel_diff(a: list[list[float]], b: list[list[float]]) -> float:
    worst = 0.0
    for row_a, row_b in zip(a, b, strict=True):
        for x, y in zip(row_a, row_b, strict=True):
            scale = max(abs(x), abs(y))
            if scale > 0.0:
                worst = max(worst, abs(x - y) / scale)
    return worst


CASES = {
    # name: (model, steps, settings by variable name)
    "Battery_I500": ("Battery", 500, {"I": 500.0}),
    "StarterMotor2_Ub24_omega10": ("StarterMotor2", 50, {"U_b": 24.0, "omega": 10.0}),
    "Engine2_Tem1500": ("Engine2", 500, {"T_em": 1500.0}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_c_host_matches_fmpy(case: str, host: Path, fmus: dict[str, Fmu]) -> None:
    model, n_steps, settings = CASES[case]
    fmu = fmus[model]
    t0 = time.perf_counter()
    result = run_host(host, fmu, n_steps, fmu.outputs, settings, embedded_python_env(LIBPYTHON))
    elapsed = time.perf_counter() - t0
    assert result.returncode == 0, f"exit {result.returncode}\n{result.stderr}"
    # The slaves log nothing in a healthy run; anything on stderr would be a warning.
    assert result.stderr == "", result.stderr
    c_rows = parse_csv(result.stdout)
    py_rows = run_fmpy(fmu, n_steps, fmu.outputs, settings)
    assert len(c_rows) == n_steps + 1
    assert [r[0] for r in c_rows] == [r[0] for r in py_rows]
    diff = max_rel_diff(c_rows, py_rows)
    print(f"{case}: {n_steps} steps in {elapsed:.3f} s, max relative difference {diff:.3g}")
    assert diff <= REL_TOL
    if model == "StarterMotor2":
        # Algebraic: I = U_b/(R_em + kappa_em·K_g·omega) with the physical defaults.
        assert c_rows[-1][1] == pytest.approx(24.0 / (0.008 + 0.00015 * (158 / 12) * 10.0))
    else:
        # The states moved: the outputs left their initial values.
        assert c_rows[-1][1:] != c_rows[0][1:]


def test_engine_is_cranked_in_the_c_host(host: Path, fmus: dict[str, Fmu]) -> None:
    fmu = fmus["Engine2"]
    result = run_host(
        host, fmu, 500, ["theta", "rpm"], {"T_em": 1500.0}, embedded_python_env(LIBPYTHON)
    )
    assert result.returncode == 0, result.stderr
    t, theta, rpm = parse_csv(result.stdout)[-1]
    assert t == pytest.approx(0.5)
    assert theta > 4 * 3.141592653589793  # through all five compressions at least once
    assert rpm > 100.0


def test_recipe_does_not_depend_on_path(host: Path, fmus: dict[str, Fmu]) -> None:
    """PYTHONHOME pins the stdlib even if PATH's first python3 is another installation."""
    fmu = fmus["StarterMotor2"]
    env = embedded_python_env(LIBPYTHON, base={"PATH": "/usr/bin:/bin"})
    result = run_host(host, fmu, 3, fmu.outputs, {"U_b": 24.0, "omega": 0.0}, env)
    assert result.returncode == 0, result.stderr
    assert parse_csv(result.stdout)[-1][1] == pytest.approx(24.0 / 0.008)  # I = U_b/R_em


def test_without_ld_preload_the_python_symbols_are_missing(
    host: Path, fmus: dict[str, Fmu]
) -> None:
    fmu = fmus["Battery"]
    result = run_host(host, fmu, 1, ["U_b"], {"I": 500.0}, embedded_python_env(None))
    assert result.returncode == 9, result.stderr  # EXIT_LOAD_FAILED
    assert result.stdout == ""
    # The shim reports why it could not load the pythonfmu wrapper (fmi2Fatal, dlerror text)
    # and fmi2Instantiate returns NULL.
    match = re.search(r"undefined symbol: (_?Py\w+)", result.stderr)
    assert match, result.stderr
    assert match.group(1) == "_Py_NoneStruct"  # the symbol FMI-NOTES.md documents
    assert f"{fmu.model_identifier}_pythonfmu.so" in result.stderr
    assert "[fmi2Fatal]" in result.stderr
    assert "fmi2Instantiate returned NULL" in result.stderr


def test_bad_parameter_gives_fmi2error_with_log_message(host: Path, fmus: dict[str, Fmu]) -> None:
    fmu = fmus["Battery"]
    result = run_host(
        host, fmu, 10, ["U_b"], {"I": 500.0, "C_0": -1.0}, embedded_python_env(LIBPYTHON)
    )
    assert result.returncode == 3, result.stderr  # fmi2Error
    assert "fmi2ExitInitializationMode returned fmi2Error (status 3)" in result.stderr
    assert re.search(
        r"\[fmi2Error\] Battery \(logStatusError\): .*parameter C_0 = -1\.0 \[A\.s\] must be > 0",
        result.stderr,
    ), result.stderr
    assert result.stdout == ""  # no step was taken
