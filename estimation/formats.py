"""Reading and writing cranking records: the format chosen by the file's suffix.

Test-cell data arrive as MATLAB files (the thesis estimated with the System Identification
Toolbox, so ``iddata`` exports are likely, :mod:`estimation.mat_format`) or as CSV from a logger
(:mod:`estimation.csv_format`); trucks give on-board CAN/MDF logs (:mod:`estimation.onboard`).
The files carry units in labels (``speed [rpm]``, ``InputUnit``) rather than in a fixed
convention, so the loaders read the unit of every column (:mod:`estimation.units`,
:mod:`estimation.record_columns`) and the metadata (:mod:`estimation.record_metadata`),
convert to the package's SI convention and validate the result
(:func:`estimation.checks.validate_record`). The writers write SI by default, which makes both
formats round-trip bit for bit. ``docs/data-format.md`` is the user-facing description.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from fmus.parameters.files import InputFileError, regular_file

from .canlog import ONBOARD_SUFFIXES
from .checks import CheckOptions, DataError
from .csv_format import load_csv, save_csv
from .mat_format import load_mat, save_mat
from .onboard import OnboardOptions, load_onboard
from .record import CrankingRecord
from .units import UNITS, parse_unit

# the loaders' and writers' entry points; UNITS and parse_unit (estimation.units) as before
__all__ = ["MAX_RECORD_BYTES", "UNITS", "load_record", "parse_unit", "save_record"]


_LOADERS = {".csv": load_csv, ".mat": load_mat}
_SAVERS = {".csv": save_csv, ".mat": save_mat}


def load_record(
    path: str | Path,
    *,
    options: CheckOptions | None = None,
    validate: bool = True,
    onboard: OnboardOptions | None = None,
) -> CrankingRecord:
    """Load a cranking record, choosing the format by suffix: ``.csv``, ``.mat``, or an
    on-board log (``.log`` candump, ``.asc``/``.blf`` Vector, ``.mf4`` ASAM MDF 4) decoded
    with the J1939 DBC of ``onboard`` (:mod:`estimation.onboard`; needs the ``onboard`` extra).

    Validation (:func:`estimation.checks.validate_record`) runs unless ``validate=False``; it
    raises :class:`~estimation.checks.DataError` for unusable data and warns
    (:class:`~estimation.checks.DataWarning`) for suspicious units.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in ONBOARD_SUFFIXES:
        return load_onboard(path, onboard, validate=validate)
    loader = _LOADERS.get(suffix)
    if loader is None:
        raise DataError(
            f"{path}: unsupported file type {path.suffix!r}; use "
            f"{', '.join((*_LOADERS, *ONBOARD_SUFFIXES))}",
            file=str(path),
            value=path.suffix,
        )
    try:
        size = regular_file(path, "record file")  # a FIFO or device would block or never end
    except InputFileError as e:
        raise DataError(str(e), file=str(path)) from None
    except FileNotFoundError:
        size = 0  # the loader says "not found" in its words
    if size > MAX_RECORD_BYTES:
        raise DataError(
            f"{path}: {size / 2**20:.0f} MiB is more than a cranking record can be "
            f"({MAX_RECORD_BYTES / 2**20:.0f} MiB, hours at 1 kHz); cut the crankings out first",
            file=str(path),
            value=size,
        )
    return loader(path, options=options, validate=validate)


MAX_RECORD_BYTES = 256 * 2**20
"""Largest record file `load_record` reads.  Loading keeps the text and a float table in
memory (about ten times the file); a cranking of seconds at kHz rates is well below 10 MiB."""


def save_record(
    record: CrankingRecord, path: str | Path, *, units: Mapping[str, str] | None = None
) -> None:
    """Save a record as ``.csv`` or ``.mat`` by suffix; SI unless ``units`` says otherwise."""
    path = Path(path)
    saver = _SAVERS.get(path.suffix.lower())
    if saver is None:
        raise ValueError(f"{path}: unsupported file type {path.suffix!r}; use .csv or .mat")
    saver(record, path, units=units)
