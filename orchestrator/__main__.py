"""python -m orchestrator run SYSTEM.ssp|MODEL.fmu … (see orchestrator.cli).

The package's ``__init__`` imports nothing (its exports load on first use), so
`orchestrator.startup_guard` holds the stop signals before `orchestrator.cli`'s imports: a
Ctrl-C, SIGTERM or SIGHUP during them is ``python -m orchestrator: interrupted`` and 128 + the
signal, not a traceback.
"""

import sys

from .startup_guard import Command, guarded_start


def _load() -> Command:
    from .cli import main

    return main


sys.exit(guarded_start("python -m orchestrator", _load))
