"""The co-simulation master: stepping algorithms, loop solving, step control, checkpoints.

A communication step from t to t + h has two parts.

1. The pass. Every component gets its connected inputs, held constant over the step, and does
   fmi2DoStep(t, h). Jacobi steps all components with predicted inputs (extrapolated from
   the communication points t and before); Gauss-Seidel steps them one after the other in
   `order`, and a component stepped later uses the end-of-step outputs of those already
   stepped. With `extrapolation=1` every held value represents the step midpoint t + h/2
   (linear extrapolation of the last two points, or for Gauss-Seidel the mean of the start and
   end values of a component already stepped); with 0 it is the start value (extrapolated)
   or the end value (already stepped). With strong coupling the step is then repeated from
   the saved FMU states until the held values agree with the ones the resolved end-of-step
   values imply (Newton with a reused finite-difference Jacobian, or Aitken-accelerated fixed
   point; see `_couple`).
2. The communication point. Outputs with direct feedthrough are re-evaluated with inputs at
   t + h, in the topological order of the dependency graph; algebraic loops are solved there
   (and at initialization) by iterating their torn connection values with setReal/getReal.
   Afterwards every connected input equals its source output at t + h.

The hot path (pass, resolution, loop solving) keeps coupling values in Python lists and index
tuples compiled once: the vectors are a few values long, where numpy's per-operation overhead
(about 1 µs) would cost more than the arithmetic. Each FMU's coupled outputs and recorded Real
variables are read in one getReal, which the slave answers from its cache while they are
current. numpy appears at the edges (results, checkpoints, the step-size error). Fixed-step
runs normally take the same step compiled (`compiled_step`, `_step.pyx`: these structures
flattened into C arrays, bit-identical results); this Python step is its reference and the
fallback for everything it does not cover.

Step control by step doubling compares one step h with two steps h/2 from the same saved
state (FMU states and the master's own state) and keeps the two half steps if the scaled
difference on the coupling signals is <= 1.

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
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np
from fmpy import extract

from .adapters import open_slave
from .archive import inspect_fmu
from .checkpoint import Checkpoint
from .compiled_step import CompiledStep, reason
from .errors import ConfigurationError, ConvergenceError, ConvergenceWarning, FMUError
from .fmi_types import integer_range, integer_range_problem
from .graph import CouplingGraph, GetOutputs, Operation, SetInputs
from .inputs import InputTable
from .loops import Tolerance, fixed_point, newton, single_pass
from .options import MasterOptions
from .results import Recorder, Result
from .slave import Slave
from .system import Connection, Experiment, ParameterValue, System
from .validation import validate_system

Progress = Callable[[float, float], None]
Parameters = Mapping[str, Mapping[str, ParameterValue]]
Inputs = InputTable | np.ndarray | str | Path
DEFAULT_STEP = 1e-3  # [s] when neither the options nor any FMU give a step

_SET, _GET, _LOOP = 0, 1, 2
# Key of the strong-coupling iteration's inverse Jacobian next to the loops' (0, 1, ...).
COUPLING = -1


@dataclass(frozen=True)
class _Wiring:
    """A component's coupled ports as value references and indices into the source vector."""

    slave: Slave
    in_vrs: tuple[int, ...]
    in_conn: tuple[int, ...]  # connection index of each coupled input
    in_src: tuple[int, ...]  # source index feeding each coupled input
    out_vrs: tuple[int, ...]
    out_src: tuple[int, ...]  # source index of each coupled output
    reads: tuple[int, ...]  # out_vrs first, then the other recorded Real variables: one getReal


@dataclass(frozen=True)
class _LoopPlan:
    tear_sets: tuple[tuple[Slave, tuple[int, ...], tuple[int, ...]], ...]  # torn inputs <- x[pos]
    operations: tuple[tuple[int, Any, Any, Any], ...]
    tear_src: tuple[int, ...]  # source index of each torn connection


@dataclass(frozen=True)
class _DiscreteLink:
    """A connection outside the Real graph: Integer/Boolean/String, or Integer -> Real."""

    src: Slave
    src_kind: str
    src_vr: int
    dst: Slave
    dst_kind: str
    dst_vr: int


@dataclass(frozen=True)
class _InputPlan:
    """Inputs of one component and kind driven by columns of an input table."""

    slave: Slave
    kind: str
    vrs: tuple[int, ...]
    columns: tuple[str, ...]
    continuous: bool


@dataclass
class _Snapshot:
    """What a rejected step is rolled back to: FMU state handles plus the master's state."""

    states: dict[str, Any]
    t: float
    y: list[float]
    t_prev: float | None
    y_prev: list[float] | None


def _zero_counters() -> dict[str, int]:
    return {
        "steps": 0,
        "rejected_steps": 0,
        "loop_solves": 0,
        "loop_iterations": 0,
        "loop_evaluations": 0,
        "max_loop_iterations": 0,
        "coupling_iterations": 0,
        "discarded_steps": 0,
    }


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
            real, self._discrete = self._split_connections()
            self.graph = CouplingGraph({name: s.interface for name, s in self.slaves.items()}, real)
            self._compile()
            self.experiment = self._default_experiment()
            self.step_size = self._resolve_step()
        except BaseException:
            self.close()
            raise
        self._fixed_grid = any(not s.can_vary_step for s in self.slaves.values())
        self._discrete_last: list[Any] | None = None
        self._inputs: tuple[_InputPlan, ...] = ()
        self._table: InputTable | None = None
        self._termination: dict[str, Any] | None = None
        self._notes: list[str] = []
        self._counters = _zero_counters()
        self._events: list[dict[str, Any]] = []
        self._jacobians: dict[int, np.ndarray] = {}
        # The inputs the components held over the step just taken (`_pass`), while its end
        # point is resolved: where the loop iterations start (see `_solve_loop`).
        self._held_inputs: list[float] | None = None
        self._parameters: dict[str, dict[str, ParameterValue]] = {}
        self._start_time = 0.0
        self._t = 0.0
        self._k = 0
        self._h = self.step_size
        self._y = [0.0] * len(self.graph.sources)
        self._t_prev: float | None = None
        self._y_prev: list[float] | None = None
        self._wall = 0.0
        self._wall_origin = 0.0
        self._stepper: CompiledStep | None = None  # built at the first run that can use it
        self._hot_path = "python"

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
                unzipped[fmu] = Path(extract(str(fmu), unzipdir=str(target)))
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

    def _compile(self) -> None:
        """Turn the graph into value references and index arrays for the hot loop."""
        g, opts = self.graph, self.options
        self._src_of = tuple(g.source_of)
        recorded = self._compile_record(opts.record)
        wiring = {}
        for name, slave in self.slaves.items():
            conns = [i for i, c in enumerate(g.connections) if c.dst == name]
            srcs = [s for s, (c, _) in enumerate(g.sources) if c == name]
            out_vrs = tuple(slave.real_vr(g.sources[s][1]) for s in srcs)
            extra = (vr for vr in recorded.get(name, ()) if vr not in out_vrs)
            wiring[name] = _Wiring(
                slave,
                tuple(slave.real_vr(g.connections[i].dst_var) for i in conns),
                tuple(conns),
                tuple(self._src_of[i] for i in conns),
                out_vrs,
                tuple(srcs),
                out_vrs + tuple(dict.fromkeys(extra)),
            )
        self._wiring = wiring
        self._record_plan = tuple(
            (wiring[c].slave, wiring[c].reads, tuple(wiring[c].reads.index(vr) for vr in vrs))
            for c, vrs in recorded.items()
        )

        order = opts.order if opts.order is not None else g.gauss_seidel_order()
        if sorted(order) != sorted(self.slaves):
            raise ConfigurationError(
                f"MasterOptions.order {list(order)} must list every component once: "
                f"{list(self.slaves)}"
            )
        self.order = tuple(order)
        self._jacobi_stages = (tuple(wiring[n] for n in self.slaves),)
        if opts.algorithm == "gauss-seidel":
            self._stages = tuple((wiring[n],) for n in self.order)
        else:
            self._stages = self._jacobi_stages

        self._operations = self._compile_operations(g.schedule)
        plans = []
        for loop in g.loops:
            by_component: dict[str, list[int]] = {}
            for position, i in enumerate(loop.tears):
                by_component.setdefault(g.connections[i].dst, []).append(position)
            tear_sets = tuple(
                (
                    self.slaves[c],
                    tuple(self.slaves[c].real_vr(g.connections[loop.tears[p]].dst_var) for p in ps),
                    tuple(ps),
                )
                for c, ps in by_component.items()
            )
            plans.append(
                _LoopPlan(
                    tear_sets,
                    self._compile_operations(loop.schedule),
                    tuple(self._src_of[i] for i in loop.tears),
                )
            )
        self._loop_plans = tuple(plans)

    def _compile_record(self, record: tuple[str, ...] | None) -> dict[str, tuple[int, ...]]:
        """Recording plan: Real signals batched per component (the hot path), then the rest.

        Columns are ordered Real, then Integer/Boolean, then String, grouped per component in
        the order asked for; None records every output of every type. Returns the recorded
        Real value references per component, which `_compile` merges into its reads.
        """
        names = record
        if names is None:
            names = tuple(f"{c}.{v}" for c, s in self.slaves.items() for v in s.outputs)
        rank = {"Real": 0, "Integer": 1, "Boolean": 1, "String": 2}
        groups: dict[tuple[int, str, str], list[str]] = {}  # (rank, component, kind) -> vars
        for full in names:
            component, _, variable = full.partition(".")
            if component not in self.slaves or not variable:
                raise ConfigurationError(
                    f"record entry {full!r}: expected 'component.variable' with a component "
                    f"of {list(self.slaves)}"
                )
            kind = self.slaves[component].kind(variable)
            groups.setdefault((rank[kind], component, kind), []).append(variable)
        ordered = sorted(groups.items(), key=lambda item: item[0][0])  # stable within a rank

        def plan(r: int) -> list[tuple[Slave, str, tuple[int, ...]]]:
            return [
                (self.slaves[c], kind, tuple(self.slaves[c].vr(v) for v in vs))
                for (rk, c, kind), vs in ordered
                if rk == r
            ]

        recorded = {slave.name: vrs for slave, _, vrs in plan(0)}
        self._record_discrete = tuple(plan(1))
        self._record_strings = tuple((slave, vrs) for slave, _, vrs in plan(2))
        self._record_types = tuple(kind for (_, _, kind), vs in ordered for _ in vs)
        all_names = tuple(f"{c}.{v}" for (_, c, _), vs in ordered for v in vs)
        string_names = tuple(f"{c}.{v}" for (r, c, _), vs in ordered if r == 2 for v in vs)
        self._recorder = Recorder(all_names, string_names)
        return recorded

    def _split_connections(self) -> tuple[list[Connection], tuple[_DiscreteLink, ...]]:
        """Real connections (the graph's) and the typed rest.

        `validate_system` has already enforced the type rule: both ends of the same type
        (Enumeration counts as Integer), or an Integer output driving a Real input, which SSP
        1.0 allows since every Integer is exactly a Real.
        """
        real, discrete = [], []
        for c in self.system.connections:
            src, dst = self.slaves[c.src], self.slaves[c.dst]
            src_kind, dst_kind = src.kind(c.src_var), dst.kind(c.dst_var)
            if src_kind == dst_kind == "Real":
                real.append(c)
            else:
                link = _DiscreteLink(
                    src, src_kind, src.vr(c.src_var), dst, dst_kind, dst.vr(c.dst_var)
                )
                discrete.append(link)
        return real, tuple(discrete)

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

    def _compile_operations(
        self, ops: tuple[Operation, ...]
    ) -> tuple[tuple[int, Any, Any, Any], ...]:
        g = self.graph
        compiled = []
        for op in ops:
            if isinstance(op, SetInputs):
                slave = self.slaves[op.component]
                vrs = tuple(slave.real_vr(g.connections[i].dst_var) for i in op.connections)
                compiled.append((_SET, slave, vrs, tuple(self._src_of[i] for i in op.connections)))
            elif isinstance(op, GetOutputs):
                # All coupled outputs of the component in its one read (current values, also
                # of those the schedule reads later again, which the slave then serves cached).
                w = self._wiring[op.component]
                compiled.append((_GET, w.slave, w.reads, tuple(enumerate(w.out_src))))
            else:
                compiled.append((_LOOP, None, None, op.loop))
        return tuple(compiled)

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
        return self._t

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
        self._bind_inputs(inputs)
        self._counters = _zero_counters()
        self._events = []
        self._notes = []
        self._termination = None
        self._jacobians = {}
        self._wall = 0.0
        with self._session():
            self._initialize_instances(merged, start_time, solve=True)
            self._t_prev = self._y_prev = None
            self._k = 1
            self._h = self.step_size
            self._recorder.clear()
            self._record()
            self._started = True

    def _bind_inputs(self, inputs: Inputs | None) -> None:
        """Check an input table against the system and group its columns per FMU and kind."""
        if inputs is None:
            self._inputs, self._table = (), None
            return
        table = InputTable.load(inputs)
        connected = {(c.dst, c.dst_var) for c in self.system.connections}
        grouped: dict[tuple[str, str, bool], list[tuple[int, str]]] = {}
        for column in table.columns:
            where = f"{table.origin}: column {column!r}"
            component, variable = self.locate(column, where)
            slave = self.slaves[component]
            if variable not in slave.inputs:
                raise ConfigurationError(
                    f"{where}: {component}.{variable} is not an input "
                    f"(inputs: {', '.join(slave.inputs) or 'none'})"
                )
            if (component, variable) in connected:
                raise ConfigurationError(f"{where}: {component}.{variable} is already connected")
            kind = slave.kind(variable)
            if kind == "String":
                raise ConfigurationError(f"{where}: String inputs cannot come from a table")
            values = table.columns[column]
            if kind != "Real" and not np.all(values == np.round(values)):
                raise ConfigurationError(f"{where}: {kind} input with non-integer values")
            if kind == "Integer":
                declared = (slave.variables[variable].type, slave.fmi_version)
                low, high = integer_range(*declared)
                outside = np.flatnonzero((values < low) | (values > high))
                if outside.size:
                    k = int(outside[0])
                    problem = integer_range_problem(float(values[k]), *declared)
                    raise ConfigurationError(f"{where}: at t = {table.time[k]:g} s {problem}")
            if kind == "Boolean" and not np.all((values == 0) | (values == 1)):
                raise ConfigurationError(f"{where}: Boolean input with values other than 0/1")
            continuous = kind == "Real" and slave.variables[variable].variability == "continuous"
            key = (component, kind, continuous)
            grouped.setdefault(key, []).append((slave.vr(variable), column))
        self._inputs = tuple(
            _InputPlan(self.slaves[c], kind, *map(tuple, zip(*cols, strict=True)), continuous)
            for (c, kind, continuous), cols in grouped.items()
        )
        self._table = table

    def locate(self, name: str, where: str) -> tuple[str, str]:
        """(component, variable) named by "component.variable", or by the bare variable name
        in a one-component system; `where` starts the error message if there is no such one.
        """
        component, _, variable = name.partition(".")
        if component not in self.slaves:
            if len(self.slaves) != 1:
                raise ConfigurationError(
                    f"{where}: expected 'component.variable' with a component of "
                    f"{', '.join(self.slaves)}"
                )
            component, variable = next(iter(self.slaves)), name
        if variable not in self.slaves[component].variables:
            raise ConfigurationError(f"{where}: {component} has no variable {variable!r}")
        return component, variable

    def _apply_inputs(self, t: float, midpoint: bool = False) -> None:
        """Set the table-driven inputs to their values at t (with `midpoint`: continuous only)."""
        table = self._table
        for plan in self._inputs:
            if midpoint and not plan.continuous:
                continue
            values = [table.sample(c, t, plan.continuous) for c in plan.columns]
            if plan.kind == "Real":
                plan.slave.set_real(plan.vrs, values)
            else:
                cast = bool if plan.kind == "Boolean" else int
                plan.slave.set_values(plan.kind, plan.vrs, [cast(round(v)) for v in values])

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
        for slave in self.slaves.values():
            slave.reset_stats()
            if slave.used:
                slave.reset()
        self._parameters = parameters
        self._start_time = self._t = self._wall_origin = start_time
        self._discrete_last = None
        for slave in self.slaves.values():
            slave.setup_experiment(start_time, self._tolerance(slave))
        for name, values in parameters.items():
            if values:
                self.slaves[name].set_start_values(values)
        if self._inputs:
            self._apply_inputs(start_time)
        for slave in self.slaves.values():
            slave.enter_initialization_mode()
        if solve:
            self._read_sources()
            self._communication_point()
        for slave in self.slaves.values():
            slave.exit_initialization_mode()
        if solve:
            self._read_sources()
            self._communication_point()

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
        if stop_time < self._t:
            raise ConfigurationError(
                f"stop_time {stop_time} lies before the current time {self._t}"
            )
        with self._session():
            try:
                if self.options.adaptive:
                    self._advance_adaptive(stop_time, progress)
                else:
                    self._advance_fixed(stop_time, progress)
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
        last = e.last_successful_time
        if self._keeps_final_point(e):
            self._t = last
            self._record()
        reasons = [r.message for r in e.log if r.message]
        self._termination = {
            "component": e.component,
            "time": self._t,
            "last_successful_time": e.last_successful_time,
            "step": [e.time, e.step_end],
            "reason": reasons[-1] if reasons else f"{e.function}: terminate (no message)",
        }
        self._started = False

    def _keeps_final_point(self, e: FMUError) -> bool:
        """Whether a termination `e` leaves a final point to record (see `_end_run`)."""
        last = e.last_successful_time
        return (
            e.terminated
            and len(self.slaves) == 1
            and last is not None
            and self._t < last <= (e.step_end if e.step_end is not None else last)
        )

    def _advance_fixed(self, stop_time: float, progress: Progress | None) -> None:
        """Steps land on the grid start_time + k·h; an off-grid stop time adds a short step.

        Not so with a fixed-step FMU: the run ends on the last grid point before stop_time.
        """
        why = reason(self)
        self._hot_path = "compiled" if why is None else f"python: {why}"
        if why is None:
            if self._stepper is None:
                self._stepper = CompiledStep(self)
            if not self._stepper.advance(stop_time, progress):
                self._notes.append(self._off_grid_note(stop_time))
            return
        h = self.step_size
        snap = 1e-9 * h
        while stop_time - self._t > snap:
            grid = self._start_time + self._k * h
            on_grid = grid - stop_time <= snap
            if not on_grid and self._fixed_grid:
                self._notes.append(self._off_grid_note(stop_time))
                break
            t_new = stop_time if abs(grid - stop_time) <= snap or not on_grid else grid
            self._step_retrying(self._t, t_new)
            if on_grid:
                self._k += 1
            self._accept(stop_time, progress)

    def _off_grid_note(self, stop_time: float) -> str:
        return (
            f"stop time {stop_time:.9g} s is off the fixed-step grid (h = {self.step_size:g} s): "
            f"ended at {self._t:.9g} s, without a short last step"
        )

    def _step_retrying(self, t: float, t_new: float) -> None:
        """`_step`, redone as two half steps after a discard if `retry_discards` allows it."""
        if not self.options.retry_discards:
            self._step(t, t_new)
            return
        snapshot = self._snapshot()
        try:
            try:
                self._step(t, t_new)
                return
            except FMUError as e:
                if not (e.retryable or e.terminated) or self._keeps_final_point(e):
                    raise
                self._rollback(snapshot)  # also a termination leaves a consistent system
                if e.terminated or self._fixed_grid or 0.5 * (t_new - t) < self.options.h_min:
                    raise
            self._counters["discarded_steps"] += 1
        finally:
            self._free_states(snapshot.states)
        t_mid = t + 0.5 * (t_new - t)
        self._step_retrying(t, t_mid)
        self._step_retrying(t_mid, t_new)

    def _advance_adaptive(self, stop_time: float, progress: Progress | None) -> None:
        opts = self.options
        tol = opts.step_tolerance
        exponent = -1.0 / (opts.coupling_order + 1)
        while stop_time - self._t > 1e-3 * opts.h_min:
            t = self._t
            remaining = stop_time - t
            h = min(self._h, opts.h_max)
            if h >= remaining or remaining - h < opts.h_min:
                h = remaining if remaining <= opts.h_max else 0.5 * remaining
            t_new = stop_time if h == remaining else t + h
            shortened = h < min(self._h, opts.h_max)
            snapshot = self._snapshot()
            try:
                try:
                    self._step(t, t_new)
                    y_big, r_big = np.array(self._y), np.array(self._read_record())
                    self._rollback(snapshot)
                    t_mid = t + 0.5 * (t_new - t)
                    self._step(t, t_mid)
                    row_mid = self._read_row()
                    self._step(t_mid, t_new)
                except FMUError as e:
                    if not (e.retryable or e.terminated) or self._keeps_final_point(e):
                        raise
                    self._rollback(snapshot)
                    if e.terminated or h <= opts.h_min:
                        raise
                    self._counters["discarded_steps"] += 1
                    self._counters["rejected_steps"] += 1
                    self._h = max(opts.h_min, 0.5 * h)
                    continue
                y_small = np.array(self._y)
                scale = np.maximum(np.abs(y_small), np.abs(y_big))
                error = tol.error((y_small - y_big).tolist(), scale.tolist())
                r = np.array(self._read_record())
                if r.size:  # the recorded Real outputs, too (issue 11)
                    r_scale = np.maximum(np.abs(r), np.abs(r_big))
                    error = max(error, tol.error((r - r_big).tolist(), r_scale.tolist()))
                factor = (
                    opts.max_factor
                    if error == 0.0
                    else min(opts.max_factor, max(opts.min_factor, opts.safety * error**exponent))
                )
                if error <= 1.0 or h <= opts.h_min:
                    if error > 1.0:
                        self._not_converged(
                            "step size control",
                            error,
                            0,
                            f"h = h_min = {h:.3g} s; "
                            + self._worst_source(y_small - y_big, scale, tol),
                        )
                    self._recorder.append(t_mid, *row_mid)
                    self._counters["steps"] += 1
                    if progress is not None:
                        progress(t_mid, stop_time)
                    self._accept(stop_time, progress)
                    if not (shortened and factor >= 1.0):
                        self._h = min(opts.h_max, max(opts.h_min, h * factor))
                else:
                    self._rollback(snapshot)
                    self._counters["rejected_steps"] += 1
                    self._h = max(opts.h_min, h * factor)
            finally:
                self._free_states(snapshot.states)

    def _accept(self, stop_time: float, progress: Progress | None) -> None:
        self._counters["steps"] += 1
        self._record()
        if progress is not None:
            progress(self._t, stop_time)

    # -- one communication step --------------------------------------------------------------

    def _step(self, t: float, t_new: float) -> None:
        """Pass (plus strong coupling) from t to t_new, resolving the point t_new."""
        h = t_new - t
        at_point = self.options.input_timing == "point"
        if self._inputs and not at_point:  # the table's values of t, after t was recorded
            self._apply_inputs(t)
            self._read_sources()
            self._communication_point()
        y0 = self._y  # not modified below: the pass makes a new list
        held = self._predict(h)
        saved = self._save_states() if self.options.strong_coupling else None
        try:
            y_end, used = self._pass(t, h, y0, held, self._stages)
            self._t = t_new
            self._y = y_end  # fresh end-of-step values; the resolution re-reads what feeds through
            if self._inputs and at_point:
                self._apply_inputs(t_new)
                self._read_sources()
            self._held_inputs = used
            try:
                self._communication_point()
            finally:
                self._held_inputs = None
            if saved is not None:
                self._couple(t, t_new, y0, used, saved)
        finally:
            if saved is not None:
                self._free_states(saved)
        self._t_prev, self._y_prev = t, y0

    def _predict(self, h: float) -> list[float]:
        """Held value of every source for components not yet stepped (see module docstring)."""
        if self.options.extrapolation == 0 or self._y_prev is None:
            return list(self._y)
        factor = 0.5 * h / (self._t - self._t_prev)
        return [y + (y - y_prev) * factor for y, y_prev in zip(self._y, self._y_prev, strict=True)]

    def _hold(self, y0: list[float], y_end: list[float]) -> list[float]:
        """Held value implied by a source already stepped: end value, or step midpoint."""
        if self.options.extrapolation == 0:
            return y_end
        return [0.5 * (a + b) for a, b in zip(y0, y_end, strict=True)]

    def _pass(
        self,
        t: float,
        h: float,
        y0: list[float],
        held: list[float],
        stages: tuple[tuple[_Wiring, ...], ...],
    ) -> tuple[list[float], list[float]]:
        """Step every component once; returns end-of-step sources and the inputs each used.

        `held` is updated in place with the held values of the sources already stepped.
        """
        y_end = list(y0)  # every source is overwritten below
        used = [0.0] * len(self.graph.connections)
        midpoint = self.options.extrapolation == 1
        if self._inputs and self.options.extrapolation == 1:
            self._apply_inputs(t + 0.5 * h, midpoint=True)
        for stage in stages:
            for w in stage:
                if w.in_vrs:
                    u = [held[i] for i in w.in_src]
                    for c, v in zip(w.in_conn, u, strict=True):
                        used[c] = v
                    w.slave.set_real(w.in_vrs, u)
            for w in stage:
                w.slave.do_step(t, h)
                if w.out_vrs:
                    values = w.slave.get_real(w.reads)
                    for i, v in zip(w.out_src, values, strict=False):  # reads: outputs first
                        y_end[i] = v
            if len(stages) > 1:
                for w in stage:
                    for i in w.out_src:
                        held[i] = 0.5 * (y0[i] + y_end[i]) if midpoint else y_end[i]
        return y_end, used

    def _couple(
        self, t: float, t_new: float, y0: list[float], used: list[float], saved: dict[str, Any]
    ) -> None:
        """Strong coupling: iterate the held inputs of the step to self-consistency.

        The fixed point is held = hold(y0, y(t_new)), where y(t_new) are the *resolved*
        coupling values at the end of the step (feedthrough outputs re-evaluated with the end
        inputs, loops solved), not the raw end-of-step outputs, which a feedthrough FMU
        computes from its held input. So order 0 converges to implicit-Euler coupling and
        order 1 to trapezoidal coupling (second order). The last evaluation leaves the FMUs
        resolved at t_new.
        """
        tol = self.options.coupling_tolerance
        target = self._hold(y0, self._y)
        expected = [target[i] for i in self._src_of]
        if tol.error([e - u for e, u in zip(expected, used, strict=True)], expected) <= 1.0:
            return
        h = t_new - t

        def redo(held: list[float]) -> list[float]:
            self._load_states(saved)
            self._t = t
            self._y = self._pass(t, h, y0, list(held), self._jacobi_stages)[0]
            self._t = t_new
            if self._inputs and self.options.input_timing == "point":
                self._apply_inputs(t_new)
                self._read_sources()
            self._communication_point()
            return self._hold(y0, self._y)

        limit = self.options.coupling_max_iterations
        if self.options.coupling_solver == "newton":
            solution, inverse = newton(redo, target, tol, limit, self._jacobians.get(COUPLING))
            if inverse is None:
                self._jacobians.pop(COUPLING, None)
            else:
                self._jacobians[COUPLING] = inverse
        else:
            solution = fixed_point(redo, target, tol, limit)
        self._counters["coupling_iterations"] += solution.evaluations
        if not solution.converged:
            self._not_converged(
                f"strong coupling of the step from t = {t:.9g} s",
                solution.error,
                solution.iterations,
                self._worst_source(solution.residual, solution.x, tol),
            )

    # -- communication points ----------------------------------------------------------------

    def _read_sources(self) -> None:
        for w in self._wiring.values():
            if w.out_vrs:
                for i, v in zip(w.out_src, w.slave.get_real(w.reads), strict=False):
                    self._y[i] = v

    def _communication_point(self) -> None:
        """Make every coupled input consistent with its source at the current time.

        The Real graph first, then the typed connections (and the Real graph again if they
        changed an input). Expects the sources without feedthrough to be current in `self._y`
        (read after the step or by `_read_sources`).
        """
        self._execute(self._operations)
        if self._discrete and self._propagate_discrete():
            self._read_sources()
            self._execute(self._operations)

    def _propagate_discrete(self) -> bool:
        """Copy Integer/Boolean/String outputs to their inputs; True if any input changed.

        Repeated while values change (a discrete output may feed through from a discrete
        input), at most once per component plus one: a longer chain is a discrete loop.
        Values are only set when they differ from the last ones set (the memory is dropped
        whenever FMU states are loaded).
        """
        links = self._discrete
        last = self._discrete_last or [None] * len(links)
        changed_any = False
        for _ in range(len(self.slaves) + 1):
            changed = False
            for k, link in enumerate(links):
                value = link.src.get_values(link.src_kind, (link.src_vr,))[0]
                if link.dst_kind == "Real":
                    value = float(value)
                if self._discrete_last is None or last[k] != value:
                    link.dst.set_values(link.dst_kind, (link.dst_vr,), (value,))
                    last[k] = value
                    changed = True
            self._discrete_last = last
            if not changed:
                return changed_any
            changed_any = True
        raise ConvergenceError(
            f"typed (Integer/Boolean/String) connections still change after {len(self.slaves) + 1}"
            f" passes at t = {self._t:.9g} s: a loop of discrete feedthrough",
            self._t,
            math.inf,
            len(self.slaves) + 1,
        )

    def _execute(self, operations: tuple[tuple[int, Any, Any, Any], ...]) -> None:
        y = self._y
        for kind, slave, vrs, index in operations:
            if kind == _SET:
                slave.set_real(vrs, [y[i] for i in index])
            elif kind == _GET:
                values = slave.get_real(vrs)
                for position, i in index:
                    y[i] = values[position]
            else:
                self._solve_loop(index)

    def _solve_loop(self, k: int) -> None:
        plan = self._loop_plans[k]
        y = self._y

        def evaluate(x: list[float]) -> list[float]:
            for slave, vrs, positions in plan.tear_sets:
                slave.set_real(vrs, [x[p] for p in positions])
            self._execute(plan.operations)
            return [y[i] for i in plan.tear_src]

        opts = self.options
        tol = opts.loop_tolerance
        held = self._held_inputs
        if held is not None and opts.loop_solver != "none":
            # After a step, iterate from the values the torn inputs held over it: the FMUs'
            # outputs already belong to them, so the first evaluation sends and reads nothing
            # up to the first component whose input changes (4 of 21 FMI calls per Model 2
            # step). The solution is the same within the loop tolerance; `used` is rebuilt
            # by every pass, so a restored run starts from the same values. Without
            # iterating ("none") the loop stays closed with the sources' current values.
            x0 = [held[c] for c in self.graph.loops[k].tears]
        else:
            x0 = [y[i] for i in plan.tear_src]
        if opts.loop_solver == "newton":
            solution, inverse = newton(
                evaluate, x0, tol, opts.loop_max_iterations, self._jacobians.get(k)
            )
            if inverse is None:
                self._jacobians.pop(k, None)
            else:
                self._jacobians[k] = inverse
        elif opts.loop_solver == "fixed-point":
            solution = fixed_point(evaluate, x0, tol, opts.loop_max_iterations)
        else:
            solution = single_pass(evaluate, x0, tol)
        c = self._counters
        c["loop_solves"] += 1
        c["loop_iterations"] += solution.iterations
        c["loop_evaluations"] += solution.evaluations
        c["max_loop_iterations"] = max(c["max_loop_iterations"], solution.iterations)
        if opts.loop_solver != "none" and not solution.converged:
            self._loop_not_converged(
                k, solution.error, solution.iterations, solution.x, solution.fx
            )

    def _loop_not_converged(
        self, k: int, error: float, iterations: int, x: Sequence[float], fx: Sequence[float]
    ) -> None:
        """`_not_converged` for loop k, naming its torn connections with their last values."""
        loop = self.graph.loops[k]
        tears = [str(self.graph.connections[i]) for i in loop.tears]
        detail = "; ".join(
            f"{name}: x = {xi:.9g}, F(x) = {fxi:.9g}"
            for name, xi, fxi in zip(tears, x, fx, strict=True)
        )
        self._not_converged(f"algebraic loop {loop.label}", error, iterations, detail)

    def _worst_source(self, residual: Sequence[float], x: Sequence[float], tol: Tolerance) -> str:
        """Name the coupling signal with the largest scaled residual (vectors over sources)."""
        s = int(np.argmax([tol.error([r], [v]) for r, v in zip(residual, x, strict=True)]))
        return f"largest on {'.'.join(self.graph.sources[s])}"

    def _not_converged(self, what: str, error: float, iterations: int, detail: str) -> None:
        message = (
            f"{what} did not converge at t = {self._t:.9g} s: scaled residual {error:.3g} "
            f"(<= 1 passes) after {iterations} iteration(s); {detail}"
        )
        if self.options.on_nonconvergence == "raise":
            raise ConvergenceError(message, self._t, error, iterations)
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
        self._events.append(
            {
                "time": self._t,
                "what": what,
                "error": error,
                "iterations": iterations,
                "detail": detail,
            }
        )

    # -- states ------------------------------------------------------------------------------

    def _save_states(self) -> dict[str, Any]:
        return {name: s.get_state() for name, s in self.slaves.items()}

    def _load_states(self, states: dict[str, Any]) -> None:
        self._discrete_last = None
        for name, state in states.items():
            self.slaves[name].set_state(state)

    def _free_states(self, states: dict[str, Any]) -> None:
        for name, state in states.items():
            self.slaves[name].free_state(state)

    def _snapshot(self) -> _Snapshot:
        return _Snapshot(
            self._save_states(),
            self._t,
            list(self._y),
            self._t_prev,
            None if self._y_prev is None else list(self._y_prev),
        )

    def _rollback(self, snapshot: _Snapshot) -> None:
        self._load_states(snapshot.states)
        self._t = snapshot.t
        self._y = list(snapshot.y)
        self._t_prev = snapshot.t_prev
        self._y_prev = None if snapshot.y_prev is None else list(snapshot.y_prev)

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
        result_time, result_values = self._recorder.arrays()
        return Checkpoint(
            time=self._t,
            start_time=self._start_time,
            step=self._h,
            grid_index=self._k,
            coupling=np.array(self._y, dtype=float),
            history_time=self._t_prev,
            history_coupling=np.array(self._y_prev or [], dtype=float),
            counters=dict(self._counters),
            parameters={c: dict(v) for c, v in self._parameters.items()},
            events=tuple(dict(e) for e in self._events),
            jacobians={k: j.copy() for k, j in self._jacobians.items()},
            fmu_states=states,
            result_names=self._recorder.names,
            result_time=result_time,
            result_values=result_values,
            result_strings={k: v.tolist() for k, v in self._recorder.strings().items()},
        )

    def restore(self, checkpoint: Checkpoint, inputs: Inputs | None = None) -> None:
        """Continue from `checkpoint`, taken by this master or another one of the same system.

        The instances are re-initialized with the checkpoint's parameters (so even state an
        FMU derives at initialization matches), then get their serialized states back.
        Call-timing statistics restart; counters and recorded results come from the checkpoint.
        """
        cp = checkpoint
        if set(cp.fmu_states) != set(self.slaves) or cp.coupling.size != len(self._y):
            raise ConfigurationError(
                f"checkpoint of components {sorted(cp.fmu_states)} with {cp.coupling.size} "
                f"coupling signals does not fit this system ({sorted(self.slaves)}, "
                f"{len(self._y)} signals)"
            )
        if cp.result_names != self._recorder.names:
            raise ConfigurationError("checkpoint records other signals than MasterOptions.record")
        self._bind_inputs(inputs)
        self._termination = None
        self._notes = []
        self._wall = 0.0
        with self._session():
            self._initialize_instances(cp.parameters, cp.start_time, solve=False)
            for name, slave in self.slaves.items():
                slave.deserialize_state(cp.fmu_states[name])
            self._t = self._wall_origin = cp.time
            self._h = cp.step
            self._k = cp.grid_index
            self._y = cp.coupling.tolist()
            self._t_prev = cp.history_time
            self._y_prev = cp.history_coupling.tolist() if cp.history_time is not None else None
            self._counters = _zero_counters() | dict(cp.counters)
            self._events = [dict(e) for e in cp.events]
            self._jacobians = {int(k): j.copy() for k, j in cp.jacobians.items()}
            self._recorder.load(cp.result_time, cp.result_values, cp.result_strings)
            self._started = True

    # -- results -----------------------------------------------------------------------------

    def _read_record(self) -> list[float]:
        """The recorded Real signals (one read per component, shared with the coupling)."""
        row: list[float] = []
        for slave, vrs, positions in self._record_plan:
            values = slave.get_real(vrs)
            row.extend(values[p] for p in positions)
        return row

    def _read_row(self) -> tuple[list[float], tuple[str, ...]]:
        """A whole row: Real, then Integer/Boolean (as floats), and the String values."""
        row = self._read_record()
        for s, kind, vrs in self._record_discrete:
            row.extend(float(v) for v in s.get_values(kind, vrs))
        strings = tuple(v for s, vrs in self._record_strings for v in s.get_values("String", vrs))
        return row, strings

    def _record(self) -> None:
        self._recorder.append(self._t, *self._read_row())

    def result(self) -> Result:
        """The signals recorded so far and the run summary."""
        time, values = self._recorder.arrays()
        return Result(
            time,
            self._recorder.names,
            values,
            self.summary(),
            self._record_types,
            self._recorder.strings(),
        )

    def summary(self) -> dict[str, Any]:
        """Counts, loop statistics and per-FMU timing of the current run.

        Times are wall-clock seconds since `start` (or `restore`); `master_time` is the wall
        time not spent inside FMI calls; `real_time_factor` is simulated time / wall time
        (> 1: faster than real time).
        """
        opts = self.options
        fmus = {}
        fmu_time = 0.0
        for name, slave in self.slaves.items():
            stats = slave.stats
            fmus[name] = {"calls": stats.calls, "time": stats.time, "total_time": stats.total_time}
            fmu_time += stats.total_time
        wall = self._wall
        simulated = self._t - self._wall_origin
        master_time = wall - fmu_time
        steps = self._counters["steps"]
        fed = {(plan.slave.name, vr) for plan in self._inputs for vr in plan.vrs}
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
            "hot_path": self._hot_path,
            "loops": [loop.label for loop in self.graph.loops],
            "step": self.step_size,
            "start_time": self._start_time,
            "time": self._t,
            "termination": None if self._termination is None else dict(self._termination),
            "notes": list(self._notes),
            **self._counters,
            "events": [dict(e) for e in self._events],
            "wall_time": wall,
            "fmu_time": fmu_time,
            "master_time": master_time,
            "master_share": master_time / wall if wall > 0 else math.nan,
            "master_time_per_step": master_time / steps if steps else math.nan,
            "real_time_factor": simulated / wall if wall > 0 else math.nan,
            "fmus": fmus,
        }
