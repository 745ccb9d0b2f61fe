"""CAN logs of a truck → decoded J1939 parameters (SI), and frames → log files.

What vehicle engineers log, read with the field's libraries: Linux ``candump -l`` logs
(``.log``), Vector ASCII (``.asc``) and binary (``.blf``) logs through ``python-can``, decoded
with ``cantools``; ASAM MDF 4 (``.mf4``) through ``asammdf``: channels a logger decoded
already, or raw bus logging (``CAN_DataFrame``) decoded by ``asammdf``'s
``extract_bus_logging`` with the same DBC.  :mod:`estimation.onboard` turns the result into
cranking records.  Times stay those of the log, counted from its first frame.
"""

from __future__ import annotations

import datetime as dt
import gc
import math
import re
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .checks import DataError
from .j1939 import SPEED, Found, J1939Database, optional, pgn, source_address

CAN_LOG_SUFFIXES = (".log", ".asc", ".blf")
MDF_SUFFIXES = (".mf4",)
ONBOARD_SUFFIXES = (*CAN_LOG_SUFFIXES, *MDF_SUFFIXES)


@dataclass
class Series:
    """One parameter's valid values, in SI, at the times of its frames."""

    t: np.ndarray
    """Log time [s] from the log's first frame."""
    value: np.ndarray
    label: str
    """``MESSAGE.SIGNAL`` of the DBC, for messages."""
    source: int | None = None
    """J1939 source address of the sender (None where the file does not tell)."""
    bus: str = ""
    rejected: int = 0
    """Frames whose value was in J1939's error / not-available range."""


@dataclass
class DecodedLog:
    """A log's parameters by SPN, with what the messages need to say what is missing."""

    file: str
    series: dict[int, Series]
    frames: dict[int, int] = field(default_factory=dict)
    """Frames seen per PGN (raw logs only)."""
    start: str = ""
    """The log clock's reading at its first frame (ISO 8601, UTC), where known."""


def read_log(path: Path, dbc: J1939Database) -> DecodedLog:
    """Decode the J1939 parameters of ``dbc`` from a CAN log or MDF 4 file (by suffix)."""
    suffix = path.suffix.lower()
    if suffix in MDF_SUFFIXES:
        return _read_mdf(path, dbc)
    return _read_frames(path, dbc)


# -- raw CAN logs (python-can + cantools) ---------------------------------------------------------


def _messages(path: Path) -> Iterable[Any]:
    can = optional("can", str(path))

    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # unknown suffix, unreadable header
        raise DataError(f"{path}: not a readable CAN log ({exc})", file=str(path)) from None
    try:
        yield from reader
    except Exception as exc:  # python-can's parsers raise ValueError, struct.error, BLFParseError
        raise DataError(
            f"{path}: not a readable CAN log, truncated or corrupted ({type(exc).__name__}: {exc})",
            file=str(path),
        ) from None
    finally:
        reader.stop()


def _read_frames(path: Path, dbc: J1939Database) -> DecodedLog:
    wanted = {hit.pgn for hit in dbc.found.values()}
    frames: dict[int, list[tuple[float, int, bytes, str]]] = {p: [] for p in wanted}
    counts: dict[int, int] = {}
    t_first = math.nan
    for msg in _messages(path):
        if msg.is_error_frame or msg.is_remote_frame or not msg.is_extended_id:
            continue
        if math.isnan(t_first):
            t_first = float(msg.timestamp)
        group = pgn(msg.arbitration_id)
        counts[group] = counts.get(group, 0) + 1
        if group in frames:
            channel = "" if msg.channel is None else str(msg.channel)
            frames[group].append(
                (float(msg.timestamp), msg.arbitration_id, bytes(msg.data), channel)
            )
    series = {}
    for spn, hit in dbc.found.items():
        rows = _one_sender(frames[hit.pgn])
        if rows:
            series[spn] = _decode(hit, rows, t_first)
    start = _iso(t_first) if not math.isnan(t_first) and t_first > 1e8 else ""
    return DecodedLog(str(path), series, counts, start)


def _one_sender(rows: list[tuple[float, int, bytes, str]]) -> list[tuple[float, int, bytes, str]]:
    """The frames of the sender that sent most (a second engine controller's are left out)."""
    if not rows:
        return rows
    senders: dict[int, int] = {}
    for row in rows:
        sa = source_address(row[1])
        senders[sa] = senders.get(sa, 0) + 1
    main = max(senders, key=lambda sa: (senders[sa], -sa))
    return [row for row in rows if source_address(row[1]) == main]


def _decode(hit: Found, rows: list[tuple[float, int, bytes, str]], t_first: float) -> Series:
    t, values, rejected = [], [], 0
    for time, _, data, _ in rows:
        raw = hit.message.decode(data, decode_choices=False, scaling=False, allow_truncated=True)
        if hit.signal.name not in raw or not hit.valid(int(raw[hit.signal.name])):
            rejected += 1
            continue
        t.append(time - t_first)
        values.append(hit.signal.scale * raw[hit.signal.name] + hit.signal.offset)
    return Series(
        _microseconds(np.asarray(t, dtype=np.float64)),
        hit.parameter.to_si(np.asarray(values, dtype=np.float64)),
        hit.label,
        source_address(rows[0][1]),
        rows[0][3],
        rejected,
    )


def _microseconds(t: np.ndarray) -> np.ndarray:
    """Log times to the microsecond (candump's resolution; BLF and MDF 4 store finer): an
    epoch time minus the first frame's keeps float rounding of 1e-7 s that would otherwise
    make the same log differ between formats."""
    return np.round(t, 6)


def _iso(epoch: float) -> str:
    return dt.datetime.fromtimestamp(epoch, dt.timezone.utc).isoformat(timespec="microseconds")


# -- ASAM MDF 4 (asammdf) -------------------------------------------------------------------------


def _open_mdf(asammdf: Any, file: str) -> Any:
    """``asammdf.MDF(file)``, or DataError naming the file.  A file asammdf cannot read
    leaves a half-made MDF object whose ``__del__`` fails (AttributeError '_file'): Python
    would print that as "Exception ignored in … Traceback" beside the one line, so it is
    collected here, with such reports of its end swallowed."""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda report: None
    try:
        try:
            return asammdf.MDF(file)
        except Exception as exc:  # asammdf raises MdfException, OSError, ValueError ...
            problem = f"{type(exc).__name__}: {exc}"
        gc.collect()  # the half-made object (freed with the exception) in a cycle, if any
    finally:
        sys.unraisablehook = hook
    raise DataError(f"{file}: not a readable MDF 4 file ({problem})", file=file)


def _read_mdf(path: Path, dbc: J1939Database) -> DecodedLog:
    file = str(path)
    asammdf = optional("asammdf", file)
    mdf = _open_mdf(asammdf, file)
    try:
        raw_groups = [
            i for i, g in enumerate(mdf.groups) if "CAN_DataFrame" in [c.name for c in g.channels]
        ]
        counts: dict[int, int] = {}
        bus_of: dict[int, str] = {}
        t_first = math.inf
        for i in raw_groups:
            ids = mdf.get("CAN_DataFrame.ID", group=i)
            bus = mdf.get("CAN_DataFrame.BusChannel", group=i, samples_only=True)[0]
            if ids.samples.size:
                t_first = min(t_first, float(ids.timestamps[0]))
            for can_id, channel in zip(
                (ids.samples.astype(np.uint64) & 0x1FFFFFFF).tolist(), bus.tolist(), strict=True
            ):
                group = pgn(int(can_id))
                counts[group] = counts.get(group, 0) + 1
                bus_of.setdefault(group, str(channel))
        decoded = (
            mdf.extract_bus_logging({"CAN": [(dbc.file, 0)]}, ignore_value2text_conversion=True)
            if raw_groups
            else mdf
        )
        names = list(decoded.channels_db)
        series = {}
        for spn, hit in dbc.found.items():
            name = _channel(names, hit)
            if name is None:
                continue
            # asammdf decodes each sender of a PGN into a channel group of its own (comment
            # "... SA=0x21"): the one that sent most is used, as for logs
            group, index = max(
                decoded.channels_db[name],
                key=lambda gi: decoded.groups[gi[0]].channel_group.cycles_nr,
            )
            s = decoded.get(name, group=group, index=index, raw=hit.parameter.status)
            t = np.asarray(s.timestamps, dtype=np.float64)
            x = np.asarray(s.samples, dtype=np.float64)
            sa = re.search(
                r"SA=0x([0-9A-Fa-f]+)", decoded.groups[group].channel_group.comment or ""
            )
            source = int(sa[1], 16) if sa else None
            raw = np.round((x - hit.signal.offset) / hit.signal.scale).astype(np.int64)
            ok = np.array([hit.valid(int(r)) for r in raw], dtype=bool) if raw.size else raw > 0
            series[spn] = Series(
                t[ok],
                hit.parameter.to_si(x[ok]),
                hit.label,
                source,
                bus_of.get(hit.pgn, ""),
                int((~ok).sum()),
            )
        if not raw_groups:
            starts = [s.t[0] for s in series.values() if s.t.size]
            t_first = min(starts) if starts else 0.0
        for s in series.values():
            s.t = _microseconds(s.t - t_first)
        start_time = mdf.header.start_time
        start = ""
        if start_time is not None and math.isfinite(t_first):
            start = (start_time + dt.timedelta(seconds=t_first)).astimezone(dt.timezone.utc)
            start = start.isoformat(timespec="microseconds")
        if SPEED.spn not in series and not raw_groups:
            hit = dbc[SPEED.spn]
            raise DataError(
                f"{file}: {hit.signal.name}: no engine speed channel (names tried: "
                f"{', '.join(_names(hit))}) and no raw CAN frames (CAN_DataFrame) to decode; "
                f"channels: {', '.join(sorted(n for n in names if n != 'time')[:8]) or 'none'}",
                file=file,
                column=hit.signal.name,
            )
        return DecodedLog(file, series, counts, start)
    finally:
        mdf.close()


def _names(hit: Found) -> list[str]:
    signals = [hit.signal.name, *(n for n in hit.parameter.names if n != hit.signal.name)]
    return [f"{hit.message.name}.{hit.signal.name}", *signals]


def _channel(names: list[str], hit: Found) -> str | None:
    """The MDF channel holding a parameter: ``[CANn.]MESSAGE.SIGNAL`` (asammdf's names for
    decoded bus logging) or the signal's name alone (a logger's decoded channel)."""
    label = f"{hit.message.name}.{hit.signal.name}"
    for name in names:
        if name == label or name.endswith("." + label):
            return name
    for wanted in _names(hit)[1:]:
        if wanted in names:
            return wanted
    return None


# -- writing --------------------------------------------------------------------------------------


def write_log(path: Path, messages: Iterable[Any]) -> None:
    """Write ``can.Message`` frames as a candump ``.log``, Vector ``.asc``/``.blf`` or MDF 4
    ``.mf4`` bus logging (by suffix), with python-can's writers."""
    import can

    writers = {
        ".log": can.CanutilsLogWriter,
        ".asc": can.ASCWriter,
        ".blf": can.BLFWriter,
        ".mf4": can.MF4Writer,
    }
    writer = writers[path.suffix.lower()](str(path))
    try:
        for msg in messages:
            writer.on_message_received(msg)
    finally:
        writer.stop()
