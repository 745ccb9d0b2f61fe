"""Exceptions and warnings raised by the master.

Every error names what a user needs to act on: the component and variable, the simulation time
and, for FMU failures, the messages the FMU logged before it failed. All derive from
`MasterError`, so a caller (e.g. an estimator that must survive a bad parameter set) can catch
one class.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


def not_a_file(path: Path) -> str:
    """Why ``path`` is no file to read: "no such file", or what it is instead (a folder, a
    named pipe, a device: opening a FIFO would block the run until someone writes to it)."""
    if not path.exists():
        return "no such file"
    if path.is_dir():
        return "is a folder, not a file"
    return "is not a regular file (a named pipe or a device); give a file"


STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")


def status_label(status: int) -> str:
    """The FMI 2.0 name of a status code (fmi2OK = 0 ... fmi2Pending = 5)."""
    return STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else f"illegal({status})"


@dataclass(frozen=True)
class LogRecord:
    """One message an FMU passed to the logger callback."""

    instance: str
    status: int
    category: str
    message: str

    def __str__(self) -> str:
        return f"[{status_label(self.status)}] {self.category}: {self.message}"


class MasterError(Exception):
    """Base class of everything the orchestrator raises on purpose."""


class ConfigurationError(MasterError, ValueError):
    """The system, the options or the parameters are inconsistent (raised before any step)."""


class FMUError(MasterError):
    """An FMI call returned fmi2Discard, fmi2Error or fmi2Fatal.

    `status` is the FMI status code (2 discard, 3 error, 4 fatal); `log` holds the messages the
    instance logged since its last reset, so the cause is visible without a debugger. A
    discard from fmi2DoStep also carries the step (`time` .. `step_end`), whether the FMU
    asked to terminate (`terminated`), whether it asks for the step to be retried with a
    smaller one (`retryable`) and its `last_successful_time`.
    """

    def __init__(
        self,
        component: str,
        function: str,
        status: int,
        time: float | None,
        log: Sequence[LogRecord] = (),
        *,
        step_end: float | None = None,
        terminated: bool = False,
        retryable: bool = False,
        last_successful_time: float | None = None,
    ) -> None:
        self.component = component
        self.function = function
        self.status = status
        self.time = time
        self.log = tuple(log)
        self.step_end = step_end
        self.terminated = terminated
        self.retryable = retryable
        self.last_successful_time = last_successful_time
        when = "" if time is None else f" at t = {time:.9g} s"
        if time is not None and step_end is not None:
            when = f" in the step t = {time:.9g} -> {step_end:.9g} s"
            if terminated:
                flag = "fmi2Terminated" if function.startswith("fmi2") else "terminateSimulation"
                when += f" ({flag}: the FMU asks to end the simulation)"
        text = f"FMU {component!r}: {function} returned {status_label(status)}{when}"
        if self.log:
            shown = self.log[-20:]
            text += "\nFMU log" + (" (last 20 messages)" if len(self.log) > 20 else "") + ":"
            text += "".join(f"\n  {record}" for record in shown)
        else:
            text += " (the FMU logged nothing)"
        super().__init__(text)

    def __reduce__(self):
        # Rebuilt from the fields, so it survives pickling (a worker process's error reaches
        # the parent with its cause instead of as BrokenProcessPool).
        fields = (self.component, self.function, self.status, self.time, self.log)
        extra = (self.step_end, self.terminated, self.retryable, self.last_successful_time)
        return (_rebuild_fmu_error, (type(self), fields, extra))


def _rebuild_fmu_error(
    cls: type[FMUError], fields: tuple, extra: tuple[float | None, bool, bool, float | None]
) -> FMUError:
    step_end, terminated, retryable, last = extra
    return cls(
        *fields,
        step_end=step_end,
        terminated=terminated,
        retryable=retryable,
        last_successful_time=last,
    )


class ConvergenceError(MasterError):
    """An algebraic loop, the strong-coupling iteration or the step control missed its tolerance.

    `error` is the scaled residual (max over signals of |r| / (atol + rtol·|x|)); 1 would have
    been accepted.
    """

    def __init__(self, message: str, time: float, error: float, iterations: int) -> None:
        self.time = time
        self.error = error
        self.iterations = iterations
        super().__init__(message)

    def __reduce__(self):
        return (type(self), (self.args[0], self.time, self.error, self.iterations))


class ConvergenceWarning(UserWarning):
    """Issued instead of `ConvergenceError` when the options say to continue."""
