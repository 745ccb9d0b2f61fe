"""pythonfmu classes of the five FMUs; the FMI plumbing is in ``base.py``.

``SLAVES`` maps FMU name to its class, for running a slave in this process (tests) and for
the build, whose generated entry scripts import the same classes.
"""

from __future__ import annotations

from .base import CrankSlave
from .battery import Battery
from .engine import Engine1, Engine2
from .starter import StarterMotor1, StarterMotor2

SLAVES: dict[str, type[CrankSlave]] = {
    c.spec.name: c for c in (Battery, StarterMotor1, StarterMotor2, Engine1, Engine2)
}

__all__ = ["SLAVES", "CrankSlave"]
