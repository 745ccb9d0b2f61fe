"""The five slaves: physics classes on the shared plumbing of ``base.py``.

``PHYSICS`` maps FMU name to its class, which no FMI library knows: ``fmi2.SLAVES`` (pythonfmu,
FMI 2.0) and ``fmi3.SLAVES`` (pythonfmu3, FMI 3.0) are the same classes as slaves of either
version, for running a slave in this process (tests) and for the build, whose generated entry
scripts use the same classes.
"""

from __future__ import annotations

from .base import CrankSlave
from .battery import Battery
from .engine import Engine1, Engine2
from .starter import StarterMotor1, StarterMotor2

PHYSICS: dict[str, type[CrankSlave]] = {
    c.spec.name: c for c in (Battery, StarterMotor1, StarterMotor2, Engine1, Engine2)
}

__all__ = ["PHYSICS", "CrankSlave"]
