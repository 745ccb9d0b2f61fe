"""The co-simulation master: `Master`, the public entry, and the life cycle of its runs.

A `Master` instantiates the FMUs of a `System` once, compiles the coupling (`plan`) and runs
it as often as asked: `start` resets the instances (fmi2Reset), applies the run's parameters,
initializes them and solves the loops; `advance_to` steps with fixed steps (`fixed_step`,
compiled where it can be: `compiled_step`) or with step-size control (`step_control`); each
communication step (`communication_step`) is a pass over the FMUs and a communication point
(`communication_point`: feedthrough, algebraic loops, discrete connections). `checkpoint` and
`restore` save and continue a run (`run_state`, `checkpoint`); `result` and `summary` report
it (`recording`, `results`).

Instances are created once per `Master` and reused: `start` resets them (fmi2Reset) and applies
the run's parameters. Restoring an FMU state saved right after instantiation would be faster
(measured per FMU, reset + initialization vs. restore + initialization: 30 vs 11 µs for a
minimal pythonfmu FMU, 0.12-0.33 ms vs 0.015-0.05 ms for the cranking FMUs), but the difference
is below 0.1 % of a cranking run, and only fmi2Reset also resets what pythonfmu does not
register as a variable (and is defined by FMI 2.0 to return to the instantiated state), so it
is what `start` uses.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np
from fmpy import extract

from .adapters import open_slave
from .archive import inspect_fmu
from .checkpoint import Checkpoint
from .communication_point import CommunicationPoint
from .communication_step import CommunicationStep
from .errors import ConfigurationError, FMUError
from .fixed_step import FixedStepping
from .graph import CouplingGraph
from .input_binding import Inputs, apply_inputs, bind_inputs, locate
from .options import MasterOptions
from .plan import compile_plan, split_connections
from .recording import Progress, Recording
from .results import Result
from .run_state import RunState, keeps_final_point, zero_counters
from .slave import Slave
from .step_control import AdaptiveStepping
from .system import Experiment, ParameterValue, System
from .validation import validate_system

Parameters = Mapping[str, Mapping[str, ParameterValue]]
DEFAULT_STEP = 1e-3  # [s] when neither the options nor any FMU give a step


class Master:
    """Runs a `System` of FMI 2.0 Co-Simulation FMUs; see the module docstring.

    Use as a context manager (or call `close`): the FMU instances are freed on exit, also
    when a run raises. Typical use::

        with Master(read_ssp("Model2.ssp"), MasterOptions(step=1e-3)) as m:
            res = m.run(3.0, parameters={"Battery": {"SOC_0": 0.9}})
            res["Engine2.omega"], res.summary

    `run` is `start` + `advance_to` + `result`; the three are public for checkpointing.
    """

    def __init__(self, system: System, options: MasterOptions | None = None) -> None:
        self.system = system
        self.options = options or MasterOptions()
        self.slaves: dict[str, Slave] = {}
        self._closed = False
        self._started = False
        self._workdir = Path(tempfile.mkdtemp(prefix="orchestrator-"))
        try:
            self._instantiate()
            real, discrete = split_connections(self.system, self.slaves)
            self.graph = CouplingGraph({name: s.interface for name, s in self.slaves.items()}, real)
            self._plan = compile_plan(self.slaves, self.graph, discrete, self.options)
            self.experiment = self._default_experiment()
            self.step_size = self._resolve_step()
        except BaseException:
            self.close()
            raise
        self.order = self._plan.order
        self._state = state = RunState(y=[0.0] * len(self.graph.sources), h=self.step_size)
        self._point = CommunicationPoint(self._plan, state, self.options)
        step = CommunicationStep(self._plan, state, self.options, self._point)
        self._recording = Recording(self._plan.record, state)
        self._fixed = FixedStepping(
            self._plan, state, self.options, step, self._recording, self.step_size
        )
        self._adaptive = AdaptiveStepping(self._plan, state, self.options, step, self._recording)
        self._termination: dict[str, Any] | None = None
        self._parameters: dict[str, dict[str, ParameterValue]] = {}
        self._wall = 0.0
        self._wall_origin = 0.0

    # -- construction ------------------------------------------------------------------------

    def _instantiate(self) -> None:
        """Extract each distinct FMU file once and instantiate one slave per component."""
        described: dict[Path, Any] = {}
        for component in self.system.components:  # look inside before fmpy touches them
            fmu = component.fmu.resolve()
            if fmu not in described:
                described[fmu] = inspect_fmu(
                    fmu, f"component {component.name!r}: FMU {fmu}", self.options.validate
                )
        self.validation = validate_system(
            self.system, {c.name: described[c.fmu.resolve()] for c in self.system.components}
        )
        self.validation.raise_problems()
        unzipped: dict[Path, Path] = {}
        for component in self.system.components:
            fmu = component.fmu.resolve()
            if fmu not in unzipped:
                target = self._workdir / f"{len(unzipped)}_{fmu.stem}"
                try:
                    unzipped[fmu] = Path(extract(str(fmu), unzipdir=str(target)))
                except OSError as e:  # zipfile's write names no path: a full disk said only
                    raise OSError(  # "[Errno 28] No space left on device"
                        e.errno, f"{fmu.name} cannot be extracted there: {e.strerror}", str(target)
                    ) from e
            self.slaves[component.name] = open_slave(
                component.name, unzipped[fmu], self.options.logging, described[fmu]
            )
        if self.options.needs_states:
            lacking = [n for n, s in self.slaves.items() if not s.can_get_and_set_state]
            if lacking:
                raise ConfigurationError(
                    "strong coupling and adaptive steps need canGetAndSetFMUstate, which "
                    f"{', '.join(lacking)} do(es) not provide"
                )
        if self.options.adaptive:
            lacking = [n for n, s in self.slaves.items() if not s.can_vary_step]
            if lacking:
                raise ConfigurationError(
                    "adaptive steps need canHandleVariableCommunicationStepSize, which "
                    f"{', '.join(lacking)} do(es) not provide (fixed-step FMUs run only with "
                    "a fixed step)"
                )
        for component in self.system.components:
            slave = self.slaves[component.name]
            for name, value in component.parameters.items():
                slave.start_value(name, value)

    def _default_experiment(self) -> Experiment:
        """The system's default experiment, completed from the FMUs' DefaultExperiments.

        Start and stop come from the SSP, else from the FMUs (start: the latest any declares;
        stop: the earliest); the step from the options, else from the FMUs (see
        `_resolve_step`); the tolerance is per FMU (see `_tolerance`).
        """
        own = self.system.experiment
        declared = [s.experiment for s in self.slaves.values() if s.experiment is not None]

        def values(attribute: str) -> list[float]:
            return [float(v) for d in declared if (v := getattr(d, attribute)) is not None]

        starts, stops, steps = values("startTime"), values("stopTime"), values("stepSize")
        start = own.start if own.start is not None else max(starts, default=None)
        stop = own.stop if own.stop is not None else min(stops, default=None)
        if start is not None and stop is not None and stop < start:
            stop = None  # inconsistent declarations: no default stop rather than a wrong one
        return Experiment(start, stop, min(steps, default=None), own.tolerance)

    def _resolve_step(self) -> float:
        """The communication step; fixed-step FMUs get their number of substeps per step."""
        fixed = {n: s.fixed_step for n, s in self.slaves.items() if s.fixed_step is not None}
        h = self.options.step
        if h is None:
            h = max(fixed.values()) if fixed else self.experiment.step or DEFAULT_STEP
        for name, grid in fixed.items():
            k = round(h / grid)
            if k < 1 or abs(k * grid - h) > 1e-9 * h:
                raise ConfigurationError(
                    f"step {h:g} s is not a whole multiple of the fixed step {grid:g} s of "
                    f"{name} (canHandleVariableCommunicationStepSize = false)"
                )
            self.slaves[name].substeps = k
        return float(h)

    def _tolerance(self, slave: Slave) -> float | None:
        if self.options.tolerance is not None:
            return self.options.tolerance
        if slave.experiment is not None and slave.experiment.tolerance is not None:
            return float(slave.experiment.tolerance)
        return None

    # -- life cycle --------------------------------------------------------------------------

    def __enter__(self) -> Master:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Free every FMU instance and delete the extracted FMUs. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._started = False
        for slave in self.slaves.values():
            slave.close()
        shutil.rmtree(self._workdir, ignore_errors=True)

    @contextmanager
    def _session(self) -> Iterator[None]:
        """Account wall time; after fmi2Fatal release every instance (the master is unusable)."""
        if self._closed:
            raise ConfigurationError("the master is closed")
        start = perf_counter()
        try:
            yield
        except BaseException as e:
            self._started = False  # the FMUs are mid-step: only start/restore may follow
            if isinstance(e, FMUError) and any(s.failed_fatally for s in self.slaves.values()):
                self.close()
            raise
        finally:
            self._wall += perf_counter() - start

    @property
    def time(self) -> float:
        """The current communication point."""
        return self._state.t

    # -- running -----------------------------------------------------------------------------

    def run(
        self,
        stop_time: float | None = None,
        parameters: Parameters | None = None,
        start_time: float | None = None,
        progress: Progress | None = None,
        inputs: Inputs | None = None,
    ) -> Result:
        """Reset, initialize with `parameters` ({component: {variable: value}}), run, return.

        `stop_time` and `start_time` default to the default experiment (`self.experiment`);
        `inputs` drives unconnected inputs from a table (see `orchestrator.inputs`). If an FMU
        ends the simulation early, the result ends there (`summary["termination"]`).
        """
        stop = self.experiment.stop if stop_time is None else stop_time
        if stop is None:
            raise ConfigurationError(
                "no stop time given, and neither the SSP nor the FMUs declare a DefaultExperiment "
                "stopTime"
            )
        self.start(parameters, start_time, inputs)
        self.advance_to(stop, progress)
        return self.result()

    def start(
        self,
        parameters: Parameters | None = None,
        start_time: float | None = None,
        inputs: Inputs | None = None,
    ) -> None:
        """Reset the instances, apply parameters, initialize and solve the loops at start_time.

        Parameters override the system's (SSP) values for this run only; unknown components or
        variables raise `ConfigurationError` before any FMU is touched, as do input-table
        columns that name no unconnected input.
        """
        if start_time is None:
            start_time = self.experiment.start if self.experiment.start is not None else 0.0
        merged = self._merge_parameters(parameters or {})
        state = self._state
        state.inputs, state.table = bind_inputs(self.system, self.slaves, inputs)
        state.counters = zero_counters()
        state.events = []
        state.notes = []
        self._termination = None
        state.jacobians = {}
        self._wall = 0.0
        with self._session():
            self._initialize_instances(merged, start_time, solve=True)
            state.t_prev = state.y_prev = None
            state.k = 1
            state.h = self.step_size
            self._recording.recorder.clear()
            self._recording.record()
            self._started = True

    def locate(self, name: str, where: str) -> tuple[str, str]:
        """(component, variable) named by "component.variable", or by the bare variable name
        in a one-component system; `where` starts the error message if there is no such one.
        """
        return locate(self.slaves, name, where)

    def _merge_parameters(self, parameters: Parameters) -> dict[str, dict[str, ParameterValue]]:
        unknown = [c for c in parameters if c not in self.slaves]
        if unknown:
            raise ConfigurationError(
                f"parameters for unknown component(s) {', '.join(map(repr, unknown))}; "
                f"components: {', '.join(self.slaves)}"
            )
        merged = {}
        for component in self.system.components:
            values = dict(component.parameters) | dict(parameters.get(component.name, {}))
            slave = self.slaves[component.name]
            merged[component.name] = {n: slave.start_value(n, v) for n, v in values.items()}
        return merged

    def _initialize_instances(
        self, parameters: dict[str, dict[str, ParameterValue]], start_time: float, solve: bool
    ) -> None:
        """Reset (if used), set up, parameterize and initialize every instance.

        With `solve` the loops are solved in initialization mode, and again after
        fmi2ExitInitializationMode, because FMUs may compute their initial state only on exit.
        """
        state, point = self._state, self._point
        for slave in self.slaves.values():
            slave.reset_stats()
            if slave.used:
                slave.reset()
        self._parameters = parameters
        state.start_time = state.t = self._wall_origin = start_time
        state.discrete_last = None
        for slave in self.slaves.values():
            slave.setup_experiment(start_time, self._tolerance(slave))
        for name, values in parameters.items():
            if values:
                self.slaves[name].set_start_values(values)
        if state.inputs:
            apply_inputs(state.inputs, state.table, start_time)
        for slave in self.slaves.values():
            slave.enter_initialization_mode()
        if solve:
            point.read_sources()
            point.resolve()
        for slave in self.slaves.values():
            slave.exit_initialization_mode()
        if solve:
            point.read_sources()
            point.resolve()

    def advance_to(self, stop_time: float, progress: Progress | None = None) -> None:
        """Step from the current time to exactly `stop_time`, recording every accepted point.

        `progress(t, stop_time)` is called after each accepted communication point.
        """
        if self._termination is not None:
            end = self._termination
            raise ConfigurationError(
                f"the run ended at t = {end['time']:.9g} s ({end['component']} asked to "
                "terminate); call start() for a new run"
            )
        if not self._started:
            raise ConfigurationError("call start() or restore() before advance_to()")
        if stop_time < self._state.t:
            raise ConfigurationError(
                f"stop_time {stop_time} lies before the current time {self._state.t}"
            )
        with self._session():
            try:
                if self.options.adaptive:
                    self._adaptive.advance(stop_time, progress)
                else:
                    self._fixed.advance(stop_time, progress)
            except FMUError as e:
                if not e.terminated:
                    raise
                self._end_run(e)

    def _end_run(self, e: FMUError) -> None:
        """An FMU asked to terminate: the run ends (it cannot be continued, only restarted).

        A single FMU ends where it stopped: if its fmi2LastSuccessfulTime lies inside the
        discarded step, its values there are the final point (as fmpy.simulate_fmu records
        them; Stair ends at (9 s, 10)). A system ends at the last communication point all
        components reached, the start of the discarded step: the FMUs that stepped before
        the terminating one in the pass are past it, the others not.
        """
        state = self._state
        if keeps_final_point(self.slaves, state, e):
            state.t = e.last_successful_time
            self._recording.record()
        reasons = [r.message for r in e.log if r.message]
        self._termination = {
            "component": e.component,
            "time": state.t,
            "last_successful_time": e.last_successful_time,
            "step": [e.time, e.step_end],
            "reason": reasons[-1] if reasons else f"{e.function}: terminate (no message)",
        }
        self._started = False

    # -- checkpoints -------------------------------------------------------------------------

    def checkpoint(self) -> Checkpoint:
        """Everything needed to continue from this communication point (see checkpoint.py)."""
        if not self._started:
            raise ConfigurationError("nothing to checkpoint: call start() first")
        lacking = [n for n, s in self.slaves.items() if not s.can_serialize_state]
        if lacking:
            raise ConfigurationError(
                f"checkpoints need canSerializeFMUstate, which {', '.join(lacking)} lack(s)"
            )
        with self._session():
            states = {name: s.serialize_state() for name, s in self.slaves.items()}
        state, recorder = self._state, self._recording.recorder
        result_time, result_values = recorder.arrays()
        return Checkpoint(
            time=state.t,
            start_time=state.start_time,
            step=state.h,
            grid_index=state.k,
            coupling=np.array(state.y, dtype=float),
            history_time=state.t_prev,
            history_coupling=np.array(state.y_prev or [], dtype=float),
            counters=dict(state.counters),
            parameters={c: dict(v) for c, v in self._parameters.items()},
            events=tuple(dict(e) for e in state.events),
            jacobians={k: j.copy() for k, j in state.jacobians.items()},
            fmu_states=states,
            result_names=recorder.names,
            result_time=result_time,
            result_values=result_values,
            result_strings={k: v.tolist() for k, v in recorder.strings().items()},
        )

    def restore(self, checkpoint: Checkpoint, inputs: Inputs | None = None) -> None:
        """Continue from `checkpoint`, taken by this master or another one of the same system.

        The instances are re-initialized with the checkpoint's parameters (so even state an
        FMU derives at initialization matches), then get their serialized states back.
        Call-timing statistics restart; counters and recorded results come from the checkpoint.
        """
        cp, state, recorder = checkpoint, self._state, self._recording.recorder
        if set(cp.fmu_states) != set(self.slaves) or cp.coupling.size != len(state.y):
            raise ConfigurationError(
                f"checkpoint of components {sorted(cp.fmu_states)} with {cp.coupling.size} "
                f"coupling signals does not fit this system ({sorted(self.slaves)}, "
                f"{len(state.y)} signals)"
            )
        if cp.result_names != recorder.names:
            raise ConfigurationError("checkpoint records other signals than MasterOptions.record")
        state.inputs, state.table = bind_inputs(self.system, self.slaves, inputs)
        self._termination = None
        state.notes = []
        self._wall = 0.0
        with self._session():
            self._initialize_instances(cp.parameters, cp.start_time, solve=False)
            for name, slave in self.slaves.items():
                slave.deserialize_state(cp.fmu_states[name])
            state.t = self._wall_origin = cp.time
            state.h = cp.step
            state.k = cp.grid_index
            state.y = cp.coupling.tolist()
            state.t_prev = cp.history_time
            state.y_prev = cp.history_coupling.tolist() if cp.history_time is not None else None
            state.counters = zero_counters() | dict(cp.counters)
            state.events = [dict(e) for e in cp.events]
            state.jacobians = {int(k): j.copy() for k, j in cp.jacobians.items()}
            recorder.load(cp.result_time, cp.result_values, cp.result_strings)
            self._started = True

    # -- results -----------------------------------------------------------------------------

    def result(self, since: int = 0) -> Result:
        """The signals recorded so far and the run summary; with ``since`` only the rows from
        that one on (a caller that advances in chunks reads each chunk once, not the whole
        recording again: ``testcell.cell``'s crank read it 28 times per start attempt)."""
        recorder = self._recording.recorder
        time, values = recorder.arrays(since)
        return Result(
            time,
            recorder.names,
            values,
            self.summary(),
            self._plan.record.types,
            recorder.strings(since),
        )

    def summary(self) -> dict[str, Any]:
        """Counts, loop statistics and per-FMU timing of the current run.

        Times are wall-clock seconds since `start` (or `restore`); `master_time` is the wall
        time not spent inside FMI calls; `real_time_factor` is simulated time / wall time
        (> 1: faster than real time).
        """
        opts, state = self.options, self._state
        fmus = {}
        fmu_time = 0.0
        for name, slave in self.slaves.items():
            stats = slave.stats
            fmus[name] = {"calls": stats.calls, "time": stats.time, "total_time": stats.total_time}
            fmu_time += stats.total_time
        wall = self._wall
        simulated = state.t - self._wall_origin
        master_time = wall - fmu_time
        steps = state.counters["steps"]
        fed = {(plan.slave.name, vr) for plan in state.inputs for vr in plan.vrs}
        return {
            "system": self.system.name,
            # left at their start values: neither connected nor fed by an input table
            "unconnected_inputs": [
                text
                for text, (c, v) in zip(
                    self.validation.unconnected, self.validation.undriven, strict=True
                )
                if (c, self.slaves[c].vr(v)) not in fed
            ],
            "algorithm": opts.algorithm,
            "order": list(self.order) if opts.algorithm == "gauss-seidel" else None,
            "extrapolation": opts.extrapolation,
            "loop_solver": opts.loop_solver,
            "strong_coupling": opts.strong_coupling,
            "adaptive": opts.adaptive,
            "hot_path": self._fixed.hot_path,
            "loops": [loop.label for loop in self.graph.loops],
            "step": self.step_size,
            "start_time": state.start_time,
            "time": state.t,
            "termination": None if self._termination is None else dict(self._termination),
            "notes": list(state.notes),
            **state.counters,
            "events": [dict(e) for e in state.events],
            "wall_time": wall,
            "fmu_time": fmu_time,
            "master_time": master_time,
            "master_share": master_time / wall if wall > 0 else math.nan,
            "master_time_per_step": master_time / steps if steps else math.nan,
            "real_time_factor": simulated / wall if wall > 0 else math.nan,
            "fmus": fmus,
        }
