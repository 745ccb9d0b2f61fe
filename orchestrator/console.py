"""Command-line plumbing shared by `python -m orchestrator` and the `crank` command.

* One clean line instead of a traceback: `run_command` prints an error a user can act on
  (bad file, bad option, an FMU that failed) as ``<prefix>: error: <cause>`` with exit status
  2; Ctrl-C gives exit status 130 and ``<prefix>: interrupted at t = 1.23 s``. A genuine bug
  shows one line plus how to see the traceback (the `debug_variable` environment variable).
* Ctrl-C during a co-simulation must not reach the FMUs: pythonfmu runs the slaves in this
  interpreter, a ``KeyboardInterrupt`` raised inside a slave becomes fmi2Fatal, and the user
  sees "FMU 'Engine2' … fatal … KeyboardInterrupt()". `InterruptGuard` therefore turns the
  first SIGINT into a flag, and long loops call `InterruptGuard.check` between FMU calls (the
  master's progress callback, `Progress`, does), which raises `Interrupted` at a clean point.
  A second Ctrl-C interrupts at once.
* `Progress`: progress lines on stderr, so that stdout stays clean for results.
* `atomic_path`: result files appear complete or not at all.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, ClassVar, TextIO

from .errors import FMUError, MasterError, status_label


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

    _active: ClassVar[list[InterruptGuard]] = []
    """Guards in force in this process, innermost last (read by `check_interrupt`)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C: at once

    def __enter__(self) -> InterruptGuard:
        self._previous = signal.signal(signal.SIGINT, self._handler)
        InterruptGuard._active.append(self)
        return self

    def __exit__(self, *exc: object) -> None:
        InterruptGuard._active.remove(self)
        signal.signal(signal.SIGINT, self._previous or signal.default_int_handler)

    def check(self, t: float | None = None) -> None:
        if self.requested:
            raise Interrupted(t)


def check_interrupt(t: float | None = None) -> None:
    """Raise `Interrupted` if a guard in force has seen Ctrl-C; otherwise do nothing.

    For code that runs simulations but does not own the command line (the estimation's
    residuals): it calls this between two simulations, and the command that installed the
    guard decides what an interrupt means.  Outside any guard (a worker process, a library
    user) it costs one list lookup.
    """
    for guard in InterruptGuard._active:
        guard.check(t)


def ignore_interrupts() -> None:
    """Worker-process initializer: Ctrl-C reaches the whole process group, but only the parent
    decides; a worker interrupted inside an FMU call would turn it into fmi2Fatal."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def fmu_error_line(e: FMUError) -> str:
    """An `FMUError` on one line: component, call, status, time and the FMU's last problem."""
    when = "" if e.time is None else f" at t = {e.time:.6g} s"
    if e.time is not None and e.step_end is not None:
        when = f" in the step t = {e.time:.6g} -> {e.step_end:.6g} s"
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


def run_command(prefix: str, func: Callable[[Any], int], args: Any, debug_variable: str) -> int:
    """Run ``func(args)``; errors become one line on stderr (exit 2), Ctrl-C exit 130."""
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
        if os.environ.get(debug_variable):
            traceback.print_exc()
        print(
            f"{prefix}: internal error: {type(e).__name__}: {one_line(e)} "
            f"(a bug: please report it; {debug_variable}=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1


class Progress:
    """Callable ``(t, t_end)`` that prints ``label: 42 % (1.26 / 3 s)`` at most every 0.5 s."""

    def __init__(
        self,
        label: str,
        stream: TextIO = sys.stderr,
        interval: float = 0.5,
        guard: InterruptGuard | None = None,
    ) -> None:
        self.label = label
        self.guard = guard
        """With a guard, a pending Ctrl-C is raised here, between two FMU calls (cli_errors)."""
        self.stream = stream
        self.interval = interval
        self._last = -float("inf")
        self._t0 = time.perf_counter()

    def __call__(self, t: float, t_end: float) -> None:
        if self.guard is not None:
            self.guard.check(t)
        now = time.perf_counter()
        if now - self._last < self.interval and t < t_end:
            return
        self._last = now
        share = 100.0 * t / t_end if t_end > 0 else 100.0
        end = "\n" if t >= t_end else "\r"
        wall = now - self._t0
        self.stream.write(
            f"{self.label}: {share:5.1f} % ({t:.3g} / {t_end:.3g} s, {wall:.1f} s wall){end}"
        )
        self.stream.flush()


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path next to ``path`` (same suffix, so writers pick the right format) that
    replaces ``path`` when the block succeeds and is removed when it fails.

    The rename is atomic on POSIX, so readers see the old file or the complete new one, never
    a half-written one.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.partial{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
