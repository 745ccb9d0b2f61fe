"""One FMI 2.0 Co-Simulation instance, wrapped for a master that calls it many thousand times.

`Slave` sits on `fmpy.fmi2.FMU2Slave` and adds what a master needs and fmpy leaves out:

* name -> value-reference maps and the direct feedthrough of each output, read once from
  `fmpy.read_model_description`;
* the hot path of a master (`set_real`, `get_real`, `do_step`): value-reference and value
  arrays built once per group of variables, the FMI functions called through their ctypes
  pointers (fmpy's per-call wrapper is bypassed), a cache of the last Real value set on every
  input (a value the FMU already holds is not sent again) and of every group of values read
  (answered from the cache while nothing it depends on has changed: no doStep, no changed
  input it depends on according to ModelStructure, no reset or state restore);
* wall time and count of every FMI call (`stats`), for the run summary;
* the FMU's log messages, captured through a per-instance logger callback, attached to the
  `FMUError` that any status above fmi2Warning turns into;
* a registry of live instances (`live_instances`), so tests and callers can prove that no
  instance leaks when a run fails (instances that returned fmi2Fatal are abandoned, not
  freed: see `Slave.close`).

The master owns extraction (one unpacked directory per FMU file, shared by its instances).
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
from collections import defaultdict, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from time import perf_counter
from typing import Any, ClassVar, TypeVar

import numpy as np
from fmpy import calloc, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Discard,
    fmi2Error,
    fmi2Fatal,
    fmi2LastSuccessfulTime,
    fmi2Real,
    fmi2Terminated,
    fmi2ValueReference,
    fmi2Warning,
)
from fmpy.logging import addLoggerProxy

from . import pythonfmu_exit
from .errors import ConfigurationError, FMUError, LogRecord
from .fmi3_arrays import element_names, scalar_variables
from .fmi_types import KINDS, float_range_problem, integer_range_problem
from .graph import ComponentInterface
from .system import ParameterValue
from .validation import settable_before_initialization

T = TypeVar("T")


# id(slave) -> instance name of every instantiated, not yet released instance in this process.
_LIVE: dict[int, str] = {}
# Names of instances released without fmi2FreeInstance because they returned fmi2Fatal.
_ABANDONED: list[str] = []


# Log routing.  fmpy's native logger proxy (which formats the printf-style varargs that ctypes
# cannot pass to Python) keeps ONE target callback for the whole process: the last one
# registered.  So every instance registers the same dispatcher and is told apart by the
# componentEnvironment pointer, which the FMU passes back with each message.
_LOG_TARGETS: dict[int, Slave] = {}
_LOG_IDS = itertools.count(1)


def _dispatch_log(
    env: Any, instance: bytes | None, status: int, category: bytes | None, msg: bytes
) -> None:
    slave = _LOG_TARGETS.get(env or 0)
    if slave is not None:
        slave._on_log(env, instance, status, category, msg)


_DISPATCH_LOG = fmi2CallbackLoggerTYPE(_dispatch_log)  # lives as long as the module


def live_instances() -> list[str]:
    """Names of the FMU instances instantiated in this process and not released yet."""
    return sorted(_LIVE.values())


def abandoned_instances() -> list[str]:
    """Names of the instances released after fmi2Fatal without being freed (see `Slave.close`)."""
    return list(_ABANDONED)


@dataclass
class CallStats:
    """Number of calls and accumulated wall time [s] per FMI function name."""

    calls: dict[str, int]
    time: dict[str, float]

    @property
    def total_time(self) -> float:
        return sum(self.time.values())


class Slave:
    """An instantiated FMU; see the module docstring for what it adds to fmpy."""

    fmi_version = "2.0"
    state_functions: ClassVar[dict[str, str]] = {
        "get": "fmi2GetFMUstate",
        "set": "fmi2SetFMUstate",
        "free": "fmi2FreeFMUstate",
        "serialize": "fmi2SerializeFMUstate",
        "deserialize": "fmi2DeSerializeFMUstate",
    }
    """The FMI functions of the FMU-state plumbing (`get_state` ... `deserialize_state`), the
    only part of it that differs between FMI versions (`Fmi3Slave` has FMI 3.0's). fmpy's
    method of each is its name without the ``fmi2``/``fmi3`` prefix (``getFMUstate``)."""

    def __init__(
        self,
        name: str,
        unzip_dir: Path,
        logging_on: bool = True,
        max_log: int = 1000,
        model_description: Any = None,
    ) -> None:
        self.name = name
        self.unzip_dir = Path(unzip_dir)
        # Validated (or not, MasterOptions.validate) by `archive.inspect_fmu` before extraction.
        md = model_description or read_model_description(str(self.unzip_dir), validate=False)
        if md.fmiVersion != self.fmi_version or md.coSimulation is None:
            raise ConfigurationError(
                f"component {name!r}: {md.modelName} is not an FMI {self.fmi_version} "
                "Co-Simulation FMU"
            )
        self._describe(md, max_log)
        self._instantiate(md, logging_on)

    def _describe(self, md: Any, max_log: int) -> None:
        """What the master reads from the model description, and the empty caches."""
        self.model_description = md
        # FMI 3 arrays appear as their elements (fmi3_arrays); the arrays are not ports.
        self.variables = scalar_variables(md)
        ports = [(n, v) for n, v in self.variables.items() if not getattr(v, "dimensions", None)]
        self.inputs = tuple(n for n, v in ports if v.causality == "input")
        self.outputs = tuple(n for n, v in ports if v.causality == "output")
        self.can_get_and_set_state = bool(md.coSimulation.canGetAndSetFMUstate)
        self.can_vary_step = bool(md.coSimulation.canHandleVariableCommunicationStepSize)
        self.can_serialize_state = bool(md.coSimulation.canSerializeFMUstate)
        self.experiment = md.defaultExperiment  # fmpy's DefaultExperiment or None
        # Steps of a fixed-step FMU (canHandleVariableCommunicationStepSize = false) are
        # taken on the grid of its DefaultExperiment stepSize: `substeps` per master step.
        self.fixed_step: float | None = None
        if not self.can_vary_step and self.experiment and self.experiment.stepSize:
            self.fixed_step = float(self.experiment.stepSize)
        self.substeps = 1
        self.interface = ComponentInterface(self.inputs, self.outputs, self._feedthrough(md))

        self.time: float | None = None  # last communication point, for error messages
        self.used = False  # set up since instantiation or the last reset
        self.initialized = False
        self._worst_status = 0
        self._log: deque[LogRecord] = deque(maxlen=max_log)
        self._errors_logged = 0  # messages with status >= fmi2Error since instantiation
        self._calls: defaultdict[str, int] = defaultdict(int)
        self._time: defaultdict[str, float] = defaultdict(float)
        self._buffers: dict[tuple[int, ...], _Buffer] = {}
        self._last_input: dict[int, float] = {}  # input vr -> the Real value the FMU holds
        self._stale_after_set: dict[tuple[int, ...], list[_Buffer]] = {}
        self._input_vrs = frozenset(vr for n in self.inputs for vr in self._vrs_of(n))
        # output vr -> input vrs it depends on directly; other variables depend on everything
        self._depends_on = {
            vr: frozenset(i_vr for i in inputs for i_vr in self._vrs_of(i))
            for o, inputs in self.interface.feedthrough.items()
            for vr in self._vrs_of(o)
        }

    def _instantiate(self, md: Any, logging_on: bool) -> None:
        """fmi2Instantiate, with this instance's logger; the hot path's function pointers."""
        self._log_id = next(_LOG_IDS)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _DISPATCH_LOG
        self._callbacks.componentEnvironment = self._log_id
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(self._callbacks))  # see _dispatch_log
        _LOG_TARGETS[self._log_id] = self

        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=self.name,
        )
        try:
            fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as e:  # fmpy raises a bare Exception when fmi2Instantiate gives NULL
            _LOG_TARGETS.pop(self._log_id, None)
            fmu.freeLibrary()
            raise FMUError(self.name, "fmi2Instantiate", fmi2Error, None, self._log) from e
        self._fmu: Any = fmu
        _LIVE[id(self)] = self.name
        pythonfmu_exit.remember(fmu.dll)
        # The hot path calls the ctypes function pointers directly (argtypes are set by fmpy).
        self._component = fmu.component
        self._c_get_real = fmu._functions["fmi2GetReal"]
        self._c_set_real = fmu._functions["fmi2SetReal"]
        self._c_do_step = fmu._functions["fmi2DoStep"]

    # -- model description -------------------------------------------------------------------

    def _feedthrough(self, md: Any) -> dict[str, frozenset[str]]:
        """Output -> inputs it depends on directly, from ModelStructure/Outputs.

        FMI 2.0 (section 2.2.8): an output without a `dependencies` attribute depends on all
        knowns, so it is taken to depend on every input. Only inputs matter to the master;
        other listed knowns (there are none in CS) are ignored. An FMI 3 array's every element
        depends on every element of the arrays it lists.
        """
        result: dict[str, frozenset[str]] = {}
        for unknown in md.outputs:
            if unknown.dependencies is None:
                inputs = frozenset(self.inputs)
            else:
                inputs = frozenset(
                    name
                    for v in unknown.dependencies
                    if v.causality == "input"
                    for name in element_names(v, self.variables)
                )
            for name in element_names(unknown.variable, self.variables):
                result[name] = inputs
        return result

    def _vrs_of(self, name: str) -> tuple[int, ...]:
        """The value references the master uses for `name` (one; FMI 3 arrays: one each)."""
        return (int(self.variables[name].valueReference),)

    def variable(self, name: str) -> Any:
        """The fmpy `ScalarVariable` called `name`; the error names component and variable."""
        try:
            return self.variables[name]
        except KeyError:
            raise ConfigurationError(f"component {self.name!r} has no variable {name!r}") from None

    def real_vr(self, name: str) -> int:
        """Value reference of the Real variable `name`."""
        variable = self.variable(name)
        if KINDS[variable.type] != "Real":
            raise ConfigurationError(f"{self.name}.{name} is {variable.type}, not Real")
        return int(variable.valueReference)

    def kind(self, name: str) -> str:
        """FMI type of `name` as the master handles it: Real, Integer, Boolean or String."""
        return KINDS[self.variable(name).type]

    def vr(self, name: str) -> int:
        return int(self.variable(name).valueReference)

    # -- logging and bookkeeping -------------------------------------------------------------

    def _on_log(
        self, _env: Any, instance: bytes | None, status: int, category: bytes | None, msg: bytes
    ) -> None:
        def text(raw: bytes | None) -> str:
            return "" if raw is None else raw.decode("utf-8", errors="replace")

        self._log.append(LogRecord(text(instance) or self.name, status, text(category), text(msg)))
        if status >= fmi2Error:
            self._errors_logged += 1

    @property
    def stats(self) -> CallStats:
        return CallStats(dict(self._calls), dict(self._time))

    def reset_stats(self) -> None:
        self._calls.clear()
        self._time.clear()

    def _call(self, function: str, call: Callable[..., T], *args: Any) -> T:
        """Run one FMI call, timed and counted; FMI failures become `FMUError`."""
        start = perf_counter()
        try:
            return call(*args)
        except FMICallException as e:
            self._worst_status = max(self._worst_status, e.status)
            raise FMUError(self.name, function, e.status, self.time, self._log) from e
        finally:
            self._time[function] += perf_counter() - start
            self._calls[function] += 1

    def _raise_status(self, function: str, status: int) -> None:
        """Turn a status above fmi2Warning from a hot-path call into `FMUError`."""
        self._forget_values()
        self._worst_status = max(self._worst_status, status)
        raise FMUError(self.name, function, status, self.time, self._log)

    def _forget_values(self) -> None:
        """Drop the input and output caches: the FMU's values may have changed behind them."""
        self._last_input.clear()
        for buffer in self._buffers.values():
            buffer.fresh = False

    @property
    def failed_fatally(self) -> bool:
        return self._worst_status >= fmi2Fatal

    # -- life cycle --------------------------------------------------------------------------

    def setup_experiment(self, start_time: float, tolerance: float | None = None) -> None:
        """fmi2SetupExperiment without stop time, so a run can always be continued."""
        self.time = start_time
        self.used = True
        self._forget_values()
        self._call("fmi2SetupExperiment", self._fmu.setupExperiment, tolerance, start_time, None)

    def enter_initialization_mode(self) -> None:
        self._forget_values()
        self._call("fmi2EnterInitializationMode", self._fmu.enterInitializationMode)

    def exit_initialization_mode(self) -> None:
        self._forget_values()  # outputs may be computed (only) on exit
        self._call("fmi2ExitInitializationMode", self._fmu.exitInitializationMode)
        self.initialized = True

    def reset(self) -> None:
        """fmi2Reset: back to the instantiated state with default start values, log cleared."""
        self._log.clear()
        self._forget_values()
        self._call("fmi2Reset", self._fmu.reset)
        self._worst_status = 0
        self.used = False
        self.initialized = False

    def do_step(self, t: float, h: float) -> None:
        self.time = t
        for buffer in self._buffers.values():
            buffer.fresh = False
        errors = self._errors_logged
        try:
            if self.substeps == 1:
                self._do_step(t, h)
            else:
                self._substep(t, h)
        except FMUError as e:
            self._step_error(e, t, h, errors)
        self.time = t + h

    def step_failed(self, t: float, h: float, status: int, errors: int) -> None:
        """Raise what `do_step` raises when fmi2DoStep(t, h) returned `status` (> fmi2Warning)
        with `errors` error messages logged before the call (the compiled master step)."""
        self.time = t
        try:
            self._raise_status("fmi2DoStep", status)
        except FMUError as e:
            self._step_error(e, t, h, errors)

    def _step_error(self, e: FMUError, t: float, h: float, errors: int) -> None:
        if e.status != fmi2Discard:
            raise e
        raise self._discarded(e, t, t + h, self._errors_logged > errors) from e

    def _substep(self, t: float, h: float) -> None:
        """A master step of a fixed-step FMU: `substeps` steps of its own size."""
        for k in range(self.substeps):
            self.time = t + k * self.fixed_step
            self._do_step(self.time, self.fixed_step)

    def _do_step(self, t: float, h: float) -> None:
        start = perf_counter()
        status = self._c_do_step(self._component, t, h, 1)  # noSetFMUStatePriorToCurrentPoint
        self._time["fmi2DoStep"] += perf_counter() - start
        self._calls["fmi2DoStep"] += 1
        if status > fmi2Warning:
            self._raise_status("fmi2DoStep", status)

    def _discarded(self, error: FMUError, start: float, end: float, failed: bool) -> FMUError:
        """The FMUError for an fmi2Discard from doStep: a termination, a retry or a failure.

        FMI 2.0 (4.2.3): after fmi2Discard, fmi2Terminated says whether the slave wants to
        end the simulation and fmi2LastSuccessfulTime up to where it computed. An FMU that
        cannot answer is taken to ask for a retry. A discard that comes with an error message
        (`failed`) is neither: unshimmed pythonfmu FMUs (Windows) report errors that way.
        """
        fmu = self._fmu
        terminated = False
        if not failed:
            with contextlib.suppress(FMICallException):
                terminated = bool(fmu.getBooleanStatus(fmi2Terminated))
        try:
            last = float(fmu.getRealStatus(fmi2LastSuccessfulTime))
        except FMICallException:
            last = start
        return FMUError(
            self.name,
            "fmi2DoStep",
            fmi2Discard,
            start,
            self._log,
            step_end=end,
            terminated=terminated,
            retryable=not (terminated or failed),
            last_successful_time=last,
        )

    def close(self) -> None:
        """Release the instance: terminate if its state allows it, then free it. Idempotent.

        After fmi2Error only fmi2FreeInstance is called. After fmi2Fatal nothing is called:
        FMI 2.0 forbids any further call, and with pythonfmu 0.7.0 it would be harmful, since
        the wrapper already released the Python slave object when the exception escaped and
        fmi2FreeInstance releases it a second time (the heap corruption crashes the interpreter
        at a later garbage collection). Such an instance is listed by
        `abandoned_instances` instead of being freed.
        """
        fmu, self._fmu = self._fmu, None
        if fmu is None:
            return
        _LIVE.pop(id(self), None)
        if self.failed_fatally:
            _ABANDONED.append(self.name)
            _LOG_TARGETS.pop(self._log_id, None)
            return
        try:
            if self.initialized and self._worst_status < fmi2Error:
                # Freeing below is what matters; a failing terminate shows in the FMU's log.
                with contextlib.suppress(FMICallException):
                    fmu.terminate()
        finally:
            fmu.freeInstance()  # also unloads the shared library
            _LOG_TARGETS.pop(self._log_id, None)

    # -- values ------------------------------------------------------------------------------

    def _buffer(self, vrs: tuple[int, ...]) -> _Buffer:
        buffer = self._buffers.get(vrs)
        if buffer is None:
            if all(vr in self._depends_on for vr in vrs):
                depends_on = frozenset().union(*(self._depends_on[vr] for vr in vrs))
            else:
                depends_on = self._input_vrs  # not all outputs: FMI declares no dependencies
            buffer = self._buffers[vrs] = _Buffer(vrs, depends_on)
            self._stale_after_set.clear()  # to be recomputed with the new buffer
        return buffer

    def get_real(self, vrs: tuple[int, ...]) -> list[float]:
        """Values of the Real variables `vrs` (a list the caller must not modify).

        Without a doStep, a changed input the values depend on, a reset or a state restore
        since the last read of the same `vrs`, the last values are returned without an FMI call.
        """
        buffer = self._buffers.get(vrs) or self._buffer(vrs)
        if buffer.fresh:
            return buffer.values
        start = perf_counter()
        status = self._c_get_real(self._component, buffer.c_vrs, buffer.size, buffer.c_values)
        self._time["fmi2GetReal"] += perf_counter() - start
        self._calls["fmi2GetReal"] += 1
        if status > fmi2Warning:
            self._raise_status("fmi2GetReal", status)
        buffer.values = values = buffer.c_view.tolist()
        buffer.fresh = True
        return values

    def get_values(self, kind: str, vrs: Sequence[int]) -> list[Any]:
        """Values of variables of one non-Real kind (the rarely taken path; lists)."""
        getter = {
            "Integer": self._fmu.getInteger,
            "Boolean": self._fmu.getBoolean,
            "String": self._fmu.getString,
        }[kind]
        values = self._call(f"fmi2Get{kind}", getter, list(vrs))
        if kind == "Boolean":
            return [bool(v) for v in values]
        if kind == "String":
            return [v.decode("utf-8", errors="replace") if v is not None else "" for v in values]
        return [int(v) for v in values]

    def set_values(self, kind: str, vrs: Sequence[int], values: Sequence[Any]) -> None:
        """Set variables of one kind by value reference (Real included; not the hot path).

        An integer that its variable's type cannot hold is refused (`ConfigurationError`),
        e.g. an FMI 3 Int64 output's value on an fmi2Integer input.
        """
        if kind == "Integer":
            self._check_integers(vrs, values)
        try:
            self._set_values(kind, list(vrs), list(values))
        except FMUError:
            self._forget_values()
            raise
        if kind == "Real":
            self._last_input.update(zip(vrs, (float(v) for v in values), strict=True))
        for stale in self._stale_after(tuple(vrs)):
            stale.fresh = False

    def _set_values(self, kind: str, vrs: list[int], values: list[Any]) -> None:
        setter = {
            "Real": self._fmu.setReal,
            "Integer": self._fmu.setInteger,
            "Boolean": self._fmu.setBoolean,
            "String": self._fmu.setString,
        }[kind]
        self._call(f"fmi2Set{kind}", setter, vrs, values)

    def _check_integers(self, vrs: Sequence[int], values: Sequence[Any]) -> None:
        names = {int(v.valueReference): v for v in reversed(self.variables.values())}
        for vr, value in zip(vrs, values, strict=True):
            variable = names[vr]
            problem = integer_range_problem(value, variable.type, self.fmi_version)
            if problem is not None:
                when = "" if self.time is None else f" at t = {self.time:.9g} s"
                raise ConfigurationError(
                    f"{self.name}.{variable.name} is {variable.type}{when}: {problem}"
                )

    def set_real(self, vrs: tuple[int, ...], values: Sequence[float]) -> None:
        """Set Real inputs (or parameters) `vrs`; one FMI call, none if the FMU holds them.

        A NaN is always sent (NaN != NaN), so the FMU can reject it.
        """
        last = self._last_input
        for vr, v in zip(vrs, values, strict=True):
            if last.get(vr) != v:
                break
        else:
            return
        buffer = self._buffers.get(vrs) or self._buffer(vrs)
        buffer.c_values[:] = values
        start = perf_counter()
        status = self._c_set_real(self._component, buffer.c_vrs, buffer.size, buffer.c_values)
        self._time["fmi2SetReal"] += perf_counter() - start
        self._calls["fmi2SetReal"] += 1
        if status > fmi2Warning:
            self._raise_status("fmi2SetReal", status)
        # What the FMU holds: each value as a C double (float() is that conversion; reading
        # the ctypes array back costs more than the FMI call's wrapper). The slice assignment
        # above has checked the lengths.
        for vr, v in zip(vrs, values, strict=False):
            last[vr] = float(v)
        for stale in self._stale_after_set.get(vrs) or self._stale_after(vrs):  # never empty
            stale.fresh = False

    def _stale_after(self, vrs: tuple[int, ...]) -> list[_Buffer]:
        """The buffers a set of `vrs` makes stale (its own, whose c_values it overwrote, too)."""
        stale = [
            b for b in self._buffers.values() if b.vrs == vrs or not b.depends_on.isdisjoint(vrs)
        ]
        self._stale_after_set[vrs] = stale
        return stale

    def start_value(self, name: str, value: ParameterValue) -> ParameterValue:
        """`value` converted to the variable's FMI type, after checking it may be set.

        SSP's rule decides what may be set before initialization (`validation`'s
        `settable_before_initialization`).
        """
        variable = self.variable(name)
        settable = settable_before_initialization(variable)
        if not settable:
            raise ConfigurationError(
                f"{self.name}.{name} (causality {variable.causality}, variability "
                f"{variable.variability}) cannot be set before initialization"
            )
        return _convert(self.name, name, variable.type, value, self.fmi_version)

    def set_start_values(self, values: Mapping[str, ParameterValue]) -> None:
        """Set parameters / start values by name, each with the setter of its declared type."""
        grouped: dict[str, tuple[list[int], list[Any]]] = {}
        for name, value in values.items():
            converted = self.start_value(name, value)
            vrs, vals = grouped.setdefault(self.kind(name), ([], []))
            vrs.append(self.vr(name))
            vals.append(converted)
        self._forget_values()
        for kind, (vrs, vals) in grouped.items():
            self.set_values(kind, vrs, vals)

    # -- FMU state ---------------------------------------------------------------------------

    def _state_call(self, operation: str, *args: Any) -> Any:
        """`operation` of `state_functions` through fmpy, timed and checked like every call."""
        function = self.state_functions[operation]
        method = getattr(self._fmu, function[4].lower() + function[5:])
        return self._call(function, method, *args)

    def get_state(self) -> ctypes.c_void_p:
        """A new FMU state handle (fmi2FMUstate/fmi3FMUState; free it with `free_state`)."""
        return self._state_call("get")

    def set_state(self, state: ctypes.c_void_p) -> None:
        self._forget_values()
        self._state_call("set", state)

    def free_state(self, state: ctypes.c_void_p) -> None:
        """Free a state handle; skipped after an error or fatal status (FMI 2 and 3 number
        them alike), when freeInstance follows."""
        if self._fmu is not None and self._worst_status < fmi2Error:
            self._state_call("free", state)

    def serialize_state(self) -> bytes:
        """The current FMU state as bytes."""
        state = self.get_state()
        try:
            return self._state_call("serialize", state)
        finally:
            self.free_state(state)

    def deserialize_state(self, data: bytes) -> None:
        """Make the bytes from `serialize_state` the current FMU state."""
        state = self._state_call("deserialize", data)
        try:
            self.set_state(state)
        finally:
            self.free_state(state)


class _Buffer:
    """ctypes value-reference and value arrays of one group of Real variables, built once.

    `values` are the values last read; `fresh` says that they are what the FMU would return
    now; `depends_on` are the input value references whose change makes them stale.
    """

    __slots__ = ("c_values", "c_view", "c_vrs", "depends_on", "fresh", "size", "values", "vrs")

    def __init__(self, vrs: tuple[int, ...], depends_on: frozenset[int]) -> None:
        self.vrs = vrs
        self.size = len(vrs)
        self.c_vrs = (fmi2ValueReference * self.size)(*vrs)
        self.c_values = (fmi2Real * self.size)()
        # A float64 view of the same memory: its tolist() is the fastest copy into Python.
        self.c_view = memoryview(self.c_values).cast("B").cast("d")
        self.values: list[float] = []
        self.depends_on = depends_on
        self.fresh = False


def _convert(
    component: str, name: str, type_name: str, value: ParameterValue, fmi_version: str = "2.0"
) -> Any:
    """Coerce a user value to the FMI type `type_name`, rejecting lossy conversions with a
    clear message (an integer outside its type's range, too: ctypes would wrap it silently)."""
    kind = KINDS[type_name]
    try:
        converted = _coerce(kind, value)
        if type_name == "Binary":
            bytes.fromhex(converted)
    except (TypeError, ValueError):
        raise ConfigurationError(
            f"{component}.{name} is {type_name}; cannot set it to {value!r}"
        ) from None
    if kind == "Integer":
        problem = integer_range_problem(converted, type_name, fmi_version)
    else:
        problem = float_range_problem(converted, type_name) if kind == "Real" else None
    if problem is not None:
        raise ConfigurationError(f"{component}.{name} is {type_name}: {problem}")
    return converted


def _coerce(kind: str, value: ParameterValue) -> Any:
    if kind == "Real":
        if isinstance(value, str):
            raise TypeError
        return float(value)
    if kind == "Integer":
        if isinstance(value, float) and not value.is_integer():
            raise TypeError
        return int(value)
    if kind == "Boolean":
        if not isinstance(value, bool | int | np.bool_):
            raise TypeError
        return bool(value)
    return str(value)
