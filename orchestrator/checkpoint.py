"""Whole-system checkpoints: every FMU's serialized state plus the master's own state.

A checkpoint taken at a communication point holds everything the continuation depends on, so
`Master.restore(cp)` followed by `advance_to` reproduces the uninterrupted run to round-off:

* each FMU's state from fmi2SerializeFMUstate (bytes; for pythonfmu, JSON of the registered
  variables),
* the coupling signals at that time and the previous point (the extrapolation history), the
  next step size and fixed-step grid index, the inverse loop Jacobians Newton reuses,
* the counters of the run, the warnings recorded so far, the parameters the run started with
  and the results recorded up to that time (so a resumed run returns a complete result).

File format (`save`/`load`): an uncompressed numpy .npz archive, readable without this package
and without pickle:

  meta                   0-d unicode array with JSON: format, time, start_time, step,
                         grid_index, history_time (null without history), counters,
                         parameters, events, components, result_names, result_strings
                         (String signals: name -> values), loops (indices with a stored
                         Jacobian)
  coupling               float64 (n_sources,)
  history_coupling       float64 (n_sources,), or (0,) without history
  result_time            float64 (n,)
  result_values          float64 (n, len(result_names))
  jacobian_<k>           float64 (m, m), inverse Newton Jacobian of loop k
                         (k = -1: of the strong-coupling iteration)
  fmu_state_<component>  uint8, the serialized FMU state
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigurationError
from .system import ParameterValue

FORMAT = "orchestrator-checkpoint/1"


@dataclass(frozen=True)
class Checkpoint:
    time: float
    start_time: float
    step: float
    grid_index: int
    coupling: np.ndarray
    history_time: float | None
    history_coupling: np.ndarray
    counters: dict[str, int]
    parameters: dict[str, dict[str, ParameterValue]]
    events: tuple[dict[str, Any], ...]
    jacobians: dict[int, np.ndarray]
    fmu_states: dict[str, bytes]
    result_names: tuple[str, ...]
    result_time: np.ndarray
    result_values: np.ndarray
    result_strings: dict[str, list[str]] = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        """Write the checkpoint as an .npz file (layout in the module docstring)."""
        meta = {
            "format": FORMAT,
            "time": self.time,
            "start_time": self.start_time,
            "step": self.step,
            "grid_index": self.grid_index,
            "history_time": self.history_time,
            "counters": self.counters,
            "parameters": self.parameters,
            "events": list(self.events),
            "components": list(self.fmu_states),
            "result_names": list(self.result_names),
            "result_strings": self.result_strings,
            "loops": sorted(self.jacobians),
        }
        arrays: dict[str, np.ndarray] = {
            "meta": np.array(json.dumps(meta)),
            "coupling": self.coupling,
            "history_coupling": self.history_coupling,
            "result_time": self.result_time,
            "result_values": self.result_values,
        }
        arrays |= {f"jacobian_{k}": j for k, j in self.jacobians.items()}
        arrays |= {
            f"fmu_state_{name}": np.frombuffer(state, dtype=np.uint8)
            for name, state in self.fmu_states.items()
        }
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Checkpoint:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format") != FORMAT:
                raise ConfigurationError(f"{path}: not an {FORMAT} file")
            return cls(
                time=meta["time"],
                start_time=meta["start_time"],
                step=meta["step"],
                grid_index=meta["grid_index"],
                coupling=data["coupling"].copy(),
                history_time=meta["history_time"],
                history_coupling=data["history_coupling"].copy(),
                counters=meta["counters"],
                parameters=meta["parameters"],
                events=tuple(meta["events"]),
                jacobians={k: data[f"jacobian_{k}"].copy() for k in meta["loops"]},
                fmu_states={n: data[f"fmu_state_{n}"].tobytes() for n in meta["components"]},
                result_names=tuple(meta["result_names"]),
                result_time=data["result_time"].copy(),
                result_values=data["result_values"].copy(),
                result_strings=meta.get("result_strings", {}),
            )
