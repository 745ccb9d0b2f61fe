"""Compiled twins of the physics (``fmus.native``, ``fmus.packaging.cythonize``).

Same equations, same integrator decisions: the compiled and the pure-Python FMUs must give the
same co-simulation (the issue asks for 1e-9 relative; they agree bit for bit). An FMU whose
twin cannot be used (removed, or named for another Python) must run on its Python modules and
say so once in its log. These checks need Cython and a C compiler; without them the build is
pure and there is nothing to compare.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cranking.simulate import signal_names
from cranking.systems import full_parameters, operating_point
from fmus import native
from fmus.packaging import cythonize
from orchestrator import Master, MasterOptions, read_ssp

pytestmark = pytest.mark.skipif(
    cythonize.unavailable() is not None, reason=f"no compiled build: {cythonize.unavailable()}"
)

# Steps one FMU alone with a constant input and prints its log and one final output:
# argv = FMU file, input name, input value, output name.
RUN_FMU = """
import json, sys
from pathlib import Path
from fmpy import extract
from orchestrator.slave import Slave
fmu, input_name, value, output = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
slave = Slave(Path(fmu).stem, Path(extract(fmu)), logging_on=True)
slave.setup_experiment(0.0)
slave.enter_initialization_mode()
slave.exit_initialization_mode()
slave.set_real((slave.real_vr(input_name),), [value])
for k in range(200):
    slave.do_step(k * 1e-3, 1e-3)
log = [r.message for r in slave._log if "compiled physics" in r.message]
print(json.dumps({"output": slave.get_real((slave.real_vr(output),))[0], "log": log}))
slave.close()
"""

# (FMU, input, value, output) whose run exercises its compiled modules: the engine at 600 N.m
# turns the crank in 0.2 s; the battery delivers 400 A (its U_b depends on every state).
RUNS = {
    "Engine2": ("T_em", 600.0, "omega"),
    "Battery": ("I", 400.0, "U_b"),
    "StarterMotor1": ("U_b", 22.0, "I"),
}

BUILD = """
import sys
from pathlib import Path
from cranking.artifacts import build
build(Path(sys.argv[1]), pure=sys.argv[2] == "pure")
"""


@pytest.fixture(scope="module")
def builds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The five FMUs built twice, compiled and --pure, and the SSPs of each.

    Each build runs in a fresh interpreter, as build_fmus.py does: pythonfmu's builder keeps
    state in the process (staged modules), which earlier tests of the session may have left.
    """
    out = {}
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    for flavour in ("compiled", "pure"):
        root = tmp_path_factory.mktemp(flavour)
        subprocess.run(
            [sys.executable, "-c", BUILD, str(root), flavour],
            check=True,
            timeout=600,
            env=env,
            capture_output=True,
        )
        out[flavour] = root
    return out


def test_compiled_build_ships_twins_and_the_python_modules(builds: dict[str, Path]) -> None:
    """Each FMU: one stable-ABI twins file holding the modules its slave computes with (the
    manifest's), and the Python modules beside them."""
    for fmu, modules in cythonize.MODULES_OF.items():
        with zipfile.ZipFile(builds["compiled"] / "fmus" / f"{fmu}.fmu") as z:
            names = z.namelist()
            folder = f"/{native.FOLDER}/"
            manifest = json.loads(
                z.read(next(n for n in names if n.endswith(folder + "manifest.json")))
            )
        twins = [n.split(folder, 1)[1] for n in names if folder in n and n.endswith(".so")]
        assert twins == [f"{native.TWINS}{native.STABLE_SUFFIX}"], fmu
        assert sorted(manifest["modules"]) == sorted(modules), fmu
        assert manifest["abi"] == cythonize.STABLE.abi, fmu
        assert any(n.endswith("/physics/engine.py") for n in names)
    assert set().union(*cythonize.MODULES_OF.values()) == set(cythonize.COMPILED)
    with zipfile.ZipFile(builds["pure"] / "fmus" / "Engine2.fmu") as z:
        assert not [n for n in z.namelist() if native.FOLDER in n]


# Imports the compiled modules of an unpacked FMU's package in this interpreter (no fmpy, no
# pythonfmu) and prints what loaded and one value each computes; argv = resources, package.
IMPORT_TWINS = """
import importlib, json, sys
sys.path.insert(0, sys.argv[1])
package = sys.argv[2]
importlib.import_module(package)  # installs its finder of compiled twins
native = importlib.import_module(package + ".native")
engine = importlib.import_module(package + ".physics.engine")
geometry = importlib.import_module(package + ".physics.geometry")
importlib.import_module(package + ".integrator")
print(json.dumps({
    "compiled": sorted(native.compiled(package)),
    "fallbacks": native.fallbacks(package),
    "mu": repr(engine.oil_viscosity(253.15)),
}))
"""


def test_twins_load_on_every_cpython_found(builds: dict[str, Path], tmp_path: Path) -> None:
    """Every CPython >= 3.10 of this machine loads Engine2's one twins file (no fallback) and
    computes the same bits; the interpreters need nothing installed."""
    pythons = _pythons()
    if len(pythons) < 2:
        pytest.skip("only the building CPython on this machine")
    with zipfile.ZipFile(builds["compiled"] / "fmus" / "Engine2.fmu") as z:
        z.extractall(tmp_path)
    resources = tmp_path / "resources"
    package = next(p.name for p in resources.iterdir() if p.name.startswith("crankfmu_"))
    seen = {}
    for version, exe in pythons.items():
        done = subprocess.run(
            [exe, "-I", "-c", IMPORT_TWINS, str(resources), package],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
        seen[version] = json.loads(done.stdout.strip().splitlines()[-1])
    for version, run in seen.items():
        assert run["compiled"] == ["integrator", "physics.engine", "physics.geometry"], version
        assert run["fallbacks"] == {}, version
    assert len({run["mu"] for run in seen.values()}) == 1, seen


def _pythons() -> dict[str, str]:
    """This interpreter and every other CPython >= 3.10 on PATH or under pyenv, by version."""
    found = {"{}.{}".format(*sys.version_info[:2]): sys.executable}
    candidates = [shutil.which(f"python3.{minor}") for minor in range(10, 20)]
    pyenv = Path(os.environ.get("PYENV_ROOT") or Path.home() / ".pyenv") / "versions"
    candidates += [str(p / "bin" / "python") for p in sorted(pyenv.glob("3.[1-9][0-9]*"))]
    code = "import sys; print(sys.implementation.name, '%d.%d' % sys.version_info[:2])"
    for exe in filter(None, candidates):
        try:
            done = subprocess.run([exe, "-c", code], capture_output=True, text=True, timeout=30)
            name, version = done.stdout.split()
        except (OSError, subprocess.SubprocessError, ValueError):
            continue
        if name == "cpython" and tuple(map(int, version.split("."))) >= (3, 10):
            found.setdefault(version, exe)
    return found


@pytest.mark.parametrize("model", [1, 2])
def test_compiled_and_pure_fmus_agree(builds: dict[str, Path], model: int) -> None:
    """One process, both builds (their packages are named apart): every signal identical."""
    parameters = full_parameters(model, operating_point(model, -20.0, 0.9))
    names = tuple(signal_names(model).values())
    results = {}
    for flavour, root in builds.items():
        with Master(read_ssp(root / f"Model{model}.ssp"), MasterOptions(record=names)) as m:
            results[flavour] = m.run(0.4, parameters)
    compiled, pure = results["compiled"], results["pure"]
    for name in names:  # C's libm and IEEE arithmetic in the same order: bit for bit
        assert np.array_equal(compiled[name], pure[name]), name
    assert np.max(pure[f"Engine{model}.omega"]) > 5.0  # the crank has turned


def _run(fmu: Path) -> dict:
    """RUN_FMU in a fresh interpreter: module caching must not hide a fallback."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    input_name, value, output = RUNS[fmu.stem]
    done = subprocess.run(
        [sys.executable, "-c", RUN_FMU, str(fmu), input_name, str(value), output],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


_FAST: dict[Path, dict] = {}  # FMU with all its twins -> its run (the same for every case)


def _without_twin(fmu: Path, out: Path, rename: str | None) -> Path:
    """A copy of `fmu` whose twins file is removed, or renamed to `rename`."""
    twins = f"/{native.FOLDER}/{native.TWINS}{native.STABLE_SUFFIX}"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            name = info.filename
            if name.endswith(twins):
                if rename is None:
                    continue
                name = name.replace(native.STABLE_SUFFIX, rename)
            dst.writestr(name, src.read(info.filename))
    return out


@pytest.mark.parametrize(
    ("fmu", "rename"),
    [
        ("Engine2", None),
        ("Engine2", ".cpython-39-x86_64-linux-gnu.so"),
        ("Battery", None),
        ("StarterMotor1", ".cpython-39-x86_64-linux-gnu.so"),
    ],
)
def test_fmu_without_a_usable_twin_runs_python_and_says_so_once(
    builds: dict[str, Path], tmp_path: Path, fmu: str, rename: str | None
) -> None:
    """Every module of the FMU's twins file falls back, named in the one warning."""
    path = builds["compiled"] / "fmus" / f"{fmu}.fmu"
    if path not in _FAST:
        _FAST[path] = _run(path)
    fast = _FAST[path]
    assert fast["log"] == []
    slow = _run(_without_twin(path, tmp_path / path.name, rename))
    assert len(slow["log"]) == 1
    for module in cythonize.MODULES_OF[fmu]:
        why = f"{module}: no {native.TWINS}{native.SUFFIX} or {native.TWINS}{native.STABLE_SUFFIX}"
        assert why in slow["log"][0]
    assert slow["output"] == pytest.approx(fast["output"], rel=1e-9)
    assert abs(fast["output"]) > 1.0  # the crank has turned / the battery has a voltage
