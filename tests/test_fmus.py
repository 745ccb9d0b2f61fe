"""The five built FMUs through fmpy: model description, standalone runs, FMU state, errors.

All FMUs come from one session build (``fmu_dir`` in conftest) and are driven through
fmpy's ``FMU2Slave`` (``fmi_support.open_fmu``), i.e. through the pythonfmu wrapper and the
status shim, exactly as a master sees them.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from fmi_support import FMI2_ERROR, LogCapture, OpenedFmu, install_log_proxy, open_fmu
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException  # not re-exported by fmpy.fmi2 in fmpy 0.3.32
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from fmus.parameters import ParameterSet, thesis_preset

NAMES = ("Battery", "StarterMotor1", "StarterMotor2", "Engine1", "Engine2")
INPUTS = {  # sensible operating points: cranking current, battery voltage, starter torque
    "Battery": {"I": 400.0},
    "StarterMotor1": {"U_b": 22.0, "omega": 15.0},
    "StarterMotor2": {"U_b": 22.0, "omega": 15.0},
    "Engine1": {"T_em": 1500.0},
    "Engine2": {"T_em": 1500.0},
}


@pytest.fixture(scope="module")
def fmus(fmu_dir: Path) -> dict[str, OpenedFmu]:
    return {name: open_fmu(fmu_dir / f"{name}.fmu") for name in NAMES}


@contextmanager
def instance(fmu: OpenedFmu, name: str) -> Iterator[FMU2Slave]:
    """An instantiated slave in initialization mode (the caller exits it), freed afterwards."""
    s = fmu.slave(name)
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        yield s
    finally:
        s.freeInstance()


@contextmanager
def running(fmu: OpenedFmu, name: str, **params: float) -> Iterator[FMU2Slave]:
    """An initialized slave with ``params`` set before exitInitializationMode."""
    with instance(fmu, name) as s:
        fmu.set(s, **params)
        s.exitInitializationMode()
        yield s


def steps(s: FMU2Slave, t: float, h: float, n: int) -> float:
    for _ in range(n):
        s.doStep(t, h)
        t += h
    return t


def variables(fmu: OpenedFmu, causality: str | None = None, type_: str = "Real") -> list[str]:
    return [
        v.name
        for v in fmu.md.modelVariables
        if v.type == type_ and (causality is None or v.causality == causality)
    ]


def non_parameters(fmu: OpenedFmu) -> list[str]:
    """Every Real that changes while running (inputs, outputs, locals incl. states)."""
    return [
        v.name for v in fmu.md.modelVariables if v.type == "Real" and v.causality != "parameter"
    ]


def error_messages(log: LogCapture) -> list[str]:
    return [r.message for r in log.with_status(FMI2_ERROR)]


# --------------------------------------------------------------------------------------
# model description
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validation_reports_no_problem(fmu_dir: Path, name: str) -> None:
    assert list(validate_fmu(str(fmu_dir / f"{name}.fmu"))) == []


MAX_FMU_BYTES = 600_000
"""Issue 23 asks for at most 0.6 MB per FMU (deflated), with compiled twins for CPython 3.10-3.13
(one stable-ABI file; docs/using-fmus.md) inside. 1 MB = 10^6 bytes here, so the bound also
holds for 1 MB = 2^20 bytes. For both builds, FMI 2 here and FMI 3 in test_fmi3_fmus.py
(measured in benchmarks/README.md, issue 23)."""


@pytest.mark.parametrize("name", NAMES)
def test_every_member_deflated_and_fmu_small(fmu_dir: Path, name: str) -> None:
    assert_deflated_and_small(fmu_dir / f"{name}.fmu")


def assert_deflated_and_small(path: Path) -> None:
    """Every member of FMU `path` deflated, the FMU at most `MAX_FMU_BYTES`."""
    with zipfile.ZipFile(path) as z:
        stored = [i.filename for i in z.infolist() if i.compress_type != zipfile.ZIP_DEFLATED]
        unpacked = sum(i.file_size for i in z.infolist())
    assert stored == []
    assert path.stat().st_size <= MAX_FMU_BYTES
    assert path.stat().st_size < 0.6 * unpacked  # the compression did something


@pytest.mark.parametrize("name", NAMES)
def test_model_description_complete(fmus: dict[str, OpenedFmu], name: str) -> None:
    fmu = fmus[name]
    md = fmu.md
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit, v.name
            assert v.unit in units, (v.name, v.unit)
    assert md.coSimulation.modelIdentifier == name
    assert md.coSimulation.canGetAndSetFMUstate is True
    assert md.coSimulation.canSerializeFMUstate is True
    de = md.defaultExperiment
    assert de is not None
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 3.0, 1e-3)
    outputs = variables(fmu, "output")
    assert [u.variable.name for u in md.initialUnknowns] == outputs
    with zipfile.ZipFile(fmu.path) as z:
        html = z.read("documentation/index.html").decode("utf-8")
    assert name in html


EXPECTED_DEPENDENCIES = {
    "Battery": {"U_b": ["I"], "SOC": [], "DOC": [], "T_bat": []},
    "StarterMotor1": {"I": [], "T_em": []},
    "StarterMotor2": {"I": ["U_b", "omega"], "T_em": ["U_b", "omega"]},
    "Engine1": {"omega": [], "theta": [], "rpm": [], "T_p": [], "T_f": []},
    "Engine2": {"omega": [], "theta": [], "rpm": [], "T_p": [], "T_f": []},
}


@pytest.mark.parametrize("name", NAMES)
def test_model_structure_dependencies(fmus: dict[str, OpenedFmu], name: str) -> None:
    fmu = fmus[name]
    got = {u.variable.name: sorted(d.name for d in u.dependencies) for u in fmu.md.outputs}
    assert got == EXPECTED_DEPENDENCIES[name]
    # "No dependencies" must be spelled dependencies="" (absent means "depends on all").
    with zipfile.ZipFile(fmu.path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    for unknown in root.findall("./ModelStructure/Outputs/Unknown"):
        assert unknown.get("dependencies") is not None
    # Initial unknowns depend on their feedthrough inputs and on every parameter.
    params = {v.name for v in fmu.md.modelVariables if v.causality == "parameter"}
    for u in fmu.md.initialUnknowns:
        deps = {d.name for d in u.dependencies}
        assert deps == params | set(EXPECTED_DEPENDENCIES[name][u.variable.name])


# --------------------------------------------------------------------------------------
# standalone runs and start values
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_runs_standalone_in_simulate_fmu(fmu_dir: Path, name: str) -> None:
    try:
        result = simulate_fmu(str(fmu_dir / f"{name}.fmu"), start_values=INPUTS[name])
    finally:
        install_log_proxy()  # simulate_fmu re-pointed the process-wide proxy
    assert result["time"][-1] == pytest.approx(3.0)  # DefaultExperiment
    for column in result.dtype.names:
        assert np.isfinite(result[column]).all(), column
    last = result[-1]
    if name == "Battery":
        assert 20.0 < last["U_b"] < 25.6 and 0.89 < last["SOC"] < 0.9
    elif name.startswith("Starter"):
        assert last["I"] == pytest.approx(22.0 / (0.008 + 0.001975 * 15.0), rel=1e-6)
    else:
        assert last["omega"] > 0  # 1500 N·m turns the engine over compression


def test_start_values_equal_physical_defaults(fmus, defaults: ParameterSet) -> None:
    for name in NAMES:
        fmu = fmus[name]
        params = [v for v in fmu.md.modelVariables if v.causality == "parameter"]
        assert {v.name for v in params} == set(defaults[name])
        for v in params:
            value = defaults[name][v.name]
            if v.type == "Boolean":
                assert v.start == str(value).lower(), (name, v.name)
            elif v.type == "Integer":
                assert int(v.start) == value, (name, v.name)
            else:
                assert float(v.start) == value, (name, v.name)
        # What the instance holds right after instantiation is exactly the default.
        s = fmu.slave(f"start_{name}")
        try:
            for v in params:
                getter = {"Real": s.getReal, "Integer": s.getInteger, "Boolean": s.getBoolean}
                got = getter[v.type]([v.valueReference])[0]
                assert got == defaults[name][v.name], (name, v.name)
        finally:
            s.freeInstance()


def test_start_values_are_bit_exact(fmus, defaults: ParameterSet) -> None:
    off = [
        (name, v.name, v.start, defaults[name][v.name])
        for name in NAMES
        for v in fmus[name].md.modelVariables
        if v.causality == "parameter"
        and v.type == "Real"
        and float(v.start) != defaults[name][v.name]
    ]
    assert off == []


# --------------------------------------------------------------------------------------
# FMU state
# --------------------------------------------------------------------------------------


INPUTS_LATER = {  # inputs after the save point, so that restoring must bring inputs back too
    "Battery": {"I": 650.0},
    "StarterMotor1": {"U_b": 18.0, "omega": 20.0},
    "StarterMotor2": {"U_b": 18.0, "omega": 20.0},
    "Engine1": {"T_em": 1200.0},
    "Engine2": {"T_em": 1200.0},
}


@pytest.mark.parametrize("name", NAMES)
def test_fmu_state_round_trip(fmus: dict[str, OpenedFmu], name: str) -> None:
    """Save at t1, step to t2, restore, step to t2 again: identical, also via bytes."""
    fmu = fmus[name]
    watch = non_parameters(fmu)
    h = 2e-4 if name == "StarterMotor1" else 0.01  # keep the 1.3 ms current transient
    with running(fmu, f"rt_{name}") as s:
        fmu.set(s, **INPUTS[name])
        t1 = steps(s, 0.0, h, 5)
        at_t1 = fmu.get(s, *watch)
        state = s.getFMUstate()
        blob = s.serializeFMUstate(state)

        def to_t2(slave: FMU2Slave) -> list[float]:
            fmu.set(slave, **INPUTS_LATER[name])
            steps(slave, t1, h, 5)
            return fmu.get(slave, *watch)

        first = to_t2(s)
        assert first != at_t1
        s.setFMUstate(state)
        assert fmu.get(s, *watch) == at_t1
        again = to_t2(s)
        s.freeFMUstate(state)
        # Same instance, restored from the serialized bytes.
        restored = s.deSerializeFMUstate(blob)
        s.setFMUstate(restored)
        s.freeFMUstate(restored)
        assert fmu.get(s, *watch) == at_t1
        from_bytes = to_t2(s)
    # A fresh instance of the same FMU: inputs and states all come from the bytes.
    with running(fmu, f"rt2_{name}") as fresh:
        restored = fresh.deSerializeFMUstate(blob)
        fresh.setFMUstate(restored)
        fresh.freeFMUstate(restored)
        assert fmu.get(fresh, *watch) == at_t1
        fresh_out = to_t2(fresh)
    assert all(math.isfinite(x) for x in first)
    assert again == first  # bit for bit (the integrator's substep is part of the state)
    assert from_bytes == first
    assert fresh_out == first


# --------------------------------------------------------------------------------------
# several FMUs and instances in one process
# --------------------------------------------------------------------------------------


def test_instances_do_not_share_state(fmus: dict[str, OpenedFmu]) -> None:
    bat, eng = fmus["Battery"], fmus["Engine2"]
    h, n = 0.05, 20
    with (
        running(bat, "batA") as a,
        running(bat, "batB", R_00=0.012, SOC_0=0.5) as b,
        running(eng, "engA") as e,
        running(fmus["StarterMotor2"], "sm2") as m,
    ):
        bat.set(a, I=400.0)
        bat.set(b, I=400.0)
        eng.set(e, T_em=1500.0)
        fmus["StarterMotor2"].set(m, U_b=22.0, omega=15.0)
        t = 0.0
        for _ in range(n):
            for s in (a, b, e, m):
                s.doStep(t, h)
            t += h
        out_a, out_b = bat.get(a, "U_b", "SOC"), bat.get(b, "U_b", "SOC")
        out_e = eng.get(e, "omega", "theta")
    assert out_a != out_b  # different parameters, different results
    assert out_b[0] < out_a[0] - 2.0  # twice R_00 at 400 A and a half-empty battery
    # Each equals a run of the same FMU alone.
    with running(bat, "batSolo") as solo:
        bat.set(solo, I=400.0)
        steps(solo, 0.0, h, n)
        assert bat.get(solo, "U_b", "SOC") == out_a
    with running(eng, "engSolo") as solo:
        eng.set(solo, T_em=1500.0)
        steps(solo, 0.0, h, n)
        assert eng.get(solo, "omega", "theta") == out_e


# --------------------------------------------------------------------------------------
# direct feedthrough
# --------------------------------------------------------------------------------------


def test_battery_feedthrough_without_step(fmus: dict[str, OpenedFmu]) -> None:
    bat = fmus["Battery"]
    with running(bat, "ft_bat") as s:
        u0, r0 = bat.get(s, "U_b", "R_0")
        assert r0 == pytest.approx(0.006 * (1 + 0.5 * 0.1), rel=1e-14)  # SOC_0 = 0.9
        bat.set(s, I=250.0)
        assert bat.get(s, "U_b")[0] == pytest.approx(u0 - r0 * 250.0, rel=1e-14)
        steps(s, 0.0, 0.1, 10)
        u1, r1, soc = bat.get(s, "U_b", "R_0", "SOC")
        assert r1 == pytest.approx(0.006 * (1 + 0.5 * (1 - soc)), rel=1e-14)
        bat.set(s, I=600.0)
        u2, r2 = bat.get(s, "U_b", "R_0")
        assert r2 == r1
        assert u2 - u1 == pytest.approx(-r1 * 350.0, rel=1e-12)  # ΔU_b = -R_0·ΔI


def test_battery_emf_weight_and_rc_floor_through_fmi(fmus: dict[str, OpenedFmu]) -> None:
    """(B1') and (B8') (docs/battery.md) as an importer sees them: declared tunable with
    unit and range, and E_m, R_1 at rest as computed by hand (SOC_0 0.9, -20 °C)."""
    bat = fmus["Battery"]
    declared = {v.name: v for v in bat.md.modelVariables}
    w, floor = declared["w_E"], declared["R_1f"]
    assert (w.variability, w.unit, float(w.min), float(w.max)) == ("tunable", "1", 0.0, 1.0)
    assert (floor.variability, floor.unit, float(floor.min)) == ("tunable", "Ohm", 0.0)
    assert (float(w.start), float(floor.start)) == (1.0, 0.0)
    with running(bat, "b1b8", T_amb=253.15, w_E=0.0, R_1f=0.004) as s:
        e_m, r_1 = bat.get(s, "E_m", "R_1")
        # 25.6 - 0.0072·298.15·0.1 = 25.385332 V (no temperature); 4 mOhm + 0.01·ln(1/0.9)
        assert e_m == pytest.approx(25.385332, rel=1e-13)
        assert r_1 == pytest.approx(0.004 + 0.01 * math.log(1.0 / 0.9), rel=1e-12)
        bat.set(s, w_E=1.0)  # tunable: the next step computes (B1) at 253.15 K
        steps(s, 0.0, 1e-3, 1)
        assert bat.get(s, "E_m")[0] == pytest.approx(25.6 - 0.0072 * 253.15 * 0.1, rel=1e-9)


def test_battery_exchange_current_power_through_fmi(fmus: dict[str, OpenedFmu]) -> None:
    """(B12') (docs/battery.md) as an importer sees it: gamma_k declared tunable with unit
    and range, and eta_ct at 1000 A, SOC_0 0.64, 25 °C by hand: I_k = 200·0.64^1.5 =
    102.4 A, eta = 12·2RT/F·asinh(1000/102.4) = 1.8342201 V."""
    bat = fmus["Battery"]
    g = {v.name: v for v in bat.md.modelVariables}["gamma_k"]
    assert (g.variability, g.unit, float(g.min), float(g.max), float(g.start)) == (
        "tunable", "1", 0.0, 10.0, 0.0
    )  # fmt: skip
    params = {"charge_transfer": True, "I_k0": 200.0, "SOC_0": 0.64, "T_amb": 298.15}
    with running(bat, "b12p", gamma_k=1.5, **params) as s:
        bat.set(s, I=1000.0)
        assert bat.get(s, "eta_ct")[0] == pytest.approx(1.834220111478482, rel=1e-12)


def test_starter2_feedthrough_without_step(fmus: dict[str, OpenedFmu]) -> None:
    sm = fmus["StarterMotor2"]
    kappa, k_g, r_em = 1.5e-4, 158.0 / 12.0, 0.008
    with running(sm, "ft_sm2") as s:
        for u_b, omega in ((24.0, 0.0), (18.5, 12.0), (21.0, 25.0)):
            sm.set(s, U_b=u_b, omega=omega)
            i, t_em = sm.get(s, "I", "T_em")
            assert i == pytest.approx(u_b / (r_em + kappa * k_g * omega), rel=1e-14)
            expected_t = k_g * (kappa * i * i - 3.0 * math.tanh(omega / 0.5))
            assert t_em == pytest.approx(expected_t, rel=1e-14)


# --------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------

BAD_PARAMETERS = [
    ("Battery", "C_0", 0.0),
    ("Battery", "C_0", -1.0),
    ("Battery", "R_00", 0.0),
    ("Battery", "R_00", -0.006),
    ("Battery", "SOC_0", 0.0),
    ("Battery", "SOC_0", 1.2),
    ("Battery", "C_0", math.nan),
    ("Battery", "R_10", math.nan),
    ("Battery", "w_E", 1.5),
    ("Battery", "w_E", -0.1),
    ("Battery", "R_1f", -0.001),
    ("Battery", "gamma_k", -0.5),
    ("Battery", "gamma_k", 11.0),
    ("Engine1", "J_e", 0.0),
    ("Engine2", "J", -5.0),
    ("StarterMotor1", "L_em", 0.0),
]


def _expect_error(call, *args) -> None:
    with pytest.raises(FMICallException) as exc:
        call(*args)
    assert exc.value.status == FMI2_ERROR


@pytest.mark.parametrize(("name", "param", "value"), BAD_PARAMETERS)
def test_bad_parameter_fails_initialization_then_reset_works(
    fmus: dict[str, OpenedFmu], log: LogCapture, name: str, param: str, value: float
) -> None:
    fmu = fmus[name]
    with instance(fmu, f"bad_{name}") as s:
        fmu.set(s, **{param: value})
        _expect_error(s.exitInitializationMode)
        messages = error_messages(log)
        assert len(messages) == 1, messages
        assert f"parameter {param} = {value!r}" in messages[0]
        assert name in messages[0] and f"bad_{name}" in messages[0]
        # fmi2Reset: back to the defaults, and a working instance.
        s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        fmu.set(s, **INPUTS[name])
        steps(s, 0.0, 0.01, 3)
        assert all(math.isfinite(x) for x in fmu.get(s, *variables(fmu, "output")))
    assert len(error_messages(log)) == 1


BAD_TUNABLES = [
    ("Battery", "R_00", -1.0),
    ("Battery", "tau_1", 0.0),
    ("Battery", "R_1f", -1e-3),
    ("Battery", "w_E", 2.0),
    ("Battery", "gamma_k", -1.0),
    ("StarterMotor1", "L_em", 0.0),
    ("StarterMotor2", "R_em", 0.0),
    ("Engine2", "J", 0.0),
    ("Engine1", "K_1", -0.1),
]


@pytest.mark.parametrize(("name", "param", "value"), BAD_TUNABLES)
def test_bad_tunable_parameter_fails_next_step_then_reset_works(
    fmus: dict[str, OpenedFmu], log: LogCapture, name: str, param: str, value: float
) -> None:
    fmu = fmus[name]
    assert next(v for v in fmu.md.modelVariables if v.name == param).variability == "tunable"
    with running(fmu, f"tune_{name}") as s:
        fmu.set(s, **INPUTS[name])
        t = steps(s, 0.0, 0.01, 3)
        good = fmu.get(s, *variables(fmu, "output"))
        fmu.set(s, **{param: value})
        _expect_error(s.doStep, t, 0.01)
        messages = error_messages(log)
        assert len(messages) == 1, messages
        assert f"parameter {param} = {value!r}" in messages[0]
        # Still in error: further steps are refused until reset.
        _expect_error(s.doStep, t, 0.01)
        s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        fmu.set(s, **INPUTS[name])
        steps(s, 0.0, 0.01, 3)
        assert fmu.get(s, *variables(fmu, "output")) == good  # same as before the bad value


@pytest.mark.parametrize(("params", "current"), [({"C_0": 1000.0}, 500.0), ({}, 1e5)])
def test_battery_driven_empty(
    fmus: dict[str, OpenedFmu], log: LogCapture, params: dict, current: float
) -> None:
    bat = fmus["Battery"]
    with running(bat, "empty", **params) as s:
        bat.set(s, I=current)
        t, h = 0.0, 0.1
        with pytest.raises(FMICallException) as exc:
            while t < 20.0:
                s.doStep(t, h)
                t += h
        assert exc.value.status == FMI2_ERROR
        messages = error_messages(log)
        assert len(messages) == 1, messages
        (doc,) = bat.get(s, "DOC")
        assert doc <= 1e-6
        assert "empty" in messages[0]
        assert f"DOC = {doc:.3g}" in messages[0]


@pytest.mark.parametrize(("torque", "needle"), [(1e300, "diverged"), (math.inf, "not finite")])
def test_engine_absurd_torque_is_an_error_not_nan(
    fmus: dict[str, OpenedFmu], log: LogCapture, torque: float, needle: str
) -> None:
    for name in ("Engine1", "Engine2"):
        eng = fmus[name]
        log.records.clear()
        with running(eng, f"absurd_{name}") as s:
            eng.set(s, T_em=1500.0)
            t = steps(s, 0.0, 0.01, 3)
            eng.set(s, T_em=torque)
            _expect_error(s.doStep, t, 0.01)
            messages = error_messages(log)
            assert len(messages) == 1 and needle in messages[0], messages
            if needle == "diverged":
                # Outputs keep the last good values: never NaN without an error.
                assert all(math.isfinite(x) for x in eng.get(s, "omega", "theta", "rpm"))


def test_engines_with_thesis_preset(fmus: dict[str, OpenedFmu], log: LogCapture) -> None:
    preset = thesis_preset()
    e1, e2 = fmus["Engine1"], fmus["Engine2"]
    with (
        running(e1, "thesis1", **preset["Engine1"]) as s1,
        running(e2, "thesis2", **preset["Engine2"]) as s2,
    ):
        assert e1.get(s1, "J_e") == [14.1112]
        assert e2.get(s2, "J") == [17.1965]
        for fmu, s in ((e1, s1), (e2, s2)):
            fmu.set(s, T_em=1500.0)
        t, h = 0.0, 0.01
        for _ in range(100):
            s1.doStep(t, h)
            s2.doStep(t, h)
            t += h
        out1 = e1.get(s1, "omega", "theta", "T_p", "T_f")
        out2 = e2.get(s2, "omega", "theta", "T_p", "T_f")
    assert error_messages(log) == []
    for out in (out1, out2):
        assert all(math.isfinite(x) for x in out)
        assert out[0] > 0
    assert out1 != out2
