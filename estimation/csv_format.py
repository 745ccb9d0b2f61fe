"""CSV cranking records: ``# key: value`` metadata comments, a labelled header, the rows.

The reader takes UTF-8 (with or without BOM), UTF-16 with its BOM or cp1252 text, a comma,
semicolon or tab as delimiter, and reports a cell that is no number with its line and time.
The writer writes ``repr`` floats, the shortest text that reads back to the same float, so an
SI file round-trips bit for bit. ``docs/data-format.md`` is the user-facing description.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .checks import CheckOptions, DataError, format_location
from .record import CrankingRecord
from .record_columns import assemble, fields_to_write, make_column, split_label
from .record_metadata import MetaItem, apply_meta, meta_pairs, sidecar_items

_COMMENT = re.compile(r"^\s*#\s?(?P<body>.*)$")
_META_LINE = re.compile(
    r"^(?P<key>[A-Za-z][^:\[\]]*?)\s*(?:\[(?P<unit>[^\]]*)\])?\s*:\s?(?P<value>.*)$"
)


def read_csv_text(path: Path) -> str:
    """The text of a CSV file (a record, a fleet's manifest): UTF-8 (with or without BOM),
    UTF-16 with its BOM (a spreadsheet's "Unicode text"), else cp1252; a binary file is
    refused without echoing it."""
    raw = path.read_bytes()
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return raw.decode("utf-16")
        except UnicodeDecodeError:
            raise DataError(f"{path}: damaged UTF-16 text", file=str(path)) from None
    if b"\x00" in raw:
        raise DataError(
            f"{path}: binary data (NUL bytes), not a CSV text file", file=str(path)
        ) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("cp1252", errors="replace")


def load_csv(
    path: str | Path, *, options: CheckOptions | None = None, validate: bool = True
) -> CrankingRecord:
    """Read a CSV cranking record (see ``docs/data-format.md``) and validate it."""
    path = Path(path)
    file = str(path)
    items: list[MetaItem] = []
    header: tuple[int, str] | None = None
    data_lines: list[int] = []
    data_text: list[str] = []
    for number, line in enumerate(read_csv_text(path).splitlines(), start=1):
        comment = _COMMENT.match(line)
        if comment:
            m = _META_LINE.match(comment["body"].strip())
            if m and header is None:
                items.append(
                    MetaItem(m["key"].strip(), m["unit"], m["value"].strip(), f"line {number}")
                )
            continue
        if not line.strip():
            continue
        if header is None:
            header = (number, line)
        else:
            data_lines.append(number)
            data_text.append(line)
    if header is None:
        raise DataError(
            f"{file}: no header row (expected e.g. 'time [s],I [A],U_b [V],speed [rpm]')",
            file=file,
        )
    delimiter = max((",", ";", "\t"), key=header[1].count)
    labels = [label.strip() for label in next(csv.reader([header[1]], delimiter=delimiter))]
    reader = csv.reader(data_text, delimiter=delimiter)
    try:
        rows = list(reader)
    except csv.Error as exc:  # e.g. a field beyond csv.field_size_limit(): not a record's cell
        line = data_lines[min(reader.line_num, len(data_lines)) - 1] if data_lines else 0
        raise DataError(
            f"{file}, line {line}: not a CSV cranking record ({exc})", file=file
        ) from None
    for k, row in enumerate(rows):
        if len(row) != len(labels):
            raise DataError(
                f"{format_location(file, index=k, line=data_lines[k])}: {len(row)} fields, "
                f"the header has {len(labels)}",
                file=file,
                index=k,
                value=len(row),
            )
    table = _to_float(file, labels, rows, data_lines)
    meta = apply_meta(file, [*items, *sidecar_items(path)])
    columns = []
    for j, label in enumerate(labels):
        name, unit_text = split_label(label)
        columns.append(make_column(file, name, unit_text, label, table[:, j]))
    return assemble(file, columns, meta, options=options, validate=validate, lines=data_lines)


def _to_float(file: str, labels: list[str], rows: list[list[str]], lines: list[int]) -> np.ndarray:
    """Text cells → float matrix; a cell that is no number is reported with its row and time."""
    if not rows:
        return np.empty((0, len(labels)))
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError:
        pass
    for k, row in enumerate(rows):
        for j, cell in enumerate(row):
            try:
                float(cell)
            except ValueError:
                try:
                    time: float | None = float(row[0])
                except ValueError:
                    time = None
                text = cell.strip()
                what = f"value {text!r} is not a number" if text else "empty field"
                raise DataError(
                    f"{format_location(file, labels[j], k, time, lines[k])}: {what}",
                    file=file,
                    column=labels[j],
                    index=k,
                    time=time,
                    value=cell,
                ) from None
    raise AssertionError("unreachable: numpy rejected a table whose cells all parse")


def _check_line(key: str, value: str) -> str:
    if "\n" in value or "\r" in value:
        raise ValueError(f"metadata {key!r} must be a single line for CSV, got {value!r}")
    return value


def save_csv(
    record: CrankingRecord, path: str | Path, *, units: Mapping[str, str] | None = None
) -> None:
    """Write a record as CSV: ``# key: value`` metadata, a labelled header, ``repr`` floats.

    ``repr`` is the shortest text that reads back to the same float, so an SI file round-trips
    bit for bit; ``units`` (field → unit, e.g. ``{"omega": "rpm"}``) writes the thesis's units
    at the cost of one rounding per value.
    """
    buf = io.StringIO()
    buf.write("# cranking record, estimation.formats CSV (docs/data-format.md)\n")
    meta = record.meta
    for key, value in meta_pairs(meta):
        text = repr(float(value)) if isinstance(value, float) else str(value)
        buf.write(f"# {key}: {_check_line(key, text)}\n")
    for line in meta.notes.split("\n") if meta.notes else []:
        buf.write(f"# notes: {line}\n")
    for key, value in meta.extra.items():
        buf.write(f"# {key}: {_check_line(key, value)}\n")
    written = fields_to_write(record, units or {})
    header = []
    for name, unit, _ in written:
        label = {"t": "time", "omega": "omega" if unit == "rad/s" else "speed"}.get(name, name)
        header.append(f"{label} [{unit}]")
    buf.write(",".join(header) + "\n")
    matrix = np.column_stack([values for _, _, values in written]) if len(record) else []
    for row in np.asarray(matrix).tolist():
        buf.write(",".join(map(repr, row)) + "\n")
    Path(path).write_text(buf.getvalue(), encoding="utf-8")
