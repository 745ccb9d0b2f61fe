"""MATLAB cranking records: ``.mat`` v5/v7 through scipy, v7.3 (HDF5) through h5py.

A file holds one numeric vector per channel with a ``units`` and a ``meta`` struct (what
:func:`save_mat` writes), or an ``iddata``-like struct as the System Identification Toolbox
exports it (the thesis estimated with it): ``InputData``/``OutputData`` split by their
``InputName``/``OutputName`` and units, time from ``SamplingInstants`` or ``Tstart + k·Ts``.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .checks import CheckOptions, DataError, format_location
from .record import CrankingRecord, RecordMeta
from .record_columns import Column, assemble, fields_to_write, known_field, make_column
from .record_metadata import MetaItem, apply_meta

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _is_hdf5(path: Path) -> bool:
    """HDF5 superblock at 0 or 512·2ⁿ bytes; MATLAB v7.3 puts it at 512 after a text header."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        offset = 0
        while offset + len(_HDF5_SIGNATURE) <= size:
            fh.seek(offset)
            if fh.read(len(_HDF5_SIGNATURE)) == _HDF5_SIGNATURE:
                return True
            offset = 512 if offset == 0 else offset * 2
    return False


def _load_mat73(path: Path) -> dict[str, Any]:
    """Variables of a v7.3 MAT-file in the shape ``loadmat(simplify_cells=True)`` gives."""
    try:
        import h5py
    except ImportError:
        raise DataError(
            f"{path} is a MATLAB v7.3 (HDF5) file; reading it needs the optional package h5py: "
            "pip install h5py (or pip install 'crank-cosim[hdf5]'), or re-save the file in "
            "MATLAB with save(filename, '-v7')",
            file=str(path),
        ) from None
    with h5py.File(path, "r") as fh:
        return {key: _h5_value(fh, fh[key]) for key in fh if not key.startswith("#")}


def _h5_value(fh: Any, node: Any) -> Any:
    import h5py

    if isinstance(node, h5py.Group):
        return {key: _h5_value(fh, node[key]) for key in node if not key.startswith("#")}
    cls = node.attrs.get("MATLAB_class", b"double")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if node.attrs.get("MATLAB_empty", 0):
        return "" if cls == "char" else np.array([])
    data = node[()]
    if cls == "char":
        return "".join(chr(c) for c in np.asarray(data).T.ravel())
    if cls == "cell":
        items = [_h5_value(fh, fh[ref]) for ref in np.asarray(data).T.ravel()]
        return items[0] if len(items) == 1 else items
    arr = np.asarray(data).T
    if cls == "logical":
        arr = arr.astype(bool)
    arr = np.squeeze(arr)
    return arr.item() if arr.ndim == 0 else arr


def _read_mat(path: Path) -> dict[str, Any]:
    if _is_hdf5(path):
        return _load_mat73(path)
    from scipy.io import loadmat

    try:
        data = loadmat(path, simplify_cells=True)
    except NotImplementedError:
        return _load_mat73(path)
    except Exception as exc:  # scipy's MatReadError, zlib.error, ValueError, OSError …
        raise DataError(
            f"{path}: not a readable MATLAB file, truncated or corrupted "
            f"({type(exc).__name__}: {exc})",
            file=str(path),
        ) from None
    return {k: v for k, v in data.items() if not k.startswith("__")}


def _text(value: Any) -> str:
    """A MATLAB char array or cellstr (as scipy returns them) as one Python string."""
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray) and value.size == 0:
        return ""
    if isinstance(value, (list, np.ndarray)):
        return "\n".join(_text(v) for v in value)
    return str(value)


def _strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, np.ndarray) and value.size == 0:
        return []
    if isinstance(value, (list, np.ndarray)):
        return [_text(v) for v in value]
    return [] if value is None else [str(value)]


def _is_scalar(value: Any) -> bool:
    return isinstance(value, (str, int, float, np.integer, np.floating)) or (
        isinstance(value, np.ndarray) and value.size <= 1
    )


def _scalar(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.size == 0:
            return "" if value.dtype.kind == "U" else None
        return value.item()
    return value.item() if isinstance(value, (np.integer, np.floating)) else value


def _struct_items(file: str, struct: Mapping[str, Any], where: str) -> list[MetaItem]:
    items: list[MetaItem] = []
    for key, value in struct.items():
        if key == "extra" and isinstance(value, dict):
            items.extend(MetaItem(k, None, _text(v), f"{where}.extra") for k, v in value.items())
        elif key == "notes":
            text = _text(value)
            items.extend(MetaItem(key, None, line, where) for line in text.split("\n") if text)
        else:
            value = _scalar(value) if _is_scalar(value) else None
            if value is None:
                continue
            items.append(MetaItem(key, None, value, f"{where}.{key}"))
    return items


def load_mat(
    path: str | Path, *, options: CheckOptions | None = None, validate: bool = True
) -> CrankingRecord:
    """Read a ``.mat`` cranking record: one variable per channel, or an iddata-like struct."""
    path = Path(path)
    file = str(path)
    variables = _read_mat(path)
    iddata = [k for k, v in variables.items() if isinstance(v, dict) and "OutputData" in v]
    if len(iddata) > 1:
        raise DataError(
            f"{file}: several iddata-like structs ({', '.join(iddata)}); store one per file",
            file=file,
        )
    meta_struct = variables.get("meta")
    items = _struct_items(file, meta_struct, "meta") if isinstance(meta_struct, dict) else []
    if iddata:
        columns, more = _iddata_columns(file, iddata[0], variables[iddata[0]])
        items.extend(more)
    else:
        columns = _variable_columns(file, variables, items)
    return assemble(file, columns, apply_meta(file, items), options=options, validate=validate)


def _variable_columns(
    file: str, variables: Mapping[str, Any], items: list[MetaItem]
) -> list[Column]:
    """One vector per channel (the format :func:`save_mat` writes); scalars become metadata."""
    units = variables.get("units")
    units = units if isinstance(units, dict) else {}
    columns = []
    for name, value in variables.items():
        if name in ("meta", "units") or isinstance(value, dict):
            continue
        if _is_scalar(value):
            scalar = _scalar(value)
            if scalar is not None:
                items.append(MetaItem(name, None, scalar, f"variable {name!r}"))
            continue
        arr = np.asarray(value)
        if arr.dtype.kind not in "fiub" or arr.ndim != 1:
            shape = "×".join(str(s) for s in arr.shape)
            raise DataError(
                f"{file}: variable {name!r} is a {shape} array; store one "
                "numeric vector per channel, or an iddata-like struct",
                file=file,
                column=name,
            )
        unit_text = _text(units[name]) if name in units else None
        label = name if unit_text is None else f"{name} [{unit_text}]"
        columns.append(make_column(file, name, unit_text, label, arr.astype(np.float64)))
    return columns


_TIME_UNITS = {"": "s", "seconds": "s", "milliseconds": "ms", "minutes": "minutes"}


def _iddata_columns(
    file: str, var: str, s: Mapping[str, Any]
) -> tuple[list[Column], list[MetaItem]]:
    """iddata fields → columns: ``InputData``/``OutputData`` split by ``InputName``/``OutputName``
    with ``InputUnit``/``OutputUnit``; time from ``SamplingInstants`` or ``Tstart + k·Ts``."""
    columns: list[Column] = []
    n: int | None = None
    for part in ("Input", "Output"):
        data = s.get(f"{part}Data")
        if data is None or (isinstance(data, np.ndarray) and data.size == 0):
            continue
        if isinstance(data, list) or (isinstance(data, np.ndarray) and data.dtype == object):
            if len(data) != 1:
                raise DataError(
                    f"{file}: {var}.{part}Data holds {len(data)} experiments; export one "
                    "(getexp(data, k)) per file",
                    file=file,
                    column=f"{var}.{part}Data",
                )
            data = data[0]
        matrix = np.asarray(data, dtype=np.float64)
        matrix = matrix[:, None] if matrix.ndim == 1 else matrix
        names = _strings(s.get(f"{part}Name"))
        unit_texts = _strings(s.get(f"{part}Unit"))
        if len(names) != matrix.shape[1]:
            raise DataError(
                f"{file}: {var}.{part}Data has {matrix.shape[1]} channel(s) but "
                f"{var}.{part}Name names {len(names)}",
                file=file,
                column=f"{var}.{part}Name",
            )
        for j, name in enumerate(names):
            unit_text = unit_texts[j] if j < len(unit_texts) else ""
            label = f"{var}.{part}Data(:,{j + 1}) {name} [{unit_text}]"
            if known_field(name) is None and re.fullmatch(r"[uy]\d+", name):
                raise DataError(
                    f"{format_location(file, label)}: default iddata channel name {name!r}; set "
                    f"{var}.{part}Name to say what it is (e.g. 'I', 'U_b', 'speed')",
                    file=file,
                    column=label,
                    value=name,
                )
            columns.append(make_column(file, name, unit_text, label, matrix[:, j]))
        n = matrix.shape[0]
    if n is None:
        raise DataError(f"{file}: {var} has neither InputData nor OutputData", file=file)
    time_unit = _text(s.get("TimeUnit", "")).strip().lower()
    unit_text = _TIME_UNITS.get(time_unit, time_unit)
    instants = s.get("SamplingInstants")
    if isinstance(instants, np.ndarray) and instants.size > 1:
        t = np.asarray(instants, dtype=np.float64).ravel()
        label = f"{var}.SamplingInstants [{unit_text}]"
    else:
        ts = _scalar(s.get("Ts"))
        if not isinstance(ts, (int, float)) or not ts > 0:
            shown = "empty" if ts is None else repr(ts)
            raise DataError(
                f"{file}: {var}.Ts is {shown}; a positive sample time or SamplingInstants is "
                "needed",
                file=file,
                column=f"{var}.Ts",
                value=ts,
            )
        t0 = _scalar(s.get("Tstart"))
        t = (0.0 if t0 is None else float(t0)) + np.arange(n) * float(ts)
        label = f"{var}.Ts [{unit_text}]"
    columns.insert(0, make_column(file, "t", unit_text, label, t))
    notes = _text(s.get("Notes", ""))
    items = [MetaItem("notes", None, line, f"{var}.Notes") for line in notes.split("\n") if notes]
    return columns, items


def save_mat(
    record: CrankingRecord, path: str | Path, *, units: Mapping[str, str] | None = None
) -> None:
    """Write a record as a MATLAB v7 (compressed v5) MAT-file readable by MATLAB and scipy.

    One column vector per channel (``t``, ``I``, ``U_b``, ``omega``, then the optional channels),
    a ``units`` struct naming each variable's unit and a ``meta`` struct (SI values; empty fields
    left out; free-form keys under ``meta.extra``).
    """
    from scipy.io import savemat

    data: dict[str, Any] = {}
    unit_struct: dict[str, str] = {}
    for name, unit, values in fields_to_write(record, units or {}):
        data[name] = values
        unit_struct[name] = unit
    meta: dict[str, Any] = {
        f.name: getattr(record.meta, f.name)
        for f in dataclasses.fields(RecordMeta)
        if f.name != "extra" and getattr(record.meta, f.name) not in (None, "")
    }
    if record.meta.extra:
        bad = [k for k in record.meta.extra if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,62}", k)]
        if bad:
            raise ValueError(f"metadata keys {bad} are not MATLAB field names")
        meta["extra"] = dict(record.meta.extra)
    data["units"] = unit_struct
    data["meta"] = meta
    savemat(Path(path), data, oned_as="column", do_compression=True, long_field_names=True)
