"""FMI cross-check artefacts for the five FMUs: ``<Model>_in.csv``, ``_ref.csv``, ``_ref.opt``.

Format of https://github.com/modelica/fmi-cross-check (``FMI-CROSS-CHECK-RULES.md``, §9.1.4 and
appendix B), so that another tool can import an FMU, drive it with the same inputs and compare
its result with ours:

* ``<Model>_ref.opt``: one ``Name,value`` pair per line with the required ``StartTime``,
  ``StopTime``, ``StepSize`` (the communication step) and ``RelTol``, plus the optional
  ``OutputIntervalLength`` (the spacing of the reference rows);
* ``<Model>_in.csv``: the input trajectory, piecewise linear (importers interpolate linearly
  between rows), all breakpoints on the communication grid and no jumps, so every importer
  that samples the inputs at the communication points sees the same values;
* ``<Model>_ref.csv``: the reference result, every output of the FMU at every communication
  point from StartTime to StopTime, computed with ``fmpy.simulate_fmu``.

CSV rules: comma separated, a first line of double-quoted variable names starting with
``"time"``, unquoted numbers in C floating-point syntax (Python's shortest round-trip ``repr``,
so the files read back bit for bit), time monotonically increasing, each file < 1 MB.

``RelTol`` is the FMUs' own default ``rtol`` (1e-6): the FMUs integrate their states inside
``doStep`` with that tolerance and ignore the tolerance of ``fmi2SetupExperiment``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..spec import SPECS

REL_TOL = 1e-6
"""``RelTol`` written to ``_ref.opt`` (= the default ``rtol`` parameter of the stateful FMUs)."""

MAX_CSV_BYTES = 1_000_000
"""The cross-check rules' size limit for a CSV file."""

# Input trajectories (time [s], value): breakpoints of piecewise linear signals, chosen on the
# 1 ms communication grid.  Physical defaults are used for all parameters.
_STARTER_U_B = [(0.0, 0.0), (0.05, 0.0), (0.06, 24.0), (0.1, 18.0), (0.5, 21.0), (3.0, 21.0)]
"""Starter voltage [V]: switch-on ramp to 24 V, inrush sag to 18 V, recovery to 21 V."""
_STARTER_OMEGA = [(0.0, 0.0), (0.06, 0.0), (1.0, 30.0), (3.0, 30.0)]
"""Crank speed [rad/s]: standstill, then a ramp to 30 rad/s (about 290 rpm) and hold."""
_ENGINE_T_EM = [(0.0, 0.0), (0.05, 0.0), (0.06, 3000.0), (0.2, 200.0), (3.0, 200.0)]
"""Crank torque [N.m]: a 3 kN.m inrush that breaks away over the first compression, then
200 N.m held; Engine1 ends near 270 rpm and Engine2 near 460 rpm with the physical defaults."""

INPUT_PROFILES: dict[str, dict[str, list[tuple[float, float]]]] = {
    # A cranking-like current pulse [A]: inrush to 1.8 kA, decay to 500 A, 450 A while the
    # engine turns, switched off at 2.55 s; the battery then relaxes for 0.45 s.
    "Battery": {
        "I": [
            (0.0, 0.0),
            (0.05, 0.0),
            (0.06, 1800.0),
            (0.4, 500.0),
            (2.5, 450.0),
            (2.55, 0.0),
            (3.0, 0.0),
        ]
    },
    "StarterMotor1": {"U_b": _STARTER_U_B, "omega": _STARTER_OMEGA},
    "StarterMotor2": {"U_b": _STARTER_U_B, "omega": _STARTER_OMEGA},
    "Engine1": {"T_em": _ENGINE_T_EM},
    "Engine2": {"T_em": _ENGINE_T_EM},
}
"""Breakpoints of each FMU's input signals, by FMU name and input name."""


def input_signals(model: str) -> np.ndarray:
    """The input trajectory of ``model`` as fmpy's structured array (``time`` + one per input).

    The rows are the union of all breakpoints; each signal is interpolated linearly there.
    """
    profiles = INPUT_PROFILES[model]
    times = sorted({t for points in profiles.values() for t, _ in points})
    dtype = [("time", np.float64)] + [(name, np.float64) for name in profiles]
    rows = []
    for t in times:
        values = []
        for points in profiles.values():
            ts, ys = zip(*points, strict=True)
            values.append(float(np.interp(t, ts, ys)))
        rows.append((t, *values))
    return np.array(rows, dtype=dtype)


def _number(value: float) -> str:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"cannot write the non-finite value {value!r} into a cross-check CSV")
    return repr(value)


def write_csv(path: Path, table: np.ndarray) -> Path:
    """Write a structured array as a cross-check CSV (quoted header, ``repr`` numbers)."""
    names = table.dtype.names
    if names is None or names[0] != "time":
        raise ValueError(f"{path.name}: the first column must be 'time', got {names}")
    lines = [",".join(f'"{n}"' for n in names)]
    lines += [",".join(_number(row[n]) for n in names) for row in table]
    text = "\n".join(lines) + "\n"
    if len(text.encode("ascii")) > MAX_CSV_BYTES:
        raise ValueError(f"{path.name} would be {len(text)} bytes, above the 1 MB limit")
    path.write_text(text, encoding="ascii")
    return path


def write_opt(path: Path, start: float, stop: float, step: float, rel_tol: float) -> Path:
    """Write ``_ref.opt`` with the required elements and ``OutputIntervalLength``."""
    lines = [
        f"StartTime,{_number(start)}",
        f"StopTime,{_number(stop)}",
        f"StepSize,{_number(step)}",
        f"RelTol,{_number(rel_tol)}",
        f"OutputIntervalLength,{_number(step)}",
    ]
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def simulate(
    fmu_path: Path, inputs: np.ndarray | None, outputs: list[str], stop: float, step: float
) -> np.ndarray:
    """One fixed-step fmpy run as the cross-check expects an importer to do it."""
    from fmpy import simulate_fmu  # importer-side dependency, not needed inside the FMUs

    return simulate_fmu(
        str(fmu_path),
        start_time=0.0,
        stop_time=stop,
        output_interval=step,
        relative_tolerance=REL_TOL,
        input=inputs,
        output=outputs,
    )


def write_crosscheck(fmu_path: Path, out_dir: Path) -> list[Path]:
    """Simulate one FMU with its cross-check inputs and write the files to ``out_dir/<Model>/``.

    Returns the written paths: ``<Model>_in.csv`` (only if the model has inputs; all five
    have), ``<Model>_ref.csv`` and ``<Model>_ref.opt``.
    """
    from fmpy import read_model_description

    fmu_path = Path(fmu_path)
    md = read_model_description(str(fmu_path))
    model = md.modelName
    if model not in SPECS or model not in INPUT_PROFILES:
        raise ValueError(f"{fmu_path}: no cross-check definition for model {model!r}")
    spec = SPECS[model]
    inputs_md = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    if sorted(inputs_md) != sorted(INPUT_PROFILES[model]):
        raise ValueError(
            f"{fmu_path}: inputs {inputs_md} do not match the cross-check profile "
            f"{sorted(INPUT_PROFILES[model])}"
        )
    stop, step = spec.stop_time, spec.step_size
    signals = input_signals(model) if inputs_md else None
    result = simulate(fmu_path, signals, outputs, stop, step)
    if not math.isclose(float(result["time"][-1]), stop, rel_tol=1e-12, abs_tol=1e-12):
        raise RuntimeError(f"{model}: the run stopped at t = {result['time'][-1]!r}, not {stop}")

    target = Path(out_dir) / model
    target.mkdir(parents=True, exist_ok=True)
    written = []
    if signals is not None:
        written.append(write_csv(target / f"{model}_in.csv", signals))
    written.append(write_csv(target / f"{model}_ref.csv", result[["time", *outputs]]))
    written.append(write_opt(target / f"{model}_ref.opt", 0.0, stop, step, REL_TOL))
    return written
