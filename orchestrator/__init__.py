"""FMI 2.0 / 3.0 Co-Simulation master for systems of FMUs (general: it knows nothing about
engines).

Modules: `system` (what is coupled), `ssp` (SSP 1.0 files), `slave` (one FMI 2.0 instance),
`fmi3_slave` (one FMI 3.0 instance, same interface), `adapters` (which of the two),
`fmi_types` (the FMI types as the master moves them), `graph` (dependencies, loops, orders),
`loops` (loop solvers), `master` (`Master`: runs, checkpoints, summary), `plan` (the coupling
compiled once), `run_state`, `communication_step` and `communication_point` (one step and the
point after it), `fixed_step` and `step_control` (fixed and adaptive stepping; `compiled_step`
the fixed step in C), `recording`, `inputs` and `input_binding` (input tables), `results`,
`checkpoint`, `options`, `errors`; `cli` is
`python -m orchestrator run`, `console` its command-line plumbing, `startup_guard` the stop
signals of a command before its imports, `lazy_exports` the first-use loading below.

The exports are loaded on first use (PEP 562 ``__getattr__``): ``from orchestrator import
Master`` imports `orchestrator.master` then, not ``import orchestrator``.  So importing the
package costs nothing, and ``python -m orchestrator`` (whose ``__main__`` runs after this
file) installs its stop-signal handlers before the 1-3 s of numpy, fmpy and the master: a
Ctrl-C then is one line, not a traceback.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .lazy_exports import lazy_exports

if TYPE_CHECKING:  # what the names are, for type checkers and the reference pages
    from .checkpoint import Checkpoint
    from .errors import (
        ConfigurationError,
        ConvergenceError,
        ConvergenceWarning,
        FMUError,
        LogRecord,
        MasterError,
    )
    from .fmi3_slave import Fmi3Slave
    from .graph import AlgebraicLoop, ComponentInterface, CouplingGraph
    from .inputs import InputTable
    from .master import Master
    from .options import MasterOptions
    from .results import Result
    from .slave import Slave, abandoned_instances, live_instances
    from .ssp import read_ssp, write_ssp
    from .system import Component, Connection, Experiment, System

__all__ = [
    "AlgebraicLoop",
    "Checkpoint",
    "Component",
    "ComponentInterface",
    "ConfigurationError",
    "Connection",
    "ConvergenceError",
    "ConvergenceWarning",
    "CouplingGraph",
    "Experiment",
    "FMUError",
    "Fmi3Slave",
    "InputTable",
    "LogRecord",
    "Master",
    "MasterError",
    "MasterOptions",
    "Result",
    "Slave",
    "System",
    "abandoned_instances",
    "live_instances",
    "read_ssp",
    "write_ssp",
]

_DEFINED_IN = {
    "AlgebraicLoop": "graph",
    "Checkpoint": "checkpoint",
    "Component": "system",
    "ComponentInterface": "graph",
    "ConfigurationError": "errors",
    "Connection": "system",
    "ConvergenceError": "errors",
    "ConvergenceWarning": "errors",
    "CouplingGraph": "graph",
    "Experiment": "system",
    "FMUError": "errors",
    "Fmi3Slave": "fmi3_slave",
    "InputTable": "inputs",
    "LogRecord": "errors",
    "Master": "master",
    "MasterError": "errors",
    "MasterOptions": "options",
    "Result": "results",
    "Slave": "slave",
    "System": "system",
    "abandoned_instances": "slave",
    "live_instances": "slave",
    "read_ssp": "ssp",
    "write_ssp": "ssp",
}
"""Each export's module (the ``TYPE_CHECKING`` imports above, for the interpreter)."""


__getattr__, __dir__ = lazy_exports(__name__, _DEFINED_IN, globals(), __all__)
