"""What the data can and cannot determine: verdicts from the scaled Jacobian at the estimate.

A parameter is *undetermined* when it sits at a bound, when its whole effect on the output is
below the noise (changing it by 100 % moves the simulated signal by less than the residuals'
RMS s: then only the noise model "determines" it, and any systematic error of a few mV — a
sensor offset — moves it freely; this is K_E from a crank at SOC_0 = 1, where the EMF term
K_E·T·(1 − SOC) changes by millivolts), when its relative standard deviation
exceeds ``rel_std_max`` (100 %), when it lies in a direction the Jacobian does not see (a zero
singular value: infinite variance), or when it is correlated beyond ``corr_max`` (0.95) with
another parameter.  For each such correlated pair the data usually do determine a
combination: in log space the best-determined one is ln a + k·ln b with k = −cov_ab/var_b,
reported when it is a ratio (k ≈ −1, e.g. R_10/tau_1 from a crank much shorter than tau_1) or a
product (k ≈ 1), with its value and relative standard deviation (other pairs, such as R_00 and
A_0 at one SOC, are listed as high correlations only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .space import ParameterSpace


@dataclass
class Verdict:
    """The identifiability report of one fit (estimates.json ``identifiability``)."""

    undetermined: dict[str, list[str]]
    """name -> reasons"""
    combinations: list[dict[str, Any]] = field(default_factory=list)
    singular_values: list[float] = field(default_factory=list)
    high_correlations: list[tuple[str, str, float]] = field(default_factory=list)
    rel_std: dict[str, float | None] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "undetermined": sorted(self.undetermined),
            "reasons": self.undetermined,
            "combinations": self.combinations,
            "singular_values": self.singular_values,
            "high_correlations": [list(c) for c in self.high_correlations],
            "rel_std": self.rel_std,
        }


def _exponent(k: float) -> float | None:
    """-1 (a ratio) or +1 (a product) when k is near one of them, else None (no simple law)."""
    for whole in (-1.0, 1.0):
        if abs(k - whole) < 0.2:
            return whole
    return None


def combination(names: list[str], x: np.ndarray, i: int, j: int, k: float, var: float) -> dict:
    """The ratio (k = −1) or product (k = 1) of parameters i and j with its relative std;
    a ratio is written with the names in alphabetical order (R_10/tau_1, not tau_1/R_10)."""
    a, b = sorted((i, j), key=lambda n: names[n].lower())
    if k < 0:
        expression, value = f"{names[a]}/{names[b]}", x[a] / x[b]
    else:
        expression, value = f"{names[a]}*{names[b]}", x[a] * x[b]
    return {
        "expression": expression,
        "value": float(value),
        "rel_std": float(math.sqrt(max(var, 0.0))),
    }


def log_covariance(space: ParameterSpace, u: np.ndarray, cov_u: np.ndarray) -> np.ndarray:
    """Covariance of ln(value) (NaN rows for non-positive values)."""
    x = space.unscale(u)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(x > 0, space.dvalue_du(u) / x, np.nan)
    return cov_u * np.outer(d, d)


def assess(
    space: ParameterSpace,
    u: np.ndarray,
    cov_u: np.ndarray,
    corr: np.ndarray,
    at_bound: np.ndarray,
    singular_values: np.ndarray,
    effect: np.ndarray,
    noise: float,
    rel_std_max: float = 1.0,
    corr_max: float = 0.95,
    null: np.ndarray | None = None,
    cov_informative: np.ndarray | None = None,
) -> Verdict:
    """The verdicts for a fit at ``u``; ``effect`` is the RMS change of the residuals per
    100 % change of each parameter, ``noise`` the residuals' RMS s = √(SSR/(N − p))."""
    names = space.names
    x = space.unscale(u)
    d = space.dvalue_du(u)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.sqrt(np.diag(cov_u)) * np.abs(d) / np.abs(x)
    reasons: dict[str, list[str]] = {}

    def flag(i: int, why: str) -> None:
        reasons.setdefault(names[i], []).append(why)

    for i in range(len(names)):
        if at_bound[i]:
            flag(i, "at a bound")
        if effect[i] < noise:
            flag(i, f"effect of a 100 % change ({effect[i]:.3g}) below the noise ({noise:.3g})")
        if not math.isfinite(rel[i]):
            flag(i, "not seen by the data (zero singular value)")
        elif rel[i] > rel_std_max:
            flag(i, f"relative std {100 * rel[i]:.0f} % > {100 * rel_std_max:.0f} %")
    pairs = []
    L = log_covariance(space, u, cov_u)
    combos = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            c = corr[i, j]
            if not (math.isfinite(c) and abs(c) > corr_max):
                continue
            pairs.append((names[i], names[j], round(float(c), 4)))
            flag(i, f"|corr| {abs(c):.3f} with {names[j]}")
            flag(j, f"|corr| {abs(c):.3f} with {names[i]}")
            if at_bound[i] or at_bound[j] or not np.all(np.isfinite(L[np.ix_([i, j], [i, j])])):
                continue  # a pair pinned at bounds (a degenerate corner) determines nothing
            k = _exponent(-L[i, j] / L[j, j])
            if k is None:
                continue
            var = L[i, i] + L[j, j] + 2 * k * L[i, j]
            combos.append(combination(names, x, i, j, k, var))
    if null is not None and cov_informative is not None:
        # Exactly degenerate pairs: a direction the data do not see that moves two parameters
        # only.  Same-sign loadings in ln space leave their ratio unchanged: that is determined.
        Li = log_covariance(space, u, cov_informative)
        with np.errstate(divide="ignore", invalid="ignore"):
            to_log = np.where(x > 0, d / x, np.nan)
        for v in null:
            w = v * to_log
            if not np.all(np.isfinite(w)):
                continue
            loud = np.flatnonzero(np.abs(w) > 0.1 * np.max(np.abs(w)))
            if loud.size != 2:
                continue
            i, j = loud
            if at_bound[i] or at_bound[j]:
                continue
            k = -1.0 if w[i] * w[j] > 0 else 1.0
            var = Li[i, i] + Li[j, j] + 2 * k * Li[i, j]
            combos.append(combination(names, x, i, j, k, var))
    return Verdict(
        undetermined=reasons,
        combinations=combos,
        singular_values=[float(s) for s in singular_values],
        high_correlations=pairs,
        rel_std={
            n: (float(r) if math.isfinite(r) else None) for n, r in zip(names, rel, strict=True)
        },
    )
