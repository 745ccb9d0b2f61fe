"""`Fmi3Slave`'s handling of fmi3DoStep's out-arguments where no Reference-FMU goes.

The Reference-FMUs return early only when allowed and discard no step, so these cases replace
the instance's fmi3DoStep function pointer by a Python stand-in that first runs the real step
and then reports what a misbehaving FMU would: an early return although it was not allowed,
a discard that asks to terminate, one that asks for a retry, a terminateSimulation with status
OK. The master's reaction is the one the docs state (docs/commands.md, FMI 3.0).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fmpy.fmi3 import fmi3Discard, fmi3OK
from third_party import FMI_TEST_FMUS, third_party

from orchestrator import Component, FMUError, Master, MasterOptions, System


@pytest.fixture(scope="module")
def dahlquist() -> Path:
    return third_party(FMI_TEST_FMUS) / "fmi3" / "Dahlquist.fmu"


def misbehaving(slave, at: float, status: int, early=False, terminate=False, last=None):
    """From the step starting at `at` on: the real step, then `status` and these flags."""
    real = slave._c_do_step

    def do_step(component, t, h, no_set, event, term, early_out, last_out):
        code = real(component, t, h, no_set, event, term, early_out, last_out)
        if t >= at - 1e-12:
            slave._early.value, slave._terminate.value = early, terminate
            slave._last.value = t + 0.5 * h if last is None else last
            return status
        return code

    slave._c_do_step = do_step


def test_early_return_without_permission_fails_the_step_in_one_message(dahlquist) -> None:
    with Master(System("D", [Component("D", dahlquist)]), MasterOptions(step=0.1)) as master:
        master.start()
        misbehaving(master.slaves["D"], 0.3, fmi3OK, early=True)
        with pytest.raises(FMUError) as failed:
            master.advance_to(1.0)
    message = str(failed.value)
    assert "fmi3DoStep returned error at t = 0.3 s" in message
    assert "returned early at t = 0.35 s (step t = 0.3 -> 0.4 s), although the master" in message


def test_terminate_with_status_ok_keeps_the_single_fmus_final_point(dahlquist) -> None:
    with Master(System("D", [Component("D", dahlquist)]), MasterOptions(step=0.1)) as master:
        master.start()
        misbehaving(master.slaves["D"], 0.5, fmi3OK, terminate=True, last=0.55)
        master.advance_to(1.0)
        result = master.result()
    assert result.time[-2:].tolist() == pytest.approx([0.5, 0.55])
    assert result.summary["termination"]["time"] == pytest.approx(0.55)
    assert result.summary["termination"]["reason"] == "fmi3DoStep: terminate (no message)"


def test_discard_asking_to_terminate_ends_the_run(dahlquist) -> None:
    with Master(System("D", [Component("D", dahlquist)]), MasterOptions(step=0.1)) as master:
        master.start()
        misbehaving(master.slaves["D"], 0.2, fmi3Discard, terminate=True, last=0.25)
        master.advance_to(1.0)
        end = master.summary()["termination"]
    assert end["component"] == "D" and end["time"] == pytest.approx(0.25)


def test_discard_without_terminate_is_retried_with_half_steps(dahlquist) -> None:
    """--retry-discards: the discarded step 0.2 -> 0.3 is redone as two halves (which the
    stand-in discards again from 0.2 on, until h_min ends the retries with the error)."""
    options = MasterOptions(step=0.1, retry_discards=True, h_min=0.04)
    with Master(System("D", [Component("D", dahlquist)]), options) as master:
        master.start()
        misbehaving(master.slaves["D"], 0.2, fmi3Discard)
        with pytest.raises(FMUError, match="fmi3DoStep returned discard"):
            master.advance_to(1.0)
        assert master.summary()["discarded_steps"] >= 1
