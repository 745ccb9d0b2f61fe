"""``crank simulate``: one crank of Model 1 or 2, by co-simulation or the monolithic reference.

Data → numbers → files: ``simulate`` returns a ``CrankRun`` (arrays and a summary, nothing on
disk); ``write_run`` writes ``result.csv``, ``result.png``, ``summary.json`` and the complete
``parameters.json`` that produced it (same format as every parameter file of the package).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmus.parameters import ParameterSet, save
from fmus.physics.units import T_ZERO_CELSIUS
from orchestrator import ConfigurationError, Master, MasterOptions, read_ssp
from orchestrator.archive import inspect_fmu
from orchestrator.console import Interrupted, json_text
from orchestrator.validation import validate_system

from . import artifacts, plots
from .outputs import atomic_path, write_text_atomic
from .reference import simulate_reference
from .systems import full_parameters, model_sections, operating_point, system

COLUMNS = ("time", "U_b", "I", "T_em", "omega", "rpm", "SOC", "DOC", "theta")
UNITS = {
    "time": "s",
    "U_b": "V",
    "I": "A",
    "T_em": "N.m",
    "omega": "rad/s",
    "rpm": "rpm",
    "SOC": "1",
    "DOC": "1",
    "theta": "rad",
}
MASTERS = ("gauss-seidel", "jacobi", "reference")


@dataclass
class CrankRun:
    """One simulated crank: signals on the communication grid plus a summary."""

    model: int
    master: str
    parameters: ParameterSet
    columns: dict[str, np.ndarray]
    summary: dict[str, Any] = field(default_factory=dict)
    measured: dict[str, np.ndarray] | None = None
    """A measured record on the simulation's time axis, drawn for comparison (``--compare``)."""


def signal_names(model: int) -> dict[str, str]:
    """Column name -> ``component.variable`` of the master's result for ``model``."""
    s = system(model)
    return {
        "U_b": f"{s.battery}.U_b",
        "I": f"{s.starter}.I",
        "T_em": f"{s.starter}.T_em",
        "omega": f"{s.engine}.omega",
        "rpm": f"{s.engine}.rpm",
        "SOC": f"{s.battery}.SOC",
        "DOC": f"{s.battery}.DOC",
        "theta": f"{s.engine}.theta",
    }


def crank_summary(columns: dict[str, np.ndarray]) -> dict[str, float]:
    """Figures an engineer reads first; means over the second half (the quasi-steady crank)."""
    t = columns["time"]
    late = t >= 0.5 * t[-1]
    return {
        "peak_current_A": float(np.max(columns["I"])),
        "mean_current_A": float(np.mean(columns["I"][late])),
        "mean_cranking_rpm": float(np.mean(columns["rpm"][late])),
        "min_U_b_V": float(np.min(columns["U_b"])),
        "final_SOC": float(columns["SOC"][-1]),
    }


def select_parameters(
    model: int,
    file_parameters: ParameterSet | None,
    temperature_C: float | None,
    soc: float | None,
    bindings: ParameterSet | None = None,
    source: str = "parameter file",
) -> tuple[ParameterSet, list[str]]:
    """Defaults < SSP bindings < parameter file < command-line operating point.

    Returns (set, ignored FMUs).  A parameter file may cover both models (the thesis preset
    does); FMUs of the other model are ignored and reported rather than rejected, unless
    none of the file's is in the model (`model_sections`; ``source`` names the file).
    """
    s = system(model)
    overrides, ignored = model_sections(model, file_parameters, source)
    layers = (bindings or {}, overrides)
    merged = full_parameters(model, *layers)
    T = merged[s.battery]["T_amb"] - T_ZERO_CELSIUS if temperature_C is None else temperature_C
    SOC_0 = merged[s.battery]["SOC_0"] if soc is None else soc
    return full_parameters(model, *layers, operating_point(model, T, SOC_0)), ignored


def ssp_bindings(model: int, ssp: Path) -> ParameterSet:
    """The parameter bindings of a user's SSP file, after checking it is a Model ``model``.

    The file must hold the model's three components wired as thesis Fig. 3.1 (every input the
    model needs driven by the right output): an SSP that runs but leaves, say, the engine's
    T_em undriven would crank at 0 rpm and exit 0.  Variable-level checks (types, causality,
    ranges of the bindings) are `orchestrator.validation`'s, run here before any FMU starts.
    """
    sys_ = read_ssp(ssp)
    s = system(model)
    names = [c.name for c in sys_.components]
    missing = [n for n in s.components if n not in names]
    if missing:
        raise ConfigurationError(
            f"--ssp {ssp}: has no component {', '.join(map(repr, missing))} of Model {model} "
            f"(components: {', '.join(names) or 'none'}); is it the other model's system?"
        )
    report = validate_system(
        sys_, {c.name: inspect_fmu(c.fmu, f"--ssp {ssp}: {c.name}") for c in sys_.components}
    )
    report.raise_problems()
    wired = {(c.src, c.src_var, c.dst, c.dst_var) for c in sys_.connections}
    for src, src_var, dst, dst_var in s.connections:
        if (src, src_var, dst, dst_var) not in wired:
            raise ConfigurationError(
                f"--ssp {ssp}: input {dst}.{dst_var} is not driven by {src}.{src_var} "
                f"(Model {model} needs {src}.{src_var} -> {dst}.{dst_var}; undriven inputs: "
                f"{', '.join(report.unconnected) or 'none'})"
            )
    return {c.name: dict(c.parameters) for c in sys_.components if c.name in s.components}


def simulate(
    model: int,
    parameters: ParameterSet,
    duration: float,
    step: float = 1e-3,
    master: str = "gauss-seidel",
    loop_solver: str = "newton",
    ssp: Path | None = None,
    progress=None,
    extrapolation: int = 1,
) -> CrankRun:
    """Run one crank; ``master`` is gauss-seidel, jacobi or reference (monolithic ODE).

    ``extrapolation=1`` (inputs held at their linearly extrapolated mid-step value) is the
    default here: on the cranking models it is 8-30x more accurate in rpm than holding the
    start value at the same cost (benchmarks/cosim.py).
    """
    if master == "reference":
        t0 = time.perf_counter()
        try:
            ref = simulate_reference(model, parameters, duration, step)
        except RuntimeError as e:  # an empty battery or a failed solve: this run, not a bug
            raise ValueError(f"reference: {e}") from None
        wall = time.perf_counter() - t0
        columns = {"time": ref.time, **{k: ref[k] for k in COLUMNS[1:]}}
        summary: dict[str, Any] = {"wall_time_s": wall, "real_time_factor": duration / wall}
    else:
        names = signal_names(model)
        options = MasterOptions(
            algorithm=master,
            step=step,
            extrapolation=extrapolation,
            loop_solver=loop_solver,
            record=tuple(names.values()),
        )
        interrupted = None
        with Master(read_ssp(artifacts.ssp_path(model, ssp)), options) as m:
            try:
                res = m.run(duration, parameters=parameters, progress=progress)
            except Interrupted as e:  # keep what was simulated up to the last full step
                res, interrupted = m.result(), e.time
        columns = {"time": res.time, **{k: res[v] for k, v in names.items()}}
        s = res.summary
        summary = {
            "wall_time_s": s["wall_time"],
            "real_time_factor": s["real_time_factor"],
            "extrapolation": extrapolation,
            "steps": s["steps"],
            "loop_solves": s["loop_solves"],
            "loop_iterations": s["loop_iterations"],
            "max_loop_iterations": s["max_loop_iterations"],
            "master_share": s["master_share"],
            "fmu_time_s": {k: v["total_time"] for k, v in s["fmus"].items()},
        }
        if interrupted is not None:
            summary["interrupted_at_s"] = interrupted
    summary = {"model": model, "master": master, **crank_summary(columns), **summary}
    return CrankRun(model, master, parameters, columns, summary)


def fit_percent(measured: np.ndarray, simulated: np.ndarray) -> float:
    """Normalised fit 100·(1 − ‖y − ŷ‖/‖y − ȳ‖), the thesis's (System Identification) measure."""
    spread = np.linalg.norm(measured - np.mean(measured))
    return float(100.0 * (1.0 - np.linalg.norm(measured - simulated) / spread))


def switch_on_time(record, window) -> float:
    """Time of the first sample on the current's rising edge (half-way to the inrush peak).

    The simulation's t = 0 is the instant the starter circuit closes, and its inrush is
    immediate (Model 2) or within milliseconds (Model 1); the window's onset may be one sample
    before the rise.  Aligning at the edge keeps one misplaced inrush sample from dominating
    the fit of U_b and I.  A record without current has no edge to align on: its window's
    onset (the last sample before the speed rises or the starter mode engages) is used.
    """
    if window.method != "current":
        return window.t_onset
    level = window.I_baseline + 0.5 * (window.I_peak - window.I_baseline)
    inside = (record.t >= window.t_start) & (record.t <= window.t_end) & (level <= record.I)
    return float(record.t[np.argmax(inside)]) if inside.any() else window.t_start


def compare_with_record(
    run: CrankRun, record, t_switch: float, t_end: float
) -> dict[str, dict[str, float]]:
    """Simulated vs measured on the record's samples from ``t_switch`` to the end of the
    cranking window ``t_end`` (or the simulation's end if earlier).

    The simulation, started at ``t_switch`` (see ``switch_on_time``), is interpolated linearly
    onto the measured time stamps.  Returns, per signal, RMS error, mean error (bias) and Fit %
    (None, with a note, for a measured signal without spread: the fit is then undefined).
    A simulation longer than the crank (``--duration 100``) is not compared past ignition,
    where the model, which has no combustion, cannot follow the engine.
    """
    t_sim = run.columns["time"] + t_switch
    inside = (record.t >= t_sim[0]) & (record.t <= min(t_sim[-1], t_end))
    measured = {"U_b": record.U_b, "I": record.I, "rpm": record.rpm}
    out = {}
    for key, unit in (("U_b", "V"), ("I", "A"), ("rpm", "rpm")):
        if measured[key] is None:
            continue
        y = measured[key][inside]
        y_hat = np.interp(record.t[inside], t_sim, run.columns[key])
        constant = len(y) == 0 or np.ptp(y) == 0
        out[key] = {
            "unit": unit,
            "rms_error": float(np.sqrt(np.mean((y - y_hat) ** 2))),
            "mean_error": float(np.mean(y_hat - y)),
            "fit_percent": None if constant else fit_percent(y, y_hat),
            "samples": int(inside.sum()),
        }
        if constant:
            out[key]["note"] = "the measured signal is constant in the window: Fit % is undefined"
    return out


RESULT_FILES = ("result.csv", "result.png", "summary.json", "parameters.json")
"""What `write_run` writes into the output folder (checked beforehand by the CLI)."""

OWNER = ("command", "crank simulate")
"""The summary.json entry that marks a folder as an earlier ``crank simulate`` result."""


def write_run(run: CrankRun, out_dir: Path, title: str) -> list[Path]:
    """Write result.csv (SI columns + rpm), result.png, summary.json and parameters.json.

    Each file is written under a temporary name and renamed into place, so an interrupted or
    failed write never leaves a half-written result (cranking.outputs).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    csv, png, summary, params = (out_dir / name for name in RESULT_FILES)
    header = ",".join(f"{c} [{UNITS[c]}]" for c in COLUMNS)
    table = np.column_stack([run.columns[c] for c in COLUMNS])
    with atomic_path(csv) as tmp:
        np.savetxt(tmp, table, delimiter=",", header=header, comments="", fmt="%.10g")
    with atomic_path(png) as tmp:
        plots.cranking_figure(tmp, run.columns["time"], run.columns, title, run.measured)
    write_text_atomic(summary, json_text({OWNER[0]: OWNER[1], **run.summary}))
    with atomic_path(params) as tmp:
        save(run.parameters, tmp, comment=f"parameters of {title}")
    return [csv, png, summary, params]
