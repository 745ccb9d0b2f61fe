"""The J1939 parameters the package reads from a truck's CAN bus, and the DBC that defines them.

A heavy-duty truck broadcasts its engine data by SAE J1939 (J1939-71 application layer):
29-bit identifiers of priority (3 bits), parameter group number PGN (18 bits) and source
address (8 bits), eight data bytes of little-endian parameters (SPNs).  ``j1939_crank.dbc``
beside this file defines the few the package uses, written from the public definitions:

========  =====  ======================  =============  ===============  ==============
message   PGN    parameter (SPN)         bytes (bits)   resolution       offset
========  =====  ======================  =============  ===============  ==============
EEC1      61444  engine speed (190)      4–5            0.125 rpm/bit    0
EEC1      61444  starter mode (1675)     7 (bits 1–4)   state code       —
ET1       65262  coolant temp. (110)     1              1 °C/bit         −40 °C
ET1       65262  oil temp. 1 (175)       3–4            0.03125 °C/bit   −273 °C
AMB       65269  ambient air temp. (171) 4–5            0.03125 °C/bit   −273 °C
VEP1      65271  battery potential (168) 5–6            0.05 V/bit       0
========  =====  ======================  =============  ===============  ==============

``cantools`` reads the DBC (another one with ``--dbc FILE``); a signal is found by its DBC
``SPN`` attribute, else by its usual name (:data:`PARAMETERS`).  Frames are matched by PGN
whatever their priority and source address, as J1939 receivers do.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orchestrator.errors import not_a_file

from ..checks import DataError
from ..record import RPM_PER_RAD_S, T_ZERO_CELSIUS

SHIPPED_DBC = Path(__file__).with_name("j1939_crank.dbc")
"""The package's DBC of the parameters in :data:`PARAMETERS`."""


@dataclass(frozen=True)
class Parameter:
    """One J1939 parameter as a record channel."""

    spn: int
    channel: str
    """Record field or channel it fills (``omega``, ``starter_mode``, ``T_oil`` ...)."""
    words: str
    names: tuple[str, ...]
    """Usual DBC signal names, tried when a DBC has no ``SPN`` attribute."""
    unit: str
    """The DBC's physical unit; :meth:`to_si` converts from it."""
    status: bool = False
    """A state code (all values valid), not a measured value (J1939 error/not-available
    ranges apply: raw ≥ 0xFB00 of 16 bits, ≥ 0xFB of 8 bits)."""

    def to_si(self, value: Any) -> Any:
        if self.unit == "rpm":  # as estimation.formats converts rpm: bit-identical records
            return value * (1.0 / RPM_PER_RAD_S)
        if self.unit == "degC":
            return value + T_ZERO_CELSIUS
        return value


SPEED = Parameter(190, "omega", "engine speed", ("EngSpeed", "EngineSpeed"), "rpm")
STARTER = Parameter(
    1675,
    "starter_mode",
    "engine starter mode",
    ("EngStarterMode", "EngineStarterMode"),
    "1",
    status=True,
)
PARAMETERS: tuple[Parameter, ...] = (
    SPEED,
    STARTER,
    Parameter(
        110,
        "T_cool",
        "engine coolant temperature",
        ("EngCoolantTemp", "EngineCoolantTemp", "EngineCoolantTemperature"),
        "degC",
    ),
    Parameter(
        175,
        "T_oil",
        "engine oil temperature",
        ("EngOilTemp1", "EngineOilTemp", "EngineOilTemperature1"),
        "degC",
    ),
    Parameter(
        171,
        "T_amb",
        "ambient air temperature",
        ("AmbientAirTemp", "AmbientAirTemperature"),
        "degC",
    ),
    Parameter(
        168,
        "U_bus",
        "battery potential",
        ("BatteryPotential_PowerInput1", "BatteryPotentialPowerInput1", "BatteryPotential"),
        "V",
    ),
)
"""What the package reads, by SPN."""

UNITS = {"rpm": ("rpm", "1/min"), "degC": ("degC", "°C", "deg C", "C"), "V": ("V",), "1": ("",)}
"""DBC unit spellings accepted for each parameter unit."""


def pgn(can_id: int) -> int:
    """The PGN of a 29-bit identifier: data page and PDU format, plus PDU specific when it is
    a group extension (PDU2, PF ≥ 240) rather than a destination address (J1939-21)."""
    pf = (can_id >> 16) & 0xFF
    base = (can_id >> 8) & 0x3FF00
    return base | ((can_id >> 8) & 0xFF) if pf >= 240 else base


def source_address(can_id: int) -> int:
    """The sender's address: the identifier's low byte."""
    return can_id & 0xFF


@dataclass(frozen=True)
class Found:
    """A parameter's message and signal in a DBC."""

    parameter: Parameter
    message: Any
    """``cantools.database.Message``."""
    signal: Any
    """``cantools.database.Signal``."""

    @property
    def pgn(self) -> int:
        return pgn(self.message.frame_id)

    @property
    def label(self) -> str:
        return f"{self.message.name}.{self.signal.name}"

    def valid(self, raw: int) -> bool:
        """Not in J1939's reserved, error or not-available ranges (J1939-71: a parameter of
        whole bytes is valid up to 0xFA in its top byte, 0x00–0xFA or 0x0000–0xFAFF; a
        parameter of a few bits up to the value below "error")."""
        if self.parameter.status:
            return True
        n = self.signal.length
        return raw < (0xFB << (n - 8) if n % 8 == 0 else (1 << n) - 2)


@dataclass(frozen=True)
class J1939Database:
    """The parameters one DBC defines (``found``), with the file it came from."""

    file: str
    database: Any
    found: dict[int, Found]

    def __getitem__(self, spn: int) -> Found:
        return self.found[spn]


def optional(module: str, file: str) -> Any:
    """Import one of the ``onboard`` extra's packages, or a one-line DataError that says how
    to install it (on-board logs are optional; CSV/MAT records need none of them)."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise DataError(
            f"{file}: reading on-board logs needs the package {module.split('.')[0]}: "
            "pip install 'crank-cosim[onboard]'",
            file=file,
        ) from None


def load_dbc(path: str | Path | None = None) -> J1939Database:
    """The DBC (default: the shipped one) with its J1939 parameters; DataError naming the
    file when it cannot be read or lacks the engine speed (SPN 190)."""
    cantools = optional("cantools", str(path or SHIPPED_DBC))

    path = SHIPPED_DBC if path is None else Path(path)
    file = str(path)
    if path.exists() and not path.is_file():  # a FIFO would block cantools' read for ever
        raise DataError(f"{file}: {not_a_file(path)}", file=file)
    try:
        db = cantools.database.load_file(file, database_format="dbc", strict=False)
    except FileNotFoundError:
        raise DataError(f"{file}: no such DBC file", file=file) from None
    except Exception as exc:  # cantools' ParseError, UnicodeDecodeError ...
        raise DataError(
            f"{file}: not a readable DBC file ({type(exc).__name__}: {exc})", file=file
        ) from None
    found: dict[int, Found] = {}
    for p in PARAMETERS:
        hit = _find(db, p)
        if hit is not None:
            _check_unit(file, hit)
            found[p.spn] = hit
    if SPEED.spn not in found:
        signals = sorted(f"{m.name}.{s.name}" for m in db.messages for s in m.signals)
        shown = ", ".join(signals[:8]) + (" …" if len(signals) > 8 else "") or "none"
        raise DataError(
            f"{file}: EngSpeed: the DBC has no engine speed signal (J1939 SPN 190: an SPN "
            f"attribute 190 or a signal named {' or '.join(SPEED.names)}); signals: {shown}",
            file=file,
            column="EngSpeed",
        )
    return J1939Database(file, db, found)


def _find(db: Any, p: Parameter) -> Found | None:
    by_name = None
    for message in db.messages:
        for signal in message.signals:
            if getattr(signal, "spn", None) == p.spn:
                return Found(p, message, signal)
            if by_name is None and signal.name in p.names:
                by_name = Found(p, message, signal)
    return by_name


def _check_unit(file: str, hit: Found) -> None:
    unit = (hit.signal.unit or "").strip()
    if unit not in UNITS[hit.parameter.unit]:
        raise DataError(
            f"{file}: {hit.label}: unit {unit!r} for {hit.parameter.words} (SPN "
            f"{hit.parameter.spn}); expected {' or '.join(map(repr, UNITS[hit.parameter.unit]))}",
            file=file,
            column=hit.label,
            value=unit,
        )
