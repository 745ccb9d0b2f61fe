"""Progress lines for long work, on stderr so that stdout stays clean for results."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from .cli_errors import InterruptGuard


class Progress:
    """Callable ``(t, t_end)`` that prints ``label: 42 % (1.26 / 3 s)`` at most every 0.5 s."""

    def __init__(
        self,
        label: str,
        stream: TextIO = sys.stderr,
        interval: float = 0.5,
        guard: InterruptGuard | None = None,
    ) -> None:
        self.label = label
        self.guard = guard
        """With a guard, a pending Ctrl-C is raised here, between two FMU calls (cli_errors)."""
        self.stream = stream
        self.interval = interval
        self._last = -float("inf")
        self._t0 = time.perf_counter()

    def __call__(self, t: float, t_end: float) -> None:
        if self.guard is not None:
            self.guard.check(t)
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
