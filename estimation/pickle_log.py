"""Checkpoint files that grow by appended pickled records and survive a kill mid-write.

The optimiser's evaluation cache (``optimiser.EvaluationCache``) and the multi-start ledger
(``multistart.Ledger``) append one pickled tuple per finished evaluation or run.  A kill can
cut the last one short; reading stops there, and the writer appends after the last whole
record, so the cut tail goes and the file never holds a partial entry.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any


def read_records(path: Path, width: int) -> tuple[list[tuple[Any, ...]], int]:
    """The whole records of ``path`` in order, each a ``width``-tuple, and the offset just
    after the last of them (where the next record is appended).  Reading stops at the first
    record that is cut short or damaged or not of ``width`` fields; ([], 0) without a file."""
    records: list[tuple[Any, ...]] = []
    good_end = 0
    if not path.exists():
        return records, good_end
    with path.open("rb") as f:
        while True:
            try:
                fields = tuple(pickle.load(f))
                if len(fields) != width:
                    raise ValueError(f"a record of {len(fields)} fields, not {width}")
            except (EOFError, pickle.UnpicklingError, ValueError, TypeError):
                break
            records.append(fields)
            good_end = f.tell()
    return records, good_end
