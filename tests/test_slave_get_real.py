"""`Fmi2Plumbing.get_real` (the fast read) answers and acts exactly as pythonfmu's generic one.

Two instances of each slave are driven identically; one is read with the override, the other
with pythonfmu's `Fmi2Slave.get_real`, at moments where the outputs are fresh and where an
input that feeds through has just changed (so the read must refresh them first), and with a
parameter that makes the refresh fail (the read must log the same error, as often).
"""

from __future__ import annotations

import pytest
from pythonfmu import Fmi2Slave, Real

from fmus.slaves.fmi2 import SLAVES

INPUTS = {
    "Battery": {"I": 300.0},
    "StarterMotor1": {"U_b": 22.0, "omega": 20.0},
    "StarterMotor2": {"U_b": 22.0, "omega": 20.0},
    "Engine1": {"T_em": 400.0},
    "Engine2": {"T_em": 400.0},
}


def started(name: str, instance: str):
    s = SLAVES[name](instance_name=instance)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def set_inputs(s, values: dict[str, float]) -> None:
    by_name = {v.name: vr for vr, v in s.vars.items()}
    s.set_real([by_name[k] for k in values], list(values.values()))


@pytest.mark.parametrize("name", sorted(SLAVES))
def test_fast_read_equals_pythonfmus_read(name: str) -> None:
    fast, generic = started(name, "fast"), started(name, "generic")
    reals = [vr for vr, v in fast.vars.items() if isinstance(v, Real)]
    for s in (fast, generic):
        set_inputs(s, INPUTS[name])  # outputs with feedthrough are stale now
    assert fast._outputs_dirty == generic._outputs_dirty
    assert fast.get_real(reals) == Fmi2Slave.get_real(generic, reals)
    assert fast._outputs_dirty is generic._outputs_dirty is False
    for s in (fast, generic):
        assert s.do_step(0.0, 1e-3), [m.msg for m in s.log_queue]
    assert fast.get_real(reals[::-1]) == Fmi2Slave.get_real(generic, reals[::-1])
    assert fast.get_real([]) == Fmi2Slave.get_real(generic, []) == []


def test_failed_refresh_is_logged_as_by_pythonfmu() -> None:
    fast, generic = started("Battery", "fast"), started("Battery", "generic")
    by_name = {v.name: vr for vr, v in fast.vars.items()}
    outputs = [by_name["U_b"], by_name["SOC"]]
    for s in (fast, generic):
        s.log_queue.clear()
        s.set_real([by_name["K_E"]], [-1.0])  # invalid: the refresh before a read fails
    assert fast.get_real(outputs) == Fmi2Slave.get_real(generic, outputs)
    assert [m.msg for m in fast.log_queue] == [
        m.msg.replace("'generic'", "'fast'") for m in generic.log_queue
    ]
    assert fast.log_queue  # the failure was reported


def test_non_real_value_reference_raises_pythonfmus_type_error() -> None:
    s = started("Battery", "b")
    integer = next(vr for vr, v in s.vars.items() if not isinstance(v, Real))
    with pytest.raises(TypeError, match=f"valueReference={integer} is not of type Real"):
        s.get_real([integer])
