"""Dependency graph of the coupled system: algebraic loops, their tearing, and evaluation order.

Nodes are the coupled ports: the destination input of every connection and every output that
drives a connection ("source"). Edges are

* source output -> destination input, one per connection, and
* input -> output of the same component when the FMU declares that the output depends
  directly on the input (ModelStructure/Outputs `dependencies`; no attribute means "depends on
  every input", as FMI 2.0 prescribes).

A strongly connected component with more than one node is an algebraic loop: at a
communication point its values can only be found by iteration. Everything else is evaluated
once, in topological order (`schedule`), except sources that depend on no coupled input: their
values after a step are final, so the master reads them with the step and the schedule skips
them. Each loop is torn: a few of its connections become iteration
variables (chosen greedily so that cutting them leaves the fewest nodes on cycles), and the rest
of the loop is evaluated in order once the torn inputs are set. For Model 2 of the cranking
system the loop is Battery.U_b <-> StarterMotor2.I and a single torn connection suffices.

The graph also gives the Gauss-Seidel order of the components (`gauss_seidel_order`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from .errors import ConfigurationError
from .system import Connection


@dataclass(frozen=True)
class ComponentInterface:
    """What the graph needs to know of an FMU: its inputs, outputs and direct feedthrough."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    feedthrough: Mapping[str, frozenset[str]]  # output -> inputs it depends on directly


@dataclass(frozen=True)
class SetInputs:
    """Set the destination inputs of `connections` (all into `component`) from their sources."""

    component: str
    connections: tuple[int, ...]


@dataclass(frozen=True)
class GetOutputs:
    """Read the source outputs `sources` (all of `component`)."""

    component: str
    sources: tuple[int, ...]


@dataclass(frozen=True)
class SolveLoop:
    """Solve algebraic loop number `loop`."""

    loop: int


Operation = SetInputs | GetOutputs | SolveLoop


@dataclass(frozen=True)
class AlgebraicLoop:
    """A strongly connected set of coupled ports.

    `tears` are the connections whose values are iterated; with the torn inputs set, `schedule`
    evaluates the rest of the loop. After it, the torn connections' sources hold F(x).
    """

    connections: tuple[int, ...]
    tears: tuple[int, ...]
    schedule: tuple[SetInputs | GetOutputs, ...]
    label: str


def strongly_connected_components(successors: Sequence[Sequence[int]]) -> list[list[int]]:
    """Tarjan's algorithm, iterative; components come out in reverse topological order."""
    n = len(successors)
    index = [-1] * n
    low = [0] * n
    on_stack = [False] * n
    stack: list[int] = []
    result: list[list[int]] = []
    counter = 0
    for root in range(n):
        if index[root] != -1:
            continue
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack[root] = True
        work = [(root, 0)]
        while work:
            v, i = work[-1]
            if i < len(successors[v]):
                work[-1] = (v, i + 1)
                w = successors[v][i]
                if index[w] == -1:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack[w] = True
                    work.append((w, 0))
                elif on_stack[w]:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack[w] = False
                    component.append(w)
                    if w == v:
                        break
                result.append(sorted(component))
    return result


def _levels(groups: list[list[int]], successors: Sequence[Sequence[int]]) -> list[int]:
    """Longest-path level of each group (groups in topological order, edges between groups)."""
    group_of = {node: g for g, group in enumerate(groups) for node in group}
    level = [0] * len(groups)
    for g, group in enumerate(groups):
        for node in group:
            for w in successors[node]:
                h = group_of.get(w)
                if h is not None and h != g:
                    level[h] = max(level[h], level[g] + 1)
    return level


class CouplingGraph:
    """Ports, loops and evaluation schedule of a system (see the module docstring)."""

    def __init__(
        self, interfaces: Mapping[str, ComponentInterface], connections: Sequence[Connection]
    ) -> None:
        self.components = tuple(interfaces)
        self.connections = tuple(connections)
        sources: dict[tuple[str, str], int] = {}
        for c in self.connections:
            self.check_connection(interfaces, c)
            sources.setdefault((c.src, c.src_var), len(sources))
        self.sources = tuple(sources)
        self.source_of = tuple(sources[(c.src, c.src_var)] for c in self.connections)

        # Node numbering: input of connection i -> i; source s -> n_conn + s.
        n_conn = len(self.connections)
        self._n_conn = n_conn
        successors: list[list[int]] = [[] for _ in range(n_conn + len(self.sources))]
        for i, s in enumerate(self.source_of):
            successors[n_conn + s].append(i)
        feedthrough = set()
        for i, c in enumerate(self.connections):
            for s, (component, output) in enumerate(self.sources):
                if component == c.dst and c.dst_var in interfaces[component].feedthrough.get(
                    output, ()
                ):
                    successors[i].append(n_conn + s)
                    feedthrough.add(component)
        self._successors = successors
        self.feedthrough_components = frozenset(feedthrough)

        # Sources that depend on no coupled input are read right after each step (and at
        # initialization); the schedule need not read them again.
        driven = {w for succ in successors for w in succ}
        groups = strongly_connected_components(successors)[::-1]
        loops: list[AlgebraicLoop] = []
        schedule: list[Operation] = []
        levels = _levels(groups, successors)
        for level in range(max(levels, default=-1) + 1):
            members = [g for g, lv in zip(groups, levels, strict=True) if lv == level]
            singles = [g[0] for g in members if len(g) == 1 and g[0] in driven]
            schedule.extend(self._operations(singles))
            for group in members:
                if len(group) > 1:
                    schedule.append(SolveLoop(len(loops)))
                    loops.append(self._loop(group))
        self.loops = tuple(loops)
        self.schedule = tuple(schedule)

    @staticmethod
    def check_connection(interfaces: Mapping[str, ComponentInterface], c: Connection) -> None:
        """Both ends exist, the start is an output and the end an input."""
        for component in (c.src, c.dst):
            if component not in interfaces:
                raise ConfigurationError(f"connection {c}: unknown component {component!r}")
        src, dst = interfaces[c.src], interfaces[c.dst]
        if c.src_var not in src.outputs:
            raise ConfigurationError(
                f"connection {c}: {c.src}.{c.src_var} is not an output of {c.src} "
                f"(outputs: {', '.join(src.outputs) or 'none'})"
            )
        if c.dst_var not in dst.inputs:
            raise ConfigurationError(
                f"connection {c}: {c.dst}.{c.dst_var} is not an input of {c.dst} "
                f"(inputs: {', '.join(dst.inputs) or 'none'})"
            )

    def _operations(self, nodes: Sequence[int]) -> list[SetInputs | GetOutputs]:
        """Batch independent nodes into one set and one get per component."""
        sets: dict[str, list[int]] = {}
        gets: dict[str, list[int]] = {}
        for node in nodes:
            if node < self._n_conn:
                sets.setdefault(self.connections[node].dst, []).append(node)
            else:
                s = node - self._n_conn
                gets.setdefault(self.sources[s][0], []).append(s)
        return [SetInputs(c, tuple(v)) for c, v in sets.items()] + [
            GetOutputs(c, tuple(v)) for c, v in gets.items()
        ]

    def _cyclic_nodes(self, nodes: Sequence[int], torn: set[int]) -> int:
        """Number of nodes still on cycles in `nodes` when the connections `torn` are cut."""
        local = {node: k for k, node in enumerate(nodes)}
        successors = [
            [local[w] for w in self._successors[node] if w in local and w not in torn]
            for node in nodes
        ]
        return sum(len(g) for g in strongly_connected_components(successors) if len(g) > 1)

    def _loop(self, group: list[int]) -> AlgebraicLoop:
        connections = tuple(i for i in group if i < self._n_conn)
        torn: set[int] = set()
        while self._cyclic_nodes(group, torn):
            best = min(
                (i for i in connections if i not in torn),
                key=lambda i: (self._cyclic_nodes(group, torn | {i}), i),
            )
            torn.add(best)
        # With the torn inputs given, the rest of the loop is a DAG: evaluate it level by level.
        rest = [node for node in group if node not in torn]
        local = {node: k for k, node in enumerate(rest)}
        successors = [[local[w] for w in self._successors[n] if w in local] for n in rest]
        order = [[rest[g[0]]] for g in strongly_connected_components(successors)[::-1]]
        levels = _levels(order, self._successors)
        schedule: list[SetInputs | GetOutputs] = []
        for level in range(max(levels, default=-1) + 1):
            nodes = [g[0] for g, lv in zip(order, levels, strict=True) if lv == level]
            schedule.extend(self._operations(nodes))
        tears = tuple(sorted(torn))
        label = ", ".join(str(self.connections[i]) for i in connections)
        label += " (iterated: " + ", ".join(str(self.connections[i]) for i in tears) + ")"
        return AlgebraicLoop(connections, tears, tuple(schedule), label)

    def gauss_seidel_order(self) -> tuple[str, ...]:
        """Order in which Gauss-Seidel steps the components.

        Repeatedly take, in declaration order, a component all of whose providers are already
        ordered. When none qualifies (the components form a cycle) take the first component
        without direct feedthrough: its outputs after the step depend only on its state, so
        it is the natural place to cut the cycle and use extrapolated inputs. If every
        remaining component has feedthrough, take the one with the most providers already
        ordered (ties: declaration order).
        """
        providers = {name: set() for name in self.components}
        for c in self.connections:
            if c.src != c.dst:
                providers[c.dst].add(c.src)
        remaining = list(self.components)
        order: list[str] = []
        while remaining:
            done = set(order)
            ready = [c for c in remaining if providers[c] <= done]
            no_feedthrough = [c for c in remaining if c not in self.feedthrough_components]
            if ready:
                pick = ready[0]
            elif no_feedthrough:
                pick = no_feedthrough[0]
            else:
                pick = max(remaining, key=lambda c: len(providers[c] & done))
            order.append(pick)
            remaining.remove(pick)
        return tuple(order)
