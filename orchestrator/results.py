"""The result of a run: numpy arrays plus a summary dict, nothing written to disk.

Writing CSV/HDF5/plots is the caller's business; a `Result` only holds the recorded signals at
every accepted communication point (`time`, `values`, indexed by "component.variable") and the
run's `summary` (counts, loop iterations, per-FMU call timing, warnings).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Result:
    time: np.ndarray  # shape (n,)
    names: tuple[str, ...]  # "component.variable", one per column of `values`
    values: np.ndarray  # shape (n, len(names))
    summary: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        """The recorded signal `name` ("component.variable"); "time" gives the time axis."""
        if name == "time":
            return self.time
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            close = difflib.get_close_matches(name, self.names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise KeyError(f"no recorded signal {name!r}{hint}") from None

    def __contains__(self, name: object) -> bool:
        return name == "time" or name in self.names

    def as_dict(self) -> dict[str, np.ndarray]:
        """Columns by name, "time" first (e.g. for `np.savez(path, **result.as_dict())`)."""
        return {"time": self.time} | {n: self.values[:, k] for k, n in enumerate(self.names)}


class Recorder:
    """Accumulates rows during a run; rows are copies, so later FMU calls cannot alter them."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self._time: list[float] = []
        self._rows: list[np.ndarray] = []

    def clear(self) -> None:
        self._time.clear()
        self._rows.clear()

    def append(self, t: float, row: np.ndarray) -> None:
        self._time.append(t)
        self._rows.append(row)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        time = np.array(self._time, dtype=float)
        values = np.vstack(self._rows) if self._rows else np.empty((0, len(self.names)))
        return time, values

    def load(self, time: np.ndarray, values: np.ndarray) -> None:
        self._time = [float(t) for t in time]
        self._rows = [np.array(row, dtype=float) for row in values]
