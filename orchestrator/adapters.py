"""Which slave adapter runs an FMU: the one of its model description's FMI version.

`slave.Slave` runs FMI 2.0 Co-Simulation FMUs, `fmi3_slave.Fmi3Slave` FMI 3.0 ones; both
offer the master the same methods, so a system may mix the two versions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmpy import read_model_description

from .fmi3_slave import Fmi3Slave
from .slave import Slave


def open_slave(
    name: str, unzip_dir: Path, logging_on: bool = True, model_description: Any = None
) -> Slave:
    """An instance of the FMU unpacked in `unzip_dir`, on the adapter of its FMI version."""
    md = model_description or read_model_description(str(unzip_dir), validate=False)
    adapter = Fmi3Slave if str(md.fmiVersion).startswith("3") else Slave
    return adapter(name, unzip_dir, logging_on=logging_on, model_description=md)
