"""Progress lines for long work, on stderr so that stdout stays clean for results."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Callable ``(t, t_end)`` that prints ``label: 42 % (1.26 / 3 s)`` at most every 0.5 s."""

    def __init__(self, label: str, stream: TextIO = sys.stderr, interval: float = 0.5) -> None:
        self.label = label
        self.stream = stream
        self.interval = interval
        self._last = -float("inf")
        self._t0 = time.perf_counter()

    def __call__(self, t: float, t_end: float) -> None:
        now = time.perf_counter()
        if now - self._last < self.interval and t < t_end:
            return
        self._last = now
        share = 100.0 * t / t_end if t_end > 0 else 100.0
        end = "\n" if t >= t_end else "\r"
        wall = now - self._t0
        self.stream.write(
            f"{self.label}: {share:5.1f} % ({t:.3g} / {t_end:.3g} s, {wall:.1f} s wall){end}"
        )
        self.stream.flush()
