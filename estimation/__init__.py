"""Cranking data for parameter estimation: records, file formats, checks, window isolation.

The public names are imported lazily (PEP 562), so ``import estimation`` costs nothing until a
name is used; scipy is imported only by the functions that need it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from orchestrator.lazy_exports import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals(), __all__)
