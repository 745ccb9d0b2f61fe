"""A command's stop signals before its imports: the entry points of ``crank`` and ``python -m
orchestrator`` (`crank.launch`, ``orchestrator/__main__.py``), kept free of imports.

Importing a command line (numpy, scipy, fmpy, the master) takes 1-3 s, and a Ctrl-C in that
time used to end in Python's own KeyboardInterrupt traceback, a SIGTERM or SIGHUP without a
word (exit by the signal), instead of the one line every later moment gives.  `guarded_start`
blocks the stop signals while it imports the command and takes a signal that came meanwhile
once the imports are done: ``<prog>: interrupted`` (``by SIGTERM`` / ``by SIGHUP``) and 128 +
the signal, as `orchestrator.console.run_command` does once it runs.  Blocked, not caught in
the middle: a KeyboardInterrupt raised inside a C extension's initialisation comes out as
something else (numpy's "PyCapsule_Import could not import module 'datetime'" ImportError,
with its traceback), and one raised inside Cython's module set-up code leaves the interpreter
to kill itself by SIGINT at exit (exit -2 after the line was printed).  The delay is the rest
of the imports, at most those 1-3 s.  A signal the command was started with ignored stays
ignored (``nohup``; a background job's SIGINT), as there.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable

Command = Callable[[list[str] | None], int]
"""A command line's ``main(argv)``: its exit status."""

STOP = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Ctrl-C, ``kill``, a closed terminal (`orchestrator.console.STOP_SIGNALS`, not imported:
that module's imports are what is guarded)."""


class Stopped(KeyboardInterrupt):
    """A SIGTERM or SIGHUP before `orchestrator.console.run_command` has taken over."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _stop(signum: int, frame: object) -> None:
    raise Stopped(signum)


def guarded_start(prog: str, load: Callable[[], Command], argv: list[str] | None = None) -> int:
    """Import the command (``load()``, which returns its ``main``) with the stop signals
    blocked, then run ``main(argv)``; a stop signal before `run_command` has taken over (the
    imports, the parsing of the options) is one line, ``<prog>: interrupted``, and 128 + the
    signal.  The SIGTERM / SIGHUP handlers stay in place for the process's life: between
    them and `run_command`'s there is no moment where SIGTERM would end the process
    unannounced."""
    taken = [s for s in STOP if signal.getsignal(s) != signal.SIG_IGN]
    for s in taken:
        if s != signal.SIGINT:  # SIGINT's is Python's: KeyboardInterrupt
            signal.signal(s, _stop)
    try:
        signal.pthread_sigmask(signal.SIG_BLOCK, taken)
        try:
            main = load()
        finally:  # a signal pending since is raised here, in this frame
            signal.pthread_sigmask(signal.SIG_UNBLOCK, taken)
        return main(argv)
    except KeyboardInterrupt as e:
        signum = e.signum if isinstance(e, Stopped) else signal.SIGINT
        by = "" if signum == signal.SIGINT else f" by {signal.Signals(signum).name}"
        print(f"{prog}: interrupted{by}", file=sys.stderr)
        return 128 + signum
