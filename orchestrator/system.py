"""The description of a coupled system: which FMUs, with which parameter values, wired how.

These are plain values. Nothing here loads an FMU: a `System` is what `ssp.write_ssp` stores,
what `ssp.read_ssp` returns and what a `Master` is built from. Checks that need the FMUs'
model descriptions (does the variable exist, is it an output) happen in the master.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigurationError

ParameterValue = float | int | bool | str


@dataclass
class Component:
    """One FMU instance in the system.

    `parameters` are start values applied before initialization in every run (the SSP
    parameter bindings); per-run values passed to `Master.run` override them.
    Component names may not contain a dot, because results name signals "component.variable"
    and variable names may themselves be dotted (FMI structured names).
    """

    name: str
    fmu: Path
    parameters: dict[str, ParameterValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.fmu = Path(self.fmu)
        if not self.name or "." in self.name:
            raise ConfigurationError(f"component name {self.name!r} must be non-empty without '.'")


@dataclass(frozen=True)
class Connection:
    """Output `src_var` of component `src` drives input `dst_var` of component `dst`."""

    src: str
    src_var: str
    dst: str
    dst_var: str

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


@dataclass(frozen=True)
class Experiment:
    """A default experiment (SSP DefaultExperiment / FMI DefaultExperiment); None = not given.

    What the master uses when a run names no start or stop time, step or tolerance.
    """

    start: float | None = None
    stop: float | None = None
    step: float | None = None
    tolerance: float | None = None

    def __post_init__(self) -> None:
        for name in ("start", "stop", "step", "tolerance"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ConfigurationError(f"default experiment: {name} = {value!r}")
        for name in ("step", "tolerance"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ConfigurationError(f"default experiment: {name} = {value!r} must be > 0")
        if self.start is not None and self.stop is not None and self.stop < self.start:
            raise ConfigurationError(
                f"default experiment: stop {self.stop!r} lies before start {self.start!r}"
            )


@dataclass
class System:
    """Components plus connections; validated for the structural rules that need no FMU.

    `experiment` is the system's default experiment (an SSP's DefaultExperiment); the master
    completes it from the FMUs' own DefaultExperiments.
    """

    name: str
    components: list[Component]
    connections: list[Connection] = field(default_factory=list)
    experiment: Experiment = field(default_factory=Experiment)

    def __post_init__(self) -> None:
        names = [c.name for c in self.components]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ConfigurationError(
                f"system {self.name!r}: duplicate component names {duplicates}"
            )
        known = set(names)
        driven: dict[tuple[str, str], Connection] = {}
        for connection in self.connections:
            for end in (connection.src, connection.dst):
                if end not in known:
                    raise ConfigurationError(
                        f"system {self.name!r}: connection {connection} names unknown component "
                        f"{end!r} (components: {', '.join(names)})"
                    )
            key = (connection.dst, connection.dst_var)
            if key in driven:
                raise ConfigurationError(
                    f"system {self.name!r}: input {connection.dst}.{connection.dst_var} is driven "
                    f"twice ({driven[key]} and {connection})"
                )
            driven[key] = connection

    def component(self, name: str) -> Component:
        """The component called `name`; a `ConfigurationError` lists the valid names otherwise."""
        for component in self.components:
            if component.name == name:
                return component
        raise ConfigurationError(
            f"system {self.name!r} has no component {name!r} "
            f"(components: {', '.join(c.name for c in self.components)})"
        )
