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
  A second Ctrl-C interrupts at once.  SIGTERM and SIGHUP (a `kill`, a closed terminal) end a
  command the same way, with exit status 143 / 129: the command stops its worker processes and
  keeps its checkpoints, instead of dying at once and leaving the workers running.  A signal
  received after the guarded work's last check is not dropped: the guard's end raises it.
  A stop signal the command was started with ignored stays ignored for the whole run:
  ``nohup`` ignores SIGHUP, and a non-interactive shell starts a background job (``crank …
  &``) with SIGINT ignored, so that a Ctrl-C meant for the script does not end it.  (Before,
  SIGHUP was taken regardless, and SIGINT inside a guard only: a Ctrl-C to a background job
  was lost before the guard and honoured inside it.)
* Worker processes (`start_worker`, `stop_workers`): they ignore the signals the parent
  handles, end themselves when the parent is gone (killed with SIGKILL, nobody else would
  stop them), and an interrupted command ends them at once instead of waiting for their task.
* `Progress`: progress lines on stderr, so that stdout stays clean for results.
* `atomic_path`: result files appear complete or not at all.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import secrets
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, ClassVar, NoReturn, TextIO

from .errors import FMUError, MasterError, status_label

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""The signals that end a command cleanly: Ctrl-C, ``kill``, a closed terminal."""

_received: list[int] = []
"""The stop signals this process has received, in order (the exit status is the first's)."""


def stop_signal() -> int:
    """The first stop signal received (SIGINT if none was: a KeyboardInterrupt from Python)."""
    return _received[0] if _received else signal.SIGINT


class Interrupted(KeyboardInterrupt):
    """The user pressed Ctrl-C (or the process got SIGTERM / SIGHUP); ``time`` is the
    simulation time reached (None if unknown)."""

    def __init__(self, time: float | None = None, kept: str = "") -> None:
        self.time = time
        self.kept = kept
        super().__init__(time, kept)

    def __str__(self) -> str:
        where = "" if self.time is None else f" at t = {self.time:.6g} s"
        signum = stop_signal()
        by = "" if signum == signal.SIGINT else f" by {signal.Signals(signum).name}"
        return f"interrupted{by}{where}" + (f"; {self.kept}" if self.kept else "")


def catchable(signum: int) -> bool:
    """Whether this command may handle ``signum``: not if it was started with the signal
    ignored (``nohup``'s SIGHUP, a background job's SIGINT), a choice of whoever started it."""
    return signal.getsignal(signum) != signal.SIG_IGN


def _raise_now(signum: int, frame: Any) -> None:
    """A stop signal where no guard defers it: `Interrupted` at once (as Python's Ctrl-C)."""
    _received.append(signum)
    raise Interrupted()


class InterruptGuard:
    """Context manager: the first stop signal (SIGINT, SIGTERM, SIGHUP; those not ignored,
    `catchable`) sets a flag that `check` turns into `Interrupted`; a second one interrupts at
    once.  A flag no `check` has turned into `Interrupted` by the end of the block is raised
    there: a signal that came after the block's last check (while a pool shuts down, the last
    table is written) ends the command all the same, it is never dropped."""

    _active: ClassVar[list[InterruptGuard]] = []
    """Guards in force in this process, innermost last (read by `check_interrupt`)."""

    def __init__(self) -> None:
        self.requested = False
        self.raised = False
        """Whether `check` has raised the flag (the block then decided what it means)."""
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        _received.append(signum)
        self.requested = True
        for s in self._previous:  # a second signal: at once
            signal.signal(s, _raise_now)

    def __enter__(self) -> InterruptGuard:
        for s in STOP_SIGNALS:
            if catchable(s):
                self._previous[s] = signal.signal(s, self._handler)
        InterruptGuard._active.append(self)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        InterruptGuard._active.remove(self)
        for s, previous in self._previous.items():
            signal.signal(s, previous if previous is not None else signal.SIG_DFL)
        if exc_type is None and self.requested and not self.raised:
            self.raised = True
            raise Interrupted()

    def check(self, t: float | None = None) -> None:
        if self.requested:
            self.raised = True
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
    """Worker-process initializer: Ctrl-C (and a closed terminal's SIGHUP) reaches the whole
    process group, but only the parent decides; a worker interrupted inside an FMU call would
    turn it into fmi2Fatal.  SIGTERM stays the parent's way to end a worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


def start_worker(parent: int, scratch: str | None = None) -> None:
    """Worker-process initializer: `ignore_interrupts`, temporary files (extracted FMUs) under
    ``scratch``, a folder the parent removes (a worker `stop_workers` ends runs no clean-up),
    and a watchdog thread that ends the worker once its parent ``parent`` (a PID) is gone: a
    parent killed with SIGKILL cannot stop its workers, and an orphaned worker (with the
    multiprocessing resource tracker it keeps alive) would run on, re-parented to PID 1."""
    ignore_interrupts()
    if scratch is not None:
        tempfile.tempdir = scratch

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def stop_workers(pool: Any) -> None:
    """End a ``concurrent.futures.ProcessPoolExecutor`` now: cancel what is queued, terminate
    the running workers (a task may take minutes; its finished work is on disk) and wait
    until they are gone."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=5)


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


def number(option: str, ok: Callable[[float], bool], requirement: str) -> Callable[[str], float]:
    """An argparse ``type=``: a finite float that must satisfy ``ok`` (``requirement`` says
    how, e.g. "> 0"); the message names the option, so `OneLineParser` ends a bad value in one
    line (``--stop must be > 0, got '-1'``).  Shared by `python -m orchestrator` and ``crank``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} must be a number, got {text!r}") from None
        if not math.isfinite(value):  # 'inf' is > 0, but no value of any option
            raise argparse.ArgumentTypeError(f"{option} must be a finite number, got {text!r}")
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{option} must be {requirement}, got {text!r}")
        return value

    return parse


def positive(option: str) -> Callable[[str], float]:
    """A finite float option > 0 (`number`)."""
    return number(option, lambda v: v > 0, "> 0")


USER_ERRORS: tuple[type[BaseException], ...] = (MasterError, ValueError, OSError, MemoryError)
"""Failures caused by input or environment (``ParameterError``, ``DataError`` … are
``ValueError``s): reported as one line, exit status 2."""


def run_command(prefix: str, func: Callable[[Any], int], args: Any, debug_variable: str) -> int:
    """Run ``func(args)``; errors become one line on stderr (exit 2), Ctrl-C exit 130,
    SIGTERM 143, SIGHUP 129 (128 + the signal, as a shell reports a signal's end)."""
    _received.clear()
    unraisable = sys.unraisablehook
    in_main = threading.current_thread() is threading.main_thread()  # where signals can go
    previous = {
        s: signal.signal(s, _raise_now) for s in STOP_SIGNALS[1:] if in_main and catchable(s)
    }

    def show(message: Any, category: Any, filename: str, lineno: int, *rest: Any) -> None:
        """A warning as one line ``<prefix>: warning: …``, not Python's two-line format with
        the source file, line number and code of the warning."""
        text = " ".join(str(message).split())
        print(f"{prefix}: warning: {text}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = show
            return func(args)
    except KeyboardInterrupt as e:
        # An object the stop cut short in its constructor (a ZipFile opening the SSP) is
        # freed when this handler lets go of the exception, and its __del__ may fail on the
        # half-built state: Python's "Exception ignored" traceback is no news after the line.
        sys.unraisablehook = _quiet_unraisable
        if not isinstance(e, Interrupted):
            e = Interrupted()
        print(f"{prefix}: {e}", file=sys.stderr)
        return 128 + stop_signal()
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
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        sys.unraisablehook = unraisable


def _quiet_unraisable(unraisable: Any) -> None:
    """``sys.unraisablehook`` while a stop is reported: drops the clean-up errors of objects
    the interrupt left half-built (``run_command``)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block before it): the bad-input standard of
    the CLIs.  "argument --workers: --workers 1000: …" loses its doubled option name.

    An option that takes values, given twice, is refused: argparse keeps the last silently,
    so ``--data a.csv --data b.csv`` fitted b.csv alone and ``--duration 1 --duration 2``
    ran 2 s (probe round 6).  Options meant to repeat (``action="append"``, counts, flags)
    are not concerned."""

    def parse_known_args(  # type: ignore[override]
        self, args: list[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        words = sys.argv[1:] if args is None else list(args)
        self._refuse_repeated(words)
        return super().parse_known_args(words, namespace)

    def _refuse_repeated(self, words: list[str]) -> None:
        seen: dict[argparse.Action, str] = {}  # the first value given
        for k, word in enumerate(words):
            if word == "--":
                return
            name, equals, value = word.partition("=")
            action = self._option_string_actions.get(name) if word.startswith("--") else None
            if type(action) is not argparse._StoreAction:  # "store": the last value wins
                continue
            if not equals:
                value = words[k + 1] if k + 1 < len(words) else ""
            if action in seen:
                several = action.nargs in ("+", "*")
                self.error(
                    f"{name} given twice ({seen[action]}, then {value}): the second would "
                    "replace the first; "
                    + (f"give all its values after one {name}" if several else "give it once")
                )
            seen[action] = value

    def error(self, message: str) -> NoReturn:
        head, sep, rest = message.partition(": ")
        if head.startswith("argument ") and sep and rest.startswith(head[len("argument ") :]):
            message = rest
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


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


def json_ready(obj: Any, where: str = "", replaced: list[str] | None = None) -> Any:
    """``obj`` with numpy values as Python ones, paths as text, and every non-finite float as
    None (JSON has no NaN or Infinity: ``json.dumps`` would write ``-Infinity``, which no
    strict JSON reader accepts); each replaced value is listed in ``replaced`` by its path."""
    if isinstance(obj, dict):
        return {
            str(k): json_ready(v, f"{where}.{k}" if where else str(k), replaced)
            for k, v in obj.items()
        }
    if isinstance(obj, list | tuple):
        return [json_ready(v, f"{where}[{i}]", replaced) for i, v in enumerate(obj)]
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy array or scalar
        return json_ready(obj.tolist(), where, replaced)
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        if replaced is not None:
            replaced.append(f"{where} = {obj}")
        return None
    return obj


def json_text(doc: dict[str, Any], indent: int | None = 2) -> str:
    """``doc`` as strict JSON text (`json_ready`); non-finite values become null and are
    named under ``"non_finite_as_null"``, so that a reader knows a null is not "absent"."""
    replaced: list[str] = []
    ready = json_ready(doc, "", replaced)
    if replaced:
        ready["non_finite_as_null"] = replaced
    return json.dumps(ready, indent=indent, allow_nan=False) + "\n"


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one existing file (links and ``..`` seen through)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def refuse_replacing_inputs(
    targets: Iterable[tuple[str, Path | None]],
    inputs: dict[str, Path | None],
    error: type[Exception],
) -> None:
    """Raise ``error`` if an output of ``targets`` ((option, path) pairs) is one of the files
    of ``inputs`` ({option: path}): ``--out X --input X --overwrite`` would replace the input
    with the result made from it (``--overwrite`` allows replacing results, not inputs)."""
    for option, target in targets:
        for source_option, source in inputs.items():
            if target is not None and source is not None and same_file(target, source):
                raise error(
                    f"{option} {target}: is the {source_option} file this run reads; write "
                    "the result elsewhere"
                )


def refuse_nesting(
    out: Path, option: str, inputs: dict[str, Path | None], error: type[Exception]
) -> None:
    """Raise ``error`` if an input of ``inputs`` ({option: path}) lies inside the output
    folder ``out``, or ``out`` inside an input folder: the run would write over what it reads
    (``crank campaign --truth out/truth.json --out out``), or its results would be read as
    inputs by the next run (``crank estimate pipeline --data camp --out camp/est``)."""
    here = Path(out).resolve()
    for source_option, source in inputs.items():
        if source is None:
            continue
        there = Path(source).resolve()
        if there == here and there.is_dir():
            raise error(
                f"{option} {out}: is the {source_option} folder this run reads; give an output "
                "folder apart from the inputs"
            )
        if there == here or here in there.parents:
            raise error(
                f"{source_option} {source}: lies inside the {option} folder {out}, which this "
                "run writes; give an output folder apart from the inputs"
            )
        if there.is_dir() and there in here.parents:
            raise error(
                f"{option} {out}: lies inside the {source_option} folder {source}, which this "
                "run reads (its results would be taken as inputs); give an output folder "
                "apart from the inputs"
            )


def writable(folder: Path) -> bool:
    """Whether files can be created in ``folder``, tried for real: root ignores mode bits,
    and /proc, /sys or a read-only mount refuse what ``os.access`` allows.  Asked before a
    run, so that its result is not computed only to fail at the write."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        fd, probe = tempfile.mkstemp(prefix=".crank-probe-", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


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
    except OSError as e:
        # A write to an open file names no path; one naming the hidden temporary would send
        # the user looking for a file they never named: both are reported as ``path``.
        if e.filename is None or disk_full(e) or e.filename == str(tmp):
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


DISK_FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)
"""No space left on the device, a file beyond the size limit, the disk quota exceeded."""


def removed_when_disk_full(
    func: Callable[[Any], int], outputs: Callable[[Any], Iterable[Path | None]]
) -> Callable[[Any], int]:
    """``func`` that, when the disk fills up, removes the outputs (``outputs(args)``: folders
    or files) that did not exist before it ran: no empty or partial output folder is left.
    An output that existed (an earlier result being resumed or replaced) stays."""

    def run(args: Any) -> int:
        made = [Path(p) for p in outputs(args) if p is not None and not Path(p).exists()]
        try:
            return func(args)
        except OSError as e:
            if not disk_full(e):
                raise
            for path in made:
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
            if e.filename is None:  # a write no layer named: say at least where the run wrote
                where = ", ".join(str(p) for p in outputs(args) if p is not None) or "output"
                raise OSError(e.errno, e.strerror, where) from e
            raise

    return run


def disk_full(e: BaseException) -> bool:
    """Whether ``e`` is (or was caused by) a write that found no room: every later write of
    the run would fail too, so it ends the command instead of being one task's failure."""
    return disk_full_error(e) is not None


def disk_full_error(e: BaseException | None) -> OSError | None:
    """The OSError of a write that found no room in ``e`` or its causes, or None; re-raised as
    itself by a worker process (its cause chain does not survive the pickling)."""
    while e is not None:
        if isinstance(e, OSError) and e.errno in DISK_FULL:
            return e
        e = e.__cause__ or e.__context__
    return None
