"""Validation of cranking records: hard errors for broken data, warnings for suspicious units.

Parameter estimation silently absorbs bad data into wrong parameters (a rad/s column read as rpm
scales the fitted inertia by 10⁻², a charge-positive current flips the battery's sign), so every
loader runs these checks by default. Errors name the file, the column as labelled in the file, the
sample (zero-based index, time and, for CSV, the 1-based file line) and the offending value, so
the fix can be made in the file without a debugger. See ``docs/data-format.md`` for every case.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fmus.spec import SPECS

from .record import CORE_FIELDS, KNOWN_CHANNELS, RPM_PER_RAD_S, T_ZERO_CELSIUS, CrankingRecord


class DataError(ValueError):
    """Data that cannot be used; the message says where (file, column, sample) and what.

    The attributes repeat the location for programs that want to react to it (``None`` where a
    problem has no column or sample, e.g. an empty file).
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        column: str | None = None,
        index: int | None = None,
        time: float | None = None,
        value: object = None,
    ) -> None:
        super().__init__(message)
        self.file = file
        self.column = column
        self.index = index
        self.time = time
        self.value = value


class DataWarning(UserWarning):
    """Data that can be used but look wrong (most often a unit or sign mislabelled)."""


@dataclass(frozen=True)
class CheckOptions:
    """Limits of the validation; defaults fit test-cell crankings such as the thesis's."""

    sampling_tolerance: float | None = 0.01
    """Largest allowed deviation of a sampling interval from the median interval, as a fraction
    of the median (1 %); ``None`` accepts non-uniform sampling."""
    min_samples: int = 10
    """Fewest samples a record may have (the thesis's slowest crankings: 5 Hz for a few s)."""
    min_duration: float = 0.1
    """Shortest record [s]; a cranking lasts from a few tenths of a second to several seconds."""
    plausibility: bool = True
    """Issue :class:`DataWarning` for implausible units and signs."""


def _identity(x: float) -> float:
    return x


@dataclass(frozen=True)
class ColumnSource:
    """How a record field appeared in its file, so that messages speak the file's language.

    ``unit`` is the canonical unit name (``"rpm"``, ``"rad/s"``, ``"degC"``, ``"K"``, ``"A"`` ...);
    ``from_si`` converts an SI value back to the file's unit for the message.
    """

    label: str
    unit: str
    from_si: Callable[[float], float] = _identity


def num(x: float) -> str:
    """A number as messages print it: 7 significant digits, enough to find it in a file."""
    return f"{float(x):.7g}"


def format_location(
    file: str,
    column: str | None = None,
    index: int | None = None,
    time: float | None = None,
    line: int | None = None,
) -> str:
    """``"run.csv: column 'I [A]', sample 12 (t = 0.0024 s, line 17)"`` — the common prefix of
    every message, so that all errors read the same way."""
    parts = []
    if column is not None:
        parts.append(f"column {column!r}")
    if index is not None:
        detail = [] if time is None else [f"t = {num(time)} s"]
        if line is not None:
            detail.append(f"line {line}")
        parts.append(f"sample {index}" + (f" ({', '.join(detail)})" if detail else ""))
    return f"{file}: {', '.join(parts)}" if parts else file


# Plausibility bands. A unit warning needs the value to be implausible as labelled *and*
# plausible in the other unit, so that an odd but genuine record (a seized engine at 0 rpm, a hot
# block) does not warn.
_CRANK_BAND_RPM = (50.0, 400.0)  # HD diesel cranking, −25 … +35 °C (MODEL.md §4)
_SPEED_OK_RPM = (30.0, 600.0)  # anything a cranking phase could show, as labelled
_TEMP_OK_C = (-60.0, 150.0)  # test cell to hot starter brushes
_VOLT_OK = (0.7, 1.3)  # resting voltage / nominal voltage (deep discharge … charging)
_MIN_CRANK_CURRENT = 50.0  # [A]; below this the record has no cranking phase to judge


class _Context:
    """Everything a check needs to word its message: file name, labels, line numbers."""

    def __init__(
        self,
        record: CrankingRecord,
        file: str | None,
        columns: Mapping[str, ColumnSource] | None,
        lines: Sequence[int] | None,
    ) -> None:
        self.record = record
        self.file = file or record.meta.source or "<record>"
        self.lines = lines
        given = dict(columns or {})
        self.columns: dict[str, ColumnSource] = {}
        for name in (*record.present_fields, *record.channels):
            default = ColumnSource(
                f"{'time' if name == 't' else name} [{record.unit(name)}]", record.unit(name)
            )
            self.columns[name] = given.get(name, default)

    def values(self, name: str) -> np.ndarray:
        rec = self.record
        return getattr(rec, name) if name in CORE_FIELDS else rec.channels[name]

    def at(self, name: str, index: int) -> str:
        line = None if self.lines is None else self.lines[index]
        return format_location(
            self.file, self.columns[name].label, index, float(self.record.t[index]), line
        )

    def span(self, mask: np.ndarray) -> str:
        idx = np.flatnonzero(mask)
        t = self.record.t
        return (
            f"{idx.size} cranking samples {idx[0]}…{idx[-1]} "
            f"(t = {num(t[idx[0]])} … {num(t[idx[-1]])} s)"
        )

    def fail(self, name: str, index: int, problem: str, value: float) -> DataError:
        return DataError(
            f"{self.at(name, index)}: {problem}",
            file=self.file,
            column=self.columns[name].label,
            index=index,
            time=float(self.record.t[index]),
            value=value,
        )


def validate_record(
    record: CrankingRecord,
    options: CheckOptions | None = None,
    *,
    file: str | None = None,
    columns: Mapping[str, ColumnSource] | None = None,
    lines: Sequence[int] | None = None,
) -> None:
    """Raise :class:`DataError` for unusable data and warn (:class:`DataWarning`) for suspicious
    units; return ``None`` when the record is fit for estimation.

    ``file``, ``columns`` (field → how it was labelled in the file) and ``lines`` (sample → file
    line) only shape the messages; the loaders pass them, a caller checking an in-memory record
    need not. Checks run in order: size, finiteness, time order and duplicates, sampling
    regularity, duration, then the plausibility warnings.
    """
    opts = options or CheckOptions()
    ctx = _Context(record, file, columns, lines)
    n = len(record)
    if n == 0:
        raise DataError(f"{ctx.file}: no data rows (0 samples)", file=ctx.file, value=0)
    if n < opts.min_samples:
        raise DataError(
            f"{ctx.file}: record too short: {n} samples, at least {opts.min_samples} needed",
            file=ctx.file,
            value=n,
        )
    for name in ctx.columns:
        _check_finite(ctx, name)
    _check_time(ctx)
    if opts.sampling_tolerance is not None:
        _check_sampling(ctx, opts.sampling_tolerance)
    if record.duration < opts.min_duration:
        col = ctx.columns["t"]
        factor = _TIME_UNITS.get(col.unit)
        likely = (
            _likely_unit(record.duration, (opts.min_duration, 600.0), factor, _TIME_UNITS)
            if factor
            else ""
        )
        raise DataError(
            f"{ctx.file}: column {col.label!r}: record too short: duration "
            f"{num(record.duration)} s (t = {num(record.t[0])} … {num(record.t[-1])} s), "
            f"at least {num(opts.min_duration)} s needed{likely}",
            file=ctx.file,
            column=col.label,
            value=record.duration,
        )
    if opts.plausibility:
        _warn_sample_rate(ctx)
        _warn_units(ctx)


def _check_finite(ctx: _Context, name: str) -> None:
    v = ctx.values(name)
    bad = ~np.isfinite(v)
    if bad.any():
        k = int(np.argmax(bad))
        value = ctx.columns[name].from_si(float(v[k]))
        raise ctx.fail(
            name,
            k,
            f"value {num(value)} is not finite ({int(bad.sum())} non-finite sample(s) in this "
            "column)",
            value,
        )


def _check_time(ctx: _Context) -> None:
    t = ctx.record.t
    dt = np.diff(t)
    bad = dt <= 0.0
    if not bad.any():
        return
    k = int(np.argmax(bad)) + 1
    col = ctx.columns["t"]
    value, prev = col.from_si(float(t[k])), col.from_si(float(t[k - 1]))
    if dt[k - 1] < 0.0:
        problem = (
            f"time not strictly increasing: value {num(value)} comes after {num(prev)} "
            f"at sample {k - 1}"
        )
    elif all(ctx.values(name)[k] == ctx.values(name)[k - 1] for name in ctx.columns):
        problem = (
            f"duplicated sample: value {num(value)} and all other columns equal sample {k - 1}"
        )
    else:
        problem = (
            f"duplicated time stamp: value {num(value)} equals sample {k - 1} "
            "(other columns differ)"
        )
    raise ctx.fail("t", k, problem, value)


def _check_sampling(ctx: _Context, tolerance: float) -> None:
    t = ctx.record.t
    dt = np.diff(t)
    median = float(np.median(dt))
    off = np.abs(dt - median) > tolerance * median
    if not off.any():
        return
    k = int(np.argmax(off)) + 1
    col = ctx.columns["t"]
    interval = col.from_si(float(t[k])) - col.from_si(float(t[k - 1]))
    med_file = col.from_si(float(t[0]) + median) - col.from_si(float(t[0]))
    raise ctx.fail(
        "t",
        k,
        f"irregular sampling: interval {num(interval)} {col.unit} from sample {k - 1} is "
        f"{abs(dt[k - 1] / median - 1.0):.0%} off the median interval {num(med_file)} "
        f"{col.unit} (tolerance {tolerance:.0%}; {int(off.sum())} such interval(s))",
        interval,
    )


def _warn(message: str) -> None:
    warnings.warn(DataWarning(message), stacklevel=2)


def _warn_sample_rate(ctx: _Context) -> None:
    fs = ctx.record.meta.fs
    measured = ctx.record.sample_rate
    if fs is not None and abs(measured / fs - 1.0) > 0.01:
        _warn(
            f"{ctx.file}: metadata fs = {num(fs)} Hz but column {ctx.columns['t'].label!r} gives "
            f"{num(measured)} Hz (median interval {num(1.0 / measured)} s)"
        )


def _cranking_mask(current: np.ndarray) -> np.ndarray | None:
    """Samples that carry cranking current: |I| at least a quarter of its 99th percentile.

    ``None`` when the record has no current worth the name (idle only), so the checks that
    need the cranking phase stay silent instead of judging noise.
    """
    a = np.abs(current)
    high = float(np.quantile(a, 0.99))
    if high < _MIN_CRANK_CURRENT:
        return None
    return a >= 0.25 * high


_CRANK_PEAK_CURRENT = (100.0, 5000.0)
"""[A] the inrush of a heavy-duty starter (thesis Fig. 2.4: about 1500 A at -20 °C)."""
_CRANK_SECONDS = (0.1, 30.0)
"""[s] how long a cranking's current flows: tenths of a second warm, seconds in the cold."""
_LONGEST_CRANK = 100.0
"""[s] longer cranking current is no crank (a starter would burn out first)."""
_ORDERS = 10.0
"""A record this many times outside a scale is refused (inside it merely odd: no error)."""
_CURRENT_UNITS = {"A": 1.0, "mA": 1e-3, "kA": 1e3}
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "minutes": 60.0}


def _likely_unit(value_si: float, band: tuple[float, float], factor: float, units: dict) -> str:
    """The unit whose reading of the file's numbers would put ``value_si`` (read with the
    labelled unit's ``factor`` to SI) inside ``band``, as " (the values look like ms)"."""
    for name, to_si in units.items():
        if to_si != factor and _inside(value_si / factor * to_si, band):
            return f"; the values look like {name}: fix the column's unit"
    return ""


def _check_magnitudes(ctx: _Context) -> None:
    """Refuse a record whose current or crank duration is orders of magnitude outside any
    cranking (current in mA labelled A, time in ms labelled s): the fit would end at its
    bounds or simulate a 1208 s crank.  The message names the column and the likely unit."""
    rec = ctx.record
    if rec.I is None:
        return
    peak = float(np.quantile(np.abs(rec.I), 0.999))
    col = ctx.columns["I"]
    factor = _CURRENT_UNITS.get(col.unit)
    lo, hi = _CRANK_PEAK_CURRENT
    likely = _likely_unit(peak, _CRANK_PEAK_CURRENT, factor, _CURRENT_UNITS) if factor else ""
    # Too low only with a unit that explains it: a record without cranking current (0 A) is
    # "no cranking found" for the window isolation to say.
    if factor is not None and ((peak < lo / _ORDERS and likely) or peak > hi * _ORDERS):
        raise DataError(
            f"{ctx.file}: column {col.label!r}: peak current {num(col.from_si(peak))} {col.unit} "
            f"({num(peak)} A) is orders of magnitude off a cranking's {lo:g}–{hi:g} A{likely}",
            file=ctx.file,
            column=col.label,
            value=col.from_si(peak),
        )
    mask = _cranking_mask(rec.I)
    if mask is None:
        return
    idx = np.flatnonzero(mask)
    crank = float(rec.t[idx[-1]] - rec.t[idx[0]])
    col = ctx.columns["t"]
    factor = _TIME_UNITS.get(col.unit)
    lo, hi = _CRANK_SECONDS
    if factor is not None and crank > _LONGEST_CRANK:
        raise DataError(
            f"{ctx.file}: column {col.label!r}: the cranking current flows for "
            f"{num(col.from_si(rec.t[idx[-1]]) - col.from_si(rec.t[idx[0]]))} {col.unit} "
            f"({ctx.span(mask)}), longer than any crank ({lo:g}–{hi:g} s; a starter's duty "
            f"limit is about {hi:g} s)" + _likely_unit(crank, _CRANK_SECONDS, factor, _TIME_UNITS),
            file=ctx.file,
            column=col.label,
            value=crank,
        )


def _warn_units(ctx: _Context) -> None:
    rec = ctx.record
    _check_magnitudes(ctx)
    # The cranking samples are those that carry cranking current; without a current nothing
    # tells cranking from the running engine after a start, so the speed is not judged.
    mask = None if rec.I is None else _cranking_mask(rec.I)
    if mask is not None:
        _warn_current_sign(ctx, mask)
        _check_speed_unit(ctx, mask)
    elif rec.I is None and np.any(rec.omega):
        _check_speed_unit(ctx, _speed_only_cranking(rec))
    if rec.U_b is not None:
        _warn_voltage(ctx)
    for name, unit in rec.channel_units.items():
        if unit == "K":
            _warn_temperature(ctx, name)
    _warn_meta_temperature(ctx)


_SPEED_ONLY_CRANK_S = 0.5
"""[s] of a speed-only record from the speed's onset judged as its cranking phase."""


def _speed_only_cranking(rec: CrankingRecord) -> np.ndarray:
    """The samples of a speed-only record (an on-board log) that stand in for its cranking
    phase: the first ``_SPEED_ONLY_CRANK_S`` from the speed's onset (above 5 % of its 99th
    percentile).  A crank comes first and lasts at least that long (a diagnosis needs 0.3 s).
    After an ignition the engine runs 4-6 times faster than it cranked, so a share of the
    top speed does not find the crank: the samples above a quarter of the 99th percentile,
    as this was judged before, were the run-up's alone on the on-board campaign's -25 °C
    logs (1.1 s at 144 rpm, then 0.4 s up to 740 rpm: "734 rpm ... the values look like
    rpm", refused)."""
    speed = np.abs(rec.omega)
    turning = speed >= 0.05 * float(np.quantile(speed, 0.99))
    t_on = float(rec.t[int(np.argmax(turning))])
    return turning & (rec.t <= t_on + _SPEED_ONLY_CRANK_S)


def require_signals(
    record: CrankingRecord, names: Sequence[str], purpose: str, *, file: str | None = None
) -> None:
    """Raise :class:`DataError` when ``record`` lacks a core field or channel that ``purpose``
    needs: one line naming the file, the signal and who needs it ("…: no battery current (I)
    in the record; the battery stage needs battery current (I) and battery voltage (U_b)")."""
    missing = [name for name in names if not record.has(name)]
    if not missing:
        return
    where = file or record.meta.source or "<record>"
    needed = " and ".join(f"{SIGNAL_WORDS.get(n, n)} ({n})" for n in names)
    first = missing[0]
    raise DataError(
        f"{where}: no {SIGNAL_WORDS.get(first, first)} ({first}) in the record; "
        f"{purpose} needs {needed}",
        file=where,
        column=first,
    )


SIGNAL_WORDS = {
    "t": "time",
    "I": "battery current",
    "U_b": "battery voltage",
    "omega": "engine speed",
    **{name: words for name, (_unit, words) in KNOWN_CHANNELS.items()},
}
"""How messages name the signals a computation may need."""


_NEGATIVE_CRANK_REFUSED = 0.9
"""Share of the cranking samples with negative current beyond which the record is refused
(a cranking discharges the battery throughout: the clamp was the wrong way round); between
half and this a warning."""


def _warn_current_sign(ctx: _Context, mask: np.ndarray) -> None:
    current = ctx.record.I[mask]
    negative = float(np.mean(current < 0.0))
    if negative > 0.5:
        col = ctx.columns["I"]
        message = (
            f"{ctx.file}: column {col.label!r}: current is negative in {negative:.0%} of the "
            f"{ctx.span(mask)}, median {num(col.from_si(float(np.median(current))))} {col.unit}; "
            "the package expects discharge-positive current (out of the battery): negate the "
            "column or check the clamp direction"
        )
        if negative > _NEGATIVE_CRANK_REFUSED:
            raise DataError(message, file=ctx.file, column=col.label, value=negative)
        _warn(message)


def _inside(x: float, band: tuple[float, float]) -> bool:
    return band[0] <= x <= band[1]


def _check_speed_unit(ctx: _Context, mask: np.ndarray) -> None:
    col = ctx.columns["omega"]
    if col.unit not in ("rpm", "rad/s"):
        return
    median_si = float(np.median(np.abs(ctx.record.omega[mask])))
    in_file = col.from_si(median_si)
    as_labelled = median_si * RPM_PER_RAD_S
    other = "rad/s" if col.unit == "rpm" else "rpm"
    as_other = in_file * RPM_PER_RAD_S if other == "rad/s" else in_file
    if as_labelled > _SPEED_OK_RPM[1] * _ORDERS:
        # No diesel turns at this speed (it is not rad/s read as rpm either): a scaled column.
        raise DataError(
            f"{ctx.file}: column {col.label!r}: median speed {num(in_file)} {col.unit}"
            f"{'' if col.unit == 'rpm' else f' ({as_labelled:.0f} rpm)'} over the "
            f"{ctx.span(mask)} is orders of magnitude off a "
            f"cranking's {_CRANK_BAND_RPM[0]:.0f}–{_CRANK_BAND_RPM[1]:.0f} rpm: fix the "
            "column's unit or scale",
            file=ctx.file,
            column=col.label,
            value=in_file,
        )
    if not _inside(as_labelled, _SPEED_OK_RPM) and _inside(as_other, _CRANK_BAND_RPM):
        # An error, not a warning: a fit of a speed off by 9.55 gives confident nonsense
        # (a new battery diagnosed at 4.5 times its resistance).
        in_rpm = f" ({as_labelled:.0f} rpm)" if col.unit == "rad/s" else ""
        raise DataError(
            f"{ctx.file}: column {col.label!r}: median speed {num(in_file)} {col.unit}{in_rpm} "
            f"over the {ctx.span(mask)} is implausible for a cranking; read as "
            f"{other} it would be {as_other:.0f} rpm, inside the "
            f"{_CRANK_BAND_RPM[0]:.0f}–{_CRANK_BAND_RPM[1]:.0f} rpm cranking band: "
            f"the values look like {other}: fix the column's unit",
            file=ctx.file,
            column=col.label,
            value=in_file,
        )


_STANDARD_VOLTAGES = (12.0, 24.0, 48.0)


_VOLTAGE_UNITS = {"V": 1.0, "mV": 1e-3, "kV": 1e3}


def _check_voltage_magnitude(ctx: _Context) -> None:
    """Refuse a battery voltage that is not positive or orders of magnitude off the nominal
    (metadata U_nom, else the nearest of 12/24/48 V): millivolts labelled V made the battery
    stage fit U_b to -1465 %.  Inside a factor ``_ORDERS`` of the nominal band it is a
    warning (``_warn_voltage``)."""
    col = ctx.columns["U_b"]
    rest = float(np.quantile(ctx.record.U_b, 0.95))
    if rest <= 0.0:
        raise DataError(
            f"{ctx.file}: column {col.label!r}: the battery voltage is not positive (95th "
            f"percentile {num(col.from_si(rest))} {col.unit} of all {len(ctx.record)} samples): "
            "swapped leads or another signal; the package expects the battery's terminal "
            "voltage (> 0)",
            file=ctx.file,
            column=col.label,
            value=col.from_si(rest),
        )
    u_nom = ctx.record.meta.U_nom
    ref = u_nom or min(_STANDARD_VOLTAGES, key=lambda v: abs(np.log(rest / v)))
    if _VOLT_OK[0] * ref / _ORDERS <= rest <= _VOLT_OK[1] * ref * _ORDERS:
        return
    factor = _VOLTAGE_UNITS.get(col.unit)
    likely = ""
    for nominal in (u_nom,) if u_nom else _STANDARD_VOLTAGES:
        band = (_VOLT_OK[0] * nominal, _VOLT_OK[1] * nominal)
        likely = likely or (_likely_unit(rest, band, factor, _VOLTAGE_UNITS) if factor else "")
    said = "the nominal {0:g} V of metadata U_nom" if u_nom else "a {0:g} V battery's voltage"
    raise DataError(
        f"{ctx.file}: column {col.label!r}: resting voltage {num(col.from_si(rest))} "
        f"{col.unit} (95th percentile of all {len(ctx.record)} samples) is orders of "
        f"magnitude off {said.format(ref)}{likely}",
        file=ctx.file,
        column=col.label,
        value=col.from_si(rest),
    )


def _warn_voltage(ctx: _Context) -> None:
    _check_voltage_magnitude(ctx)
    u_nom = ctx.record.meta.U_nom
    if u_nom is None:
        return
    rest = float(np.quantile(ctx.record.U_b, 0.95))
    if _inside(rest / u_nom, _VOLT_OK):
        return
    col = ctx.columns["U_b"]
    hint = ""
    if _inside(rest / 1000.0 / u_nom, _VOLT_OK):
        hint = "; it looks like millivolts"
    else:
        for system in _STANDARD_VOLTAGES:
            if system != u_nom and _inside(rest / system, _VOLT_OK):
                hint = f"; it looks like a {system:g} V system"
                break
    _warn(
        f"{ctx.file}: column {col.label!r}: resting voltage {num(col.from_si(rest))} {col.unit} "
        f"(95th percentile of all {len(ctx.record)} samples) does not fit the nominal "
        f"{num(u_nom)} V of metadata U_nom{hint}"
    )


def _warn_temperature(ctx: _Context, name: str) -> None:
    col = ctx.columns[name]
    if col.unit not in ("degC", "K"):
        return
    median_k = float(np.median(ctx.record.channels[name]))
    in_file = col.from_si(median_k)
    as_labelled = median_k - T_ZERO_CELSIUS
    other, as_other = ("K", in_file - T_ZERO_CELSIUS) if col.unit == "degC" else ("°C", in_file)
    if not _inside(as_labelled, _TEMP_OK_C) and _inside(as_other, _TEMP_OK_C):
        shown = "°C" if col.unit == "degC" else f"K ({num(as_labelled)} °C)"
        _warn(
            f"{ctx.file}: column {col.label!r}: median {num(in_file)} {shown} over all "
            f"{len(ctx.record)} samples is implausible; read as {other} it would be "
            f"{num(as_other)} °C: check the unit"
        )


_T_AMB_SIMULATED = (SPECS["Battery"].by_name["T_amb"].lo, SPECS["Battery"].by_name["T_amb"].hi)
"""[K] the ambient temperatures the FMUs take (Battery and Engine declare the same range)."""


def _warn_meta_temperature(ctx: _Context) -> None:
    """Warn of an implausible metadata T_amb; refuse one no FMU can take (a kelvin value in a
    °C field is 526 K): the run would otherwise fail inside the battery FMU, naming neither
    the record nor its metadata line."""
    t_amb = ctx.record.meta.T_amb
    if t_amb is None or _inside(t_amb - T_ZERO_CELSIUS, _TEMP_OK_C):
        return
    if _inside(t_amb - 2 * T_ZERO_CELSIUS, _TEMP_OK_C):
        hint = "; it looks like a kelvin value given as °C"
    elif _inside(t_amb, _TEMP_OK_C):
        hint = "; it looks like a °C value given as K"
    else:
        hint = ""
    said = f"{ctx.file}: metadata T_amb = {num(t_amb)} K ({num(t_amb - T_ZERO_CELSIUS)} °C)"
    low, high = _T_AMB_SIMULATED
    if not low <= t_amb <= high:
        raise DataError(
            f"{said} is outside the {num(low)} … {num(high)} K the model simulates{hint}",
            file=ctx.file,
            column="T_amb",
            value=t_amb,
        )
    _warn(f"{said} is implausible{hint}")
