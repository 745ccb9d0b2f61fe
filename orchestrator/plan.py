"""The coupling plan: a system's graph turned into value references and index tuples, once.

The hot path (pass, resolution, loop solving) keeps coupling values in Python lists indexed by
source (`CouplingGraph.sources`) and walks the tuples built here: the vectors are a few values
long, where numpy's per-operation overhead (about 1 µs) would cost more than the arithmetic.
Each FMU's coupled outputs and recorded Real variables are read in one getReal (`Wiring.reads`),
which the slave answers from its cache while they are current. The compiled fixed step
(`compiled_step`) flattens the same plan into C arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from .errors import ConfigurationError
from .graph import CouplingGraph, GetOutputs, Operation, SetInputs
from .options import MasterOptions
from .slave import Slave
from .system import Connection, System

SET, GET, LOOP = 0, 1, 2
"""Kinds of a compiled operation (kind, slave, value references, indices)."""

Operations = tuple[tuple[int, Any, Any, Any], ...]


@dataclass(frozen=True)
class Wiring:
    """A component's coupled ports as value references and indices into the source vector."""

    slave: Slave
    in_vrs: tuple[int, ...]
    in_conn: tuple[int, ...]  # connection index of each coupled input
    in_src: tuple[int, ...]  # source index feeding each coupled input
    out_vrs: tuple[int, ...]
    out_src: tuple[int, ...]  # source index of each coupled output
    reads: tuple[int, ...]  # out_vrs first, then the other recorded Real variables: one getReal


@dataclass(frozen=True)
class LoopPlan:
    """One algebraic loop: where its torn values go, what evaluates it, where they come from."""

    tear_sets: tuple[tuple[Slave, tuple[int, ...], tuple[int, ...]], ...]  # torn inputs <- x[pos]
    operations: Operations
    tear_src: tuple[int, ...]  # source index of each torn connection


@dataclass(frozen=True)
class DiscreteLink:
    """A connection outside the Real graph: Integer/Boolean/String, or Integer -> Real."""

    src: Slave
    src_kind: str
    src_vr: int
    dst: Slave
    dst_kind: str
    dst_vr: int


@dataclass(frozen=True)
class RecordPlan:
    """What a result row holds: Real signals, then Integer/Boolean, then String.

    Columns are grouped per component in the order asked for. The Real ones are read with
    the coupling (`real`: slave, its `Wiring.reads`, the positions of the recorded values).
    """

    real: tuple[tuple[Slave, tuple[int, ...], tuple[int, ...]], ...]
    discrete: tuple[tuple[Slave, str, tuple[int, ...]], ...]  # (slave, kind, value references)
    strings: tuple[tuple[Slave, tuple[int, ...]], ...]
    types: tuple[str, ...]  # FMI type of every column
    names: tuple[str, ...]  # "component.variable" of every column
    string_names: tuple[str, ...]


@dataclass(frozen=True)
class Plan:
    """Everything the stepping walks, compiled once per `Master` (see the module docstring)."""

    slaves: Mapping[str, Slave]
    graph: CouplingGraph
    src_of: tuple[int, ...]  # source index of each connection
    wiring: Mapping[str, Wiring]
    order: tuple[str, ...]  # the Gauss-Seidel order
    stages: tuple[tuple[Wiring, ...], ...]  # of the pass: one per component, or all in one
    jacobi_stages: tuple[tuple[Wiring, ...], ...]  # all in one (strong coupling's repeats)
    operations: Operations  # the communication point's schedule
    loops: tuple[LoopPlan, ...]
    record: RecordPlan
    discrete: tuple[DiscreteLink, ...]

    @property
    def fixed_grid(self) -> bool:
        """Whether a fixed-step FMU (canHandleVariableCommunicationStepSize = false) takes part."""
        return any(not s.can_vary_step for s in self.slaves.values())


def split_connections(
    system: System, slaves: Mapping[str, Slave]
) -> tuple[list[Connection], tuple[DiscreteLink, ...]]:
    """Real connections (the graph's) and the typed rest.

    `validate_system` has already enforced the type rule: both ends of the same type
    (Enumeration counts as Integer), or an Integer output driving a Real input, which SSP
    1.0 allows since every Integer is exactly a Real.
    """
    real, discrete = [], []
    for c in system.connections:
        src, dst = slaves[c.src], slaves[c.dst]
        src_kind, dst_kind = src.kind(c.src_var), dst.kind(c.dst_var)
        if src_kind == dst_kind == "Real":
            real.append(c)
        else:
            link = DiscreteLink(src, src_kind, src.vr(c.src_var), dst, dst_kind, dst.vr(c.dst_var))
            discrete.append(link)
    return real, tuple(discrete)


def compile_plan(
    slaves: Mapping[str, Slave],
    graph: CouplingGraph,
    discrete: tuple[DiscreteLink, ...],
    options: MasterOptions,
) -> Plan:
    """Turn the graph into value references and index arrays for the hot loop."""
    g = graph
    src_of = tuple(g.source_of)
    recorded, columns = _record_columns(slaves, options.record)
    wiring = {}
    for name, slave in slaves.items():
        conns = [i for i, c in enumerate(g.connections) if c.dst == name]
        srcs = [s for s, (c, _) in enumerate(g.sources) if c == name]
        out_vrs = tuple(slave.real_vr(g.sources[s][1]) for s in srcs)
        extra = (vr for vr in recorded.get(name, ()) if vr not in out_vrs)
        wiring[name] = Wiring(
            slave,
            tuple(slave.real_vr(g.connections[i].dst_var) for i in conns),
            tuple(conns),
            tuple(src_of[i] for i in conns),
            out_vrs,
            tuple(srcs),
            out_vrs + tuple(dict.fromkeys(extra)),
        )
    record = replace(
        columns,
        real=tuple(
            (wiring[c].slave, wiring[c].reads, tuple(wiring[c].reads.index(vr) for vr in vrs))
            for c, vrs in recorded.items()
        ),
    )

    order = options.order if options.order is not None else g.gauss_seidel_order()
    if sorted(order) != sorted(slaves):
        raise ConfigurationError(
            f"MasterOptions.order {list(order)} must list every component once: {list(slaves)}"
        )
    jacobi_stages = (tuple(wiring[n] for n in slaves),)
    if options.algorithm == "gauss-seidel":
        stages = tuple((wiring[n],) for n in order)
    else:
        stages = jacobi_stages

    operations = _compile_operations(g.schedule, slaves, g, src_of, wiring)
    loops = []
    for loop in g.loops:
        by_component: dict[str, list[int]] = {}
        for position, i in enumerate(loop.tears):
            by_component.setdefault(g.connections[i].dst, []).append(position)
        tear_sets = tuple(
            (
                slaves[c],
                tuple(slaves[c].real_vr(g.connections[loop.tears[p]].dst_var) for p in ps),
                tuple(ps),
            )
            for c, ps in by_component.items()
        )
        loops.append(
            LoopPlan(
                tear_sets,
                _compile_operations(loop.schedule, slaves, g, src_of, wiring),
                tuple(src_of[i] for i in loop.tears),
            )
        )
    return Plan(
        slaves,
        g,
        src_of,
        wiring,
        tuple(order),
        stages,
        jacobi_stages,
        operations,
        tuple(loops),
        record,
        discrete,
    )


def _record_columns(
    slaves: Mapping[str, Slave], record: Sequence[str] | None
) -> tuple[dict[str, tuple[int, ...]], RecordPlan]:
    """Recording plan: Real signals batched per component (the hot path), then the rest.

    Columns are ordered Real, then Integer/Boolean, then String, grouped per component in
    the order asked for; None records every output of every type. Returns the recorded
    Real value references per component, which `compile_plan` merges into its reads, and
    the `RecordPlan` without its Real reads (`real`, which need the reads).
    """
    names = record
    if names is None:
        names = tuple(f"{c}.{v}" for c, s in slaves.items() for v in s.outputs)
    rank = {"Real": 0, "Integer": 1, "Boolean": 1, "String": 2}
    groups: dict[tuple[int, str, str], list[str]] = {}  # (rank, component, kind) -> vars
    for full in names:
        component, _, variable = full.partition(".")
        if component not in slaves or not variable:
            raise ConfigurationError(
                f"record entry {full!r}: expected 'component.variable' with a component "
                f"of {list(slaves)}"
            )
        kind = slaves[component].kind(variable)
        groups.setdefault((rank[kind], component, kind), []).append(variable)
    ordered = sorted(groups.items(), key=lambda item: item[0][0])  # stable within a rank

    def plan(r: int) -> list[tuple[Slave, str, tuple[int, ...]]]:
        return [
            (slaves[c], kind, tuple(slaves[c].vr(v) for v in vs))
            for (rk, c, kind), vs in ordered
            if rk == r
        ]

    recorded = {slave.name: vrs for slave, _, vrs in plan(0)}
    return recorded, RecordPlan(
        real=(),
        discrete=tuple(plan(1)),
        strings=tuple((slave, vrs) for slave, _, vrs in plan(2)),
        types=tuple(kind for (_, _, kind), vs in ordered for _ in vs),
        names=tuple(f"{c}.{v}" for (_, c, _), vs in ordered for v in vs),
        string_names=tuple(f"{c}.{v}" for (r, c, _), vs in ordered if r == 2 for v in vs),
    )


def _compile_operations(
    ops: tuple[Operation, ...],
    slaves: Mapping[str, Slave],
    graph: CouplingGraph,
    src_of: tuple[int, ...],
    wiring: Mapping[str, Wiring],
) -> Operations:
    compiled = []
    for op in ops:
        if isinstance(op, SetInputs):
            slave = slaves[op.component]
            vrs = tuple(slave.real_vr(graph.connections[i].dst_var) for i in op.connections)
            compiled.append((SET, slave, vrs, tuple(src_of[i] for i in op.connections)))
        elif isinstance(op, GetOutputs):
            # All coupled outputs of the component in its one read (current values, also
            # of those the schedule reads later again, which the slave then serves cached).
            w = wiring[op.component]
            compiled.append((GET, w.slave, w.reads, tuple(enumerate(w.out_src))))
        else:
            compiled.append((LOOP, None, None, op.loop))
    return tuple(compiled)
