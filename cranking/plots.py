"""Figures a person would rather see than read (matplotlib, written to files, no display)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: CI and servers have no display
    import matplotlib.pyplot as plt

    return plt


def cranking_figure(
    path: Path,
    time: np.ndarray,
    signals: Mapping[str, np.ndarray],
    title: str,
    reference: Mapping[str, np.ndarray] | None = None,
    reference_label: str = "measured",
) -> Path:
    """Battery voltage, current and engine speed against time, like thesis Fig. 2.8.

    ``signals`` needs ``U_b`` [V], ``I`` [A] and ``rpm``; an optional ``reference`` with the
    same keys (and ``time``; a key may be missing or ``None``: a record without current) is
    drawn behind it for comparison.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7), constrained_layout=True)
    rows = (
        ("U_b", "battery voltage U_b [V]"),
        ("I", "current I [A]"),
        ("rpm", "engine speed [rpm]"),
    )
    for ax, (key, label) in zip(axes, rows, strict=True):
        if reference is not None and reference.get(key) is not None:
            ax.plot(reference["time"], reference[key], lw=0.8, color="0.6", label=reference_label)
        ax.plot(time, signals[key], lw=1.0, label="simulated" if reference else None)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    if reference is not None:
        axes[0].legend(loc="best")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
