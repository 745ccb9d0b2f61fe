"""Input signals: time tables that drive unconnected inputs of a system's components.

A table has a strictly non-decreasing time column and one column per driven input, named
"component.variable" (for a one-component system the bare variable name will do). It comes
as a numpy structured array with a first field "time", as `fmpy.simulate_fmu(input=...)`
takes it, or as a CSV file with the same header.

Values between the rows follow fmpy's convention: continuous Real inputs are interpolated
linearly; discrete ones (Integer, Boolean, Enumeration, and Real inputs with variability
"discrete") hold the value of the last row at or before t. String inputs cannot be driven
from a table (it holds numbers; Booleans as 0/1 or true/false). Two rows with the same
time are an event: from that time on the second row counts. Before the first row the first
value holds, after the last row the last one.

The master samples a table where it holds other inputs: at every communication point (so
feedthrough outputs and the recorded values see u(t)), and, with `extrapolation=1`, at the
step midpoint t + h/2 for continuous inputs before the step, the same point its coupled
inputs represent. Discrete inputs change only at communication points; an event between
two points takes effect at the next one.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigurationError


@dataclass(frozen=True)
class InputTable:
    """Time plus named columns (float; Boolean as 0/1), validated on construction."""

    time: np.ndarray
    columns: Mapping[str, np.ndarray]
    origin: str = "input table"  # for error messages: a file name or "input table"

    def __post_init__(self) -> None:
        t = self.time
        if t.ndim != 1 or t.size == 0:
            raise ConfigurationError(f"{self.origin}: needs at least one row")
        if not np.all(np.isfinite(t)):
            row = int(np.argmin(np.isfinite(t)))
            raise ConfigurationError(f"{self.origin}: time in row {row + 1} is {float(t[row])!r}")
        if t.size > 1 and np.any(np.diff(t) < 0):
            row = int(np.argmax(np.diff(t) < 0)) + 1
            raise ConfigurationError(
                f"{self.origin}: time decreases in row {row + 1} "
                f"({float(t[row - 1])!r} -> {float(t[row])!r})"
            )
        if not self.columns:
            raise ConfigurationError(f"{self.origin}: no input columns besides time")

    @classmethod
    def from_array(cls, table: np.ndarray) -> InputTable:
        """From a numpy structured array with a first field "time" (fmpy's input format)."""
        names = table.dtype.names
        if not names or names[0] != "time":
            raise ConfigurationError("input table: a structured array whose first field is 'time'")
        try:
            columns = {n: np.asarray(table[n], dtype=float) for n in names[1:]}
        except (TypeError, ValueError) as e:
            raise ConfigurationError(f"input table: non-numeric column ({e})") from None
        return cls(np.asarray(table["time"], dtype=float), columns)

    @classmethod
    def from_csv(cls, path: str | Path) -> InputTable:
        """From a CSV file: header "time,component.variable,...", then numbers (or true/false)."""
        path = Path(path)
        try:
            with open(path, newline="", encoding="utf-8-sig") as f:  # a spreadsheet's BOM
                rows = list(csv.reader(f))
        except OSError as e:
            raise ConfigurationError(f"{path}: cannot read input file ({e.strerror})") from None
        except UnicodeDecodeError:
            raise ConfigurationError(f"{path}: not a text (CSV) file") from None
        rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
        if not rows:
            raise ConfigurationError(f"{path}: empty input file")
        header = [h.strip() for h in rows[0]]
        if header[0] != "time":
            raise ConfigurationError(f"{path}: first column must be 'time', not {header[0]!r}")
        duplicate = sorted({h for h in header if header.count(h) > 1})
        if duplicate:
            raise ConfigurationError(f"{path}: duplicate column(s) {', '.join(duplicate)}")
        data = np.empty((len(rows) - 1, len(header)))
        for i, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise ConfigurationError(
                    f"{path}: row {i} has {len(row)} fields, the header {len(header)}"
                )
            for j, text in enumerate(row):
                data[i - 2, j] = _number(path, i, header[j], text)
        columns = {name: data[:, j] for j, name in enumerate(header) if j > 0}
        return cls(data[:, 0], columns, str(path))

    @classmethod
    def load(cls, source: str | Path | np.ndarray | InputTable) -> InputTable:
        """Accept what `Master.run(inputs=...)` accepts: a table, an array or a CSV path."""
        if isinstance(source, InputTable):
            return source
        if isinstance(source, np.ndarray):
            return cls.from_array(source)
        return cls.from_csv(source)

    def sample(self, column: str, t: float, continuous: bool) -> float:
        """Value of `column` at time `t` (see the module docstring for the convention)."""
        time, values = self.time, self.columns[column]
        i = int(np.searchsorted(time, t, side="right")) - 1
        if i < 0:
            return float(values[0])
        if not continuous or i == time.size - 1 or time[i] == t:
            return float(values[i])
        w = (t - time[i]) / (time[i + 1] - time[i])
        return float(values[i] + w * (values[i + 1] - values[i]))


def _number(path: Path, row: int, column: str, text: str) -> float:
    word = text.strip().lower()
    if word in ("true", "false"):
        return 1.0 if word == "true" else 0.0
    try:
        value = float(word)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ConfigurationError(f"{path}: row {row}, column {column!r}: {text!r} is not a number")
    return value
