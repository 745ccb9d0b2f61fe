"""A record file's columns ↔ a record's fields: names, units, assembly into SI, and back.

Column names are matched to record fields by their aliases (``current``, ``battery current``
→ ``I``; ``speed``, ``rpm`` → ``omega``), others become free-form channels named as
identifiers. Each column's unit is checked against what its name says it measures
(:func:`make_column`); :func:`assemble` converts the columns of a file to an SI
:class:`~estimation.record.CrankingRecord` and validates it with the file's labels, and
:func:`fields_to_write` gives the writers each field in the unit asked for.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .checks import CheckOptions, ColumnSource, DataError, format_location, validate_record
from .record import (
    CORE_FIELDS,
    KNOWN_CHANNELS,
    REQUIRED_FIELDS,
    CrankingRecord,
    RecordMeta,
    si_unit,
)
from .units import (
    QUANTITY_OF_SI,
    QUANTITY_WORDS,
    SI_UNITS,
    UNITS,
    Unit,
    parse_unit,
    recognised_units,
)

_FIELD_ALIASES: dict[str, tuple[str, ...]] = {
    "t": ("t", "time", "sampling instants"),
    "I": ("i", "i_b", "i_bat", "current", "battery current", "cranking current"),
    "U_b": ("u_b", "u", "v_b", "u_bat", "v_bat", "voltage", "battery voltage"),
    "omega": (
        "omega",
        "omega_e",
        "speed",
        "n",
        "n_e",
        "rpm",
        "engine speed",
        "engine rotational speed",
    ),
    "U_em": ("u_em", "v_em", "starter voltage", "starter motor voltage"),
    "T_amb": ("t_amb", "ambient temperature", "ambient temp"),
    "T_bat": ("t_bat", "battery temperature", "battery temp"),
    "T_oil": ("t_oil", "oil temperature", "oil temp"),
    "T_cool": ("t_cool", "coolant temperature", "coolant temp", "engine coolant temperature"),
    "T_block": ("t_block", "engine block temperature", "engine block temp", "block temp"),
    "T_brush": ("t_brush", "starter motor brush temperature", "starter motor brush temp"),
    "T_stator": ("t_stator", "starter motor stator temperature", "starter motor stator temp"),
    "p_fuel": ("p_fuel", "fuel pressure"),
    "SOC": ("soc",),
    "starter_mode": ("starter_mode", "starter mode", "engine starter mode"),
}
_FIELD_WORDS = {
    "t": "time",
    "I": "battery current",
    "U_b": "battery voltage",
    "omega": "engine speed",
    **{name: words for name, (_unit, words) in KNOWN_CHANNELS.items()},
}
_RPM_NAMES = ("speed", "n", "n e", "rpm", "engine speed", "engine rotational speed")
"""Speed columns without a unit are in the thesis's rpm when their name says speed, not omega."""


def norm_name(text: str) -> str:
    """A name for matching: lower case, runs of blanks, ``_`` and ``-`` as one space."""
    return re.sub(r"[\s_\-]+", " ", text.strip().lower())


_ALIAS_TO_FIELD = {
    norm_name(alias): name for name, aliases in _FIELD_ALIASES.items() for alias in aliases
}

_LABEL = re.compile(r"^(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*$")


def split_label(label: str) -> tuple[str, str | None]:
    """``"speed [rpm]"`` → ``("speed", "rpm")``; a label without brackets → (label, None)."""
    m = _LABEL.match(label.strip())
    return (m["name"], m["unit"]) if m else (label.strip(), None)


def identifier(text: str, prefix: str) -> str:
    """``text`` as an ASCII identifier (a valid MATLAB variable or field name)."""
    name = re.sub(r"[^A-Za-z0-9_]+", "_", text.strip()).strip("_")
    if not re.match(r"[A-Za-z]", name):
        name = f"{prefix}_{name}".rstrip("_")
    return name[:63]


def known_field(name: str) -> str | None:
    """The record field a column name is an alias of (``"battery current"`` → ``"I"``), or
    None for a free-form channel."""
    return _ALIAS_TO_FIELD.get(norm_name(name))


def _channel_name(raw: str) -> str:
    """A column name as a record field: a known one by its aliases, else an identifier."""
    return known_field(raw) or identifier(raw, "c")


@dataclass
class Column:
    """A column on its way from a file into a record."""

    field: str
    label: str
    values: np.ndarray
    unit: Unit | None
    unit_text: str


def _resolve_unit(
    file: str, field: str, label: str, unit_text: str | None, raw: str
) -> Unit | None:
    """The unit of a column, checked against what the column name says it measures.

    A column without a unit is taken to be in the SI unit its name implies (:func:`si_unit`),
    except speeds named like the thesis's rpm channel. ``None`` means an unrecognised unit on a
    free-form channel: its values are kept as they are, with the unit text.
    """
    quantity = QUANTITY_OF_SI[si_unit(field)] if field in _FIELD_WORDS else None
    if unit_text is None or unit_text.strip() == "":
        if field == "omega" and norm_name(raw) in _RPM_NAMES:
            return UNITS["rpm"]
        return parse_unit(si_unit(field))
    unit = parse_unit(unit_text)
    if unit is None:
        if quantity is None:
            return None
        raise DataError(
            f"{format_location(file, label)}: unknown unit {unit_text!r} for "
            f"{_FIELD_WORDS[field]} ({field}); recognised: {', '.join(recognised_units(quantity))}",
            file=file,
            column=label,
            value=unit_text,
        )
    if quantity is not None and unit.quantity != quantity:
        raise DataError(
            f"{format_location(file, label)}: unit {unit_text!r} is "
            f"{QUANTITY_WORDS[unit.quantity]}, but {_FIELD_WORDS[field]} ({field}) is "
            f"{QUANTITY_WORDS[quantity]}",
            file=file,
            column=label,
            value=unit_text,
        )
    return unit


def make_column(
    file: str, raw_name: str, unit_text: str | None, label: str, values: np.ndarray
) -> Column:
    """A file's column as a record field, its unit checked against what the field measures."""
    field = _channel_name(raw_name)
    unit = _resolve_unit(file, field, label, unit_text, raw_name)
    return Column(field, label, values, unit, (unit_text or "").strip())


def assemble(
    file: str,
    columns: list[Column],
    meta: RecordMeta,
    *,
    options: CheckOptions | None,
    validate: bool,
    lines: list[int] | None = None,
) -> CrankingRecord:
    """Columns (in file units) → SI record, then validation with the file's labels."""
    seen: dict[str, Column] = {}
    for col in columns:
        if col.field in ("meta", "units"):
            raise DataError(
                f"{format_location(file, col.label)}: the name {col.field!r} is reserved",
                file=file,
                column=col.label,
                value=col.field,
            )
        if col.field in seen:
            first = seen[col.field]
            what = _FIELD_WORDS.get(col.field, "the same channel")
            raise DataError(
                f"{file}: columns {first.label!r} and {col.label!r} both give {what} "
                f"({col.field}); keep one",
                file=file,
                column=col.label,
                value=col.field,
            )
        seen[col.field] = col
    missing = [name for name in REQUIRED_FIELDS if name not in seen]
    if missing:
        name = missing[0]
        looked = ", ".join(_FIELD_ALIASES[name])
        found = ", ".join(repr(c.label) for c in columns) or "none"
        raise DataError(
            f"{file}: missing required column for {_FIELD_WORDS[name]} ({name}); "
            f"names recognised: {looked}; columns found: {found}",
            file=file,
            column=name,
        )
    n = seen["t"].values.size
    for col in columns:
        if col.values.size != n:
            raise DataError(
                f"{format_location(file, col.label)}: {col.values.size} samples, but "
                f"{seen['t'].label!r} has {n}",
                file=file,
                column=col.label,
                value=col.values.size,
            )

    def si(col: Column) -> np.ndarray:
        return col.values if col.unit is None else col.unit.to_si(col.values)

    channels = {c.field: si(c) for c in columns if c.field not in CORE_FIELDS}
    channel_units = {
        c.field: (c.unit_text if c.unit is None else SI_UNITS[c.unit.quantity])
        for c in columns
        if c.field not in CORE_FIELDS
    }
    if not meta.source:
        meta.source = file
    record = CrankingRecord(
        t=si(seen["t"]),
        I=si(seen["I"]) if "I" in seen else None,
        U_b=si(seen["U_b"]) if "U_b" in seen else None,
        omega=si(seen["omega"]),
        channels=channels,
        meta=meta,
        channel_units=channel_units,
    )
    if validate:
        sources = {
            c.field: ColumnSource(c.label, c.unit.name, c.unit.from_si)
            if c.unit is not None
            else ColumnSource(c.label, c.unit_text)
            for c in columns
        }
        validate_record(record, options, file=file, columns=sources, lines=lines)
    return record


def _out_unit(record: CrankingRecord, name: str, units: Mapping[str, str]) -> Unit | None:
    """Unit to write a field in: SI unless ``units`` asks otherwise (None: unrecognised unit)."""
    stored = record.unit(name)
    current = parse_unit(stored)
    if name not in units:
        return current
    wanted = parse_unit(units[name])
    if wanted is None or current is None or wanted.quantity != current.quantity:
        raise ValueError(f"cannot write {name!r} ({stored}) in {units[name]!r}")
    return wanted


def fields_to_write(
    record: CrankingRecord, units: Mapping[str, str]
) -> list[tuple[str, str, np.ndarray]]:
    """(name, unit text, values in that unit) for every field, in file order."""
    unknown = set(units) - {*record.present_fields, *record.channels}
    if unknown:
        raise ValueError(f"units given for fields the record does not have: {sorted(unknown)}")
    out = []
    for name in (*record.present_fields, *record.channels):
        values = getattr(record, name) if name in CORE_FIELDS else record.channels[name]
        unit = _out_unit(record, name, units)
        if unit is None:
            out.append((name, record.unit(name), values))
        else:
            si = parse_unit(record.unit(name))
            assert si is not None
            out.append((name, unit.name, unit.from_si(si.to_si(values))))
    return out
