"""Whole-system checkpoints and repeated runs on reused instances.

The system mixes a dynamic FMU (a lag driven by the source's EMF) with the source/load
algebraic loop, so a checkpoint must carry FMU states, the extrapolation history, the step
size, the loop Jacobians and the results recorded so far.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)

from orchestrator import (
    Checkpoint,
    Component,
    ConfigurationError,
    Connection,
    Master,
    MasterOptions,
    System,
    live_instances,
)

OPTIONS = {
    "gauss-seidel, extrapolation 1": MasterOptions(step=0.01, extrapolation=1),
    "adaptive": MasterOptions(adaptive=True, step=0.1, rtol=1e-6, atol=1e-8, extrapolation=1),
    "strong coupling": MasterOptions(algorithm="jacobi", strong_coupling=True, step=0.02),
}


def mixed_system(fmus: dict) -> System:
    return System(
        "mixed",
        [
            Component("Lag", fmus["lag"], {"a": 0.5, "b": 0.1, "x0": 1.0}),
            Component("Source", fmus["source"]),
            Component("Load", fmus["load"]),
        ],
        [
            Connection("Source", "U", "Load", "U"),
            Connection("Load", "I", "Source", "I"),
            Connection("Source", "E", "Lag", "u"),
        ],
    )


def assert_same(a, b) -> None:
    """Equal to round-off: here the arithmetic is identical, so bit for bit."""
    assert a.names == b.names
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_array_equal(a.values, b.values)
    for key in ("steps", "rejected_steps", "loop_solves", "loop_iterations", "coupling_iterations"):
        assert a.summary[key] == b.summary[key], key


@pytest.mark.parametrize("options", OPTIONS.values(), ids=OPTIONS.keys())
def test_restore_and_continue_equals_the_uninterrupted_run(master_fmus, tmp_path, options):
    system = mixed_system(master_fmus)
    path = tmp_path / "t1.npz"
    with Master(system, options) as m:
        m.start(parameters={"Source": {"E0": 20.0}})
        m.advance_to(0.5)
        checkpoint = m.checkpoint()
        checkpoint.save(path)
        m.advance_to(2.0)
        uninterrupted = m.result()

        m.restore(checkpoint)  # in memory, same master
        m.advance_to(2.0)
        assert_same(m.result(), uninterrupted)

    with Master(system, options) as fresh:  # from the file, in a new master
        fresh.restore(Checkpoint.load(path))
        assert fresh.time == 0.5
        fresh.advance_to(2.0)
        assert_same(fresh.result(), uninterrupted)

    if not options.adaptive:  # on the fixed grid, stopping at t1 changes nothing
        with Master(system, options) as m:
            straight = m.run(2.0, parameters={"Source": {"E0": 20.0}})
        np.testing.assert_array_equal(straight.values, uninterrupted.values)


def test_checkpoint_file_is_plain_npz(master_fmus, tmp_path):
    with Master(mixed_system(master_fmus), OPTIONS["adaptive"]) as m:
        m.start()
        m.advance_to(0.3)
        m.checkpoint().save(tmp_path / "cp.npz")
    with np.load(tmp_path / "cp.npz", allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        assert meta["format"] == "orchestrator-checkpoint/1"
        assert meta["time"] == pytest.approx(0.3) and meta["history_time"] < meta["time"]
        assert meta["components"] == ["Lag", "Source", "Load"]
        # pythonfmu serializes the registered variables as JSON
        state = json.loads(data["fmu_state_Source"].tobytes())
        column = meta["result_names"].index("Source.E")
        assert state["E"] == data["result_values"][-1, column]
        assert data["result_time"][-1] == pytest.approx(0.3)
        assert data["jacobian_0"].shape == (1, 1)  # the loop's (inverse) Newton Jacobian


def test_restore_rejects_a_checkpoint_of_another_system(master_fmus):
    with Master(mixed_system(master_fmus)) as m:
        m.start()
        checkpoint = m.checkpoint()
    other = System("lag only", [Component("Lag", master_fmus["lag"])])
    with Master(other) as m, pytest.raises(ConfigurationError, match="does not fit"):
        m.restore(checkpoint)


def test_repeated_runs_reuse_instances_and_match_fresh_masters(master_fmus):
    system = mixed_system(master_fmus)
    options = MasterOptions(step=0.01, extrapolation=1)
    first = {"Source": {"E0": 12.0}}
    second = {"Source": {"E0": 30.0, "R": 2.0}, "Lag": {"a": 2.0}}
    with Master(system, options) as m:
        slaves = dict(m.slaves)
        live = live_instances()
        a = m.run(1.0, parameters=first)
        b = m.run(1.0, parameters=second)
        c = m.run(1.0, parameters=first)
        assert m.slaves == slaves and live_instances() == live  # no new instances
        assert m.slaves["Source"].stats.calls["fmi2Reset"] == 1  # stats are per run
    assert not np.array_equal(a.values, b.values)
    assert_same(a, c)
    with Master(system, options) as fresh:
        assert_same(fresh.run(1.0, parameters=second), b)


def test_unknown_parameters_raise_naming_component_and_variable(master_fmus):
    with Master(mixed_system(master_fmus)) as m:
        with pytest.raises(ConfigurationError, match=r"unknown component.*'Sauce'"):
            m.run(0.1, parameters={"Sauce": {"E0": 1.0}})
        with pytest.raises(ConfigurationError, match="'Source' has no variable 'E00'"):
            m.run(0.1, parameters={"Source": {"E00": 1.0}})
        with pytest.raises(ConfigurationError, match=r"Source.U .*cannot be set"):
            m.run(0.1, parameters={"Source": {"U": 1.0}})
        with pytest.raises(ConfigurationError, match=r"Source.E0 is Real"):
            m.run(0.1, parameters={"Source": {"E0": "high"}})
        assert m.run(0.1).time[-1] == 0.1  # still usable
