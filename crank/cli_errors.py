"""One clean line instead of a traceback, and Ctrl-C as "interrupted at t = … s".

The machinery is `orchestrator.console` (shared with `python -m orchestrator`); this module
gives it the ``crank <command>`` prefix and ``CRANK_DEBUG``.

Every ``crank`` subcommand runs inside `run_command`: an error a user can act on (bad file,
bad option, an FMU that failed, a folder that cannot take the results) is printed as one line
``crank <command>: error: <cause>`` with exit status 2; Ctrl-C gives exit status 130 and
``crank <command>: interrupted at t = 1.23 s`` (what was kept is said by the command).  A
genuine bug still shows one line plus how to see the traceback (``CRANK_DEBUG=1``).

Ctrl-C during a co-simulation must not reach the FMUs: pythonfmu runs the slaves in this
interpreter, a ``KeyboardInterrupt`` raised inside a slave becomes fmi2Fatal, and the user sees
"FMU 'Engine2' … fatal … KeyboardInterrupt()".  `InterruptGuard` therefore turns the first
SIGINT into a flag, and long loops call `InterruptGuard.check` between FMU calls (the master's
progress callback does), which raises `Interrupted` at a clean point.  A second Ctrl-C
interrupts at once.  Other commands (``crank estimate``, ``crank diagnose``) use it as::

    from crank.cli_errors import InterruptGuard, run_command

    def _run_estimate(args) -> int:
        with InterruptGuard() as guard:
            for k, item in enumerate(work):
                guard.check(t=None)        # raises Interrupted at a clean point
                ...
    # in main():  return run_command("estimate", _run_estimate, args)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from orchestrator import console
from orchestrator.console import (
    USER_ERRORS,
    Interrupted,
    InterruptGuard,
    fmu_error_line,
    one_line,
)

__all__ = [
    "USER_ERRORS",
    "InterruptGuard",
    "Interrupted",
    "fmu_error_line",
    "one_line",
    "run_command",
]


def run_command(command: str, func: Callable[[Any], int], args: Any) -> int:
    """Run ``func(args)`` as ``crank <command>`` (see `orchestrator.console.run_command`); an
    ``--out`` folder the command made is removed again if the disk fills up."""
    guarded = console.removed_when_disk_full(func, lambda a: [getattr(a, "out", None)])
    return console.run_command(f"crank {command}", guarded, args, "CRANK_DEBUG")
