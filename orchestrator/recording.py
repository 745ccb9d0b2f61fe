"""Recording a run: the row of every accepted communication point into the `Recorder`.

The recorded Real signals are read in the same getReal as the coupling (`Plan.wiring`'s
`reads`), so a recorded output costs no extra FMI call while the slave's cache is current;
Integer/Boolean (as floats) and String values follow.
"""

from __future__ import annotations

from collections.abc import Callable

from .plan import RecordPlan
from .results import Recorder
from .run_state import RunState

Progress = Callable[[float, float], None]


class Recording:
    """Reads the rows a `RecordPlan` names and appends them to a `Recorder`."""

    def __init__(self, plan: RecordPlan, state: RunState) -> None:
        self.plan = plan
        self.state = state
        self.recorder = Recorder(plan.names, plan.string_names)

    def read_record(self) -> list[float]:
        """The recorded Real signals (one read per component, shared with the coupling)."""
        row: list[float] = []
        for slave, vrs, positions in self.plan.real:
            values = slave.get_real(vrs)
            row.extend(values[p] for p in positions)
        return row

    def read_row(self) -> tuple[list[float], tuple[str, ...]]:
        """A whole row: Real, then Integer/Boolean (as floats), and the String values."""
        row = self.read_record()
        for s, kind, vrs in self.plan.discrete:
            row.extend(float(v) for v in s.get_values(kind, vrs))
        strings = tuple(v for s, vrs in self.plan.strings for v in s.get_values("String", vrs))
        return row, strings

    def record(self) -> None:
        """Append the row of the current communication point."""
        self.recorder.append(self.state.t, *self.read_row())

    def accept(self, stop_time: float, progress: Progress | None) -> None:
        """An accepted step: count it, record its end point, report progress."""
        self.state.counters["steps"] += 1
        self.record()
        if progress is not None:
            progress(self.state.t, stop_time)
