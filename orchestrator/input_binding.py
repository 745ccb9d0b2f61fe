"""An input table bound to a system: its columns checked and grouped per FMU and kind.

`orchestrator.inputs` holds the table itself (time and columns, sampling); this module decides
which unconnected input each column drives, refuses what cannot be driven (connected inputs,
String inputs, non-integer values for Integer/Boolean inputs, Integers out of range) with
one line naming the column, and sets the values during a run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigurationError
from .fmi_types import EXACT_INTEGERS, integer_range, integer_range_problem
from .inputs import InputTable
from .slave import Slave
from .system import System

Inputs = InputTable | np.ndarray | str | Path


@dataclass(frozen=True)
class InputPlan:
    """Inputs of one component and kind driven by columns of an input table."""

    slave: Slave
    kind: str
    vrs: tuple[int, ...]
    columns: tuple[str, ...]
    continuous: bool


def locate(slaves: Mapping[str, Slave], name: str, where: str) -> tuple[str, str]:
    """(component, variable) named by "component.variable", or by the bare variable name
    in a one-component system; `where` starts the error message if there is no such one.
    """
    component, _, variable = name.partition(".")
    if component not in slaves:
        if len(slaves) != 1:
            raise ConfigurationError(
                f"{where}: expected 'component.variable' with a component of {', '.join(slaves)}"
            )
        component, variable = next(iter(slaves)), name
    if variable not in slaves[component].variables:
        raise ConfigurationError(f"{where}: {component} has no variable {variable!r}")
    return component, variable


def bind_inputs(
    system: System, slaves: Mapping[str, Slave], inputs: Inputs | None
) -> tuple[tuple[InputPlan, ...], InputTable | None]:
    """Check an input table against the system and group its columns per FMU and kind."""
    if inputs is None:
        return (), None
    table = InputTable.load(inputs)
    connected = {(c.dst, c.dst_var) for c in system.connections}
    grouped: dict[tuple[str, str, bool], list[tuple[int, str]]] = {}
    for column in table.columns:
        where = f"{table.origin}: column {column!r}"
        component, variable = locate(slaves, column, where)
        slave = slaves[component]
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
            inexact = np.flatnonzero(np.abs(values) > EXACT_INTEGERS)
            if inexact.size:  # an FMI 3 (U)Int64 beyond what a float64 table holds exactly
                k = int(inexact[0])
                raise ConfigurationError(
                    f"{where}: at t = {table.time[k]:g} s {float(values[k])!r} is beyond "
                    f"2**53, the integers an input table (float64) holds exactly; give the "
                    "value as --param or an SSP parameter binding (exact)"
                )
        if kind == "Boolean" and not np.all((values == 0) | (values == 1)):
            raise ConfigurationError(f"{where}: Boolean input with values other than 0/1")
        continuous = kind == "Real" and slave.variables[variable].variability == "continuous"
        key = (component, kind, continuous)
        grouped.setdefault(key, []).append((slave.vr(variable), column))
    plans = tuple(
        InputPlan(slaves[c], kind, *map(tuple, zip(*cols, strict=True)), continuous)
        for (c, kind, continuous), cols in grouped.items()
    )
    return plans, table


def apply_inputs(
    plans: tuple[InputPlan, ...], table: InputTable | None, t: float, midpoint: bool = False
) -> None:
    """Set the table-driven inputs to their values at t (with `midpoint`: continuous only)."""
    for plan in plans:
        if midpoint and not plan.continuous:
            continue
        values = [table.sample(c, t, plan.continuous) for c in plan.columns]
        if plan.kind == "Real":
            plan.slave.set_real(plan.vrs, values)
        else:
            cast = bool if plan.kind == "Boolean" else int
            plan.slave.set_values(plan.kind, plan.vrs, [cast(round(v)) for v in values])
