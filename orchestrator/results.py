"""The result of a run: numpy arrays plus a summary dict, nothing written to disk.

Writing CSV/HDF5/plots is the caller's business; a `Result` only holds the recorded signals at
every accepted communication point (`time`, `values`, indexed by "component.variable") and the
run's `summary` (counts, loop iterations, per-FMU call timing, warnings, termination).

Signals keep their FMI type: `values` is one float matrix (Integer values are exact in a
float64 up to 2**53, Booleans are 0/1, String columns are NaN there), and `result[name]` gives
an int64, bool or str (object) array for Integer/Enumeration, Boolean and String signals (an
FMI 3 Int64/UInt64 signal beyond int64's range: Python ints, rounded to float64 like all).
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_DTYPES = {"Real": float, "Integer": np.int64, "Boolean": bool}

BYTES_PER_VALUE = 64
"""Peak memory per recorded value of a run [B]: the recorder's Python float and list slot
(32), the result matrix (8) and the CSV text (about 20), rounded up."""


def available_memory() -> int | None:
    """Memory free for this run [B] (Linux ``MemAvailable``, else free pages), None unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def size_text(n: float) -> str:
    """``n`` bytes for a person: ``1.5 GiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} B"


def memory_refusal(points: float, bytes_per_point: float) -> str | None:
    """Why a run of ``points`` communication points cannot keep its result in memory (more
    than half of what is free), or None: such a run would end in a MemoryError or swapping
    hours later instead of being refused before it starts.  The caller names its options."""
    need = points * bytes_per_point
    available = available_memory()
    if available is None or need <= 0.5 * available:
        return None
    return (
        f"{points:.3g} communication points, about {size_text(need)} of results; only "
        f"{size_text(available)} of memory is free"
    )


@dataclass(frozen=True)
class Result:
    time: np.ndarray  # shape (n,)
    names: tuple[str, ...]  # "component.variable", one per column of `values`
    values: np.ndarray  # shape (n, len(names)), float64
    summary: dict[str, Any]
    types: tuple[str, ...] = ()  # FMI type per name (Real/Integer/Boolean/String); () = all Real
    strings: dict[str, np.ndarray] = field(default_factory=dict)  # String signals (object)

    def __getitem__(self, name: str) -> np.ndarray:
        """The recorded signal `name` ("component.variable") in its type; "time" gives time."""
        if name == "time":
            return self.time
        try:
            k = self.names.index(name)
        except ValueError:
            close = difflib.get_close_matches(name, self.names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise KeyError(f"no recorded signal {name!r}{hint}") from None
        kind = self.types[k] if self.types else "Real"
        if kind == "String":
            return self.strings[name]
        column = self.values[:, k]
        if kind == "Integer" and column.size and not np.all(np.abs(column) < 2.0**63):
            return np.array([int(v) for v in column], dtype=object)  # an FMI 3 (U)Int64
        return column if kind == "Real" else column.astype(_DTYPES[kind])

    def type_of(self, name: str) -> str:
        """FMI type of the recorded signal `name`."""
        return self.types[self.names.index(name)] if self.types else "Real"

    def __contains__(self, name: object) -> bool:
        return name == "time" or name in self.names

    def as_dict(self) -> dict[str, np.ndarray]:
        """Columns by name, "time" first (e.g. for `np.savez(path, **result.as_dict())`)."""
        return {"time": self.time} | {n: self[n] for n in self.names}


class Recorder:
    """Accumulates rows during a run; rows are copies, so later FMU calls cannot alter them.

    A row holds the numeric signals (the first len(names) - len(string_names) names); the
    String signals, always last, are kept as tuples beside it.
    """

    def __init__(self, names: tuple[str, ...], string_names: tuple[str, ...] = ()) -> None:
        self.names = names
        self.string_names = string_names
        self._time: list[float] = []
        self._rows: list[list[float]] = []
        self._strings: list[tuple[str, ...]] = []

    def clear(self) -> None:
        self._time.clear()
        self._rows.clear()
        self._strings.clear()

    def append(self, t: float, row: list[float], strings: tuple[str, ...] = ()) -> None:
        self._time.append(t)
        self._rows.append(row)
        if self.string_names:
            self._strings.append(strings)

    def extend(self, time: np.ndarray, rows: np.ndarray) -> None:
        """Append Real-only rows (no String signals), one per element of `time`."""
        self._time.extend(time.tolist())
        self._rows.extend(rows.tolist())

    def drop_last(self) -> None:
        """Forget the last row (a point that turned out not to be reached)."""
        self._time.pop()
        self._rows.pop()
        if self.string_names:
            self._strings.pop()

    def strings(self, since: int = 0) -> dict[str, np.ndarray]:
        """String signals by name, one object array each (from row ``since`` on)."""
        rows = self._strings[since:]
        columns = list(zip(*rows, strict=True)) or [()] * len(self.string_names)
        return {
            n: np.array(c, dtype=object) for n, c in zip(self.string_names, columns, strict=True)
        }

    def arrays(self, since: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Time and the float matrix of all names (NaN columns for the String signals), from
        row ``since`` on."""
        time = np.array(self._time[since:], dtype=float)
        width = len(self.names)
        numeric = width - len(self.string_names)
        rows = self._rows[since:]
        values = np.array(rows, dtype=float).reshape(len(rows), numeric)
        if self.string_names:
            values = np.hstack([values, np.full((values.shape[0], width - numeric), np.nan)])
        return time, values

    def load(
        self, time: np.ndarray, values: np.ndarray, strings: dict[str, Any] | None = None
    ) -> None:
        numeric = len(self.names) - len(self.string_names)
        self._time = [float(t) for t in time]
        self._rows = np.asarray(values, dtype=float)[:, :numeric].tolist()
        columns = [list((strings or {}).get(n, [])) for n in self.string_names]
        self._strings = list(zip(*columns, strict=True)) if self.string_names else []
