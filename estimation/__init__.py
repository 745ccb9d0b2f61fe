"""Cranking data for parameter estimation: records, file formats, checks, window isolation.

The public names are imported lazily (PEP 562), so ``import estimation`` costs nothing until a
name is used; scipy is imported only by the functions that need it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .checks import CheckOptions, DataError, DataWarning, validate_record
    from .formats import load_record, save_record
    from .record import CrankingRecord, RecordMeta, RecordSummary
    from .window import CrankingWindow, WindowOptions, cut_cranking, find_cranking_window

_EXPORTS = {
    "CrankingRecord": "record",
    "RecordMeta": "record",
    "RecordSummary": "record",
    "load_record": "formats",
    "save_record": "formats",
    "CheckOptions": "checks",
    "DataError": "checks",
    "DataWarning": "checks",
    "validate_record": "checks",
    "CrankingWindow": "window",
    "WindowOptions": "window",
    "cut_cranking": "window",
    "find_cranking_window": "window",
}

__all__ = [
    "CheckOptions",
    "CrankingRecord",
    "CrankingWindow",
    "DataError",
    "DataWarning",
    "RecordMeta",
    "RecordSummary",
    "WindowOptions",
    "cut_cranking",
    "find_cranking_window",
    "load_record",
    "save_record",
    "validate_record",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
