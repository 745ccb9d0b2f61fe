"""The cold-capacity law K_t(T) from a battery's capacity test (issue 20).

Cranking records at one charge cannot tell how the capacity changes with temperature: a crank
draws about 0.1 % of it (C_0 is not identifiable from one crank, docs/onboard.md).  The law comes
from the battery's capacity test, as a data sheet gives it: the charge Q(T) delivered from full
to a cut-off voltage at one constant current (e.g. the EN 50342-1 capacity test, I_20 = C_20/20
to 10.5 V per 12 V battery) at several temperatures.

**The K_t table from Q(T).**  By MODEL.md (B2) the capacity at a constant discharge current I is
C(I, T) = K_c·C_0·K_t(T) / (1 + (K_c − 1)·(I/I*)^δ): the temperature and the current enter as
separate factors, so at the test's one current

    K_t(T_i) = K_t,ref(25 °C) · Q(T_i) / Q(25 °C)

whatever K_c, C_0, I* and δ are.  It is anchored at 25 °C, the temperature of the rated capacity
C_20 from which MODEL.md §1.5 derives C_0 (C(I_20, 25 °C) = C_20): the battery's capacity at
25 °C, and so its C_0, stay what they were; K_t,ref is the K_t at 25 °C of the parameter set the
table goes into (1.18 for the defaults).  Q(25 °C) is interpolated linearly where the test has no
25 °C point; the test must reach 25 °C from both sides or at it.

**Six breakpoints.**  The parameter format holds six (``T_Kt_1..6``, ``K_t_1..6``, MODEL.md
§1.5).  A test with fewer temperatures is filled by splitting its widest interval at the middle,
point by point: the law is piecewise linear between the breakpoints and extrapolated linearly
beyond the end ones (``fmus.physics.battery.interpolate_kt``), so a split leaves it unchanged
everywhere, beyond the tested range too.  A test with more than six temperatures is refused
rather than thinned silently.  Repeated temperatures are averaged.

Input: a CSV file, ``#`` comment lines, a header ``temperature_C,charge_Ah``, one row per test
(°C and A·h at the data's edge, as a data sheet gives them; kelvin and A·s inside).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from fmus.parameters import KT_NAMES, ParameterSet, merge, physical_defaults
from fmus.parameters.files import InputFileError, regular_file
from fmus.physics import battery
from fmus.physics.units import T_ZERO_CELSIUS

from .checks import DataError

COLUMNS = ("temperature_C", "charge_Ah")
"""The header of a capacity-test CSV (°C, A·h)."""

REFERENCE_K = 25.0 + T_ZERO_CELSIUS
"""[K] The temperature K_t is anchored at (the rated capacity's, MODEL.md §1.5)."""

MAX_BYTES = 2**20
"""Largest capacity-test file read (a data sheet's table is a few hundred bytes)."""

TEMPERATURE_RANGE_K = (150.0, 450.0)
"""The T_Kt_i parameters' range (``fmus.spec``)."""


@dataclass(frozen=True)
class CapacityTest:
    """Delivered charge per test temperature, ascending."""

    source: str
    temperatures_K: tuple[float, ...]
    charges_As: tuple[float, ...]

    def charge_at_reference(self) -> float:
        """Q(25 °C) [A·s], linear between the tested temperatures."""
        return float(np.interp(REFERENCE_K, self.temperatures_K, self.charges_As))


def read_capacity_test(path: Path) -> CapacityTest:
    """Read and check a capacity-test CSV (module docstring); DataError naming the file, the
    line and the value."""
    where = str(path)
    try:
        size = regular_file(path, "capacity-test file")
    except FileNotFoundError:
        raise DataError(f"{where}: capacity-test file not found", file=where) from None
    except InputFileError as e:
        raise DataError(f"{where}: {e}", file=where) from None
    if size > MAX_BYTES:
        raise DataError(f"{where}: {size} bytes, larger than a capacity test", file=where)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise DataError(f"{where}: not UTF-8 text", file=where) from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), 1) if line.strip()]
    lines = [(n, line) for n, line in lines if not line.lstrip().startswith("#")]
    if not lines:
        raise DataError(f"{where}: empty; expected the header {','.join(COLUMNS)}", file=where)
    header = [c.strip() for c in next(csv.reader([lines[0][1]]))]
    if header != list(COLUMNS):
        raise DataError(
            f"{where}: line {lines[0][0]}: header {','.join(header)!r}, expected "
            f"{','.join(COLUMNS)} (°C, A·h)",
            file=where,
        )
    rows: dict[float, list[float]] = {}
    for n, line in lines[1:]:
        cells = [c.strip() for c in next(csv.reader([line]))]
        if len(cells) != 2:
            raise DataError(f"{where}: line {n}: {len(cells)} values, expected 2", file=where)
        try:
            T_C, Q_Ah = float(cells[0]), float(cells[1])
        except ValueError:
            raise DataError(f"{where}: line {n}: {line.strip()!r} is not two numbers") from None
        T_K = T_C + T_ZERO_CELSIUS
        if not (math.isfinite(T_K) and TEMPERATURE_RANGE_K[0] <= T_K <= TEMPERATURE_RANGE_K[1]):
            lo, hi = (t - T_ZERO_CELSIUS for t in TEMPERATURE_RANGE_K)
            raise DataError(
                f"{where}: line {n}: temperature {cells[0]} °C outside {lo:g}…{hi:g} °C",
                file=where,
            )
        if not (math.isfinite(Q_Ah) and Q_Ah > 0.0):
            raise DataError(
                f"{where}: line {n}: charge {cells[1]} A·h must be a number > 0", file=where
            )
        rows.setdefault(T_K, []).append(Q_Ah * 3600.0)
    temps = sorted(rows)
    if len(temps) < 2:
        raise DataError(
            f"{where}: {len(temps)} test temperature(s); K_t(T) needs at least 2", file=where
        )
    if len(temps) > battery.KT_POINTS:
        raise DataError(
            f"{where}: {len(temps)} test temperatures; the K_t table has {battery.KT_POINTS} "
            "breakpoints (MODEL.md §1.5): give at most that many",
            file=where,
        )
    if not temps[0] <= REFERENCE_K <= temps[-1]:
        raise DataError(
            f"{where}: tested {temps[0] - T_ZERO_CELSIUS:+g}…{temps[-1] - T_ZERO_CELSIUS:+g} °C; "
            "the table is relative to 25 °C, which the test must include or enclose",
            file=where,
        )
    charges = tuple(float(np.mean(rows[t])) for t in temps)
    return CapacityTest(where, tuple(temps), charges)


def _six(xs: list[float], ys: list[float]) -> tuple[list[float], list[float]]:
    """The same piecewise-linear law on ``KT_POINTS`` breakpoints (module docstring)."""
    while len(xs) < battery.KT_POINTS:
        j = int(np.argmax(np.diff(xs)))
        xs.insert(j + 1, 0.5 * (xs[j] + xs[j + 1]))
        ys.insert(j + 1, 0.5 * (ys[j] + ys[j + 1]))
    return xs, ys


def kt_parameters(test: CapacityTest, base: ParameterSet) -> dict[str, float]:
    """The Battery's ``T_Kt_i``/``K_t_i`` from ``test``, anchored at K_t(25 °C) of ``base`` (a
    parameter set; missing values are the physical defaults')."""
    defaults = physical_defaults()["Battery"]
    table = merge({"Battery": {k: defaults[k] for k in KT_NAMES}}, base)["Battery"]
    k_ref = battery.interpolate_kt(REFERENCE_K, battery.kt_table(SimpleNamespace(**table)))
    q_ref = test.charge_at_reference()
    xs, ys = _six(list(test.temperatures_K), [k_ref * q / q_ref for q in test.charges_As])
    out: dict[str, float] = {}
    for i, (x, y) in enumerate(zip(xs, ys, strict=True), 1):
        out[f"T_Kt_{i}"] = x
        out[f"K_t_{i}"] = y
    return out


def source_text(test: CapacityTest, table: dict[str, float]) -> str:
    """The ``_K_t_source`` of a parameter file whose table came from ``test``."""
    temps = ", ".join(f"{t - T_ZERO_CELSIUS:+g}" for t in test.temperatures_K)
    k_ref = float(np.interp(REFERENCE_K, *_xy(table)))
    return (
        f"capacity test {test.source} (delivered charge at {temps} °C; K_t(T) = "
        f"{k_ref:.4g}·Q(T)/Q(25 °C), Q(25 °C) = {test.charge_at_reference() / 3600.0:.4g} A·h)"
    )


def _xy(table: dict[str, float]) -> tuple[list[float], list[float]]:
    n = battery.KT_POINTS
    return [table[f"T_Kt_{i}"] for i in range(1, n + 1)], [
        table[f"K_t_{i}"] for i in range(1, n + 1)
    ]
