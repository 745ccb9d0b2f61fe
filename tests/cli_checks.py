"""What a run of the real CLI leaves behind, checked the same way by the tests of
``tests/error_cases.py`` (``tests/test_errors.py``) and by ``scripts/probe_bad_inputs.py``
(which imports this module; nothing here imports from ``scripts/``).

A run is tagged by an environment variable (``CRANK_TEST_TAG``) that its children inherit,
so a process it left alive is found by its environment, whatever became its parent.
`run_cli_tagged` is the one way both run a command: its own process group, the stop signals
at their defaults, a signal sent on a sign that the work is under way.
"""

from __future__ import annotations

import hashlib
import os
import re
import resource
import signal
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path


def snapshot(folder: Path, hidden: bool = True) -> dict[str, str]:
    """SHA-256 of every regular file under ``folder`` by relative path, to tell which of
    the user's files a run changed; ``hidden=False`` leaves out dot-files and symlinks (the
    probe's own bookkeeping and links it made on purpose)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and (hidden or not (p.is_symlink() or p.name.startswith(".")))
    }


def processes_tagged(tag: str) -> list[int]:
    """PIDs whose environment carries ``tag`` (the run and anything it started)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if tag.encode() in (entry / "environ").read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def numpy_loaded(pid: int) -> bool:
    """The sign that a command's imports are under way (numpy is among the first of both
    command lines', and fmpy, scipy and the master still follow)."""
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler installed for ``signum`` (``SigCgt`` of
    /proc/PID/status): the sign that a command's own code runs (its stop-signal guard),
    past the interpreter's start-up, whose site imports no handler of the command covers."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = re.search(r"^SigCgt:\s*([0-9a-f]+)", status, re.M)
    return mask is not None and bool(int(mask.group(1), 16) >> (signum - 1) & 1)


def limit_file_size(size: int) -> None:
    """In the child before exec: files beyond ``size`` bytes cannot be written (EFBIG, as a
    write on a full disk fails with ENOSPC); SIGXFSZ ignored, so the write fails instead of
    killing the process."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))


def default_signals() -> None:
    """In the child before exec: SIGINT, SIGTERM and SIGHUP at their default dispositions, as
    in a terminal.  A command keeps a stop signal it was started with ignored (``nohup``; a
    non-interactive shell's background job has SIGINT ignored), so a test or probe that sends
    one must not hand down the ignoring of a harness run in the background."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


@dataclass(frozen=True)
class Ran:
    """What `run_cli_tagged` saw."""

    returncode: int | None
    """None: still running at the timeout (its process group was then killed)."""
    stdout: str
    stderr: str
    seconds: float
    matched: bool
    """Whether a stderr line matched ``signal_on`` before the signal went."""


def run_cli_tagged(
    cmd: Sequence[str],
    cwd: Path,
    env: Mapping[str, str],
    timeout: float,
    signal_on: str | None = None,
    signum: int = signal.SIGINT,
    fsize: int | None = None,
) -> Ran:
    """Run ``cmd`` in its own process group with the stop signals at their defaults
    (`default_signals`) and, with ``fsize``, its files limited (`limit_file_size`).  With
    ``signal_on``, send ``signum`` as soon as a stderr line (ended by a newline or a carriage
    return: a progress line) matches that regular expression, a sign that the work is under
    way and never a fixed delay (a run that got faster would end before it); without a match
    by half the timeout, the signal goes all the same.  Still running at ``timeout`` seconds:
    the process group is killed (``returncode`` None)."""

    def child() -> None:
        os.setpgrp()
        default_signals()
        if fsize is not None:
            limit_file_size(fsize)

    t0 = time.monotonic()
    proc = subprocess.Popen(
        list(cmd),
        cwd=cwd,
        env=dict(env),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=child,
    )
    pattern = re.compile(signal_on) if signal_on is not None else None
    err: list[str] = []
    out: list[str] = []
    matched = threading.Event()
    done = threading.Event()

    def read_stderr() -> None:
        line = ""
        for chunk in iter(lambda: proc.stderr.read(1), ""):
            err.append(chunk)
            if chunk not in "\r\n":
                line += chunk
                continue
            if pattern is not None and not matched.is_set() and pattern.search(line):
                matched.set()
            line = ""
        done.set()

    readers = [
        threading.Thread(target=read_stderr, daemon=True),
        threading.Thread(target=lambda: out.append(proc.stdout.read()), daemon=True),
    ]
    for reader in readers:
        reader.start()
    if pattern is not None:
        deadline = t0 + timeout / 2
        while not (matched.is_set() or done.is_set()) and time.monotonic() < deadline:
            matched.wait(timeout=0.05)
        if proc.poll() is None:
            proc.send_signal(signum)
    try:
        proc.wait(timeout=max(1.0, timeout - (time.monotonic() - t0)))
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        code = None
    for reader in readers:
        reader.join(timeout=10)
    return Ran(code, "".join(out), "".join(err), time.monotonic() - t0, matched.is_set())
