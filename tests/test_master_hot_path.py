"""The master's hot path: input and output caches of `Slave`, one call per FMU and step.

The caches may only skip FMI calls whose answer is known: a value the FMU already holds is not
set again, a read is answered from the last read while nothing it depends on has changed. Each
test checks the *values* against the battery's terminal equation (B10) U_b = E_m - I·R_0 - V_c
with R_0 = R_00·[1 + A_0·(1 - SOC)] (B7), and the call counts against what was skipped.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract

from cranking.artifacts import write_systems
from cranking.simulate import signal_names
from orchestrator import Master, MasterOptions, read_ssp
from orchestrator import compiled_step as compiled_step_module
from orchestrator.slave import Slave


@pytest.fixture
def battery(fmu_dir: Path, tmp_path: Path, defaults):
    unzipped = Path(extract(str(fmu_dir / "Battery.fmu"), unzipdir=str(tmp_path / "battery")))
    slave = Slave("Battery", unzipped, logging_on=False)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    p = defaults["Battery"]
    R_0 = p["R_00"] * (1.0 + p["A_0"] * (1.0 - p["SOC_0"]))  # (B7) at t = 0
    yield slave, R_0
    slave.close()


def vr(slave: Slave, *names: str) -> tuple[int, ...]:
    return tuple(slave.real_vr(n) for n in names)


def calls(slave: Slave, function: str) -> int:
    return slave.stats.calls.get(function, 0)


def test_unchanged_input_is_not_set_again(battery):
    slave, R_0 = battery
    I, U_b = vr(slave, "I"), vr(slave, "U_b")
    slave.set_real(I, [0.0])
    u0 = slave.get_real(U_b)[0]
    sets = calls(slave, "fmi2SetReal")
    slave.set_real(I, [100.0])
    slave.set_real(I, [100.0])
    assert calls(slave, "fmi2SetReal") == sets + 1
    u100 = slave.get_real(U_b)[0]
    assert u0 - u100 == pytest.approx(100.0 * R_0, rel=1e-12)  # (B10), V_c = 0 at t = 0


def test_read_is_cached_until_an_input_it_depends_on_changes(battery):
    slave, R_0 = battery
    I, U_b, SOC = vr(slave, "I"), vr(slave, "U_b"), vr(slave, "SOC")
    slave.set_real(I, [50.0])
    first, soc = slave.get_real(U_b)[0], slave.get_real(SOC)[0]
    gets = calls(slave, "fmi2GetReal")
    assert slave.get_real(U_b)[0] == first
    assert calls(slave, "fmi2GetReal") == gets
    slave.set_real(I, [150.0])  # U_b feeds through from I, SOC does not (ModelStructure)
    assert slave.get_real(SOC)[0] == soc
    assert calls(slave, "fmi2GetReal") == gets
    assert first - slave.get_real(U_b)[0] == pytest.approx(100.0 * R_0, rel=1e-12)
    assert calls(slave, "fmi2GetReal") == gets + 1
    slave.do_step(0.0, 0.01)  # 10 ms at 150 A discharges the battery: SOC must be re-read
    assert slave.get_real(SOC)[0] < soc


def test_state_restore_and_reset_forget_the_inputs(battery):
    slave, R_0 = battery
    I, U_b = vr(slave, "I"), vr(slave, "U_b")
    slave.set_real(I, [0.0])
    state = slave.get_state()
    u0 = slave.get_real(U_b)[0]
    slave.set_real(I, [200.0])
    slave.set_state(state)  # the FMU holds I = 0 again, whatever the cache said
    assert slave.get_real(U_b)[0] == u0
    slave.set_real(I, [200.0])
    assert u0 - slave.get_real(U_b)[0] == pytest.approx(200.0 * R_0, rel=1e-12)
    slave.free_state(state)
    slave.reset()  # inputs back to their start values (I = 0)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    assert slave.get_real(U_b)[0] == u0
    sets = calls(slave, "fmi2SetReal")
    slave.set_real(I, [200.0])
    assert calls(slave, "fmi2SetReal") == sets + 1
    assert u0 - slave.get_real(U_b)[0] == pytest.approx(200.0 * R_0, rel=1e-12)


def test_nan_is_always_sent(battery):
    slave, _ = battery
    I = vr(slave, "I")
    slave.set_real(I, [float("nan")])
    sets = calls(slave, "fmi2SetReal")
    slave.set_real(I, [float("nan")])
    assert calls(slave, "fmi2SetReal") == sets + 1


def test_model2_calls_per_step(fmu_dir: Path, tmp_path: Path):
    """Engine2 (no loop): one setReal, one getReal per step, recording included. The loop
    members get one setReal/getReal per loop evaluation plus the pass; nothing more."""
    ssp = write_systems(tmp_path, fmu_dir)[1]
    names = tuple(signal_names(2).values())
    with Master(read_ssp(ssp), MasterOptions(step=1e-3, record=names)) as master:
        result = master.run(0.2)
    s = result.summary
    steps, evaluations = s["steps"], s["loop_evaluations"]
    engine = s["fmus"]["Engine2"]["calls"]
    assert engine["fmi2DoStep"] == steps
    assert engine["fmi2SetReal"] <= steps + 3  # + parameters, the two initial resolutions
    assert engine["fmi2GetReal"] <= steps + 3
    for name in ("Battery", "StarterMotor2"):
        c = s["fmus"][name]["calls"]
        assert c["fmi2GetReal"] <= steps + evaluations + 3
        assert c["fmi2SetReal"] <= steps + evaluations + 3
    # The loop is torn at StarterMotor2.U_b and iterates from the value that input held over
    # the step: the first evaluation of each step's solve finds it set and the outputs read
    # (the pass's one call per step, then evaluations - 1); the two resolutions at
    # initialization start from the sources (3 more calls each at most).
    torn = s["fmus"]["StarterMotor2"]["calls"]
    assert s["loop_solves"] == steps + 2
    assert torn["fmi2SetReal"] <= steps + (evaluations - steps) + 6
    assert torn["fmi2GetReal"] <= steps + (evaluations - steps) + 6
    omega = result["Engine2.omega"]
    assert np.all(np.isfinite(omega)) and omega[-1] > 0.0


@pytest.mark.parametrize(
    "compiled_step",
    [
        pytest.param(
            True,
            id="compiled",
            marks=pytest.mark.skipif(
                compiled_step_module.unavailable() is not None and not os.environ.get("CI"),
                reason="compiled master step not built",
            ),
        ),
        pytest.param(False, id="python"),
    ],
)
def test_recording_makes_no_fmi_call_of_its_own(fmu_dir: Path, tmp_path: Path, compiled_step):
    """Recording every output or none makes the same FMI calls per FMU on Model 2: the
    recorded outputs are read in the getReal that reads the coupled ones (`_Wiring.reads`),
    so the `record=()` rows of benchmarks/cosim.py part 3 differ only in what each call reads.
    The loop still takes its evaluations (U_b of the battery (B10) against the motor's I)."""
    ssp = write_systems(tmp_path, fmu_dir)[1]
    counts, evaluations = [], []
    for record in (None, ()):
        options = MasterOptions(step=1e-3, record=record, compiled_step=compiled_step)
        with Master(read_ssp(ssp), options) as master:
            result = master.run(0.2)
        s = result.summary
        assert s["hot_path"].startswith("compiled" if compiled_step else "python")
        counts.append({name: fmu["calls"] for name, fmu in s["fmus"].items()})
        evaluations.append(s["loop_evaluations"])
        assert s["steps"] == 200
        every = sum(len(slave.outputs) for slave in master.slaves.values())  # 11 on Model 2
        assert len(result.names) == (0 if record == () else every)
    assert counts[0] == counts[1]
    assert evaluations[0] == evaluations[1] > 200  # the loop is evaluated in every step
