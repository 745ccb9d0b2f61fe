"""One clean line instead of a traceback, and Ctrl-C as "interrupted at t = … s".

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

import os
import signal
import sys
import traceback
from collections.abc import Callable
from typing import Any

from orchestrator.errors import FMUError, MasterError, status_label


class Interrupted(KeyboardInterrupt):
    """The user pressed Ctrl-C; ``time`` is the simulation time reached (None if unknown)."""

    def __init__(self, time: float | None = None, kept: str = "") -> None:
        self.time = time
        self.kept = kept
        super().__init__(time, kept)

    def __str__(self) -> str:
        where = "" if self.time is None else f" at t = {self.time:.6g} s"
        return f"interrupted{where}" + (f"; {self.kept}" if self.kept else "")


class InterruptGuard:
    """Context manager: the first SIGINT sets a flag that `check` turns into `Interrupted`."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C: at once

    def __enter__(self) -> InterruptGuard:
        self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        signal.signal(signal.SIGINT, self._previous or signal.default_int_handler)

    def check(self, t: float | None = None) -> None:
        if self.requested:
            raise Interrupted(t)


def fmu_error_line(e: FMUError) -> str:
    """An `FMUError` on one line: component, call, status, time and the FMU's last problem."""
    when = "" if e.time is None else f" at t = {e.time:.6g} s"
    text = f"FMU {e.component!r}: {e.function} returned {status_label(e.status)}{when}"
    problems = [r for r in e.log if r.status >= 2] or list(e.log)
    if problems:
        message = " ".join(problems[-1].message.split())
        text += f": {message}"
    return text


def one_line(e: BaseException) -> str:
    """The message of ``e`` as a single line."""
    if isinstance(e, FMUError):
        return fmu_error_line(e)
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror}"
    text = str(e)
    if isinstance(e, KeyError):
        text = f"missing {text}"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return "; ".join(lines) or type(e).__name__


USER_ERRORS: tuple[type[BaseException], ...] = (MasterError, ValueError, OSError, MemoryError)
"""Failures caused by input or environment (``ParameterError``, ``DataError`` … are
``ValueError``s): reported as one line, exit status 2."""


def run_command(command: str, func: Callable[[Any], int], args: Any) -> int:
    """Run ``func(args)``; errors become one line on stderr (exit 2), Ctrl-C exit 130."""
    prefix = f"crank {command}"
    try:
        return func(args)
    except Interrupted as e:
        print(f"{prefix}: {e}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130
    except USER_ERRORS as e:
        print(f"{prefix}: error: {one_line(e)}", file=sys.stderr)
        return 2
    except Exception as e:
        if os.environ.get("CRANK_DEBUG"):
            traceback.print_exc()
        print(
            f"{prefix}: internal error: {type(e).__name__}: {one_line(e)} "
            "(a bug: please report it; CRANK_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1
