"""FMI test helpers shared by the test modules: fmpy log capture and opening our FMUs.

Log capture: fmpy passes the FMU's (printf-style, variadic) log call through a small
native proxy (``fmpy.logging.addLoggerProxy``) that formats the message.  That proxy
keeps its target in a single process-wide variable, so all tests share one long-lived
ctypes callback (``LOG``) and re-install it before each instantiation
(``install_log_proxy``, done by ``instantiate``); a callback that was garbage-collected
while still registered would crash the process.  Anything that installs its own logger
(``fmpy.simulate_fmu``, the orchestrator's ``Slave``) re-points the proxy: call
``install_log_proxy`` again afterwards before relying on ``LOG``.

Our FMUs: ``open_fmu(path)`` extracts a built FMU once per session and reads its
modelDescription; ``OpenedFmu.slave(name)`` then gives an instantiated ``FMU2Slave``.
"""

from __future__ import annotations

import shutil
from ctypes import byref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)
from fmpy.logging import addLoggerProxy

from orchestrator.errors import LogRecord  # the same record the master keeps

FMI2_OK, FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR, FMI2_FATAL = 0, 1, 2, 3, 4


# --------------------------------------------------------------------------------------
# log capture
# --------------------------------------------------------------------------------------


@dataclass
class LogCapture:
    records: list[LogRecord] = field(default_factory=list)

    def __call__(self, env, instance_name, status, category, message) -> None:
        self.records.append(
            LogRecord(
                (instance_name or b"").decode(),
                int(status),
                (category or b"").decode(),
                (message or b"").decode(),
            )
        )

    def with_status(self, status: int) -> list[LogRecord]:
        return [r for r in self.records if r.status == status]

    def messages(self, instance: str | None = None) -> list[str]:
        return [r.message for r in self.records if instance is None or r.instance == instance]


LOG = LogCapture()
_LOGGER_THUNK = fmi2CallbackLoggerTYPE(LOG)  # process lifetime: see module docstring
CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


def install_log_proxy() -> None:
    """(Re)point fmpy's process-wide formatting proxy at ``LOG``."""
    CALLBACKS.logger = _LOGGER_THUNK
    addLoggerProxy(byref(CALLBACKS))


def instantiate(fmu: FMU2Slave, logging_on: bool = False) -> FMU2Slave:
    """Instantiate ``fmu`` with its log going to ``LOG``."""
    install_log_proxy()
    fmu.instantiate(loggingOn=logging_on, callbacks=CALLBACKS)
    return fmu


# --------------------------------------------------------------------------------------
# our built FMUs
# --------------------------------------------------------------------------------------


@dataclass
class OpenedFmu:
    """One extracted FMU: where it is, its modelDescription and name -> value reference."""

    path: Path
    unzip_dir: Path
    md: Any
    vrs: dict[str, int]
    types: dict[str, str]

    def slave(self, instance_name: str, logging_on: bool = False) -> FMU2Slave:
        """A new, instantiated ``FMU2Slave`` (the caller frees it)."""
        fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        return instantiate(fmu, logging_on)

    def set(self, fmu: FMU2Slave, **values: Any) -> None:
        """Set variables by name, each with the setter of its FMI type."""
        for name, value in values.items():
            vr, kind = [self.vrs[name]], self.types[name]
            if kind == "Boolean":
                fmu.setBoolean(vr, [bool(value)])
            elif kind == "Integer":
                fmu.setInteger(vr, [int(value)])
            else:
                fmu.setReal(vr, [float(value)])

    def get(self, fmu: FMU2Slave, *names: str) -> list[float]:
        """Real values by name."""
        return list(fmu.getReal([self.vrs[n] for n in names]))


_OPENED: dict[Path, OpenedFmu] = {}


def open_fmu(path: str | Path) -> OpenedFmu:
    """Extract ``path`` next to itself (once per session) and read its modelDescription."""
    path = Path(path).resolve()
    if path not in _OPENED:
        unzip_dir = path.parent / f"{path.stem}.extracted"
        shutil.rmtree(unzip_dir, ignore_errors=True)
        extract(str(path), unzipdir=str(unzip_dir))
        md = read_model_description(str(path))
        _OPENED[path] = OpenedFmu(
            path=path,
            unzip_dir=unzip_dir,
            md=md,
            vrs={v.name: v.valueReference for v in md.modelVariables},
            types={v.name: v.type for v in md.modelVariables},
        )
    return _OPENED[path]
