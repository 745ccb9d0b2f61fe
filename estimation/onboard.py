"""On-board logs → one cranking record per crank (issue #19 item 4).

A truck's log (:mod:`estimation.canlog`) holds minutes of bus traffic and any number of
engine starts.  This module lays the decoded J1939 parameters on the time base of the engine
speed (EEC1's frames), finds every crank in it (:func:`estimation.window.find_cranking_window`
on the starter mode, else on the speed's rise), and cuts the chosen one out with its rest
before and its end after.  The record has no current and no voltage (``I``, ``U_b`` None);
its temperatures are kept apart (channels ``T_amb``, ``T_oil``, ``T_cool``, and the battery
potential ``U_bus`` at VEP1's ~1 Hz), its metadata say where it came from (J1939 source
address, bus, time base, the speed sensor with its measured broadcast period).

Every way a log can be unfit ends in one :class:`~estimation.checks.DataError` naming the
file, the signal and what is wrong, before anything is simulated.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from orchestrator.errors import not_a_file

from .canlog import DecodedLog, Series, read_log
from .checks import CheckOptions, DataError, num, validate_record
from .j1939 import PARAMETERS, SPEED, STARTER, J1939Database, load_dbc
from .record import CrankingRecord, RecordMeta
from .speed_sensor import META_KEY, j1939_eec1
from .window import STARTER_ENGAGED, CrankingWindow, WindowOptions, find_cranking_window

MIN_REST = 75.0
"""Rest [s] a crank needs before it: 3 τ1 of the battery's averaging current (τ1 = 25 s,
MODEL.md B4), after which I_avg and V_c of the previous crank have fallen to 5 %.  The model
starts every crank from a rested battery (MODEL.md §6: I_avg(0) = V_c(0) = 0)."""
MIN_PRE = 0.5
"""Log [s] a crank needs before its switch-on: the zero reading of the speed
(``estimation.sensors``: 20 samples and a 20 ms guard at 50 Hz)."""
PRE_ROLL = 2.0
"""Rest [s] before the switch-on kept in a crank's record."""
POST_ROLL = 1.0
"""Log [s] after the end of the crank kept in its record."""
MAX_GAP = 5.0
"""Largest interval between two EEC1 frames, in broadcast periods, that is still one log; a
longer one (or one backwards) means the logger's clock jumped or frames are missing."""
TIME_EPS = 1e-7
"""Slack [s] of a cut's bounds, so that a frame on the bound is kept whatever its rounding."""
REST_RUN = 0.5
"""A crank's attempt is over once the engine stands still (below the window's 30 rpm, the
starter not engaged) for this long [s]; the next crank is sought from there."""


@dataclass(frozen=True)
class OnboardOptions:
    """How to read an on-board log: its DBC (default: the shipped J1939 one) and which crank
    (1-based; ``None``: the only one)."""

    dbc: Path | None = None
    crank: int | None = None


@dataclass(frozen=True)
class Crank:
    """One crank found in a log."""

    number: int
    window: CrankingWindow
    rest_before: float
    """Log [s] since the previous crank's attempt ended (or since the log began)."""
    problem: str | None
    """Why it cannot be diagnosed (cut off, too soon after the previous one), else None."""


def load_onboard(
    path: str | Path,
    options: OnboardOptions | None = None,
    *,
    validate: bool = True,
    dbc: J1939Database | None = None,
) -> CrankingRecord:
    """The chosen crank of a CAN log or MDF 4 file as a cranking record (SI)."""
    opts = options or OnboardOptions()
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: {not_a_file(path)}", file=str(path))
    dbc = dbc or load_dbc(opts.dbc)
    decoded = read_log(path, dbc)
    whole = log_record(decoded, dbc)
    cranks = find_cranks(whole)
    crank = select_crank(whole, cranks, opts.crank)
    record = cut(whole, cranks, crank)
    if validate:
        validate_record(record, CheckOptions(sampling_tolerance=None), file=str(path))
    return record


def log_record(decoded: DecodedLog, dbc: J1939Database) -> CrankingRecord:
    """The whole log on the engine speed's time base: other parameters hold their latest
    value (a logger's view of a slower message, speed_sensor D3); before their first frame
    they take their first value (temperatures change over minutes, not seconds)."""
    file = decoded.file
    speed = decoded.series.get(SPEED.spn)
    hit = dbc[SPEED.spn]
    if speed is None or speed.t.size == 0:
        seen = ", ".join(
            f"{group} ({n})" for group, n in sorted(decoded.frames.items(), key=lambda i: -i[1])
        )
        rejected = f"; {speed.rejected} frames say 'not available'" if speed else ""
        raise DataError(
            f"{file}: {hit.signal.name}: no {hit.message.name} frames (PGN {hit.pgn}, engine "
            f"speed SPN 190) in the log{rejected}; frames by PGN: {seen or 'none'}",
            file=file,
            column=hit.signal.name,
        )
    _check_clock(file, hit.message.name, speed)
    t = speed.t
    channels = {}
    for p in PARAMETERS:
        s = decoded.series.get(p.spn)
        if p is SPEED or s is None or s.t.size == 0:
            continue
        k = np.clip(np.searchsorted(s.t, t, side="right") - 1, 0, None)
        channels[p.channel] = s.value[k]
    period = float(np.median(np.diff(t))) if t.size > 1 else float("nan")
    extra = {
        "j1939_source_address": "?" if speed.source is None else str(speed.source),
        "can_bus": speed.bus or "?",
        "time_base": "s from the log's first frame"
        + (f" ({decoded.start})" if decoded.start else ""),
        META_KEY: j1939_eec1(period=round(period, 6)).describe(),
        "speed_signal": speed.label,
        "dbc": Path(dbc.file).name,
    }
    meta = RecordMeta(source=file, engine="", notes="on-board log", extra=extra)
    return CrankingRecord(t, None, None, speed.value, channels=channels, meta=meta)


def _check_clock(file: str, message: str, speed: Series) -> None:
    dt = np.diff(speed.t)
    if dt.size == 0:
        return
    period = float(np.median(dt))
    bad = (dt <= 0.0) | (dt > MAX_GAP * period)
    if bad.any():
        k = int(np.argmax(bad))
        raise DataError(
            f"{file}: {speed.label}: the log's clock jumps by {dt[k]:+.6g} s at t = "
            f"{num(speed.t[k])} s ({message} frame {k + 1}; {message} comes every "
            f"{num(period * 1e3)} ms): a logger restart or lost frames; cut the log there",
            file=file,
            column=speed.label,
            time=float(speed.t[k]),
            value=float(dt[k]),
        )


def find_cranks(record: CrankingRecord) -> list[Crank]:
    """Every crank of a log, in order.  The first is sought from the log's start; each next
    one once the engine has stood still for ``REST_RUN`` after the previous attempt."""
    opts = WindowOptions()
    mode = record.channels.get(STARTER.channel)
    resting = record.omega < opts.speed_start
    if mode is not None:
        resting &= ~np.isin(mode, STARTER_ENGAGED)
    cranks: list[Crank] = []
    t_from, t_last_end = float(record.t[0]), None
    while True:
        part = record.slice(t_from, None)
        if len(part) < 3:
            break
        try:
            window = find_cranking_window(part, options=opts)
        except DataError:
            if not cranks:
                raise
            break
        rest = window.t_onset - (t_from if t_last_end is None else t_last_end)
        problem = None
        if window.reason == "end of record":
            problem = (
                f"cut off at the log's end: the crank from t = {num(window.t_onset)} s is still "
                f"on at the last frame (t = {num(record.t[-1])} s)"
            )
        elif t_last_end is None and (window.clipped or rest < MIN_PRE):
            problem = (
                f"cut off at the log's start: {num(max(rest, 0.0))} s of log before the "
                f"switch-on at t = {num(window.t_onset)} s; {num(MIN_PRE)} s of rest needed"
            )
        elif t_last_end is not None and rest < MIN_REST:
            problem = (
                f"starts {rest:.1f} s after crank {len(cranks)} ended (t = "
                f"{num(window.t_onset)} s); a crank needs {MIN_REST:g} s of rest before it "
                "(the battery relaxes with τ1 = 25 s; the model starts from a rested battery)"
            )
        cranks.append(Crank(len(cranks) + 1, window, rest, problem))
        if window.reason == "end of record":
            break
        k_end = int(np.searchsorted(record.t, window.t_end, side="right"))
        k_rest = _first_rest(resting, k_end, max(1, round(REST_RUN / _period(record))))
        if k_rest is None:
            break
        t_from, t_last_end = float(record.t[k_rest]), window.t_end
    return cranks


def _period(record: CrankingRecord) -> float:
    return float(np.median(np.diff(record.t)))


def _first_rest(resting: np.ndarray, start: int, run: int) -> int | None:
    """First index >= start of ``run`` resting samples in a row."""
    m = resting[start:].astype(np.int64)
    if m.size < run:
        return None
    c = np.concatenate(([0], np.cumsum(m)))
    full = np.flatnonzero(c[run:] - c[:-run] == run)
    return start + int(full[0]) if full.size else None


def select_crank(record: CrankingRecord, cranks: list[Crank], number: int | None) -> Crank:
    """The crank ``number`` (1-based), or the only one; DataError if it cannot be used."""
    file = record.meta.source
    label = record.meta.extra.get("speed_signal", "omega")
    if number is None:
        if len(cranks) > 1:
            starts = ", ".join(f"{c.window.t_onset:.2f}" for c in cranks)
            raise DataError(
                f"{file}: {label}: the log holds {len(cranks)} cranks (switch-on at t = "
                f"{starts} s); choose one with --crank N",
                file=file,
                column=label,
            )
        number = 1
    if not 1 <= number <= len(cranks):
        raise DataError(
            f"{file}: --crank {number}: the log holds {len(cranks)} crank(s)",
            file=file,
            value=number,
        )
    crank = cranks[number - 1]
    if crank.problem is not None:
        raise DataError(
            f"{file}: {label}: crank {number}: {crank.problem}", file=file, column=label
        )
    return crank


def cut(record: CrankingRecord, cranks: list[Crank], crank: Crank) -> CrankingRecord:
    """The crank's part of the log: ``PRE_ROLL`` of rest before its switch-on (at most back
    to where its rest began), ``POST_ROLL`` after its end (at most to the next crank)."""
    w = crank.window
    t0 = max(w.t_onset - min(PRE_ROLL, crank.rest_before), float(record.t[0]))
    t1 = w.t_end + POST_ROLL
    if crank.number < len(cranks):
        t1 = min(t1, cranks[crank.number].window.t_onset - PRE_ROLL)
    part = record.slice(t0 - TIME_EPS, t1 + TIME_EPS)
    at = int(np.searchsorted(record.t, w.t_onset))
    temperatures = {
        name: float(values[at])
        for name, values in record.channels.items()
        if record.channel_units[name] == "K"
    }
    extra = {
        **part.meta.extra,
        "crank": f"{crank.number} of {len(cranks)}",
        **{f"{name}_at_switch_on_K": repr(value) for name, value in temperatures.items()},
    }
    if "U_bus" in record.channels:
        extra["U_bus_at_switch_on_V"] = repr(float(record.channels["U_bus"][at]))
    part.meta = dataclasses.replace(part.meta, T_amb=temperatures.get("T_amb"), extra=extra)
    return part
