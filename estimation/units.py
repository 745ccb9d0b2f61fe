"""Units of a cranking record's columns and metadata: the recognised spellings and SI.

Every column of a record file may carry its unit in its label (``speed [rpm]``,
``InputUnit``); the loaders look it up here (case-insensitive, :func:`parse_unit`) and convert
to the package's SI convention (rad/s, K, A, V, Pa) with :meth:`Unit.to_si`. The writers use
:meth:`Unit.from_si` where a caller asks for the thesis's units (rpm, °C).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from .record import RPM_PER_RAD_S, T_ZERO_CELSIUS


@dataclass(frozen=True)
class Unit:
    """A recognised unit: ``si = value * scale + offset`` (only temperatures have an offset)."""

    name: str
    quantity: str
    scale: float = 1.0
    offset: float = 0.0

    @property
    def is_si(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0

    def to_si(self, x: Any) -> Any:
        # The identity is skipped, not computed, so that SI data stay bit-exact (even -0.0).
        return x if self.is_si else x * self.scale + self.offset

    def from_si(self, x: Any) -> Any:
        return x if self.is_si else (x - self.offset) / self.scale


_UNIT_LIST = (
    (("s", "sec", "second", "seconds"), Unit("s", "time")),
    (("ms", "msec", "millisecond", "milliseconds"), Unit("ms", "time", 1e-3)),
    (("minutes",), Unit("minutes", "time", 60.0)),
    (("A",), Unit("A", "current")),
    (("kA",), Unit("kA", "current", 1e3)),
    (("mA",), Unit("mA", "current", 1e-3)),
    (("V",), Unit("V", "voltage")),
    (("mV",), Unit("mV", "voltage", 1e-3)),
    (("rad/s", "rad/sec"), Unit("rad/s", "speed")),
    (
        ("rpm", "1/min", "min^-1", "min-1", "r/min", "rev/min", "U/min"),
        Unit("rpm", "speed", 1.0 / RPM_PER_RAD_S),
    ),
    (("K", "kelvin"), Unit("K", "temperature")),
    (
        ("°C", "degC", "deg C", "C", "celsius", "ºC"),
        Unit("degC", "temperature", 1.0, T_ZERO_CELSIUS),
    ),
    (("Pa",), Unit("Pa", "pressure")),
    (("kPa",), Unit("kPa", "pressure", 1e3)),
    (("MPa",), Unit("MPa", "pressure", 1e6)),
    (("bar",), Unit("bar", "pressure", 1e5)),
    (("mbar",), Unit("mbar", "pressure", 1e2)),
    (("Hz", "1/s"), Unit("Hz", "frequency")),
    (("kHz",), Unit("kHz", "frequency", 1e3)),
    (("1", "-", ""), Unit("1", "ratio")),
    (("%",), Unit("%", "ratio", 1e-2)),
)
UNITS: dict[str, Unit] = {alias.lower(): unit for aliases, unit in _UNIT_LIST for alias in aliases}
"""Recognised unit spellings, lower-cased (matching is case-insensitive) → unit."""

SI_UNITS = {
    "time": "s",
    "current": "A",
    "voltage": "V",
    "speed": "rad/s",
    "temperature": "K",
    "pressure": "Pa",
    "frequency": "Hz",
    "ratio": "1",
}
QUANTITY_OF_SI = {unit: quantity for quantity, unit in SI_UNITS.items()}
QUANTITY_WORDS = {
    "time": "a time",
    "current": "a current",
    "voltage": "a voltage",
    "speed": "a speed",
    "temperature": "a temperature",
    "pressure": "a pressure",
    "frequency": "a frequency",
    "ratio": "dimensionless",
}


def parse_unit(text: str) -> Unit | None:
    """The unit a label spells (``"rpm"``, ``"1/min"``, ``"°C"``, ``"kA"`` ...), or None."""
    return UNITS.get(re.sub(r"\s+", " ", text.strip().lower()))


def recognised_units(quantity: str) -> list[str]:
    """Spellings accepted for a quantity, for messages and the documentation."""
    return [a for aliases, unit in _UNIT_LIST if unit.quantity == quantity for a in aliases if a]
