"""One measured (or synthetic) engine cranking: the data container the estimators work on.

The thesis (Andersson 2014, §2.4 and §4.1) fits its models to test-cell crankings of a Scania DL5
sampled at 5 kHz: battery current ``I``, battery voltage ``U_b`` and engine speed, plus optional
starter voltage and temperatures. This module holds such a record in the package's internal SI
convention (s, A, V, rad/s, K, Pa) so that nothing downstream has to guess units; rpm and °C exist
only at the edges (``CrankingRecord.rpm``, the file loaders in :mod:`estimation.formats`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
from dataclasses import dataclass, field

import numpy as np

from fmus.physics.units import RPM_PER_RAD_S, T_ZERO_CELSIUS

CORE_FIELDS = ("t", "I", "U_b", "omega")
"""The core channels (thesis names): time, battery current, battery voltage, speed."""

REQUIRED_FIELDS = ("t", "omega")
"""The core channels every record has.  A truck logs its engine speed but neither the battery
current nor its voltage, so ``I`` and ``U_b`` may be absent (``None``); what needs them says so
(:func:`estimation.checks.require_signals`)."""

CORE_UNITS = {"t": "s", "I": "A", "U_b": "V", "omega": "rad/s"}

KNOWN_CHANNELS = {
    "U_em": ("V", "starter motor voltage"),
    "T_amb": ("K", "ambient temperature"),
    "T_bat": ("K", "battery temperature"),
    "T_oil": ("K", "oil temperature"),
    "T_cool": ("K", "coolant temperature"),
    "T_block": ("K", "engine block temperature"),
    "T_brush": ("K", "starter motor brush temperature"),
    "T_stator": ("K", "starter motor stator temperature"),
    "p_fuel": ("Pa", "fuel pressure"),
    "SOC": ("1", "state of charge"),
    "starter_mode": ("1", "engine starter mode (J1939 SPN 1675 code)"),
}
"""Optional channels of thesis Table 4.1 (plus battery/oil/coolant temperature, fuel pressure,
the on-board starter mode) and their SI units; other channel names are allowed and carry their
unit in ``channel_units``."""

_PREFIX_UNITS = (("T_", "K"), ("U_", "V"), ("I_", "A"), ("p_", "Pa"), ("omega_", "rad/s"))

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}\Z")


def si_unit(name: str) -> str:
    """SI unit implied by a channel name (thesis symbols: ``T_*`` in K, ``U_*`` in V ...).

    Returns ``"1"`` (dimensionless or unknown) when the name implies nothing; such channels keep
    whatever unit their file gave them, recorded in ``CrankingRecord.channel_units``.
    """
    if name in CORE_UNITS:
        return CORE_UNITS[name]
    if name in KNOWN_CHANNELS:
        return KNOWN_CHANNELS[name][0]
    for prefix, unit in _PREFIX_UNITS:
        if name.startswith(prefix):
            return unit
    return "1"


@dataclass
class RecordMeta:
    """What is known about a cranking besides the samples (thesis §2.4, §4.1).

    The thesis's crankings come in *series*: each series starts from a fully charged battery at
    one controlled temperature and cranks repeatedly (*lapses*) while the SOC falls, so the
    estimators need the temperature, an SOC estimate and the position in the series.
    """

    T_amb: float | None = None
    """Ambient (test-cell) temperature [K]; the thesis sets all initial temperatures to it."""
    SOC_0: float | None = None
    """Estimated state of charge at the start of the cranking [-], 0…1 (rough in the thesis)."""
    fs: float | None = None
    """Nominal sample rate [Hz] as declared by the source (5000 Hz in the thesis)."""
    U_nom: float | None = None
    """Nominal system voltage [V] (24 V for the two 12 V truck batteries); enables the 12/24 V
    plausibility check."""
    engine: str = ""
    series: str = ""
    """Identifier of the discharge series (one full battery, several crankings)."""
    lapse: int | None = None
    """Number of the cranking within its series (1 = first, full battery)."""
    source: str = ""
    """File the record came from (set by the loaders when the file does not name one)."""
    notes: str = ""
    extra: dict[str, str] = field(default_factory=dict)
    """Further ``key: value`` metadata found in a file, kept so that round trips lose nothing."""


@dataclass(frozen=True)
class RecordSummary:
    """Headline numbers of a record, for logs and quick looks (SI fields, rpm/°C in ``str``)."""

    n: int
    t_start: float
    t_end: float
    fs: float
    I_peak: float | None
    """``None`` (and so are the other current and voltage figures) where not recorded."""
    I_mean: float | None
    U_b_min: float | None
    U_b_max: float | None
    omega_max: float
    omega_mean: float
    channels: tuple[str, ...]
    T_amb: float | None
    SOC_0: float | None

    def __str__(self) -> str:
        temp = "?" if self.T_amb is None else f"{self.T_amb - T_ZERO_CELSIUS:.1f} °C"
        soc = "?" if self.SOC_0 is None else f"{self.SOC_0:.2f}"
        extra = ", ".join(self.channels) or "none"
        current = (
            "no current"
            if self.I_peak is None
            else f"I peak {self.I_peak:.0f} A, mean {self.I_mean:.0f} A"
        )
        voltage = (
            "no voltage"
            if self.U_b_min is None
            else f"U_b {self.U_b_min:.2f} … {self.U_b_max:.2f} V"
        )
        return (
            f"{self.n} samples, t = {self.t_start:.4g} … {self.t_end:.4g} s at {self.fs:.6g} Hz; "
            f"{current}; {voltage}; "
            f"speed max {self.omega_max * RPM_PER_RAD_S:.0f} rpm, "
            f"mean {self.omega_mean * RPM_PER_RAD_S:.0f} rpm; "
            f"T_amb {temp}, SOC_0 {soc}; other channels: {extra}"
        )


def _as_vector(name: str, values: object) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"channel {name!r} must be one-dimensional, got shape {arr.shape}")
    return arr


@dataclass(eq=False)
class CrankingRecord:
    """Samples of one cranking in SI units, with metadata.

    ``I`` is discharge-positive (current out of the battery into the starter), matching the
    thesis's text and MODEL.md §6.5. ``I`` and ``U_b`` are ``None`` in a record that does not
    have them (an on-board log: engine speed and temperatures only); they are passed explicitly
    all the same, so that no record loses its current by an omitted argument. Arrays are copied
    to float64 on construction so a record never aliases a caller's buffer. Records compare by
    identity; compare arrays explicitly.
    """

    t: np.ndarray
    """Time [s]."""
    I: np.ndarray | None
    """Battery current [A], discharge positive; ``None`` if not recorded."""
    U_b: np.ndarray | None
    """Battery terminal voltage [V]; ``None`` if not recorded."""
    omega: np.ndarray
    """Engine (crankshaft) speed [rad/s]."""
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    """Optional channels by name (``U_em``, ``T_amb``, ``T_bat``, ``T_oil``, ``p_fuel`` ...)."""
    meta: RecordMeta = field(default_factory=RecordMeta)
    channel_units: dict[str, str] = field(default_factory=dict)
    """Unit of each optional channel; defaults to the SI unit its name implies (:func:`si_unit`)."""

    def __post_init__(self) -> None:
        self.t = _as_vector("t", self.t)
        self.I = None if self.I is None else _as_vector("I", self.I)
        self.U_b = None if self.U_b is None else _as_vector("U_b", self.U_b)
        self.omega = _as_vector("omega", self.omega)
        self.channels = {name: _as_vector(name, v) for name, v in self.channels.items()}
        n = self.t.size
        for name in self.present_fields[1:]:
            if getattr(self, name).size != n:
                raise ValueError(
                    f"channel {name!r} has {getattr(self, name).size} samples, t has {n}"
                )
        for name, values in self.channels.items():
            if name in CORE_FIELDS or name in ("meta", "units"):
                raise ValueError(f"channel name {name!r} is reserved")
            if not _IDENTIFIER.match(name):
                raise ValueError(
                    f"channel name {name!r} must be an identifier (letter first, then letters, "
                    "digits or _; at most 63 characters) so that it is a valid MATLAB variable"
                )
            if values.size != n:
                raise ValueError(f"channel {name!r} has {values.size} samples, t has {n}")
        unknown = set(self.channel_units) - set(self.channels)
        if unknown:
            raise ValueError(f"channel_units names channels that do not exist: {sorted(unknown)}")
        self.channel_units = {
            name: self.channel_units.get(name, si_unit(name)) for name in self.channels
        }

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def present_fields(self) -> tuple[str, ...]:
        """The core fields this record has, in :data:`CORE_FIELDS` order."""
        return tuple(name for name in CORE_FIELDS if getattr(self, name) is not None)

    def has(self, name: str) -> bool:
        """Whether the record has the core field or optional channel ``name``."""
        if name in CORE_FIELDS:
            return getattr(self, name) is not None
        return name in self.channels

    @property
    def rpm(self) -> np.ndarray:
        """Engine speed in rpm, the unit of the thesis's data and figures."""
        return self.omega * RPM_PER_RAD_S

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def sample_rate(self) -> float:
        """Sample rate [Hz] from the median sampling interval (robust to a few bad stamps)."""
        if self.t.size < 2:
            return math.nan
        return float(1.0 / np.median(np.diff(self.t)))

    def samples_digest(self) -> str:
        """SHA-256 of the core samples as loaded, in SI (time, current, voltage, speed): the
        same measured crank in other files (another name, other metadata lines, line
        endings, separators, units, CSV or .mat) has the same digest; metadata do not count."""
        h = hashlib.sha256()
        for name in CORE_FIELDS:
            values = getattr(self, name)
            h.update(b"-" if values is None else np.ascontiguousarray(values, float).tobytes())
        return h.hexdigest()

    def unit(self, name: str) -> str:
        """Unit of a core field or optional channel (SI for the core fields)."""
        return CORE_UNITS[name] if name in CORE_UNITS else self.channel_units[name]

    def _take(self, index: slice | np.ndarray, meta: RecordMeta) -> CrankingRecord:
        return CrankingRecord(
            t=self.t[index],
            I=None if self.I is None else self.I[index],
            U_b=None if self.U_b is None else self.U_b[index],
            omega=self.omega[index],
            channels={name: v[index] for name, v in self.channels.items()},
            meta=meta,
            channel_units=dict(self.channel_units),
        )

    def slice(self, t0: float | None = None, t1: float | None = None) -> CrankingRecord:
        """Samples with ``t0 <= t <= t1`` (either bound may be None); times are not re-zeroed,
        so a cut record still lines up with the original and with its metadata."""
        lo = 0 if t0 is None else int(np.searchsorted(self.t, t0, side="left"))
        hi = self.t.size if t1 is None else int(np.searchsorted(self.t, t1, side="right"))
        meta = dataclasses.replace(self.meta, extra=dict(self.meta.extra))
        return self._take(slice(lo, hi), meta)

    def decimate(self, factor: int, *, antialias: bool = True) -> CrankingRecord:
        """Keep every ``factor``-th sample, by default after a zero-phase anti-aliasing filter.

        The filter (polyphase FIR, :func:`scipy.signal.resample_poly`) keeps the compression ripple
        and the inrush honest at the lower rate; ``antialias=False`` instead picks raw samples,
        which is what a slow logger does (the thesis's 5 Hz crankings).
        """
        if factor < 1:
            raise ValueError(f"decimation factor must be >= 1, got {factor}")
        meta = dataclasses.replace(self.meta, extra=dict(self.meta.extra))
        if meta.fs is not None:
            meta.fs = meta.fs / factor
        if factor == 1:
            return self._take(slice(None), meta)
        if not antialias:
            return self._take(slice(None, None, factor), meta)
        from scipy.signal import resample_poly

        def down(x: np.ndarray) -> np.ndarray:
            return resample_poly(x, 1, factor, padtype="line")

        return CrankingRecord(
            t=self.t[::factor],
            I=None if self.I is None else down(self.I),
            U_b=None if self.U_b is None else down(self.U_b),
            omega=down(self.omega),
            channels={name: down(v) for name, v in self.channels.items()},
            meta=meta,
            channel_units=dict(self.channel_units),
        )

    def summary(self) -> RecordSummary:
        """Headline numbers (peak and mean current, voltage range, speed) of the whole record."""
        if self.t.size == 0:
            raise ValueError("an empty record has no summary")
        I, U_b = self.I, self.U_b
        return RecordSummary(
            n=len(self),
            t_start=float(self.t[0]),
            t_end=float(self.t[-1]),
            fs=self.sample_rate,
            I_peak=None if I is None else float(np.max(I)),
            I_mean=None if I is None else float(np.mean(I)),
            U_b_min=None if U_b is None else float(np.min(U_b)),
            U_b_max=None if U_b is None else float(np.max(U_b)),
            omega_max=float(np.max(self.omega)),
            omega_mean=float(np.mean(self.omega)),
            channels=tuple(self.channels),
            T_amb=self.meta.T_amb,
            SOC_0=self.meta.SOC_0,
        )
