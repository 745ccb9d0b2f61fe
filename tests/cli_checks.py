"""What a run of the real CLI leaves behind, checked the same way by the tests of
``tests/error_cases.py`` (``tests/test_errors.py``) and by ``scripts/probe_bad_inputs.py``
(which imports this module; nothing here imports from ``scripts/``).

A run is tagged by an environment variable (``CRANK_TEST_TAG``) that its children inherit,
so a process it left alive is found by its environment, whatever became its parent.
"""

from __future__ import annotations

import hashlib
import resource
import signal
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
