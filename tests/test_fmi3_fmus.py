"""The five FMUs as FMI 3.0 Co-Simulation FMUs (pythonfmu3), from the same slaves and physics.

``build_all(..., fmi=3)`` builds them from the physics classes of ``fmus.slaves`` and the
variable table of ``fmus.spec`` that the FMI 2.0 builds use (``fmus.slaves.fmi3`` is the only
FMI 3-specific code). Held here: fmpy's validation; the model description equal to the FMI 2
build's variable by variable (unit, min/max, start, description, causality, variability,
Outputs and InitialUnknowns dependencies); each FMU on its own through ``fmpy.simulate_fmu``
with the cross-check inputs equal to the FMI 2 build (1e-12); state save/restore bit for bit;
a bad parameter reported as fmi3Error naming it; the compiled twins inside and used; Model 1
and Model 2 coupled by the master and the FMI 3 SSPs through ``python -m orchestrator run``
equal to the FMI 2 builds (1e-12). The FMU Compliance Checker does not read FMI 3.0 (held too).
Without pythonfmu3 (extra ``fmi3``) these tests skip, unless CRANK_REQUIRE_FMI3=1 (CI) makes a
missing pythonfmu3 a failure.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from test_fmus import assert_deflated_and_small
from third_party import FMUCHECK, third_party

from cranking.artifacts import write_systems
from fmus.packaging.build import FMI3_FOLDER, build_all
from fmus.packaging.crosscheck import input_signals, simulate
from fmus.spec import SPECS
from orchestrator import Master, MasterOptions, read_ssp

NAMES = list(SPECS)
REPO = Path(__file__).resolve().parent.parent

if os.environ.get("CRANK_REQUIRE_FMI3") == "1":
    import pythonfmu3  # noqa: F401  (CI: a missing pythonfmu3 is a failure)
else:
    pytest.importorskip("pythonfmu3")


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The five FMI 3 FMUs in ``fmi3/fmus/`` and their Model1/Model2.ssp in ``fmi3/``."""
    out = tmp_path_factory.mktemp("build") / FMI3_FOLDER
    build_all(out / "fmus", fmi=3)
    write_systems(out, out / "fmus")
    return out


def _variables(fmu: Path) -> dict[str, object]:
    return {v.name: v for v in read_model_description(str(fmu)).modelVariables}


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validation_clean(fmi3_dir: Path, name: str) -> None:
    fmu = fmi3_dir / "fmus" / f"{name}.fmu"
    assert read_model_description(str(fmu)).fmiVersion == "3.0"
    assert list(validate_fmu(str(fmu))) == []


@pytest.mark.parametrize("name", NAMES)
def test_model_description_is_the_fmi2_builds(fmu_dir: Path, fmi3_dir: Path, name: str) -> None:
    fmu2, fmu3 = fmu_dir / f"{name}.fmu", fmi3_dir / "fmus" / f"{name}.fmu"
    v2, v3 = _variables(fmu2), _variables(fmu3)
    independent = [n for n, v in v3.items() if v.causality == "independent"]
    assert independent == ["time"] and v3["time"].unit == "s"
    assert sorted(v2) == sorted(n for n in v3 if n != "time")
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    for n, a in v2.items():
        b = v3[n]
        assert b.type == types[a.type], n
        assert b.valueReference == a.valueReference, n
        for attr in ("causality", "variability", "initial", "description", "unit", "start"):
            assert getattr(b, attr) == getattr(a, attr), (n, attr)
        for attr in ("min", "max"):
            assert (getattr(b, attr) is None) == (getattr(a, attr) is None), (n, attr)
            if getattr(a, attr) is not None:
                assert float(getattr(b, attr)) == float(getattr(a, attr)), (n, attr)
    spec = SPECS[name]
    md2, md3 = read_model_description(str(fmu2)), read_model_description(str(fmu3))
    for field in ("outputs", "initialUnknowns"):
        deps2 = {
            u.variable.name: sorted(d.name for d in u.dependencies) for u in getattr(md2, field)
        }
        deps3 = {
            u.variable.name: sorted(d.name for d in u.dependencies) for u in getattr(md3, field)
        }
        assert deps3 == deps2, field
    # Real feedthrough, as fmus.spec declares it (e.g. StarterMotor2's I on U_b and omega).
    for var in spec.of_kind("output"):
        outputs3 = {u.variable.name: u for u in md3.outputs}
        assert sorted(d.name for d in outputs3[var.name].dependencies) == sorted(var.depends_on)


@pytest.mark.parametrize("name", NAMES)
def test_each_fmu_alone_equals_the_fmi2_build(fmu_dir: Path, fmi3_dir: Path, name: str) -> None:
    """fmpy.simulate_fmu with the cross-check inputs: 3 s at 1 ms, every output."""
    spec = SPECS[name]
    outputs = [v.name for v in spec.of_kind("output")]
    runs = [
        simulate(fmu, input_signals(name), outputs, spec.stop_time, spec.step_size)
        for fmu in (fmu_dir / f"{name}.fmu", fmi3_dir / "fmus" / f"{name}.fmu")
    ]
    assert len(runs[1]) == len(runs[0]) == round(spec.stop_time / spec.step_size) + 1
    for column in ("time", *outputs):
        np.testing.assert_allclose(runs[1][column], runs[0][column], rtol=1e-12, atol=1e-12)
    assert np.ptp(runs[0][outputs[0]]) > 0  # the inputs did move the FMU


def _instance(fmu: Path, messages: list[tuple[int, str]]) -> tuple[FMU3Slave, dict[str, int]]:
    md = read_model_description(str(fmu))
    slave = FMU3Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmu)),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=fmu.stem,
    )

    def logger(env, status, category, message) -> None:
        messages.append((int(status), message.decode()))

    slave.instantiate(loggingOn=False, logMessage=logger)
    return slave, {v.name: v.valueReference for v in md.modelVariables}


def test_bad_parameter_is_an_fmi3_error_naming_it(fmi3_dir: Path) -> None:
    messages: list[tuple[int, str]] = []
    slave, vr = _instance(fmi3_dir / "fmus" / "Battery.fmu", messages)
    try:
        slave.enterInitializationMode()
        slave.setFloat64([vr["C_0"]], [-1.0])
        slave.exitInitializationMode()  # pythonfmu3 cannot fail here (docs/using-fmus.md)
        assert messages[-1][0] == 3  # logged with status error, whatever loggingOn said
        assert "parameter C_0 = -1.0 [A.s] must be > 0" in messages[-1][1]
        with pytest.raises(FMICallException, match="status 3"):
            slave.doStep(0.0, 1e-3)
        assert "C_0 = -1.0 [A.s] must be > 0" in messages[-1][1]
        slave.reset()  # the instance stays usable
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.doStep(0.0, 1e-3)
        assert slave.getFloat64([vr["time"]]) == [1e-3]
    finally:
        slave.terminate()
        slave.freeInstance()


def test_state_save_restore_and_serialization_bit_for_bit(fmi3_dir: Path) -> None:
    messages: list[tuple[int, str]] = []
    slave, vr = _instance(fmi3_dir / "fmus" / "Engine2.fmu", messages)
    read = [vr[n] for n in ("omega", "theta", "T_p", "T_f", "h_sub", "time")]
    h = 1e-3
    try:
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.setFloat64([vr["T_em"]], [1500.0])
        for k in range(50):
            slave.doStep(k * h, h)
        state = slave.getFMUState()
        saved = slave.getFloat64(read)
        for k in range(50, 100):
            slave.doStep(k * h, h)
        first = slave.getFloat64(read)
        slave.setFMUState(state)
        assert slave.getFloat64(read) == saved
        for k in range(50, 100):
            slave.doStep(k * h, h)
        assert slave.getFloat64(read) == first
        copy = slave.deserializeFMUState(slave.serializeFMUState(state))
        slave.setFMUState(copy)
        assert slave.getFloat64(read) == saved
        assert saved[0] > 0 and saved[-1] == pytest.approx(0.05)
        slave.freeFMUState(state)
        slave.freeFMUState(copy)
    finally:
        slave.terminate()
        slave.freeInstance()
    assert [m for m in messages if m[0] >= 1] == []  # no warning: the compiled twins loaded


@pytest.mark.parametrize("name", NAMES)
def test_every_member_deflated_and_fmu_small(fmi3_dir: Path, name: str) -> None:
    """pythonfmu3's binaries are larger than pythonfmu's (its Windows DLL 178 kB deflated
    against 88 kB): the bound of the FMI 2 builds, MAX_FMU_BYTES, holds for these too."""
    assert_deflated_and_small(fmi3_dir / "fmus" / f"{name}.fmu")


@pytest.mark.parametrize("name", NAMES)
def test_compiled_twins_inside_as_in_the_fmi2_build(
    fmu_dir: Path, fmi3_dir: Path, name: str
) -> None:
    def twins(fmu: Path) -> tuple[dict, list[str]]:
        with zipfile.ZipFile(fmu) as z:
            members = [n for n in z.namelist() if "/_compiled/" in n]
            manifest = json.loads(z.read(next(n for n in members if n.endswith("manifest.json"))))
        return manifest, sorted(n.split("/_compiled/")[1] for n in members)

    manifest2, files2 = twins(fmu_dir / f"{name}.fmu")
    manifest3, files3 = twins(fmi3_dir / "fmus" / f"{name}.fmu")
    assert files3 == files2
    assert manifest3 == manifest2  # same CPython versions, same sources
    assert manifest3["abi"] and any(f.endswith(".so") for f in files3)


@pytest.mark.parametrize("model", [1, 2])
def test_models_coupled_by_the_master_equal_the_fmi2_builds(
    systems_dir: Path, fmi3_dir: Path, model: int
) -> None:
    """Model 1 and Model 2 (the SSPs' default parameters), 1 s at 1 ms, every output."""
    results = []
    for ssp in (systems_dir / f"Model{model}.ssp", fmi3_dir / f"Model{model}.ssp"):
        options = MasterOptions(step=1e-3, extrapolation=1, loop_solver="newton")
        with Master(read_ssp(ssp), options) as master:
            results.append(master.run(1.0))
    fmi2, fmi3 = results
    assert fmi3.names == fmi2.names and len(fmi2.time) == 1001
    np.testing.assert_allclose(fmi3.time, fmi2.time, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fmi3.values, fmi2.values, rtol=1e-12, atol=1e-12)
    omega = fmi2[f"Engine{model}.omega"]
    assert omega[-1] > 10.0  # the engine was cranked


@pytest.mark.parametrize("model", [1, 2])
def test_fmi3_ssp_runs_through_the_orchestrator_cli(
    systems_dir: Path, fmi3_dir: Path, tmp_path: Path, model: int
) -> None:
    """``python -m orchestrator run fmi3/ModelN.ssp``: the FMI 2 SSP's result, 0.5 s."""
    tables = []
    ssps = (("fmi2", systems_dir / f"Model{model}.ssp"), ("fmi3", fmi3_dir / f"Model{model}.ssp"))
    for tag, ssp in ssps:
        out = tmp_path / f"{tag}.csv"
        done = subprocess.run(
            [sys.executable, "-m", "orchestrator", "run", str(ssp), "--stop", "0.5", "--out", out],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr
        tables.append(np.genfromtxt(out, delimiter=",", names=True))
    assert tables[1].dtype.names == tables[0].dtype.names
    assert len(tables[0]) == 501
    for column in tables[0].dtype.names:
        np.testing.assert_allclose(tables[1][column], tables[0][column], rtol=1e-12, atol=1e-12)


def test_build_fmus_fmi_option_refuses_bad_values(tmp_path: Path) -> None:
    bad = subprocess.run(
        [sys.executable, "build_fmus.py", "--fmi", "4", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert bad.returncode == 2 and "--fmi: invalid choice: '4'" in bad.stderr
    hidden = (
        "import sys, runpy; sys.modules['pythonfmu3'] = None; "
        "sys.argv = ['build_fmus.py', '--fmi', '3', '--out', sys.argv[1]]; "
        "runpy.run_path('build_fmus.py', run_name='__main__')"
    )
    missing = subprocess.run(
        [sys.executable, "-c", hidden, str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert missing.returncode == 2
    (line,) = missing.stderr.strip().splitlines()  # one line, no traceback
    assert line.startswith("build_fmus.py: error: --fmi 3: pythonfmu3 is not installed")
    assert "pip install 'crank-cosim[fmi3]'" in line
    assert not any(tmp_path.iterdir())  # nothing built


def test_compliance_checker_does_not_read_fmi3(fmi3_dir: Path, tmp_path: Path) -> None:
    """What docs/using-fmus.md says: the FMU Compliance Checker CI runs on the FMI 2 builds
    stops at fmiVersion 3.0 (should a newer one read it, run it on these builds as well)."""
    log = tmp_path / "check.log"
    done = subprocess.run(
        [str(third_party(FMUCHECK)), "-e", str(log), str(fmi3_dir / "fmus" / "Battery.fmu")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    text = log.read_text() + done.stdout + done.stderr
    assert "This version of FMI standard is not supported (fmiVersion=3.0)" in text
    assert done.returncode != 0
