"""A stage's progress on stderr: one line per finished fit with an ETA, a live line per fit."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

from .optimiser import FitResult


class Reporter:
    """Progress with ETA on stderr: one line per finished record, a live line for a fit."""

    def __init__(self, label: str, total: int, stream=None) -> None:
        self.label = label
        self.total = total
        self.done = 0
        self.t0 = time.perf_counter()
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = 10.0

    def _eta(self) -> str:
        if self.done == 0:
            return "ETA ?"
        elapsed = time.perf_counter() - self.t0
        return f"ETA {elapsed / self.done * (self.total - self.done):.0f} s"

    def note(self, text: str) -> None:
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def live(self, name: str) -> Callable[[str], None]:
        """A callback for one fit: a line rewritten in place on a terminal, else a line every
        ``interval`` seconds (logs stay readable)."""
        last = [-math.inf]

        def show(text: str) -> None:
            now = time.perf_counter()
            if not self.tty and now - last[0] < self.interval:
                return
            last[0] = now
            line = (
                f"{self.label}: [{self.done}/{self.total}] {name}: {text} ({now - self.t0:.0f} s)"
            )
            self.stream.write(f"\r{line}\033[K" if self.tty else f"{line}\n")
            self.stream.flush()

        return show

    def finished(self, name: str, what: str) -> None:
        self.done += 1
        elapsed = time.perf_counter() - self.t0
        line = (
            f"{self.label}: [{self.done}/{self.total}] {name}: {what} "
            f"({elapsed:.0f} s, {self._eta()})"
        )
        self.stream.write(f"\r{line}\033[K\n" if self.tty else f"{line}\n")
        self.stream.flush()


def outcome_summary(outcome: dict[str, Any]) -> str:
    """A finished fit in one progress line: its Fit per output, simulations, undetermined."""
    res: FitResult = outcome["result"]
    fits = ", ".join(f"{k} {v['fit_percent']:.1f} %" for k, v in res.fit.items())
    return f"fit {fits}, {res.nfev} simulations, {len(res.verdict.undetermined)} undetermined"
