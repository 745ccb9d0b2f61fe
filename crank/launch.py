"""The ``crank`` command's entry point (``crank`` and ``python -m crank``), kept free of imports.

Importing the command line (`crank.cli`: numpy, scipy, fmpy, the orchestrator) takes 1–3 s;
`orchestrator.startup_guard.guarded_start` imports it with the stop signals held, so a Ctrl-C
in that time is ``crank: interrupted`` and exit 130 (SIGTERM 143, SIGHUP 129) once the imports
are done, not Python's KeyboardInterrupt traceback.  (The ``orchestrator`` package loads its
exports on first use: importing the guard imports nothing else.)
"""

from __future__ import annotations

from orchestrator.startup_guard import Command, guarded_start


def _load() -> Command:
    from .cli import main

    return main


def main(argv: list[str] | None = None) -> int:
    """Run ``crank argv``; a stop signal during the imports is one line and 128 + it."""
    return guarded_start("crank", _load, argv)
