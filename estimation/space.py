"""The free parameters of a fit: names, bounds, scaling, and the map to a full parameter set.

The optimiser works on a scaled vector ``u`` in which every free parameter moves by O(1):
``u = log10(value)`` for a parameter that spans decades (resistances, time constants, friction
constants), else ``u = value/|start|``.  Bounds come from the FMU's min/max
(``fmus.spec.SPECS``) narrowed to physically sensible ranges (``SENSIBLE``), widened where
needed so that the start value lies inside, so that ``--start thesis`` (Tables 4.2/4.4, partly
in other units) is a legal start.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from fmus.parameters import ParameterError, ParameterSet, merge, physical_defaults
from fmus.spec import SPECS

# (lower, upper, log) for the parameters that are fitted by default (MODEL.md §1.5, §2.3, §3.6).
SENSIBLE: dict[str, tuple[float, float, bool]] = {
    "Battery.K_E": (1e-5, 0.05, True),
    "Battery.A_0": (-0.9, 50.0, False),
    "Battery.tau_1": (0.1, 1e4, True),
    "Battery.R_10": (1e-5, 1.0, True),
    "Battery.R_00": (1e-5, 0.5, True),
    "Battery.SOC_0": (0.02, 1.0, False),
    "Battery.C_0": (1e4, 1e8, True),
    "Battery.E_m0": (20.0, 30.0, False),
    "Battery.I_k0": (1.0, 1e5, True),
    "Battery.A_k": (-5.0, 0.99, False),
    "Battery.w_E": (0.0, 1.0, False),
    "Battery.R_1f": (0.0, 0.05, False),
    "Battery.gamma_k": (0.0, 4.0, False),
    "StarterMotor1.kappa_em": (1e-5, 1.0, True),
    "StarterMotor1.R_em": (1e-4, 1.0, True),
    "StarterMotor1.L_em": (1e-7, 1e-2, True),
    "StarterMotor2.kappa_em": (1e-6, 0.1, True),
    "StarterMotor2.R_em": (1e-4, 1.0, True),
    "StarterMotor2.T_fric_em": (0.0, 50.0, False),
    "Engine1.J_e": (0.5, 50.0, True),
    "Engine2.J": (0.5, 50.0, True),
    "Engine1.C_r": (-2.0, 5.0, False),
    "Engine2.C_r": (-2.0, 5.0, False),
}
"""Physically sensible (lower, upper, log10-scaled) per "FMU.name"; the friction constants of
(3.41)/(3.43) not listed here get [default/100, default·100] on a log scale around their
physical default (MODEL.md §3.6), widened by a decade beyond a start value outside it."""

UNITS: dict[str, float] = {"Battery.R_1f": 1e-3, "Battery.A_k": 1.0, "Battery.gamma_k": 1.0}
"""Scale ``FreeParameter.unit`` of a linear parameter whose start says nothing about the
size of a change: the RC branch's floor (B8′) starts at 0 Ohm, the thesis structure, and
moves by milliohms; (B12)'s A_k and (B12′)'s gamma_k start at 0 (no SOC law) and move by
O(1) within [−5, 0.99] and [0, 4].  Without a unit a start of 0 scales by 1e-12: the fits'
difference step of 1e-4 in u moved A_k by 1e-16 and every fit left it where it started
(issue 20, round 12)."""

DECADES = 2.0
"""Half-width in decades of the default log range of a positive parameter not in SENSIBLE."""


@dataclass(frozen=True)
class FreeParameter:
    """One parameter the optimiser may move: ``fmu.name`` within [lower, upper]."""

    fmu: str
    name: str
    lower: float
    upper: float
    log: bool
    unit: float | None = None
    """Scale of a linear parameter, u = value/unit (default: |start|).  Needed where the start
    says nothing about the size of a change: a switch-on instant 0.35 s into a record moves by
    fractions of a millisecond."""

    @property
    def key(self) -> str:
        return f"{self.fmu}.{self.name}"


def split_key(key: str) -> tuple[str, str]:
    """'Battery.K_E' -> ('Battery', 'K_E'), with a clear error naming the key otherwise."""
    fmu, dot, name = key.partition(".")
    if not dot or not name:
        raise ParameterError(f"free parameter {key!r}: expected FMU.name, e.g. Battery.K_E")
    return fmu, name


def free_parameter(key: str, start: float) -> FreeParameter:
    """The free parameter ``key`` with bounds from SENSIBLE (or the default rule) and the spec.

    Raises ParameterError naming the key when it is not a tunable Real parameter of an FMU.
    """
    fmu, name = split_key(key)
    spec = SPECS.get(fmu)
    if spec is None:
        raise ParameterError(f"free parameter {key!r}: unknown FMU {fmu!r}")
    var = spec.by_name.get(name)
    if var is None or var.kind != "parameter" or var.type != "Real":
        raise ParameterError(f"free parameter {key!r}: {fmu} has no Real parameter {name!r}")
    if not var.tunable and name not in ("SOC_0", "C_0", "E_m0"):
        raise ParameterError(f"free parameter {key!r} is structural, not a fit parameter")
    centre = _physical_default(fmu, name)
    if key in SENSIBLE:
        lower, upper, log = SENSIBLE[key]
    elif centre is not None and centre > 0 and start > 0:
        # around the physical value, not the start: a start far off (the thesis preset's
        # friction constants, 10^-5 of the physical ones) must not exclude the physical range
        lower, upper, log = centre / 10**DECADES, centre * 10**DECADES, True
    elif start > 0:
        lower, upper, log = start / 10**DECADES, start * 10**DECADES, True
    else:
        span = max(abs(start), 1.0)
        lower, upper, log = start - 10 * span, start + 10 * span, False
    if var.lo is not None:
        lower = max(lower, var.lo)
    if var.hi is not None:
        upper = min(upper, var.hi)
    if log:
        # A start outside the sensible range (the thesis preset) widens it by one decade.
        lower = min(lower, start / 10.0) if start > 0 else lower
        upper = max(upper, start * 10.0)
    else:
        lower, upper = min(lower, start), max(upper, start)
    if log and lower <= 0:
        lower = upper * 1e-8
    return FreeParameter(fmu, name, float(lower), float(upper), log, UNITS.get(key))


@functools.cache
def _physical_default(fmu: str, name: str) -> float | None:
    """The physical default of ``fmu.name`` (MODEL.md), None if it has none."""
    value = physical_defaults().get(fmu, {}).get(name)
    return float(value) if isinstance(value, (int, float)) else None


class ParameterSpace:
    """Free parameters over a fixed base set: scaled vector <-> complete ``ParameterSet``."""

    def __init__(self, free: Iterable[FreeParameter], base: ParameterSet) -> None:
        self.free = tuple(free)
        keys = [p.key for p in self.free]
        duplicates = sorted({k for k in keys if keys.count(k) > 1})
        if duplicates:
            raise ParameterError(f"free parameter(s) given twice: {', '.join(duplicates)}")
        self.base = merge(base)
        self.start = np.array([float(self.base[p.fmu][p.name]) for p in self.free])
        self._unit = np.array(
            [1.0 if p.log else (p.unit or max(abs(s), 1e-12)) for p, s in self._pairs()]
        )

    @classmethod
    def from_keys(cls, keys: Iterable[str], base: ParameterSet) -> ParameterSpace:
        """Free parameters named "FMU.name", started at (and bounded around) ``base``'s values."""
        free = []
        for key in keys:
            fmu, name = split_key(key)
            if fmu not in base or name not in base[fmu]:
                raise ParameterError(f"free parameter {key!r}: not in the model's parameter set")
            free.append(free_parameter(key, float(base[fmu][name])))
        return cls(free, base)

    def _pairs(self):
        return zip(self.free, self.start, strict=True)

    @property
    def names(self) -> list[str]:
        return [p.key for p in self.free]

    @property
    def p(self) -> int:
        return len(self.free)

    @property
    def log(self) -> np.ndarray:
        return np.array([p.log for p in self.free])

    def scale(self, values: np.ndarray | Iterable[float]) -> np.ndarray:
        """Physical values -> scaled vector u."""
        v = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, float)
        return np.where(self.log, np.log10(np.where(self.log, v, 1.0)), v / self._unit)

    def unscale(self, u: np.ndarray) -> np.ndarray:
        """Scaled vector u -> physical values."""
        u = np.asarray(u, float)
        return np.where(self.log, 10.0 ** np.where(self.log, u, 0.0), u * self._unit)

    def dvalue_du(self, u: np.ndarray) -> np.ndarray:
        """d(value)/du per parameter: turns scaled standard deviations into physical ones."""
        return np.where(self.log, math.log(10.0) * self.unscale(u), self._unit)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds in the scaled space."""
        lo = self.scale([p.lower for p in self.free])
        hi = self.scale([p.upper for p in self.free])
        return lo, hi

    def x0(self) -> np.ndarray:
        """The start (base) values in the scaled space, clipped into the bounds."""
        lo, hi = self.bounds
        return np.clip(self.scale(self.start), lo, hi)

    def values(self, u: np.ndarray) -> dict[str, float]:
        return dict(zip(self.names, self.unscale(u).tolist(), strict=True))

    def to_parameters(self, u: np.ndarray) -> ParameterSet:
        """The base set with the free parameters at the scaled point ``u``."""
        out = merge(self.base)
        for p, v in zip(self.free, self.unscale(u).tolist(), strict=True):
            out[p.fmu][p.name] = v
        return out

    def with_base(self, base: ParameterSet) -> ParameterSpace:
        """Same free parameters and bounds over another base (another record's operating point)."""
        space = ParameterSpace.__new__(ParameterSpace)
        space.free, space.base = self.free, merge(base)
        space.start, space._unit = self.start, self._unit
        return space

    def subset(self, keys: Iterable[str]) -> ParameterSpace:
        """Only the free parameters ``keys`` (others fixed at the base): for fix-and-refit."""
        keep = set(keys)
        space = ParameterSpace.__new__(ParameterSpace)
        mask = [p.key in keep for p in self.free]
        space.free = tuple(p for p, m in zip(self.free, mask, strict=True) if m)
        space.base = merge(self.base)
        space.start = self.start[mask]
        space._unit = self._unit[mask]
        return space

    def describe(self) -> list[dict[str, object]]:
        return [
            {
                "name": p.key,
                "lower": p.lower,
                "upper": p.upper,
                "scale": "log10" if p.log else "linear",
            }
            for p in self.free
        ]


def start_values(space: ParameterSpace) -> Mapping[str, float]:
    return dict(zip(space.names, space.start.tolist(), strict=True))
