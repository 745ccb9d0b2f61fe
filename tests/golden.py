"""Semantic comparison of a re-made campaign record with the bundled one (the golden files).

A byte comparison flags every change, legitimate or not, without saying what changed.  This one
compares what the files mean, with stated tolerances, and names the signal, the time and the
size of the first difference beyond them:

* the time axis: same number of samples, times within 1 ns;
* each measured signal: within one step of its 12-bit quantiser (``testcell.cell``: current
  1 A, voltage 32/4096 V, speed 0.5 rpm) at every sample — a rounding that flips by one step is
  tolerated, any model change of 1 % moves hundreds of samples by many steps;
* the campaign metadata of the record (its truth): outcome and ignition equal, ``t_start_s`` and
  ``t_end_s`` within one sample, SOC, charge, means and extremes within 1e-4 relative.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from estimation import load_record

STEPS = {"I": (1.0, "A"), "U_b": (32.0 / 4096, "V"), "rpm": (0.5, "rpm")}
"""Signal -> (one quantiser step, unit), as the record's CSV columns are written."""

NUMERIC_META = (
    "SOC_start",
    "SOC_end",
    "charge_Ah",
    "mean_cranking_rpm",
    "peak_current_A",
    "mean_current_A",
    "min_U_b_V",
)


def record_differences(new: Path, old: Path) -> list[str]:
    """Human-readable differences of record ``new`` from ``old`` beyond the tolerances."""
    a, b = load_record(new), load_record(old)
    name = old.name
    if len(a) != len(b):
        return [f"{name}: {len(a)} samples instead of {len(b)} (the crank ends elsewhere)"]
    out = []
    dt = np.max(np.abs(a.t - b.t))
    if dt > 1e-9:
        out.append(f"{name}: time axis moved by up to {dt:.3g} s")
    for signal, (step, unit) in STEPS.items():
        x, y = getattr(a, signal), getattr(b, signal)
        bad = np.flatnonzero(np.abs(x - y) > step * (1 + 1e-9))
        if bad.size:
            k = bad[0]
            worst = int(np.argmax(np.abs(x - y)))
            out.append(
                f"{name}: {signal} differs by more than one ADC step ({step:g} {unit}) at "
                f"{bad.size} samples, first at t = {a.t[k]:.4f} s ({x[k]:.6g} instead of "
                f"{y[k]:.6g} {unit}), largest {x[worst] - y[worst]:+.4g} {unit} at "
                f"t = {a.t[worst]:.4f} s"
            )
    ma = json.loads(a.meta.extra["campaign"])
    mb = json.loads(b.meta.extra["campaign"])
    for key in ("outcome", "ignition"):
        if ma[key] != mb[key]:
            out.append(f"{name}: {key} is {ma[key]!r} instead of {mb[key]!r}")
    for key in ("t_start_s", "t_end_s"):
        if abs(ma[key] - mb[key]) > 1.0 / a.sample_rate + 1e-9:
            out.append(f"{name}: {key} = {ma[key]} s instead of {mb[key]} s")
    for key in NUMERIC_META:
        if abs(ma[key] - mb[key]) > 1e-4 * abs(mb[key]):
            rel = ma[key] / mb[key] - 1 if mb[key] else float("inf")
            out.append(f"{name}: {key} = {ma[key]:.6g} instead of {mb[key]:.6g} ({rel:+.3%})")
    return out
