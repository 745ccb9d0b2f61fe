"""One FMI 3.0 Co-Simulation instance behind the interface of `slave.Slave` (FMI 2.0).

The master talks to every component through the same methods (`set_real`, `get_real`,
`do_step`, `get_values`, `set_values`, states, life cycle), so its stepping code does not know
which FMI version a component has. `Fmi3Slave` keeps the caches, statistics, logging and
error handling of `Slave` and replaces what FMI 3.0 does differently, on
`fmpy.fmi3.FMU3Slave`:

* types: the master's Real is fmi3Float64 or fmi3Float32 (a Float32 is rounded to single
  precision by the FMU), its Integer any of the eight fmi3 integer types or an Enumeration
  (fmi3Int64), each value checked against its type's range before ctypes could wrap it;
  Boolean; String; a Binary as the hex text of its bytes (`fmi_types`). An array variable
  (``<Dimension>``) appears as its elements (`fmi3_arrays`): reading one reads its array,
  setting one sets its array with the values last set there. Clocks, and an array's own name
  where one value is meant, are refused in one line naming the variable;
* life cycle: no fmi2SetupExperiment: start time and tolerance go to
  fmi3EnterInitializationMode;
* fmi3DoStep's out-arguments. ``terminateSimulation`` ends the run as fmi2Terminated does
  (an `FMUError` with ``terminated`` and ``lastSuccessfulTime``: a single FMU keeps its final
  point there). Early return is not allowed at instantiation (the master's communication
  points are its own grid), so an FMU that returns early anyway without terminating fails the
  step in one line. ``eventHandlingNeeded`` is honoured where the FMU has Event Mode
  (``hasEventMode``; it is then instantiated with ``eventModeUsed``): fmi3EnterEventMode,
  fmi3UpdateDiscreteStates until no further update is needed (or the FMU asks to terminate),
  fmi3EnterStepMode, all inside `do_step`, so the outputs read afterwards are those after
  the event. After fmi3ExitInitializationMode such an FMU is in Event Mode and is brought to
  Step Mode the same way.

The compiled fixed step (`compiled_step`) drives FMI 2.0 function pointers only; a system
with an FMI 3 component takes the Python step (`Master.summary()["hot_path"]` says so).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from time import perf_counter
from typing import Any, ClassVar

from fmpy.fmi3 import (
    FMU3Slave,
    fmi3Boolean,
    fmi3Discard,
    fmi3Error,
    fmi3Float32,
    fmi3Float64,
    fmi3Int8,
    fmi3Int16,
    fmi3Int32,
    fmi3Int64,
    fmi3OK,
    fmi3String,
    fmi3UInt8,
    fmi3UInt16,
    fmi3UInt32,
    fmi3UInt64,
    fmi3ValueReference,
    fmi3Warning,
)

from . import pythonfmu_exit
from .errors import ConfigurationError, FMUError, LogRecord
from .fmi3_arrays import ELEMENT_VR_BASE, Element
from .slave import _LIVE, Slave
from .validation import unsupported

MAX_EVENT_ITERATIONS = 100
"""fmi3UpdateDiscreteStates calls of one event before the FMU is taken to be stuck."""

_INTEGERS = ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
_C_TYPES = {
    "Float64": fmi3Float64,
    "Float32": fmi3Float32,
    "Int8": fmi3Int8,
    "UInt8": fmi3UInt8,
    "Int16": fmi3Int16,
    "UInt16": fmi3UInt16,
    "Int32": fmi3Int32,
    "UInt32": fmi3UInt32,
    "Int64": fmi3Int64,
    "UInt64": fmi3UInt64,
    "Boolean": fmi3Boolean,
}
"""The C type of each fmi3Get function's values that `_get_flat` reads directly."""


class Fmi3Slave(Slave):
    """An instantiated FMI 3.0 Co-Simulation FMU; see the module docstring."""

    fmi_version = "3.0"
    state_functions: ClassVar[dict[str, str]] = {
        "get": "fmi3GetFMUState",
        "set": "fmi3SetFMUState",
        "free": "fmi3FreeFMUState",
        "serialize": "fmi3SerializeFMUState",
        "deserialize": "fmi3DeserializeFMUState",
    }

    def _instantiate(self, md: Any, logging_on: bool) -> None:
        cs = md.coSimulation
        self.event_mode = bool(cs.hasEventMode)
        self._log_id = 0  # FMI 3 log messages carry no varargs: a per-instance callback
        self._types = {int(v.valueReference): v.type for v in self.variables.values()}
        self._elements = {
            v.valueReference: v for v in self.variables.values() if isinstance(v, Element)
        }
        self._groups: dict[tuple[int, ...], tuple[tuple[str, tuple[int, ...]], ...]] = {}
        self._plans: dict[tuple[int, ...], tuple[list[int], int, list[int]]] = {}
        self._c_arrays: dict[tuple[Any, ...], tuple[Any, Any]] = {}  # see _get_flat
        self._arrays: dict[int, list[Any]] = {}  # array vr -> the values last set (see _set_typed)
        self._float64_only: dict[tuple[int, ...], bool] = {}
        fmu = FMU3Slave(
            guid=md.guid,
            unzipDirectory=str(self.unzip_dir),
            modelIdentifier=cs.modelIdentifier,
            instanceName=self.name,
        )
        # An FMU that declares hasEventMode but refuses eventModeUsed (Reference-FMUs 0.0.41
        # Roberts: "Event Mode is not supported.") runs without: it then handles its events
        # inside fmi3DoStep, as every FMU without Event Mode does.
        for event_mode in (True, False) if self.event_mode else (False,):
            try:
                fmu.instantiate(
                    loggingOn=logging_on,
                    eventModeUsed=event_mode,
                    earlyReturnAllowed=False,
                    logMessage=self._on_log3,
                )
            except Exception as e:  # fmpy raises a bare Exception when instantiation gives NULL
                failure = e
                continue
            if event_mode != self.event_mode:
                refusal = "; ".join(r.message for r in self._log) or "no message"
                self._log.clear()
                self._errors_logged = 0
                self._note(
                    f"refused eventModeUsed ({refusal}): runs without Event Mode", fmi3Warning
                )
            self.event_mode = event_mode
            break
        else:
            fmu.freeLibrary()
            raise FMUError(
                self.name, "fmi3InstantiateCoSimulation", fmi3Error, None, self._log
            ) from failure
        self._fmu = fmu
        _LIVE[id(self)] = self.name
        pythonfmu_exit.remember(fmu.dll)
        self._component = fmu.component
        self._c_get_f64 = fmu._functions["fmi3GetFloat64"]
        self._c_set_f64 = fmu._functions["fmi3SetFloat64"]
        self._c_do_step = fmu._functions["fmi3DoStep"]
        # fmi3DoStep's out-arguments, allocated once
        self._event = fmi3Boolean()
        self._terminate = fmi3Boolean()
        self._early = fmi3Boolean()
        self._last = fmi3Float64()
        self._step_out = tuple(
            ctypes.byref(x) for x in (self._event, self._terminate, self._early, self._last)
        )
        self._start_time = 0.0
        self._tolerance: float | None = None
        self._reset_arrays()

    def _reset_arrays(self) -> None:
        """The start values of every settable array, the base of setting single elements."""
        self._arrays.clear()
        for element in self._elements.values():
            array = element.array
            if array.causality in ("input", "parameter") and element.start is not None:
                values = self._arrays.setdefault(int(array.valueReference), [None] * element.size)
                values[element.position] = _parse_start(array.type, element.start)

    def _on_log3(self, _env: Any, status: int, category: bytes | None, msg: bytes) -> None:
        self._on_log(None, None, status, category, msg)

    # -- model description -------------------------------------------------------------------

    def variable(self, name: str) -> Any:
        """The fmpy `ModelVariable` called `name`; arrays and Clocks are refused here."""
        variable = super().variable(name)
        why = unsupported(variable)
        if why is not None:
            raise ConfigurationError(f"{self.name}.{name} {why}")
        return variable

    # -- life cycle --------------------------------------------------------------------------

    def setup_experiment(self, start_time: float, tolerance: float | None = None) -> None:
        """Remembered for fmi3EnterInitializationMode (FMI 3.0 has no SetupExperiment)."""
        self.time = start_time
        self.used = True
        self._forget_values()
        self._start_time, self._tolerance = start_time, tolerance

    def enter_initialization_mode(self) -> None:
        """Without stop time, so a run can always be continued (as for FMI 2.0)."""
        self._forget_values()
        self._call(
            "fmi3EnterInitializationMode",
            self._fmu.enterInitializationMode,
            self._tolerance,
            self._start_time,
            None,
        )

    def exit_initialization_mode(self) -> None:
        self._forget_values()
        self._call("fmi3ExitInitializationMode", self._fmu.exitInitializationMode)
        self.initialized = True
        if self.event_mode:  # the FMU is in Event Mode now (FMI 3.0, 4.2.2)
            if self._update_discrete_states(self._start_time):
                raise self._terminated("fmi3UpdateDiscreteStates", fmi3OK, self._start_time, None)
            self._call("fmi3EnterStepMode", self._fmu.enterStepMode)

    def reset(self) -> None:
        """fmi3Reset: back to the instantiated state with default start values, log cleared."""
        self._log.clear()
        self._forget_values()
        self._call("fmi3Reset", self._fmu.reset)
        self._reset_arrays()
        self._worst_status = 0
        self.used = False
        self.initialized = False

    # -- stepping ----------------------------------------------------------------------------

    def _do_step(self, t: float, h: float) -> None:
        start = perf_counter()
        status = self._c_do_step(self._component, t, h, True, *self._step_out)
        self._time["fmi3DoStep"] += perf_counter() - start
        self._calls["fmi3DoStep"] += 1
        if status > fmi3Warning:
            self._raise_status("fmi3DoStep", status)
        if self._terminate.value:
            self._forget_values()
            raise self._terminated("fmi3DoStep", status, t, t + h)
        if self._early.value:
            self._forget_values()
            self._note(
                f"fmi3DoStep returned early at t = {self._last.value:.9g} s (step t = {t:.9g} -> "
                f"{t + h:.9g} s), although the master did not allow early return"
            )
            self._worst_status = max(self._worst_status, fmi3Error)
            raise FMUError(self.name, "fmi3DoStep", fmi3Error, t, self._log)
        if self._event.value and self.event_mode:
            self._handle_event(t, t + h)

    def _handle_event(self, t: float, t_event: float) -> None:
        """Event Mode at the end of a step the FMU flagged with eventHandlingNeeded."""
        self._call("fmi3EnterEventMode", self._fmu.enterEventMode)
        if self._update_discrete_states(t_event):
            raise self._terminated("fmi3UpdateDiscreteStates", fmi3OK, t, t_event)
        self._call("fmi3EnterStepMode", self._fmu.enterStepMode)

    def _update_discrete_states(self, t_event: float) -> bool:
        """fmi3UpdateDiscreteStates until no further update is needed; True: terminate."""
        for _ in range(MAX_EVENT_ITERATIONS):
            need, terminate, *_ = self._call(
                "fmi3UpdateDiscreteStates", self._fmu.updateDiscreteStates
            )
            if terminate or not need:
                return bool(terminate)
        self._note(
            f"discrete states still need an update after {MAX_EVENT_ITERATIONS} calls of "
            f"fmi3UpdateDiscreteStates at t = {t_event:.9g} s"
        )
        raise FMUError(self.name, "fmi3UpdateDiscreteStates", fmi3Error, t_event, self._log)

    def _terminated(self, function: str, status: int, t: float, end: float | None) -> FMUError:
        """terminateSimulation: the FMU ends the run, its values valid at the time reached."""
        last = self._last.value if function == "fmi3DoStep" else (end or t)
        return FMUError(
            self.name,
            function,
            status,
            t,
            self._log,
            step_end=end,
            terminated=True,
            last_successful_time=last,
        )

    def _discarded(self, error: FMUError, start: float, end: float, failed: bool) -> FMUError:
        """fmi3Discard from fmi3DoStep: its own out-arguments say whether the FMU asks to
        terminate and up to where it computed (`Slave._discarded` for the rules)."""
        terminated = bool(self._terminate.value) and not failed
        return FMUError(
            self.name,
            "fmi3DoStep",
            fmi3Discard,
            start,
            self._log,
            step_end=end,
            terminated=terminated,
            retryable=not (terminated or failed),
            last_successful_time=float(self._last.value),
        )

    def _note(self, message: str, status: int = fmi3Error) -> None:
        """A message of the master's own in the instance's log (shown with an FMUError)."""
        self._log.append(LogRecord(self.name, status, "orchestrator", message))

    # -- values ------------------------------------------------------------------------------

    def _only_float64(self, vrs: tuple[int, ...]) -> bool:
        only = self._float64_only.get(vrs)
        if only is None:
            only = self._float64_only[vrs] = all(
                self._types[vr] == "Float64" and vr < ELEMENT_VR_BASE for vr in vrs
            )
        return only

    def get_real(self, vrs: tuple[int, ...]) -> list[float]:
        """`Slave.get_real` on fmi3GetFloat64 (a group with Float32 takes one call per type)."""
        buffer = self._buffers.get(vrs) or self._buffer(vrs)
        if buffer.fresh:
            return buffer.values
        if self._only_float64(vrs):
            n = buffer.size
            start = perf_counter()
            status = self._c_get_f64(self._component, buffer.c_vrs, n, buffer.c_values, n)
            self._time["fmi3GetFloat64"] += perf_counter() - start
            self._calls["fmi3GetFloat64"] += 1
            if status > fmi3Warning:
                self._raise_status("fmi3GetFloat64", status)
            buffer.values = buffer.c_view.tolist()
        else:
            buffer.values = self._get_grouped(vrs)
        buffer.fresh = True
        return buffer.values

    def set_real(self, vrs: tuple[int, ...], values: Sequence[float]) -> None:
        """`Slave.set_real` on fmi3SetFloat64 (with Float32: one call per type)."""
        last = self._last_input
        for vr, v in zip(vrs, values, strict=True):
            if last.get(vr) != v:
                break
        else:
            return
        buffer = self._buffers.get(vrs) or self._buffer(vrs)
        if self._only_float64(vrs):
            buffer.c_values[:] = values
            n = buffer.size
            start = perf_counter()
            status = self._c_set_f64(self._component, buffer.c_vrs, n, buffer.c_values, n)
            self._time["fmi3SetFloat64"] += perf_counter() - start
            self._calls["fmi3SetFloat64"] += 1
            if status > fmi3Warning:
                self._raise_status("fmi3SetFloat64", status)
        else:
            try:
                self._set_grouped(vrs, [float(v) for v in values])
            except FMUError:
                self._forget_values()
                raise
        for vr, v in zip(vrs, values, strict=False):
            last[vr] = float(v)
        for stale in self._stale_after_set.get(vrs) or self._stale_after(vrs):
            stale.fresh = False

    def get_values(self, kind: str, vrs: Sequence[int]) -> list[Any]:
        """Values of one kind, each read with its own type's fmi3Get function."""
        return self._get_grouped(tuple(vrs))

    def _set_values(self, kind: str, vrs: list[int], values: list[Any]) -> None:
        self._set_grouped(tuple(vrs), values)

    def _by_type(self, vrs: tuple[int, ...]) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """Positions in `vrs` grouped by FMI type (one fmi3Get/Set call per type)."""
        groups = self._groups.get(vrs)
        if groups is None:
            positions: dict[str, list[int]] = {}
            for k, vr in enumerate(vrs):
                positions.setdefault(self._types[vr], []).append(k)
            groups = self._groups[vrs] = tuple((t, tuple(p)) for t, p in positions.items())
        return groups

    def _get_grouped(self, vrs: tuple[int, ...]) -> list[Any]:
        out: list[Any] = [None] * len(vrs)
        for type_name, positions in self._by_type(vrs):
            values = self._get_typed(type_name, [vrs[k] for k in positions])
            for k, value in zip(positions, values, strict=True):
                out[k] = value
        return out

    def _set_grouped(self, vrs: tuple[int, ...], values: Sequence[Any]) -> None:
        for type_name, positions in self._by_type(vrs):
            self._set_typed(type_name, [vrs[k] for k in positions], [values[k] for k in positions])

    def _plan(self, vrs: tuple[int, ...]) -> tuple[list[int], int, list[int]]:
        """The FMI value references behind `vrs` (an array once), their number of values and
        the position of each of `vrs` among those values."""
        plan = self._plans.get(vrs)
        if plan is None:
            real: list[int] = []
            offsets: dict[int, int] = {}
            total = 0
            picks = []
            for vr in vrs:
                element = self._elements.get(vr)
                base, size, position = (
                    (vr, 1, 0)
                    if element is None
                    else (int(element.array.valueReference), element.size, element.position)
                )
                if base not in offsets:
                    offsets[base] = total
                    real.append(base)
                    total += size
                picks.append(offsets[base] + position)
            plan = self._plans[vrs] = (real, total, picks)
        return plan

    def _get_typed(self, type_name: str, vrs: list[int]) -> list[Any]:
        real, total, picks = self._plan(tuple(vrs))
        values = self._get_flat(type_name, real, total)
        return [values[k] for k in picks]

    def _get_flat(self, type_name: str, vrs: list[int], n: int) -> list[Any]:
        """fmi3Get<type> of `vrs` (arrays whole): `n` values, in Python types.

        Numbers and Booleans are read through the function pointer into ctypes arrays built
        once per group (fmpy's wrapper builds them at every call: a Feedthrough's 13 types
        recorded each step cost 4x the FMI 2 build's time without this).
        """
        name = "Int64" if type_name == "Enumeration" else type_name
        ctype = _C_TYPES.get(name)
        if ctype is not None:
            key = (name, *vrs)
            arrays = self._c_arrays.get(key)
            if arrays is None:
                arrays = (fmi3ValueReference * len(vrs))(*vrs), (ctype * n)()
                self._c_arrays[key] = arrays
            c_vrs, c_values = arrays
            function = f"fmi3Get{name}"
            start = perf_counter()
            status = self._fmu._functions[function](self._component, c_vrs, len(vrs), c_values, n)
            self._time[function] += perf_counter() - start
            self._calls[function] += 1
            if status > fmi3Warning:
                self._raise_status(function, status)
            return c_values[:]  # Python floats, ints or bools
        fmu = self._fmu
        if type_name == "String":
            c_vrs, c_strings = (fmi3ValueReference * len(vrs))(*vrs), (fmi3String * n)()
            self._call(
                "fmi3GetString", fmu.fmi3GetString, self._component, c_vrs, len(vrs), c_strings, n
            )
            return [v.decode("utf-8", errors="replace") if v else "" for v in c_strings]
        if type_name == "Binary":
            values = self._call("fmi3GetBinary", fmu.getBinary, vrs, n)
            return [(v or b"").hex() for v in values]
        raise ConfigurationError(f"{self.name}: {type_name} values cannot be read")

    def _set_typed(self, type_name: str, vrs: list[int], values: list[Any]) -> None:
        """fmi3Set<type>; an array element sets its whole array: the values last set (the
        start values after instantiation and reset) with the new ones in their places."""
        if any(vr in self._elements for vr in vrs):
            arrays: dict[int, tuple[Any, list[Any]]] = {}  # array vr -> (variable, values)
            scalars: list[tuple[int, Any]] = []
            for vr, value in zip(vrs, values, strict=True):
                element = self._elements.get(vr)
                if element is None:
                    scalars.append((vr, value))
                    continue
                base = int(element.array.valueReference)
                last = self._arrays.get(base) or [None] * element.size
                _, whole = arrays.setdefault(base, (element.array, list(last)))
                whole[element.position] = value
            for array, whole in arrays.values():
                if any(v is None for v in whole):
                    raise ConfigurationError(
                        f"{self.name}.{array.name}: an element is set, but the array has no "
                        "start value for the others"
                    )
            for base, (_, whole) in arrays.items():
                self._set_flat(type_name, [base], whole)
                self._arrays[base] = whole
            if scalars:
                self._set_flat(type_name, [vr for vr, _ in scalars], [v for _, v in scalars])
            return
        self._set_flat(type_name, vrs, values)

    def _set_flat(self, type_name: str, vrs: list[int], values: list[Any]) -> None:
        fmu = self._fmu
        if type_name == "Binary":
            self._call("fmi3SetBinary", fmu.setBinary, vrs, [bytes.fromhex(v) for v in values])
            return
        name = "Int64" if type_name == "Enumeration" else type_name
        if name in ("Float64", "Float32"):
            values = [float(v) for v in values]
        elif name in _INTEGERS:
            values = [int(v) for v in values]
        elif name == "Boolean":
            values = [bool(v) for v in values]
        elif name != "String":
            raise ConfigurationError(f"{self.name}: {type_name} values cannot be set")
        self._call(f"fmi3Set{name}", getattr(fmu, f"set{name}"), vrs, values)


def _parse_start(type_name: str, text: str) -> Any:
    """One element's start value (model description text) in the type the setters take."""
    if type_name in ("Float64", "Float32"):
        return float(text)
    if type_name == "Boolean":
        return text.strip().lower() in ("true", "1")
    if type_name in ("String", "Binary"):
        return text
    return int(text)
