"""Thesis (4.1)/(4.2): combine per-record estimates by inverse-variance weighting.

    θ̂ = Σ θ_i/σ_i² / Σ 1/σ_i²        (4.1)
    σ̂² = 1 / Σ 1/σ_i²                 (4.2)

The thesis applied (4.1) to every record.  A record in which a parameter is undetermined (at a
bound, rank-deficient Jacobian, relative std > 100 %, or in a > 0.95 correlated pair) reports
a standard deviation that means nothing — at a degenerate corner often a *tiny* one, which
would let that record dominate the weighted value.  Such entries are excluded here and counted.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any


def inverse_variance(values: Iterable[tuple[float, float]]) -> tuple[float, float] | None:
    """(θ̂, σ̂) of (4.1)/(4.2) from (θ_i, σ_i) pairs; None if there is none with 0 < σ < ∞."""
    pairs = [(v, s) for v, s in values if s is not None and math.isfinite(s) and s > 0]
    if not pairs:
        return None
    w = [1.0 / (s * s) for _, s in pairs]
    value = sum(wi * v for wi, (v, _) in zip(w, pairs, strict=True)) / sum(w)
    return value, math.sqrt(1.0 / sum(w))


def combine(tables: list[dict[str, dict[str, Any]]], names: list[str]) -> dict[str, dict[str, Any]]:
    """Weighted estimate per parameter over records' ``parameters`` tables (FitResult format).

    Only entries flagged ``identifiable`` enter; ``records_used`` and ``records_excluded`` say
    how many did and did not.  A parameter no record determines gets value None.
    """
    out = {}
    for name in names:
        entries = [t[name] for t in tables if name in t]
        used = [(e["value"], e["std"]) for e in entries if e["identifiable"] and e["std"]]
        w = inverse_variance(used)
        out[name] = {
            "value": None if w is None else w[0],
            "std": None if w is None else w[1],
            "records_used": len(used) if w is not None else 0,
            "records_excluded": len(entries) - (len(used) if w is not None else 0),
        }
    return out
