"""python -m orchestrator run SYSTEM.ssp|MODEL.fmu … (see orchestrator.cli)."""

import sys

from .cli import main

sys.exit(main())
