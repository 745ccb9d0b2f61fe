"""The ``crank`` command's entry point (``crank`` and ``python -m crank``), kept free of imports.

Importing the command line (`crank.cli`: numpy, scipy, fmpy, the orchestrator) takes 1–3 s,
and a Ctrl-C in that time used to end in Python's own KeyboardInterrupt traceback (exit by
the signal) instead of the one line every later moment gives.  Nothing is imported here
before the handler is in place: a stop signal during the imports ends the command with
``crank: interrupted`` (``by SIGTERM`` / ``by SIGHUP``) and 128 + the signal, as
`orchestrator.console.run_command` does once it runs.  A signal the command was started with
ignored stays ignored (``nohup``; a background job's SIGINT), as there.
"""

from __future__ import annotations

import signal
import sys

_TERMINATING = (signal.SIGTERM, signal.SIGHUP)
"""Signals whose default action would end the process without a word (SIGINT already raises
KeyboardInterrupt, unless ignored)."""


class _Stopped(KeyboardInterrupt):
    """A SIGTERM or SIGHUP while the command line is being imported."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _stop(signum: int, frame: object) -> None:
    raise _Stopped(signum)


def main(argv: list[str] | None = None) -> int:
    """Run ``crank argv``; a stop signal before `run_command` has taken over (the imports,
    the parsing of the options) is one line and 128 + the signal.  The handlers stay in
    place for the process's life: between them and `run_command`'s there is no moment
    where SIGTERM would end the process unannounced."""
    for s in _TERMINATING:
        if signal.getsignal(s) != signal.SIG_IGN:
            signal.signal(s, _stop)
    try:
        from .cli import main as run

        return run(argv)
    except KeyboardInterrupt as e:
        signum = e.signum if isinstance(e, _Stopped) else signal.SIGINT
        by = "" if signum == signal.SIGINT else f" by {signal.Signals(signum).name}"
        print(f"crank: interrupted{by}", file=sys.stderr)
        return 128 + signum
