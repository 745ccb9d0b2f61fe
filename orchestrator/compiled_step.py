"""The compiled fixed-step hot path (`_step.pyx`): when it runs, how it is fed, its fallback.

The Python step (`fixed_step`, `communication_step`, `communication_point`, `recording`) is
the reference: plain Python, every option. Where the compiled module `orchestrator._step` was
built (``build_fmus.py``, with Cython and a C compiler) and a run uses only what it
implements, `CompiledStep.advance` runs the same steps in C. It covers fixed steps,
Gauss-Seidel and Jacobi, extrapolation 0 and 1, the three loop solvers on loops with one torn
connection, and Real recording. It does not cover, and leaves to the Python path: adaptive
steps, strong coupling, retry_discards, input tables, Integer/Boolean/String connections or
recorded signals, fixed-step FMUs stepped several times per master step, and loops with more
than one torn connection (`unsupported` names the first that applies;
`Master.summary()["hot_path"]` says which path ran).

The module mirrors the Python step's modules, `loops.py` and `slave.py` (`MIRRORED`): the
build stores their SHA-256 next to it, and an edited source (or a module built for another
Python, or none at all) makes the master fall back to Python, which it says once per process
in the log of this module: as a warning where a build exists but its sources changed since (a
checkout or rebase without ``build_fmus.py``), else at INFO.

It is given what it reads and writes, not the `Master`: the `Plan` (stages, schedule, loops,
recording), the `RunState`, the options, the step, the `Recorder` and the callback that
reports a loop that did not converge. State crosses over at the start and the end of
`advance` only: the run's time, grid index, coupling values and loop inverse Jacobians, the
slaves' input caches (`_last_input`) and read buffers (`_Buffer.fresh`; the values stay in
the buffers' ctypes arrays, which both paths share), the call statistics and counters, and
the recorded rows. A failed FMI call is raised
after that copy, by the same `Slave` code as on the Python path, so the exception, its
message and the caches it clears are the same.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .loops import FD_STEP
from .options import MasterOptions
from .plan import Plan
from .results import Recorder
from .run_state import RunState

if TYPE_CHECKING:
    from .slave import Slave, _Buffer

log = logging.getLogger(__name__)

HERE = Path(__file__).parent
SOURCE = HERE / "_step.pyx"
MANIFEST = HERE / "_step.json"
MIRRORED = (
    "_step.pyx",
    "fixed_step.py",
    "communication_step.py",
    "communication_point.py",
    "recording.py",
    "loops.py",
    "slave.py",
)
"""The sources the compiled module implements: it is used only while they are unchanged."""
CHUNK = 4096  # rows recorded per call of the compiled loop before they are flushed
FUNCTIONS = ("fmi2SetReal", "fmi2GetReal", "fmi2DoStep")  # columns of Stepper.calls/seconds
SOLVERS = ("newton", "fixed-point", "none")  # Stepper's NEWTON, FIXED_POINT, NONE
SUMMED = ("steps", "loop_solves", "loop_iterations", "loop_evaluations")  # + the max iterations


def digests() -> dict[str, str]:
    return {name: hashlib.sha256((HERE / name).read_bytes()).hexdigest() for name in MIRRORED}


def _load() -> tuple[Any, str | None]:
    """The compiled module, or None and why not."""
    try:
        from . import _step  # type: ignore[attr-defined]
    except ImportError as e:
        return None, f"orchestrator._step is not built for this Python ({e})"
    try:
        built = json.loads(MANIFEST.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None, f"{MANIFEST.name} is missing or unreadable"
    try:
        now = digests()
    except OSError as e:  # an installation without the sources: nothing to compare with
        return None, f"cannot read the mirrored sources ({e})"
    changed = [name for name, digest in now.items() if built.get(name) != digest]
    if changed:
        return None, f"{', '.join(changed)} changed since orchestrator._step was built"
    return _step, None


def _stale(why: str | None) -> bool:
    """Whether a build exists but no longer matches its sources (a checkout without a rebuild).

    Unlike a module never built (an installation without a compiler, which is allowed), this
    is a mistake that costs twice the CPU of every co-simulation without changing a result,
    so it is logged as a warning, which the command line shows.
    """
    return why is not None and why.endswith("changed since orchestrator._step was built")


_MODULE, _UNAVAILABLE = _load()
_said = False


def unavailable() -> str | None:
    """Why the compiled step cannot run in this process, or None."""
    return _UNAVAILABLE


def unsupported(plan: Plan, state: RunState, opts: MasterOptions) -> str | None:
    """The first option or feature of a run the compiled step does not implement, or None."""
    reasons = (
        (any(s.fmi_version != "2.0" for s in plan.slaves.values()), "FMI 3.0 components"),
        (opts.adaptive, "adaptive steps"),
        (opts.strong_coupling, "strong coupling"),
        (opts.retry_discards, "retry_discards"),
        (bool(state.inputs), "input tables"),
        (bool(plan.discrete), "Integer/Boolean/String connections"),
        (bool(plan.record.discrete or plan.record.strings), "non-Real recording"),
        (any(s.substeps != 1 for s in plan.slaves.values()), "fixed-step substeps"),
        (any(len(p.tear_src) != 1 for p in plan.loops), "loops with several tears"),
    )
    return next((why for applies, why in reasons if applies), None)


def reason(plan: Plan, state: RunState, opts: MasterOptions) -> str | None:
    """Why the next run of `plan` cannot take the compiled step, or None if it can.

    The first time in a process that the module is unavailable, this is logged (one line).
    """
    global _said
    if _UNAVAILABLE is not None:
        if not _said:
            if _stale(_UNAVAILABLE):
                log.warning(
                    "compiled master step out of date (%s): running the Python step, about 2x "
                    "slower; run build_fmus.py",
                    _UNAVAILABLE,
                )
            else:
                log.info(
                    "compiled master step unavailable, running the Python step: %s", _UNAVAILABLE
                )
            _said = True
        return _UNAVAILABLE
    if not opts.compiled_step:
        return "MasterOptions.compiled_step is False"
    return unsupported(plan, state, opts)


def _address(ctypes_object: Any) -> int:
    return ctypes.addressof(ctypes_object)


def _function(slave: Slave, name: str) -> int:
    return ctypes.cast(slave._fmu._functions[name], ctypes.c_void_p).value or 0


def _ints(values: list[int]) -> np.ndarray:
    return np.array(values, dtype=np.intc)


LoopReport = Callable[[int, float, int, Sequence[float], Sequence[float]], None]
"""`CommunicationPoint.loop_not_converged(k, error, iterations, x, fx)`: raises or warns."""


class CompiledStep:
    """A `Plan` flattened into the arrays of `_step.Stepper` (built once per master)."""

    def __init__(
        self,
        plan: Plan,
        state: RunState,
        options: MasterOptions,
        step_size: float,
        recorder: Recorder,
        on_loop: LoopReport,
    ) -> None:
        self.state = state
        self.step_size = step_size
        self.recorder = recorder
        self.report_loop = on_loop
        slaves = tuple(plan.slaves.values())
        self.slaves = slaves
        index = {id(s): i for i, s in enumerate(slaves)}
        self.ix: list[int] = []
        self.buffers: list[tuple[Slave, _Buffer]] = []
        self._buffer_ids: dict[tuple[int, tuple[int, ...]], int] = {}
        self.slots: list[tuple[Slave, int]] = []
        self._slot_ids: dict[tuple[int, int], int] = {}
        setters: set[int] = set()

        def buffer(slave: Slave, vrs: tuple[int, ...], sets: bool) -> int:
            key = (index[id(slave)], vrs)
            if key not in self._buffer_ids:
                self._buffer_ids[key] = len(self.buffers)
                self.buffers.append((slave, slave._buffer(vrs)))
            b = self._buffer_ids[key]
            if sets:
                setters.add(b)
            return b

        def at(values: list[int]) -> int:
            self.ix.extend(values)
            return len(self.ix) - len(values)

        # stages of the pass: inputs (sources, then connections), outputs read after the step
        stage_at, stage_n = [], []
        w: dict[str, list[int]] = {k: [] for k in ("slave", "in_buf", "in_at", "in_n")}
        w |= {k: [] for k in ("read_buf", "out_at", "out_n")}
        for stage in plan.stages:
            stage_at.append(len(w["slave"]))
            stage_n.append(len(stage))
            for wiring in stage:
                s = wiring.slave
                w["slave"].append(index[id(s)])
                inputs = [*wiring.in_src, *wiring.in_conn]  # n sources, then n connections
                w["in_buf"].append(buffer(s, wiring.in_vrs, True) if wiring.in_vrs else -1)
                w["in_at"].append(at(inputs))
                w["in_n"].append(len(wiring.in_vrs))
                w["read_buf"].append(buffer(s, wiring.reads, False) if wiring.out_vrs else -1)
                w["out_at"].append(at(list(wiring.out_src)))
                w["out_n"].append(len(wiring.out_src))

        ops: dict[str, list[int]] = {k: [] for k in ("kind", "arg", "at", "n")}

        def operations(compiled: tuple[tuple[int, Any, Any, Any], ...]) -> tuple[int, int]:
            first = len(ops["kind"])
            for kind, slave, vrs, idx in compiled:
                ops["kind"].append(kind)
                if kind == 0:  # _SET: source index per value
                    ops["arg"].append(buffer(slave, vrs, True))
                    ops["at"].append(at(list(idx)))
                    ops["n"].append(len(idx))
                elif kind == 1:  # _GET: (position, source index) pairs
                    ops["arg"].append(buffer(slave, vrs, False))
                    ops["at"].append(at([v for pair in idx for v in pair]))
                    ops["n"].append(len(idx))
                else:  # _LOOP
                    ops["arg"].append(idx)
                    ops["at"].append(0)
                    ops["n"].append(0)
            return first, len(ops["kind"]) - first

        main_at, main_n = operations(plan.operations)
        loops: dict[str, list[int]] = {k: [] for k in ("ops_at", "ops_n", "sets_at", "sets_n")}
        loops |= {"src": [], "conn": []}
        for k, loop in enumerate(plan.loops):
            first, n = operations(loop.operations)
            loops["ops_at"].append(first)
            loops["ops_n"].append(n)
            sets = [buffer(s, vrs, True) for s, vrs, _ in loop.tear_sets]
            loops["sets_at"].append(at(sets))
            loops["sets_n"].append(len(sets))
            loops["src"].append(loop.tear_src[0])
            loops["conn"].append(plan.graph.loops[k].tears[0])

        rec: dict[str, list[int]] = {"buf": [], "at": [], "n": []}
        for slave, vrs, positions in plan.record.real:
            rec["buf"].append(buffer(slave, vrs, False))
            rec["at"].append(at(list(positions)))
            rec["n"].append(len(positions))
        self.width = sum(rec["n"])

        # input-cache slots of the set buffers; what each set makes stale (Slave._stale_after)
        b_slots_at, b_stale_at, b_stale_n = [], [], []
        ids = {id(buf): b for b, (_, buf) in enumerate(self.buffers)}
        for b, (slave, buf) in enumerate(self.buffers):
            if b not in setters:
                b_slots_at.append(0)
                b_stale_at.append(0)
                b_stale_n.append(0)
                continue
            slots = []
            for vr in buf.vrs:
                key = (index[id(slave)], vr)
                if key not in self._slot_ids:
                    self._slot_ids[key] = len(self.slots)
                    self.slots.append((slave, vr))
                slots.append(self._slot_ids[key])
            b_slots_at.append(at(slots))
            stale = [ids[id(x)] for x in slave._stale_after(buf.vrs) if id(x) in ids]
            b_stale_at.append(at(stale))
            b_stale_n.append(len(stale))
        per_slave = [[b for b, (s, _) in enumerate(self.buffers) if s is slave] for slave in slaves]
        slave_buffers_n = [len(bs) for bs in per_slave]
        slave_buffers_at = [at(bs) for bs in per_slave]

        ns, nsrc = len(slaves), len(state.y)
        arrays: dict[str, Any] = {
            "component": np.array([s._component or 0 for s in slaves], dtype=np.uintp),
            "set_fn": np.array([_function(s, "fmi2SetReal") for s in slaves], dtype=np.uintp),
            "get_fn": np.array([_function(s, "fmi2GetReal") for s in slaves], dtype=np.uintp),
            "step_fn": np.array([_function(s, "fmi2DoStep") for s in slaves], dtype=np.uintp),
            "calls": np.zeros((ns, 3), dtype=np.int_),
            "seconds": np.zeros((ns, 3)),
            "slave_time": np.zeros(ns),
            "slave_buffers_at": _ints(slave_buffers_at),
            "slave_buffers_n": _ints(slave_buffers_n),
            "b_slave": _ints([index[id(s)] for s, _ in self.buffers]),
            "b_size": _ints([buf.size for _, buf in self.buffers]),
            "b_slots_at": _ints(b_slots_at),
            "b_stale_at": _ints(b_stale_at),
            "b_stale_n": _ints(b_stale_n),
            "b_vrs": np.array([_address(buf.c_vrs) for _, buf in self.buffers], dtype=np.uintp),
            "b_values": np.array(
                [_address(buf.c_values) for _, buf in self.buffers], dtype=np.uintp
            ),
            "fresh": np.zeros(len(self.buffers), dtype=np.uint8),
            "known": np.zeros(len(self.slots), dtype=np.uint8),
            "last": np.zeros(len(self.slots)),
            "op_kind": _ints(ops["kind"]),
            "op_arg": _ints(ops["arg"]),
            "op_at": _ints(ops["at"]),
            "op_n": _ints(ops["n"]),
            "main_at": main_at,
            "main_n": main_n,
            "loop_ops_at": _ints(loops["ops_at"]),
            "loop_ops_n": _ints(loops["ops_n"]),
            "loop_sets_at": _ints(loops["sets_at"]),
            "loop_sets_n": _ints(loops["sets_n"]),
            "loop_src": _ints(loops["src"]),
            "loop_conn": _ints(loops["conn"]),
            "inverse": np.zeros(len(loops["src"])),
            "has_inverse": np.zeros(len(loops["src"]), dtype=np.uint8),
            "stage_at": _ints(stage_at),
            "stage_n": _ints(stage_n),
            **{f"w_{k}": _ints(v) for k, v in w.items()},
            "rec_buf": _ints(rec["buf"]),
            "rec_at": _ints(rec["at"]),
            "rec_n": _ints(rec["n"]),
            "width": self.width,
            "ix": _ints(self.ix or [0]),
            "zeros": _ints([0] * max([len(b.vrs) for _, b in self.buffers] + [1])),
            "y": np.zeros(nsrc),
            "y_prev": np.zeros(nsrc),
            "y0": np.zeros(nsrc),
            "held": np.zeros(nsrc),
            "y_end": np.zeros(nsrc),
            "used": np.zeros(len(plan.graph.connections)),
            "counters": np.zeros(5, dtype=np.int_),
            "fixed_grid": plan.fixed_grid,
            "extrapolation": options.extrapolation,
            "max_iterations": options.loop_max_iterations,
            "solver": SOLVERS.index(options.loop_solver),
            "rtol": options.loop_tolerance.rtol,
            "atol": options.loop_tolerance.atol,
            "fd_step": FD_STEP,
        }
        self.arrays = arrays  # the Stepper views these arrays: keep them alive with it
        self.stepper = _MODULE.Stepper(arrays, slaves)

    # -- state in and out ------------------------------------------------------------------

    def _load(self) -> None:
        """Copy the run's and slaves' state into the stepper's arrays."""
        m, a, st = self.state, self.arrays, self.stepper
        a["y"][:] = m.y
        st.has_prev = m.y_prev is not None
        if m.y_prev is not None:
            a["y_prev"][:] = m.y_prev
            st.t_prev = m.t_prev
        st.t, st.k, st.h, st.start_time = m.t, m.k, self.step_size, m.start_time
        for k in range(len(a["inverse"])):
            inverse = m.jacobians.get(k)
            a["has_inverse"][k] = inverse is not None
            a["inverse"][k] = 0.0 if inverse is None else float(inverse[0, 0])
        for b, (_, buf) in enumerate(self.buffers):
            a["fresh"][b] = buf.fresh
        for slot, (slave, vr) in enumerate(self.slots):
            value = slave._last_input.get(vr)
            a["known"][slot] = value is not None
            a["last"][slot] = 0.0 if value is None else value
        a["counters"][:] = 0
        a["calls"][:] = 0
        a["seconds"][:] = 0.0
        a["slave_time"][:] = [m.t if s.time is None else s.time for s in self.slaves]

    def _store(self, times: np.ndarray, rows: np.ndarray, stepped: bool) -> None:
        """Copy the stepper's state back into the run and slaves; record the rows."""
        m, a, st = self.state, self.arrays, self.stepper
        m.t, m.k = st.t, st.k
        m.y = a["y"].tolist()
        if st.has_prev:
            m.t_prev, m.y_prev = st.t_prev, a["y_prev"].tolist()
        for k in range(len(a["inverse"])):
            if a["has_inverse"][k]:
                m.jacobians[k] = np.array([[a["inverse"][k]]])
            else:
                m.jacobians.pop(k, None)
        kernel = {id(buf) for _, buf in self.buffers}
        if stepped:  # a doStep made every buffer the stepper does not know stale
            for slave in self.slaves:
                for buf in slave._buffers.values():
                    if id(buf) not in kernel:
                        buf.fresh = False
        for b, (_, buf) in enumerate(self.buffers):
            buf.fresh = bool(a["fresh"][b])
            if buf.fresh:  # what the FMU returned last is in the buffer's ctypes array
                buf.values = buf.c_view.tolist()
        for slot, (slave, vr) in enumerate(self.slots):
            if a["known"][slot]:
                slave._last_input[vr] = float(a["last"][slot])
        *sums, most = a["counters"].tolist()  # the order of Stepper.counters
        counters = m.counters
        for name, value in zip(SUMMED, sums, strict=True):
            counters[name] += value
        counters["max_loop_iterations"] = max(counters["max_loop_iterations"], most)
        for i, slave in enumerate(self.slaves):
            for j, function in enumerate(FUNCTIONS):
                if a["calls"][i, j]:
                    slave._calls[function] += int(a["calls"][i, j])
                    slave._time[function] += float(a["seconds"][i, j])
            slave.time = float(a["slave_time"][i])
        self.recorder.extend(times, rows)

    # -- running ---------------------------------------------------------------------------

    def advance(self, stop_time: float, progress: Callable[[float, float], None] | None) -> bool:
        """`FixedStepping.advance` in C; False if it stopped before an off-grid stop time."""
        st = self.stepper
        n = min(CHUNK, int((stop_time - self.state.t) / self.step_size) + 2)
        times, rows = np.empty(max(n, 1)), np.empty((max(n, 1), self.width))
        outcome = _MODULE.Outcome.FULL
        while outcome == _MODULE.Outcome.FULL:
            self._load()
            try:
                outcome = st.advance(stop_time, progress, self._on_loop, times, rows)
            finally:  # also after an exception from progress or a loop: the rows so far
                written = st.written
                self._store(times[:written], rows[:written], bool(self.arrays["calls"][:, 2].any()))
        if outcome == _MODULE.Outcome.FMI_ERROR:
            self._raise(*st.error)
        return outcome != _MODULE.Outcome.OFF_GRID

    def _on_loop(
        self, k: int, error: float, iterations: int, x: float, fx: float, t: float
    ) -> None:
        self.state.t = t
        self.report_loop(k, error, iterations, [x], [fx])

    def _raise(self, s: int, call: int, status: int, t: float, h: float, errors: int) -> None:
        slave = self.slaves[s]
        if call == 2:
            slave.step_failed(t, h, status, errors)
        slave._raise_status(FUNCTIONS[call], status)
