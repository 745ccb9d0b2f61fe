"""A record's metadata (ambient temperature, SOC_0, sample rate, …) as files carry it.

CSV comments (``# T_amb [degC]: -20``), a JSON sidecar next to the file (``run.csv.json``)
and MATLAB ``meta`` structs all give items (:class:`MetaItem`), which :func:`apply_meta` checks
(numbers, units, ranges, one value per key) and turns into an SI
:class:`~estimation.record.RecordMeta`; unknown keys are kept as free-form ``extra``.
:func:`meta_pairs` is the way back for the writers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .checks import DataError, num
from .record import RecordMeta
from .record_columns import identifier, norm_name, split_label
from .units import QUANTITY_WORDS, UNITS, parse_unit, recognised_units

_META_ALIASES: dict[str, tuple[str, ...]] = {
    "T_amb": ("t_amb", "ambient temperature", "ambient temp", "temperature"),
    "SOC_0": ("soc_0", "soc0", "soc", "initial soc", "soc at start"),
    "fs": ("fs", "sample rate", "sampling rate", "sample frequency", "sampling frequency"),
    "U_nom": ("u_nom", "nominal voltage", "system voltage"),
    "engine": ("engine",),
    "series": ("series", "series id"),
    "lapse": ("lapse", "lapse number", "start number"),
    "source": ("source", "source file"),
    "notes": ("notes", "note", "comment", "comments"),
}
_META_KEY = {norm_name(alias): key for key, aliases in _META_ALIASES.items() for alias in aliases}
_META_QUANTITY = {"T_amb": "temperature", "SOC_0": "ratio", "fs": "frequency", "U_nom": "voltage"}
_META_SI = {"T_amb": "K", "SOC_0": "", "fs": "Hz", "U_nom": "V"}


@dataclass
class MetaItem:
    """One metadata entry as a file gives it: key, unit (of ``key [unit]``), raw value."""

    key: str
    unit: str | None
    value: Any
    where: str
    """``"line 3"`` or ``"run.csv.json"``: where to look when the value is wrong."""


def _meta_error(file: str, item: MetaItem, problem: str) -> DataError:
    return DataError(
        f"{file}: metadata {item.key!r} ({item.where}): {problem}",
        file=file,
        column=item.key,
        value=item.value,
    )


def _meta_number(file: str, field: str, item: MetaItem) -> float:
    value, unit_text = item.value, item.unit
    if isinstance(value, str):
        text = value.strip()
        m = re.match(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S.*)?$", text)
        if m is None:
            raise _meta_error(file, item, f"value {value!r} is not a number")
        value = float(m[1])
        if m[2] is not None:
            if unit_text is not None:
                raise _meta_error(file, item, f"value {item.value!r} has a unit and so has the key")
            unit_text = m[2]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _meta_error(file, item, f"value {value!r} is not a number")
    x = float(value)
    if not math.isfinite(x):
        raise _meta_error(file, item, f"value {num(x)} is not finite")
    quantity = _META_QUANTITY[field]
    unit = UNITS[_META_SI[field].lower()] if unit_text is None else parse_unit(unit_text)
    if unit is None or unit.quantity != quantity:
        raise _meta_error(
            file,
            item,
            f"unit {unit_text!r} is not {QUANTITY_WORDS[quantity]} unit; "
            f"recognised: {', '.join(recognised_units(quantity))}",
        )
    return float(unit.to_si(x))


def apply_meta(file: str, items: Iterable[MetaItem]) -> RecordMeta:
    """Metadata items from comments, sidecars or structs → :class:`RecordMeta`, with checks."""
    values: dict[str, Any] = {}
    origin: dict[str, MetaItem] = {}
    notes: list[str] = []
    extra: dict[str, str] = {}
    for item in items:
        field = _META_KEY.get(norm_name(item.key))
        if field == "notes":
            notes.append(str(item.value))
            continue
        if field is None:
            raw = item.key if item.unit is None else f"{item.key} {item.unit}"
            text = item.value if isinstance(item.value, str) else json.dumps(item.value)
            extra[identifier(norm_name(raw), "x")] = text
            continue
        value: Any
        if field in _META_QUANTITY:
            value = _meta_number(file, field, item)
            checks = {
                "T_amb": (value > 0.0, "is not above absolute zero"),
                "SOC_0": (0.0 <= value <= 1.0, "is outside 0 … 1"),
                "fs": (value > 0.0, "is not positive"),
                "U_nom": (value > 0.0, "is not positive"),
            }
            ok, problem = checks[field]
            if not ok:
                shown = f"{num(value)} {_META_SI[field]}".strip()
                raise _meta_error(file, item, f"value {shown} {problem}")
        elif field == "lapse":
            raw_value = item.value.strip() if isinstance(item.value, str) else item.value
            try:
                value = int(raw_value)
                exact = not isinstance(raw_value, bool) and value == float(raw_value)
            except (TypeError, ValueError):
                exact = False
            if not exact:
                raise _meta_error(file, item, f"value {item.value!r} is not an integer")
        else:
            value = str(item.value)
        if field in values and values[field] != value:
            first = origin[field]
            unit = _META_SI.get(field, "")

            def shown(v: Any, unit: str = unit) -> str:
                return f"{num(v)} {unit}".strip() if isinstance(v, float) else repr(v)

            raise DataError(
                f"{file}: metadata {field!r} is {shown(values[field])} ({first.where}) but "
                f"{shown(value)} ({item.where})",
                file=file,
                column=field,
                value=value,
            )
        values[field] = value
        origin[field] = item
    return RecordMeta(**values, notes="\n".join(notes), extra=extra)


def sidecar_items(path: Path) -> list[MetaItem]:
    """``run.csv.json`` (or ``run.json``) next to ``run.csv``: the same keys as the comments."""
    for candidate in (path.with_name(path.name + ".json"), path.with_suffix(".json")):
        if candidate.is_file():
            try:
                data = json.loads(candidate.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise DataError(
                    f"{candidate}: not valid JSON: {exc}", file=str(candidate)
                ) from None
            if not isinstance(data, dict):
                raise DataError(
                    f"{candidate}: a metadata sidecar must hold a JSON object",
                    file=str(candidate),
                )
            items = []
            for raw, value in data.items():
                key, unit = split_label(raw)
                if _META_KEY.get(norm_name(key)) == "notes" and isinstance(value, str):
                    items.extend(MetaItem(key, unit, v, candidate.name) for v in value.split("\n"))
                else:
                    items.append(MetaItem(key, unit, value, candidate.name))
            return items
    return []


def meta_pairs(meta: RecordMeta) -> list[tuple[str, Any]]:
    """Metadata as (key with unit, value) pairs; None and empty values are left out."""
    pairs: list[tuple[str, Any]] = []
    for f in dataclasses.fields(RecordMeta):
        value = getattr(meta, f.name)
        if value is None or value == "" or f.name in ("extra", "notes"):
            continue
        unit = _META_SI.get(f.name)
        pairs.append((f"{f.name} [{unit}]" if unit else f.name, value))
    return pairs
