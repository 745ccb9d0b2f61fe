"""FMU speed benchmark (issue "FMUs"): each of the five FMUs standalone, 1 s of cranking.

    .venv/bin/python benchmarks/fmu_speed.py [--quick] [--out out/benchmarks] [--reps N]

"The engine FMU simulates one second of cranking in well under a second (measure it)."
Measured side by side in this one process (interleaved repetitions, medians):

* every FMU through fmpy's low-level ``FMU2Slave`` (instantiated once, ``fmi2Reset`` per run),
  1 s of simulated time with cranking-like inputs at communication steps 1 ms and 10 ms:
  wall time per simulated second and real-time factor; every step sets the inputs, does the
  step and reads the outputs plus ``h_sub`` (the integrator's next substep), as a master would;
* the same slave class run in this process without FMI (``fmus.slaves.fmi2.SLAVES``), timed, and
  once more instrumented to count the attempted internal substeps and right-hand-side
  evaluations (the FMUs do not expose a substep counter; see the README);
* ``fmpy.simulate_fmu`` end to end (extract + instantiate + run) at 1 ms;
* the physics per call: ``EngineTerms`` (both friction sets, compiled and Python), the engine and
  battery right-hand sides, the battery's K_t table lookup;
* single FMI calls on the Engine2 FMU: doStep, setReal, getReal of the outputs when clean and
  right after a setReal of the input (which marks the outputs for recomputation);
* accuracy: the FMUs with states under constant inputs at h = 0.1, 1 and 10 ms, against each
  other and against a tight-tolerance solution of the same right-hand side (scipy DOP853 at
  rtol 1e-12), with differences scaled by each state's tolerance atol_i + rtol·|x_i|.

Inputs: the engines get the mean starter torque of the second half of a 1 s crank of their
model (monolithic reference at +20 degC, SOC 0.9, the FMUs' default operating point) as a
constant T_em and start at that crank's mean speed (``omega_0``), so they crank at a steady
~150-300 rpm; the battery gets the reference's Model 2 current profile (inrush and
compression ripple); the starters get U_b = 22 V and omega = 20 rad/s.

Writes ``fmu_speed.json`` and ``fmu_speed.png`` into --out.  ``--quick`` (0.2 s simulated,
one repetition, accuracy at 1 and 10 ms only) is a smoke run for CI, not a measurement.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from benchlib import (
    DEFAULT_OUT,
    REPO,
    Stopwatch,
    interleaved,
    load_note,
    log,
    machine_info,
    markdown_table,
    median,
    pyplot,
    ratio,
    table,
    write_json,
    write_readme_table,
)
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from scipy.integrate import solve_ivp

import fmus.slaves.base as slave_base
from cranking.artifacts import ssp_path
from cranking.reference import simulate_reference
from cranking.systems import full_parameters, operating_point
from fmus import native
from fmus.parameters import physical_defaults
from fmus.physics import battery, engine
from fmus.slaves.fmi2 import SLAVES

FMUS = ("Battery", "StarterMotor1", "StarterMotor2", "Engine1", "Engine2")
SPEED_STEPS = (1e-3, 10e-3)
ACCURACY_STEPS = (1e-4, 1e-3, 10e-3)
TEMPERATURE_C = 20.0  # the FMUs' default T_amb: no parameter needs changing for the inputs
SOC = 0.9
STARTER_U_B = 22.0
STARTER_OMEGA = 20.0


# ------------------------------------------------------------------------------ inputs
def cranking_inputs(duration: float) -> dict[str, Any]:
    """Inputs and start values per FMU, from the monolithic reference of each model."""
    refs = {}
    for model in (1, 2):
        p = full_parameters(model, operating_point(model, TEMPERATURE_C, SOC))
        refs[model] = simulate_reference(model, p, max(duration, 1.0), 1e-4)
    spec: dict[str, Any] = {}
    for model in (1, 2):
        r = refs[model]
        late = r.time >= 0.5 * r.time[-1]
        spec[f"Engine{model}"] = {
            "inputs": ("T_em",),
            "constant": (float(np.mean(r["T_em"][late])),),
            "start": {"omega_0": float(np.mean(r["omega"][late]))},
            "state_names": ("theta", "omega"),
            "watch": "omega",
        }
    r2 = refs[2]
    spec["Battery"] = {
        "inputs": ("I",),
        "profile": (r2.time.copy(), r2["I"].copy()),
        "constant": (float(np.mean(r2["I"][r2.time >= 0.5 * r2.time[-1]])),),
        "start": {},
        "state_names": ("Q_e", "I_avg", "V_c", "T_bat"),
        "watch": "Q_e",
    }
    for n in (1, 2):
        spec[f"StarterMotor{n}"] = {
            "inputs": ("U_b", "omega"),
            "constant": (STARTER_U_B, STARTER_OMEGA),
            "start": {},
            "state_names": ("I",) if n == 1 else (),
            "watch": "I",
        }
    return spec


def input_table(spec: dict[str, Any], h: float, n: int) -> list[list[float]]:
    """Input values held over each of the n steps (profile sampled at the step start)."""
    if "profile" in spec:
        t, y = spec["profile"]
        values = np.interp(np.arange(n) * h, t, y)
        return [[float(v)] for v in values]
    return [list(spec["constant"])] * n


# ------------------------------------------------------------------- FMU through fmpy
class FmuRunner:
    """One FMU instantiated once through fmpy's FMU2Slave; ``run`` resets it first."""

    def __init__(self, name: str, path: Path, workdir: Path) -> None:
        self.name = name
        md = read_model_description(str(path))
        self.md = md
        self.unzip = extract(str(path), unzipdir=str(workdir / name))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self.read = self.outputs + (["h_sub"] if "h_sub" in self.vr else [])
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=self.unzip,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(loggingOn=False)
        self.used = False

    def start(self, start: dict[str, float]) -> None:
        f = self.fmu
        if self.used:
            f.reset()
        self.used = True
        f.setupExperiment(startTime=0.0)
        if start:
            f.setReal([self.vr[k] for k in start], list(start.values()))
        f.enterInitializationMode()
        f.exitInitializationMode()

    def run(self, spec: dict[str, Any], h: float, duration: float, constant: bool = False):
        n = round(duration / h)
        u = [list(spec["constant"])] * n if constant else input_table(spec, h, n)
        in_vrs = [self.vr[k] for k in spec["inputs"]]
        out_vrs = [self.vr[k] for k in self.read]
        f = self.fmu
        self.start(spec["start"])
        rows = []
        t0 = time.perf_counter()
        for k in range(n):
            f.setReal(in_vrs, u[k])
            f.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            rows.append(f.getReal(out_vrs))
        wall = time.perf_counter() - t0
        last = dict(zip(self.read, rows[-1], strict=True))
        out = {"wall_s": wall, "steps": n, "final": last}
        if "h_sub" in self.vr:
            hs = np.array([r[-1] for r in rows])
            out["h_sub_s"] = {
                "min": float(hs.min()),
                "median": float(np.median(hs)),
                "max": float(hs.max()),
            }
        return out

    def states(self, names: tuple[str, ...]) -> list[float]:
        return list(self.fmu.getReal([self.vr[k] for k in names])) if names else []

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


# --------------------------------------------------------------- same class, no FMI
@contextmanager
def counting_substeps() -> Iterator[list[int]]:
    """Count the integrator's attempted substeps (``integrate`` returns them; _step drops them).

    Patches ``fmus.slaves.base.integrate`` in this process only; the FMUs carry their own
    renamed copy of the package, which this does not touch.
    """
    counter = [0, 0]  # substeps, integrate calls
    original = slave_base.integrate

    def counted(*args: Any, **kwargs: Any):
        x, h_next, n = original(*args, **kwargs)
        counter[0] += n
        counter[1] += 1
        return x, h_next, n

    slave_base.integrate = counted
    try:
        yield counter
    finally:
        slave_base.integrate = original


def inprocess_slave(name: str, start: dict[str, float]):
    s = SLAVES[name](instance_name=f"bench_{name}")
    for k, v in start.items():
        setattr(s, k, v)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    if s.log_queue:
        raise RuntimeError(f"{name}: {[m.msg for m in s.log_queue]}")
    return s


def run_inprocess(
    name: str, spec: dict[str, Any], h: float, duration: float, count: bool = False
) -> dict[str, Any]:
    n = round(duration / h)
    u = input_table(spec, h, n)
    s = inprocess_slave(name, spec["start"])
    outputs = [v.name for v in s.spec.variables if v.kind == "output"]
    evaluations = [0]
    spent = {"rhs": 0.0, "outputs": 0.0}
    if count:
        clock = time.perf_counter
        rhs, outs = s.derivatives, s.compute_outputs

        def counted_rhs(x: list[float]) -> list[float]:
            evaluations[0] += 1
            t0 = clock()
            try:
                return rhs(x)
            finally:
                spent["rhs"] += clock() - t0

        def timed_outputs() -> None:
            t0 = clock()
            try:
                outs()
            finally:
                spent["outputs"] += clock() - t0

        if s.states:
            s.derivatives = counted_rhs  # instance attributes shadow the methods
        s.compute_outputs = timed_outputs
    inputs = spec["inputs"]
    with counting_substeps() if count else _nothing() as counter:
        t0 = time.perf_counter()
        for k in range(n):
            for name_, value in zip(inputs, u[k], strict=True):
                setattr(s, name_, value)
            if not s.do_step(k * h, h):
                raise RuntimeError(f"{name}: {[m.msg for m in s.log_queue]}")
            [getattr(s, o) for o in outputs]
        wall = time.perf_counter() - t0
    out: dict[str, Any] = {"wall_s": wall, "steps": n}
    if count:
        out["substeps"] = counter[0] if s.states else 0
        out["rhs_evaluations"] = evaluations[0]
        # shares of this instrumented run's wall time (timer overhead included in the rest)
        out["rhs_share"] = spent["rhs"] / wall
        out["outputs_share"] = spent["outputs"] / wall
    return out


@contextmanager
def _nothing() -> Iterator[list[int]]:
    yield [0, 0]


# -------------------------------------------------------------------- physics per call
def physics_benchmarks(calls: int) -> dict[str, Callable[[], float]]:
    """Tasks returning µs per call of the physics (no FMI, no integrator).

    ``EngineTerms`` runs twice where this process loaded its compiled twin (build_fmus.py
    compiles ``fmus/`` too): compiled, and from the Python source (``fmus.native``).
    """
    defaults = physical_defaults()
    thetas = [4.0 * math.pi * k / calls for k in range(calls)]
    tasks: dict[str, Callable[[], float]] = {}
    python_engine = native.python_module(engine)
    flavours = {"Python": python_engine}
    if python_engine is not engine:
        flavours = {"compiled": engine, **flavours}
    for model in (1, 2):
        p = SimpleNamespace(**defaults[f"Engine{model}"])
        for label, module in flavours.items():
            c = module.EngineConstants(p, engine.FRICTION_SET[model])

            def terms(c=c, module=module) -> float:
                t0 = time.perf_counter()
                for th in thetas:
                    module.EngineTerms(th, 30.0, c)
                return 1e6 * (time.perf_counter() - t0) / calls

            tasks[f"EngineTerms (Engine{model} friction set, {label})"] = terms
        s = inprocess_slave(f"Engine{model}", {})
        s.T_em = 1000.0

        def rhs(s=s) -> float:
            t0 = time.perf_counter()
            for th in thetas:
                s.derivatives([th, 30.0])
            return 1e6 * (time.perf_counter() - t0) / calls

        tasks[f"Engine{model} right-hand side (terms + acceleration)"] = rhs
    pb = inprocess_slave("Battery", {})  # the slave is the parameter namespace

    def bat_rhs() -> float:
        t0 = time.perf_counter()
        for k in range(calls):
            battery.derivatives(5000.0 + k, 300.0, 0.0, 293.15, 300.0, 600.0, pb)
        return 1e6 * (time.perf_counter() - t0) / calls

    def bat_kt() -> float:
        t0 = time.perf_counter()
        for k in range(calls):
            battery.K_t(290.0 + 1e-3 * k, pb)
        return 1e6 * (time.perf_counter() - t0) / calls

    tasks["battery.derivatives"] = bat_rhs
    tasks["battery.K_t (table lookup; 2 per derivatives call)"] = bat_kt
    return tasks


# ------------------------------------------------------------------- single FMI calls
def fmi_call_costs(runner: FmuRunner, spec: dict[str, Any], calls: int) -> dict[str, float]:
    """µs per call on the Engine2 FMU at a cranking state (after 0.1 s of cranking)."""
    f = runner.fmu
    runner.run(spec, 1e-3, 0.1, constant=True)
    out_vrs = [runner.vr[k] for k in runner.outputs]
    in_vr = [runner.vr["T_em"]]
    u = list(spec["constant"])
    res: dict[str, float] = {}
    t = 0.1
    t0 = time.perf_counter()
    for _ in range(calls):
        f.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        t += 1e-3
    res["doStep (1 ms)"] = time.perf_counter() - t0
    f.getReal(out_vrs)  # outputs clean from here on
    t0 = time.perf_counter()
    for _ in range(calls):
        f.getReal(out_vrs)
    res["getReal(outputs), outputs clean"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(calls):
        f.setReal(in_vr, u)
    res["setReal(T_em)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(calls):
        f.setReal(in_vr, u)
        f.getReal(out_vrs)
    res["setReal(T_em, same value) + getReal(outputs)"] = time.perf_counter() - t0
    return {k: 1e6 * v / calls for k, v in res.items()}


# ---------------------------------------------------------------------------- accuracy
def tight_solution(name: str, spec: dict[str, Any], duration: float) -> list[float]:
    """The slave's own right-hand side under the constant inputs, DOP853 at rtol 1e-12."""
    s = inprocess_slave(name, spec["start"])
    for k, v in zip(spec["inputs"], spec["constant"], strict=True):
        setattr(s, k, v)
    x0 = [getattr(s, k) for k in s.states]
    sol = solve_ivp(
        lambda _t, x: s.derivatives(x.tolist()),
        (0.0, duration),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=[1e-3 * a for a in s.atol],
    )
    if not sol.success:
        raise RuntimeError(f"{name}: tight solution failed: {sol.message}")
    for k, v in zip(s.states, sol.y[:, -1].tolist(), strict=True):
        setattr(s, k, v)
    s.compute_outputs()  # as after a doStep: algebraic "states" (the battery's V_c) follow
    return [getattr(s, k) for k in s.states]


def run_inprocess_tight(name: str, spec: dict[str, Any], h: float, duration: float) -> list[float]:
    """The slave class with rtol 1e-10 and atol / 1e4 (shows the spread is integrator error)."""
    s = inprocess_slave(name, spec["start"] | {"rtol": 1e-10})
    s.atol = tuple(a * 1e-4 for a in s.atol)
    for k, v in zip(spec["inputs"], spec["constant"], strict=True):
        setattr(s, k, v)
    for k in range(round(duration / h)):
        if not s.do_step(k * h, h):
            raise RuntimeError(f"{name}: {[m.msg for m in s.log_queue]}")
    return [getattr(s, k) for k in s.states]


def accuracy(
    runners: dict[str, FmuRunner],
    specs: dict[str, Any],
    steps: tuple[float, ...],
    duration: float,
    tight_tolerances: bool,
) -> list[dict[str, Any]]:
    """Final states after ``duration`` under constant inputs, per communication step.

    ``tol`` is the integrator's per-substep tolerance atol + rtol·|x| of the watched state;
    ``scaled_all_vs_tight`` is the largest such scaled difference over all states.
    """
    rows = []
    for name in FMUS:
        spec = specs[name]
        names = spec["state_names"]
        if not names:
            continue
        cls = SLAVES[name]
        rtol = physical_defaults()[name]["rtol"]
        atol = dict(zip(cls.states, cls.atol, strict=True))
        log(f"accuracy: {name}, tight solution")
        exact = dict(zip(cls.states, tight_solution(name, spec, duration), strict=True))
        runs: dict[tuple[str, float], list[float]] = {}
        for h in steps:
            log(f"accuracy: {name}, h = {h * 1e3:g} ms")
            runners[name].run(spec, h, duration, constant=True)
            runs["FMU (default tolerances)", h] = runners[name].states(names)
        if tight_tolerances and name.startswith("Engine"):
            for h in steps:
                log(f"accuracy: {name}, h = {h * 1e3:g} ms, in process with tight tolerances")
                runs["in process, rtol 1e-10, atol/1e4", h] = run_inprocess_tight(
                    name, spec, h, duration
                )
        watch = spec["watch"]
        w = names.index(watch)
        ref_h = 1e-3 if 1e-3 in steps else steps[0]
        for (setting, h), x in runs.items():
            x_ref = runs[setting, ref_h]
            tol = atol[watch] + rtol * abs(exact[watch])
            scaled_all = max(
                abs(a - exact[k]) / (atol[k] + rtol * abs(exact[k]))
                for k, a in zip(names, x, strict=True)
            )
            rows.append(
                {
                    "fmu": name,
                    "setting": setting,
                    "step_s": h,
                    "duration_s": duration,
                    "state": watch,
                    "final": x[w],
                    "tight": exact[watch],
                    "tol": tol,
                    "rtol": rtol,
                    "atol": atol,
                    "ref_step_s": ref_h,
                    "minus_ref_step": x[w] - x_ref[w],
                    "minus_ref_step_over_tol": abs(x[w] - x_ref[w]) / tol,
                    "minus_ref_step_rel": (x[w] - x_ref[w]) / abs(exact[watch]),
                    "minus_tight": x[w] - exact[watch],
                    "minus_tight_over_tol": abs(x[w] - exact[watch]) / tol,
                    "scaled_all_vs_tight": scaled_all,
                    "states": dict(zip(names, x, strict=True)),
                }
            )
    return rows


# ----------------------------------------------------------------------------- figure
def figure(path: Path, speed: list[dict[str, Any]], physics: dict[str, float]) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), constrained_layout=True)
    ax = axes[0]
    width = 0.2
    kinds = (("fmu_wall_s", "FMU via fmpy"), ("inprocess_wall_s", "same class, no FMI"))
    x = np.arange(len(FMUS))
    k = 0
    for h in SPEED_STEPS:
        for key, label in kinds:
            vals = [
                next((r[key] for r in speed if r["fmu"] == n and r["step_s"] == h), math.nan)
                for n in FMUS
            ]
            ax.bar(x + (k - 1.5) * width, vals, width, label=f"{label}, h = {h * 1e3:g} ms")
            k += 1
    ax.set_xticks(x)
    ax.set_xticklabels(FMUS, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("wall time per simulated second [s] (log)")
    ax.set_title("1 s of cranking, standalone (median); dashed: real time")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    ax = axes[1]
    names = list(physics)
    ax.barh(np.arange(len(names)), [physics[n] for n in names])
    ax.set_yticks(np.arange(len(names)))
    ax.set_yticklabels(names, fontsize=7)
    ax.set_xlabel("µs per call (median)")
    ax.set_title("physics per evaluation")
    ax.grid(True, axis="x", alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke run of a few seconds")
    parser.add_argument("--reps", type=int, default=None, help="repetitions (default 5, quick 1)")
    parser.add_argument(
        "--write-readme",
        action="store_true",
        help="put the speed table into benchmarks/README.md's current figures",
    )
    args = parser.parse_args(argv)
    if args.quick and args.write_readme:
        parser.error("--write-readme with --quick: a smoke run's numbers are not measurements")
    quick = args.quick
    duration = 0.2 if quick else 1.0
    reps = args.reps or (1 if quick else 5)
    acc_steps = (1e-3, 10e-3) if quick else ACCURACY_STEPS
    calls = 300 if quick else 2000
    t_start = time.perf_counter()
    machine = machine_info()  # load average at the start; the end's is added below
    ssp_path(1, build_dir=REPO / "build")  # builds build/ if stale
    fmu_dir = REPO / "build" / "fmus"

    log("inputs: monolithic reference cranks of Models 1 and 2")
    specs = cranking_inputs(duration)
    workdir = Path(tempfile.mkdtemp(prefix="bench-fmu-speed-"))
    runners: dict[str, FmuRunner] = {}
    try:
        for name in FMUS:
            runners[name] = FmuRunner(name, fmu_dir / f"{name}.fmu", workdir)

        tasks: dict[str, Callable[[], Any]] = {}
        for name in FMUS:
            for h in SPEED_STEPS:
                tasks[f"{name} fmu h={h:g}"] = lambda name=name, h=h: runners[name].run(
                    specs[name], h, duration
                )
                tasks[f"{name} inprocess h={h:g}"] = lambda name=name, h=h: run_inprocess(
                    name, specs[name], h, duration
                )
            tasks[f"{name} simulate_fmu h=0.001"] = lambda name=name: _simulate_fmu(
                fmu_dir / f"{name}.fmu", specs[name], 1e-3, duration
            )
        physics_tasks = physics_benchmarks(calls)
        tasks.update({f"physics {k}": v for k, v in physics_tasks.items()})
        tasks["fmi calls Engine2"] = lambda: fmi_call_costs(
            runners["Engine2"], specs["Engine2"], calls // 4
        )
        runs = interleaved(tasks, reps, "speed: ")

        log("substep counts (instrumented, untimed)")
        counts = {
            (name, h): run_inprocess(name, specs[name], h, duration, count=True)
            for name in FMUS
            for h in SPEED_STEPS
        }
        acc = accuracy(runners, specs, acc_steps, duration, tight_tolerances=not quick)
    finally:
        for r in runners.values():
            r.close()
        shutil.rmtree(workdir, ignore_errors=True)

    speed = []
    for name in FMUS:
        for h in SPEED_STEPS:
            fr = runs[f"{name} fmu h={h:g}"]
            ir = runs[f"{name} inprocess h={h:g}"]
            c = counts[name, h]
            wall = median(r["wall_s"] for r in fr) / duration
            wall_in = median(r["wall_s"] for r in ir) / duration
            row = {
                "fmu": name,
                "step_s": h,
                "duration_s": duration,
                "repetitions": reps,
                "fmu_wall_s": wall,  # per simulated second
                "fmu_wall_all_s": [r["wall_s"] / duration for r in fr],
                "real_time_factor": 1.0 / wall,
                "us_per_doStep_cycle": 1e6 * wall * duration / fr[-1]["steps"],
                "inprocess_wall_s": wall_in,
                "fmi_overhead_ratio": ratio(wall, wall_in),
                "substeps_per_s": c["substeps"] / duration,
                "substeps_per_step": c["substeps"] / c["steps"],
                "rhs_evaluations_per_s": c["rhs_evaluations"] / duration,
                "rhs_share": c["rhs_share"],
                "outputs_share": c["outputs_share"],
                "physics_share": c["rhs_share"] + c["outputs_share"],
                "final_outputs": fr[-1]["final"],
                "h_sub_s": fr[-1].get("h_sub_s"),
            }
            if h == 1e-3:
                sims = runs[f"{name} simulate_fmu h=0.001"]
                row["simulate_fmu_s"] = median(sims)
            speed.append(row)
    physics = {k: median(runs[f"physics {k}"]) for k in physics_tasks}
    fmi_calls = {
        k: median(r[k] for r in runs["fmi calls Engine2"]) for k in runs["fmi calls Engine2"][0]
    }
    out = args.out
    written = [
        write_json(
            out / "fmu_speed.json",
            {
                "benchmark": "fmu_speed",
                "quick": quick,
                "machine": machine | {"load_average_end": list(os.getloadavg())},
                "settings": {
                    "duration_s": duration,
                    "repetitions": reps,
                    "speed_steps_s": SPEED_STEPS,
                    "accuracy_steps_s": acc_steps,
                    "temperature_C": TEMPERATURE_C,
                    "inputs": {
                        n: {k: v for k, v in s.items() if k != "profile"}
                        | ({"profile": "Model 2 reference current I(t)"} if "profile" in s else {})
                        for n, s in specs.items()
                    },
                },
                "speed": speed,
                "physics_us_per_call": physics,
                "fmi_calls_us_Engine2": fmi_calls,
                "accuracy": acc,
                "total_wall_s": time.perf_counter() - t_start,
            },
        ),
        figure(out / "fmu_speed.png", speed, physics),
    ]
    report(speed, physics, fmi_calls, acc, specs, duration)
    print("\nwritten: " + ", ".join(str(p) for p in written))
    print(f"total {time.perf_counter() - t_start:.0f} s; {load_note(machine)}")
    if args.write_readme:
        md = markdown_table(
            ("FMU", "h", "wall per simulated s", "RTF", "µs/step", "FMU / no-FMI"),
            [
                (
                    r["fmu"],
                    f"{r['step_s'] * 1e3:g} ms",
                    f"{r['fmu_wall_s']:.2g} s",
                    r["real_time_factor"],
                    r["us_per_doStep_cycle"],
                    r["fmi_overhead_ratio"],
                )
                for r in speed
            ],
        )
        what = f"each FMU alone through fmpy, {duration:g} s of cranking, median of {reps}, wall"
        log(f"wrote {write_readme_table('fmu_speed', what, md, machine)}")
    return 0


def _simulate_fmu(path: Path, spec: dict[str, Any], h: float, duration: float) -> float:
    """End to end: fmpy.simulate_fmu extracts, instantiates, runs and frees (wall seconds)."""
    n = round(duration / h)
    t = np.arange(n + 1) * h
    dtype = [("time", np.float64)] + [(k, np.float64) for k in spec["inputs"]]
    sig = np.zeros(n + 1, dtype=dtype)
    sig["time"] = t
    for j, k in enumerate(spec["inputs"]):
        if "profile" in spec:
            sig[k] = np.interp(t, *spec["profile"])
        else:
            sig[k] = spec["constant"][j]
    with Stopwatch() as sw:
        simulate_fmu(
            str(path),
            stop_time=duration,
            step_size=h,
            output_interval=h,
            start_values=spec["start"],
            input=sig,
        )
    return sw.elapsed / duration


def report(speed, physics, fmi_calls, acc, specs, duration) -> None:
    print(f"\n== standalone FMUs, {duration:g} s simulated (numbers per simulated second)")
    for name in ("Engine1", "Engine2"):
        s = specs[name]
        print(
            f"   {name}: constant T_em = {s['constant'][0]:.1f} N.m, "
            f"omega_0 = {s['start']['omega_0']:.2f} rad/s"
        )
    print(
        table(
            [
                "FMU",
                "h [ms]",
                "wall/sim s",
                "RTF",
                "us/step",
                "no-FMI wall",
                "FMU/no-FMI",
                "substeps/s",
                "rhs/s",
                "h_sub med [ms]",
                "rhs share",
                "outputs share",
                "simulate_fmu",
                "final rpm",
            ],
            [
                [
                    r["fmu"],
                    f"{r['step_s'] * 1e3:g}",
                    r["fmu_wall_s"],
                    r["real_time_factor"],
                    r["us_per_doStep_cycle"],
                    r["inprocess_wall_s"],
                    r["fmi_overhead_ratio"],
                    r["substeps_per_s"],
                    r["rhs_evaluations_per_s"],
                    1e3 * r["h_sub_s"]["median"] if r["h_sub_s"] else None,
                    r["rhs_share"],
                    r["outputs_share"],
                    r.get("simulate_fmu_s"),
                    r["final_outputs"].get("rpm"),
                ]
                for r in speed
            ],
            ".3g",
        )
    )
    print("\n== physics, µs per call (median; compiled twin and Python source)")
    print(table(["function", "us/call"], [[k, v] for k, v in physics.items()], ".3g"))
    print("\n== single FMI calls on the Engine2 FMU through fmpy, µs per call (median)")
    print(table(["call", "us/call"], [[k, v] for k, v in fmi_calls.items()], ".3g"))
    print(
        "\n== accuracy vs communication step (constant inputs), final state after "
        f"{duration:g} s; tol = the integrator's per-substep tolerance atol + rtol·|x|"
    )
    print(
        table(
            [
                "FMU",
                "setting",
                "state",
                "h [ms]",
                "final",
                "- (h=1ms)",
                "/tol",
                "rel",
                "- tight",
                "/tol",
                "all states /tol",
            ],
            [
                [
                    a["fmu"],
                    a["setting"],
                    a["state"],
                    f"{a['step_s'] * 1e3:g}",
                    a["final"],
                    a["minus_ref_step"],
                    a["minus_ref_step_over_tol"],
                    a["minus_ref_step_rel"],
                    a["minus_tight"],
                    a["minus_tight_over_tol"],
                    a["scaled_all_vs_tight"],
                ]
                for a in acc
            ],
            ".4g",
        )
    )


if __name__ == "__main__":
    sys.exit(main())
