"""Every guard and cross-check of the slaves triggered through the built FMUs (issue #13).

Each case sets the parameters or inputs that a guard exists for, checks that the FMU answers
fmi2Error with a message naming what is wrong, and that no other message came with it.  The
second half checks the quantities the slaves cache per parameter set (the battery's K_t table,
the engine's geometry, valve volume and oil viscosity): a parameter changed *after* an
evaluation in initialization mode gives exactly the outputs of an instance that had the new
value from the start, and the physically expected ones.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import independent_model as im
import numpy as np
import pytest
from fmi_support import LogCapture, OpenedFmu, open_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

FMI2_ERROR = 3
NAMES = ("Battery", "StarterMotor1", "StarterMotor2", "Engine1", "Engine2")


@pytest.fixture(scope="module")
def fmus(fmu_dir: Path) -> dict[str, OpenedFmu]:
    return {name: open_fmu(fmu_dir / f"{name}.fmu") for name in NAMES}


@contextmanager
def initializing(fmu: OpenedFmu, name: str, **params: float) -> Iterator[FMU2Slave]:
    """An instance in initialization mode with ``params`` set (the caller exits it)."""
    s = fmu.slave(name)
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        fmu.set(s, **params)
        yield s
    finally:
        s.freeInstance()


def only_error(log: LogCapture) -> str:
    messages = [r.message for r in log.with_status(FMI2_ERROR)]
    assert len(messages) == 1, messages
    return messages[0]


def expect_error(call, *args) -> None:
    with pytest.raises(FMICallException) as exc:
        call(*args)
    assert exc.value.status == FMI2_ERROR


T_KT_4 = 273.15

INIT_GUARDS = [
    # battery: K_t breakpoints must ascend; K_t(T_amb) <= 0 is a frozen electrolyte
    ("Battery", {"T_Kt_4": 300.0}, "T_Kt_1..6 = [233.15, 253.15, 263.15, 300.0, 298.15"),
    ("Battery", {"T_Kt_4": 253.15}, "must be strictly ascending"),
    ("Battery", {"T_amb": 228.15}, "T_amb = 228.15 K gives K_t = -0.185 <= 0"),
    ("Battery", {"K_t_2": 0.0, "T_amb": 243.15}, "the electrolyte is frozen"),
    # battery (fmus.consistency): the EMF (B1) must be > 0 at the operating point (its R_0 > 0
    # twin cannot fire through the FMU: the ranges R_00 > 0, A_0 > -1 already guarantee it)
    ("Battery", {"K_E": 1.0, "SOC_0": 0.5}, "E_m0 - K_E·T·(1 - SOC) = -121 V is not > 0 (B1)"),
    # engines: rod longer than the crank radius, IVC before EVO, thesis-literal denominator
    ("Engine1", {"l": 0.07}, "parameter l = 0.07 m must exceed the crank radius S/2 = 0.07 m"),
    ("Engine2", {"l": 0.05}, "parameter l = 0.05 m must exceed the crank radius"),
    ("Engine2", {"theta_ivc": 9.0}, "the inlet must close before the exhaust opens"),
    ("Engine1", {"theta_evo": 3.0}, "theta_evo = 3.0 rad: the inlet must close"),
    ("Engine2", {"thesis_literal": True, "J": 0.5}, "thesis_literal: J - C_r·M_r·ΣH can reach 0"),
    ("Engine1", {"thesis_literal": True, "J_e": 0.5}, "thesis_literal: J - C_r·M_r·ΣH"),
]


@pytest.mark.parametrize(("name", "params", "needle"), INIT_GUARDS)
def test_cross_check_fails_initialization_with_its_message(
    fmus: dict[str, OpenedFmu], log: LogCapture, name: str, params: dict, needle: str
) -> None:
    fmu = fmus[name]
    with initializing(fmu, f"guard_{name}", **params) as s:
        expect_error(s.exitInitializationMode)
        message = only_error(log)
        assert needle in message, message
        assert f"{name} 'guard_{name}'" in message


def test_thesis_literal_with_the_default_inertia_passes(
    fmus: dict[str, OpenedFmu], log: LogCapture
) -> None:
    """The guard's bound (J - n·M_r·a(1 + a/l) > 0) is not a blanket refusal."""
    with initializing(fmus["Engine2"], "literal_ok", thesis_literal=True) as s:
        s.exitInitializationMode()
        s.doStep(0.0, 0.01)
    assert log.with_status(FMI2_ERROR) == []


def test_starter2_reverse_rotation_guard(fmus: dict[str, OpenedFmu], log: LogCapture) -> None:
    """R_em + κ·K_g·ω <= 0 below ω = -R_em/(κ·K_g) = -4.051 rad/s: refused, not a negative R."""
    fmu = fmus["StarterMotor2"]
    with initializing(fmu, "reverse") as s:
        s.exitInitializationMode()
        fmu.set(s, U_b=22.0, omega=-4.0)  # just inside: a finite (large) current
        (current,) = fmu.get(s, "I")
        assert current == pytest.approx(22.0 / (im.R_EM - im.KAPPA * im.K_G * 4.0), rel=1e-12)
        fmu.set(s, omega=-5.0)
        expect_error(fmu.get, s, "I")  # the refresh fails
        message = only_error(log)
        assert "omega = -5 rad/s: reverse rotation beyond -R_em/(kappa_em·K_g) = -4.051" in message
        expect_error(s.doStep, 0.0, 1e-3)
        messages = [r.message for r in log.with_status(FMI2_ERROR)]
        assert "instance is in error state; call fmi2Reset or fmi2SetFMUstate" in messages[-1]


def test_engine_speed_limit_guard(fmus: dict[str, OpenedFmu], log: LogCapture) -> None:
    """A torque that spins the crank past 2000 rad/s within the step is a diverged state."""
    fmu = fmus["Engine2"]
    with initializing(fmu, "overspeed") as s:
        s.exitInitializationMode()
        fmu.set(s, T_em=1e7)
        expect_error(s.doStep, 0.0, 0.01)
        message = only_error(log)
        assert "exceeds 2000 rad/s: the state diverged (input T_em = 1e+07 N.m)" in message


def test_nan_input_is_refused_with_its_name(fmus: dict[str, OpenedFmu], log: LogCapture) -> None:
    fmu = fmus["Battery"]
    with initializing(fmu, "nan_input") as s:
        s.exitInitializationMode()
        fmu.set(s, I=math.nan)
        expect_error(s.doStep, 0.0, 1e-3)
        assert "input I = nan [A] is not finite" in only_error(log)


# --------------------------------------------------------------------------------------
# cached quantities: a change after the first evaluation equals a fresh start
# --------------------------------------------------------------------------------------

CACHED = [
    # battery: the K_t table (prepare -> Kt_table) and the temperature it is read at
    ("Battery", {"K_t_4": 0.6}, {"I": 600.0}),
    ("Battery", {"T_Kt_4": 270.0}, {"I": 600.0}),
    ("Battery", {"T_amb": 263.15}, {"I": 600.0}),
    ("Battery", {"C_0": 4.0e5}, {"I": 600.0}),
    # engines: geometry, V_ivc and μ(T_amb) (EngineConstants)
    ("Engine2", {"B": 0.12}, {"T_em": 1500.0}),
    ("Engine2", {"S": 0.15}, {"T_em": 1500.0}),
    ("Engine2", {"r_c": 16.0}, {"T_em": 1500.0}),
    ("Engine2", {"theta_ivc": 3.5}, {"T_em": 1500.0}),
    ("Engine2", {"T_amb": 253.15}, {"T_em": 1500.0}),
    ("Engine1", {"l": 0.27}, {"T_em": 1500.0}),
    ("Engine1", {"T_amb": 303.15}, {"T_em": 1500.0}),
    ("Engine1", {"n_cyl": 6}, {"T_em": 1500.0}),
]


def trajectory(fmu: OpenedFmu, s: FMU2Slave, inputs: dict) -> list[list[float]]:
    names = [
        v.name for v in fmu.md.modelVariables if v.type == "Real" and v.causality != "parameter"
    ]
    fmu.set(s, **inputs)
    rows = [fmu.get(s, *names)]
    t = 0.0
    for _ in range(20):
        s.doStep(t, 0.01)
        t += 0.01
        rows.append(fmu.get(s, *names))
    return rows


@pytest.mark.parametrize(("name", "change", "inputs"), CACHED)
def test_parameter_changed_after_evaluation_in_init_mode(
    fmus: dict[str, OpenedFmu], log: LogCapture, name: str, change: dict, inputs: dict
) -> None:
    fmu = fmus[name]
    outputs = [v.name for v in fmu.md.modelVariables if v.causality == "output"]
    with initializing(fmu, "late_change") as late:
        fmu.set(late, **inputs)
        fmu.get(late, *outputs)  # evaluates (and caches) with the defaults
        fmu.set(late, **change)
        late_init = fmu.get(late, *outputs)
        late.exitInitializationMode()
        changed_late = trajectory(fmu, late, inputs)
    with initializing(fmu, "fresh", **change) as fresh:
        fmu.set(fresh, **inputs)
        fresh_init = fmu.get(fresh, *outputs)
        fresh.exitInitializationMode()
        from_start = trajectory(fmu, fresh, inputs)
    assert late_init == fresh_init
    assert changed_late == from_start  # bit for bit
    assert changed_late[-1] != trajectory_default(fmu, inputs)[-1], "the change has no effect"
    assert log.with_status(FMI2_ERROR) == []


def trajectory_default(fmu: OpenedFmu, inputs: dict) -> list[list[float]]:
    with initializing(fmu, "default") as s:
        s.exitInitializationMode()
        return trajectory(fmu, s, inputs)


def test_battery_capacity_follows_a_late_k_t_change(
    fmus: dict[str, OpenedFmu], log: LogCapture
) -> None:
    """At 0 °C, K_t = K_t_4: the initial charge (1 − SOC_0)·K_c·C_0·K_t (MODEL.md §3.8) and
    the SOC after 1 s at 600 A (B5) use the K_t_4 set after the first evaluation, not the
    cached 1.0 (the stale table was a real bug once, and nothing guarded it)."""
    fmu = fmus["Battery"]
    with initializing(fmu, "kt_late", T_amb=T_KT_4, I=600.0) as s:
        fmu.get(s, "SOC", "U_b")
        fmu.set(s, K_t_4=0.5)
        s.exitInitializationMode()
        (q_0,) = fmu.get(s, "Q_e")
        for k in range(100):
            s.doStep(k * 0.01, 0.01)
        q_1, T_bat, soc1 = fmu.get(s, "Q_e", "T_bat", "SOC")
    assert q_0 == pytest.approx(0.1 * im.K_C * im.C_0 * 0.5, rel=1e-12)
    assert q_1 == pytest.approx(q_0 + 600.0, rel=1e-9)
    table = im.KT_VALUES.copy()
    table[3] = 0.5
    K_t = np.interp(T_bat - im.T0, im.KT_TEMPS_C, table)  # T_bat rose by 0.02 K
    assert soc1 == pytest.approx(1.0 - q_1 / (im.K_C * im.C_0 * K_t), rel=1e-12)


def test_engine_viscosity_follows_a_late_t_amb_change(
    fmus: dict[str, OpenedFmu], log: LogCapture
) -> None:
    """μ (a local) and T_f at rest+ε follow T_amb set after the first evaluation (eq. 3.39)."""
    fmu = fmus["Engine2"]
    with initializing(fmu, "mu_late") as s:
        (mu_20,) = fmu.get(s, "mu")
        fmu.set(s, T_amb=253.15)
        (mu_m20,) = fmu.get(s, "mu")
        s.exitInitializationMode()
    assert mu_20 == pytest.approx(float(im.viscosity(np.array(20.0))), rel=1e-12)
    assert mu_m20 == pytest.approx(float(im.viscosity(np.array(-20.0))), rel=1e-12)
