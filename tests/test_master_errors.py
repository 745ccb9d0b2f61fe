"""FMU failures stop the run with a useful error, and no instance leaks.

The faulty FMU fails in the first step that would pass t = 0.5 s: its do_step returns False
(pythonfmu turns that into fmi2Discard) or raises (fmi2Fatal). It logs a message first.
"""

from __future__ import annotations

import pytest
from fmpy.fmi2 import FMU2Slave
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)

from orchestrator import (
    Component,
    ConfigurationError,
    Connection,
    FMUError,
    Master,
    MasterOptions,
    System,
    abandoned_instances,
    live_instances,
)

DISCARD, FATAL = 0, 1


def faulty_system(fmus: dict, mode: int) -> System:
    return System(
        "faulty",
        [
            Component("Lag", fmus["lag"], {"x0": 1.0}),
            Component("Faulty", fmus["faulty"], {"fail_at": 0.5, "mode": mode}),
        ],
        [Connection("Lag", "x", "Faulty", "u"), Connection("Faulty", "x", "Lag", "u")],
    )


@pytest.fixture
def freed(monkeypatch) -> list[str]:
    """Names of the instances on which fmpy's freeInstance is called during the test."""
    calls: list[str] = []
    original = FMU2Slave.freeInstance

    def spy(self):
        calls.append(self.instanceName)
        original(self)

    monkeypatch.setattr(FMU2Slave, "freeInstance", spy)
    return calls


@pytest.mark.parametrize("options", [MasterOptions(step=0.01), MasterOptions(adaptive=True)])
def test_discard_names_component_time_and_log(master_fmus, freed, options):
    before = live_instances()
    with pytest.raises(FMUError) as info, Master(faulty_system(master_fmus, DISCARD), options) as m:
        m.run(1.0)
    error = info.value
    assert error.component == "Faulty" and error.function == "fmi2DoStep"
    assert error.status == 2  # fmi2Discard
    if options.adaptive:
        assert 0.0 < error.time <= 0.5  # the start of the step that would pass 0.5
    else:
        assert error.time == pytest.approx(0.5)
    assert any("giving up at t = " in record.message for record in error.log)
    assert "FMU 'Faulty': fmi2DoStep returned discard in the step t = " in str(error)
    assert not error.terminated and not error.retryable  # it logged an error: a failure
    assert "giving up at t = " in str(error)
    assert live_instances() == before
    assert sorted(freed) == ["Faulty", "Lag"]


def test_master_stays_usable_after_a_discard(master_fmus):
    before = live_instances()
    m = Master(faulty_system(master_fmus, DISCARD), MasterOptions(step=0.01))
    try:
        with pytest.raises(FMUError):
            m.run(1.0)
        with pytest.raises(ConfigurationError, match="start"):
            m.advance_to(1.0)  # the failed run cannot be continued ...
        result = m.run(1.0, parameters={"Faulty": {"fail_at": -1.0}})  # ... but rerun
        assert result.time[-1] == 1.0
    finally:
        m.close()
    assert live_instances() == before


def test_fatal_error_releases_every_instance(master_fmus, freed):
    before = live_instances()
    abandoned = len(abandoned_instances())
    m = Master(faulty_system(master_fmus, FATAL), MasterOptions(step=0.01))
    with pytest.raises(FMUError) as info:
        m.run(1.0)
    error = info.value
    assert error.component == "Faulty" and error.status == 4  # fmi2Fatal
    assert error.time == pytest.approx(0.5)
    assert "returned fatal at t = 0.5 s" in str(error)
    assert any("Fatal py exception" in record.message for record in error.log)
    # Released at once, without waiting for close(): FMI allows no further call after fatal.
    assert live_instances() == before
    assert freed == ["Lag"]  # the fatal instance is abandoned, not freed (see Slave.close)
    assert abandoned_instances()[abandoned:] == ["Faulty"]
    with pytest.raises(ConfigurationError, match="closed"):
        m.run(1.0)
    m.close()  # idempotent


def test_no_leak_when_construction_fails(master_fmus):
    before = live_instances()
    bad = System(
        "bad",
        [Component("Lag", master_fmus["lag"]), Component("Other", master_fmus["lag"])],
        [Connection("Lag", "x", "Other", "y")],
    )
    with pytest.raises(ConfigurationError, match=r"Other\.y is not an input of Other"):
        Master(bad)
    assert live_instances() == before
