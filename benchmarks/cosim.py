"""Co-simulation benchmark (issue "master", part 5): cost, coupling error, other masters.

    .venv/bin/python benchmarks/cosim.py [--quick] [--out out/benchmarks] [--reps N]
    .venv/bin/python benchmarks/cosim.py --skip cost,convergence --tools '' --baseline REV

Three measurements, each side by side in one run (interleaved repetitions, medians):

1. cost: Models 1 and 2 at -20, 0 and +20 degC (SOC 0.9, 3 s, step 1 ms) with the master's
   default options (Gauss-Seidel, Newton loop solver), against the monolithic reference
   (``cranking.reference.simulate_reference``) of the same crank: wall time, real-time factor,
   the master's own share of the wall time, the time per step in each FMU, and the ratio
   co-simulation / reference; once with build/'s FMUs (compiled physics, unless built
   --pure) and once with a --pure build of the same sources, interleaved;
2. coupling error against the reference over communication steps 0.25 ... 4 ms for four
   variants (Gauss-Seidel with extrapolation 0 and 1, Jacobi with loop solving, plain Jacobi
   without), with observed orders and a log-log convergence plot;
3. cost per communication step of the same SSP file under ``fmpy.ssp.simulate_ssp``, ecospy
   and libcosimpy against this master (same step, same duration, +20 degC, where the SSP's
   own parameter values are the operating point, so no tool depends on parameter bindings).
   What each tool records in the timed run: this master every output (as fmpy.ssp does), and
   again recording nothing (``record=()``), as ecospy (no CSV writer) and libcosimpy (no
   observer) are timed; all take their trajectories for the error columns from the timed run
   (this master recording every output, fmpy) or from one extra, untimed run that records
   rpm and current (the others, and this master recording nothing). One more row solves the
   loop to 1e-10 (``TIGHT_LOOP``, the default before 1e-6), recording nothing.
   Each foreign tool runs in its own worker process (a crash there is reported, not fatal);
   ecospy and libcosimpy run a second time pinned to one CPU, because they step the Python
   FMUs on several threads that share one GIL.  A tool that cannot be imported is skipped
   with the reason printed.  ``--baseline REV[,REV…]`` adds this master as of earlier git
   commits (their packages extracted with ``git archive``, the same built FMUs) against the
   current one, each in a worker process timed in CPU seconds: the check that a change did
   not make the master slower per step; ``--tools ''`` leaves the other importers out.

Writes ``cosim.json``, ``convergence.csv``, ``convergence.png`` and ``cost.png`` into --out.
Progress goes to stderr, the tables to stdout.  ``--quick`` (0.3 s, -20 degC only, steps
1/2/4 ms, one repetition, no pinned runs; about 10 s) is a smoke run for CI, not a measurement.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import os
import shutil
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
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

from cranking import artifacts
from cranking.reference import simulate_reference
from cranking.simulate import signal_names
from cranking.systems import full_parameters, operating_point
from fmus import native
from fmus.packaging.build import source_hash
from orchestrator import Master, MasterError, MasterOptions, read_ssp

SOC = 0.9
MODELS = (1, 2)
TEMPERATURES = (-20.0, 0.0, 20.0)
STEPS = (0.25e-3, 0.5e-3, 1e-3, 2e-3, 4e-3)
TOOLS_TEMPERATURE = 20.0
"""The SSP files carry the physical defaults, whose operating point is +20 degC, SOC 0.9."""

TIGHT_LOOP = {"loop_rtol": 1e-10, "loop_atol": 1e-10}
"""Part 3's extra row: the loop solved to 1e-10 instead of the default 1e-6 (``MasterOptions``)
takes two Newton iterations per step instead of one on Model 2, for a current that moves by
≈ 3e-7 relative: what the looser default saves."""
VARIANTS: dict[str, dict[str, Any]] = {
    "GS ext0 newton": {"algorithm": "gauss-seidel", "extrapolation": 0, "loop_solver": "newton"},
    "GS ext1 newton": {"algorithm": "gauss-seidel", "extrapolation": 1, "loop_solver": "newton"},
    "Jacobi newton": {"algorithm": "jacobi", "extrapolation": 0, "loop_solver": "newton"},
    "Jacobi no loop solve": {"algorithm": "jacobi", "extrapolation": 0, "loop_solver": "none"},
}


# ------------------------------------------------------------------------------- helpers
def ssp(model: int) -> Path:
    return artifacts.ssp_path(model, build_dir=REPO / "build")


def flavour(ssp_file: Path) -> str:
    """ "compiled" if the system's engine FMU carries compiled physics, else "pure"."""
    with zipfile.ZipFile(next(ssp_file.parent.glob("fmus/Engine*.fmu"))) as z:
        return "compiled" if any(native.FOLDER in n for n in z.namelist()) else "pure"


def pure_ssp(model: int, out: Path) -> Path:
    """The system of a --pure build of the current sources in ``out/pure_fmus`` (cached)."""
    root = out / "pure_fmus"
    stamp = root / "fmus" / "SOURCES"
    if not (stamp.is_file() and stamp.read_text().strip() == source_hash()):
        log("cost: building pure-Python FMUs for the side-by-side comparison")
        artifacts.build(root, pure=True)
    return root / f"Model{model}.ssp"


def parameters(model: int, temperature_C: float):
    return full_parameters(model, operating_point(model, temperature_C, SOC))


def coupling_errors(t: np.ndarray, rpm: np.ndarray, current: np.ndarray, ref) -> dict[str, float]:
    """RMS errors relative to the reference's mean rpm / RMS current, and the peak error.

    The reference is interpolated onto the co-simulation's communication points (its grid
    contains them, so this is a lookup up to rounding).
    """
    rpm_ref = np.interp(t, ref.time, ref["rpm"])
    i_ref = np.interp(t, ref.time, ref["I"])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    peak_ref = float(np.max(ref["I"]))
    return {
        "rpm_rms_rel": rms(rpm - rpm_ref) / float(np.mean(ref["rpm"])),
        "current_rms_rel": rms(current - i_ref) / rms(ref["I"]),
        "peak_current_A": float(np.max(current)),
        "peak_current_ref_A": peak_ref,
        "peak_current_rel": (float(np.max(current)) - peak_ref) / peak_ref,
        "final_rpm": float(rpm[-1]),
        "mean_rpm": float(np.mean(rpm)),
    }


def observed_order(steps: list[float], errors: list[float]) -> dict[str, Any]:
    """Least-squares slope of log(error) over log(step), and the slopes between neighbours."""
    pts = [(h, e) for h, e in zip(steps, errors, strict=True) if e is not None and e > 0]
    if len(pts) < 2:
        return {"fit": math.nan, "local": []}
    x = np.log([h for h, _ in pts])
    y = np.log([e for _, e in pts])
    fit = float(np.polyfit(x, y, 1)[0])
    local = [float((y[i + 1] - y[i]) / (x[i + 1] - x[i])) for i in range(len(pts) - 1)]
    return {"fit": fit, "local": local}


def options(
    variant: str, step: float, record: tuple[str, ...] | None, tight_loop: bool = False
) -> MasterOptions:
    loop = TIGHT_LOOP if tight_loop else {}
    return MasterOptions(step=step, record=record, **VARIANTS[variant], **loop)


# --------------------------------------------------------------------- 1. cost vs reference
def measure_cost(
    temps: tuple[float, ...], duration: float, reps: int, out: Path
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    masters: dict[tuple[int, str], Master] = {}
    construction: dict[str, float] = {}
    kinds: list[str] = []
    try:
        for model in MODELS:
            names = signal_names(model)
            for path in (ssp(model), pure_ssp(model, out)):
                kind = flavour(path)
                if kind in kinds and (model, kind) in masters:
                    continue  # build/ itself is a --pure build: one pure column
                with Stopwatch() as sw:
                    masters[model, kind] = Master(
                        read_ssp(path), MasterOptions(record=tuple(names.values()))
                    )
                construction[f"Model{model} ({kind})"] = sw.elapsed
                kinds += [kind] if kind not in kinds else []

        def cosim(model: int, T: float, kind: str) -> Callable[[], dict[str, Any]]:
            def task() -> dict[str, Any]:
                res = masters[model, kind].run(duration, parameters=parameters(model, T))
                return res.summary

            return task

        def reference(model: int, T: float) -> Callable[[], dict[str, Any]]:
            def task() -> dict[str, Any]:
                with Stopwatch() as sw:
                    ref = simulate_reference(model, parameters(model, T), duration, 1e-3)
                return {
                    "wall_time": sw.elapsed,  # the whole call, as a user pays it
                    "solver_time": ref.summary["wall_time"],  # solve_ivp alone
                    "rhs_evaluations": ref.summary["rhs_evaluations"],
                }

            return task

        tasks: dict[str, Callable[[], Any]] = {}
        for model in MODELS:
            for T in temps:
                for kind in kinds:
                    tasks[f"M{model} {T:+.0f}C cosim {kind}"] = cosim(model, T, kind)
                tasks[f"M{model} {T:+.0f}C reference"] = reference(model, T)
        runs = interleaved(tasks, reps, "cost: ")
    finally:
        for m in masters.values():
            m.close()

    rows = []
    for model in MODELS:
        for T in temps:
            for kind in kinds:
                cs = runs[f"M{model} {T:+.0f}C cosim {kind}"]
                rf = runs[f"M{model} {T:+.0f}C reference"]
                walls = [s["wall_time"] for s in cs]
                ref_walls = [r["wall_time"] for r in rf]
                last = cs[-1]
                steps = last["steps"]
                fmu_times = {
                    name: median(s["fmus"][name]["total_time"] for s in cs) for name in last["fmus"]
                }
                rows.append(
                    {
                        "model": model,
                        "temperature_C": T,
                        "fmus": kind,
                        "duration_s": duration,
                        "step_s": 1e-3,
                        "repetitions": reps,
                        "cosim_wall_s": median(walls),
                        "cosim_wall_all_s": walls,
                        "real_time_factor": duration / median(walls),
                        "master_share": median(s["master_share"] for s in cs),
                        "master_us_per_step": 1e6 * median(s["master_time_per_step"] for s in cs),
                        "fmu_time_s": fmu_times,
                        "fmu_us_per_step": {k: 1e6 * v / steps for k, v in fmu_times.items()},
                        "fmu_share": {k: v / median(walls) for k, v in fmu_times.items()},
                        "fmu_calls": {k: dict(v["calls"]) for k, v in last["fmus"].items()},
                        "steps": steps,
                        "loop_solves": last["loop_solves"],
                        "loop_iterations": last["loop_iterations"],
                        "loop_evaluations": last["loop_evaluations"],
                        "max_loop_iterations": last["max_loop_iterations"],
                        "order": last["order"],
                        "reference_wall_s": median(ref_walls),
                        "reference_wall_all_s": ref_walls,
                        "reference_solver_s": median(r["solver_time"] for r in rf),
                        "reference_rhs_evaluations": rf[-1]["rhs_evaluations"],
                        "reference_real_time_factor": duration / median(ref_walls),
                        # paired: each repetition's co-simulation over the reference next to it
                        "ratio_cosim_over_reference": median(
                            a / b for a, b in zip(walls, ref_walls, strict=True)
                        ),
                    }
                )
    return rows, construction


# ------------------------------------------------------------------- 2. coupling error
def measure_convergence(
    temps: tuple[float, ...], steps: tuple[float, ...], duration: float
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    refs = {}
    for model in MODELS:
        for T in temps:
            log(
                f"convergence: reference Model {model} at {T:+.0f} degC "
                f"(output step {min(steps) * 1e3:g} ms)"
            )
            refs[model, T] = simulate_reference(model, parameters(model, T), duration, min(steps))

    rows: list[dict[str, Any]] = []
    for model in MODELS:
        names = signal_names(model)
        record = (names["rpm"], names["I"])
        for variant in VARIANTS:
            for h in steps:
                log(f"convergence: Model {model}, {variant}, h = {h * 1e3:g} ms")
                try:
                    master = Master(read_ssp(ssp(model)), options(variant, h, record))
                except MasterError as e:
                    for T in temps:
                        rows.append(_failed(model, T, variant, h, e))
                    continue
                with master:
                    for T in temps:
                        try:
                            res = master.run(duration, parameters=parameters(model, T))
                        except MasterError as e:
                            rows.append(_failed(model, T, variant, h, e))
                            continue
                        s = res.summary
                        err = coupling_errors(
                            res.time, res[names["rpm"]], res[names["I"]], refs[model, T]
                        )
                        rows.append(
                            {
                                "model": model,
                                "temperature_C": T,
                                "variant": variant,
                                "step_s": h,
                                **err,
                                "wall_s": s["wall_time"],
                                "steps": s["steps"],
                                "loop_iterations": s["loop_iterations"],
                                "failed": None,
                            }
                        )

    orders: dict[str, Any] = {}
    for model in MODELS:
        for T in temps:
            for variant in VARIANTS:
                sel = [
                    r
                    for r in rows
                    if r["model"] == model and r["temperature_C"] == T and r["variant"] == variant
                ]
                sel.sort(key=lambda r: r["step_s"])
                hs = [r["step_s"] for r in sel]
                orders[f"Model{model} {T:+.0f}C {variant}"] = {
                    "rpm": observed_order(hs, [r.get("rpm_rms_rel") for r in sel]),
                    "current": observed_order(hs, [r.get("current_rms_rel") for r in sel]),
                    "peak": observed_order(hs, [_abs(r.get("peak_current_rel")) for r in sel]),
                }
    return rows, orders


def _abs(x: float | None) -> float | None:
    return None if x is None else abs(x)


def _failed(model: int, T: float, variant: str, h: float, e: Exception) -> dict[str, Any]:
    log(f"  failed: {type(e).__name__}: {str(e).splitlines()[0][:200]}")
    return {
        "model": model,
        "temperature_C": T,
        "variant": variant,
        "step_s": h,
        "rpm_rms_rel": math.nan,
        "current_rms_rel": math.nan,
        "peak_current_rel": math.nan,
        "failed": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}",
    }


# ------------------------------------------------------------------ 3. other masters
class Tool:
    """One importer running the SSP file: ``run()`` returns (seconds, steps) of the timed part."""

    name = ""
    unavailable: str | None = None

    def run(self) -> tuple[float, int]:
        raise NotImplementedError

    def setup_seconds(self) -> float:
        return math.nan

    def trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(t, rpm, I) on the communication grid, from an untimed or the last timed run."""
        return None

    def close(self) -> None:
        pass


class OurMaster(Tool):
    """This master in this process; ``records_nothing`` times it as ecospy and libcosimpy are
    timed (``record=()``: no row is read or stored), else it records every output, as fmpy
    does. Recording costs no FMI call of its own either way (the recorded outputs are read in
    the getReal that reads the coupled ones), only the copy into the rows."""

    def __init__(
        self,
        model: int,
        variant: str,
        step: float,
        duration: float,
        records_nothing: bool = False,
        tight_loop: bool = False,
    ) -> None:
        loop = f", loop to {TIGHT_LOOP['loop_rtol']:g}" if tight_loop else ""
        self.name = f"this master ({variant}{loop}{', records nothing' if records_nothing else ''})"
        self.model, self.variant, self.step = model, variant, step
        self.duration, self.records_nothing, self.tight_loop = duration, records_nothing, tight_loop
        self.names = signal_names(model)
        record = () if records_nothing else None
        with Stopwatch() as sw:
            self.master = Master(read_ssp(ssp(model)), options(variant, step, record, tight_loop))
        self._setup = sw.elapsed
        self.result = None
        self.summaries: list[dict[str, Any]] = []

    def run(self) -> tuple[float, int]:
        self.result = self.master.run(self.duration)  # the SSP's own parameter values
        s = self.result.summary
        self.summaries.append(s)
        return s["wall_time"], s["steps"]

    def setup_seconds(self) -> float:
        return self._setup

    def trajectory(self):
        """From the last timed run; recording nothing, from an extra, untimed run that records
        rpm and current (as ecospy's trajectory comes from an extra run with its CSV writer)."""
        if self.records_nothing:
            record = (self.names["rpm"], self.names["I"])
            opts = options(self.variant, self.step, record, self.tight_loop)
            master = Master(read_ssp(ssp(self.model)), opts)
            try:
                r = master.run(self.duration)
            finally:
                master.close()
        else:
            r = self.result
        return r.time, r[self.names["rpm"]], r[self.names["I"]]

    def close(self) -> None:
        self.master.close()


class FmpySsp(Tool):
    """``fmpy.ssp.simulate_ssp``: one call extracts, instantiates, steps and frees.

    Timed twice per repetition, for the full duration and for one step; the difference over
    the difference in steps is the marginal cost per step (setup excluded, like the others).
    """

    name = "fmpy.ssp.simulate_ssp"

    def __init__(self, model: int, step: float, duration: float) -> None:
        from fmpy.ssp.simulation import simulate_ssp

        self.simulate_ssp = simulate_ssp
        self.model, self.step, self.duration = model, step, duration
        self.names = signal_names(model)
        self.rows = None
        self._setups: list[float] = []

    def _call(self, stop: float):
        with Stopwatch() as sw:
            rows = self.simulate_ssp(str(ssp(self.model)), stop_time=stop, step_size=self.step)
        return sw.elapsed, rows

    def run(self) -> tuple[float, int]:
        t_one, one = self._call(self.step)
        t_full, self.rows = self._call(self.duration)
        self._setups.append(t_one)
        return t_full - t_one, len(self.rows) - len(one)

    def setup_seconds(self) -> float:
        return median(self._setups)

    def trajectory(self):
        r = self.rows
        # a row labelled t holds the connector values *after* the step from t to t + h
        t = np.concatenate([[0.0], r["time"] + self.step])
        rpm = np.concatenate([[0.0], r[self.names["rpm"]]])
        current = np.concatenate([[0.0], r[self.names["I"]]])
        return t, rpm, current


class Ecospy(Tool):
    name = "ecospy"

    def __init__(self, model: int, step: float, duration: float) -> None:
        try:
            from ecospy import EcosLib, EcosSimulation
        except Exception as e:  # ImportError, or OSError for a missing libtbb12
            self.unavailable = f"import ecospy failed: {type(e).__name__}: {e}"
            return
        EcosLib.set_log_level("warn")
        self.EcosSimulation = EcosSimulation
        self.model, self.step, self.duration = model, step, duration
        self.n = round(duration / step)
        self.names = signal_names(model)
        with Stopwatch() as sw:
            self.sim = EcosSimulation(ssp_path=str(ssp(model)), step_size=step)
        self._setup = sw.elapsed
        self._fresh = True

    def run(self) -> tuple[float, int]:
        if not self._fresh:
            self.sim.reset()
        self._fresh = False
        with Stopwatch() as sw:
            self.sim.init()
            self.sim.step(self.n)
        return sw.elapsed, self.n

    def setup_seconds(self) -> float:
        return self._setup

    def trajectory(self):
        """An extra, untimed run with ecospy's CSV writer."""
        folder = tempfile.mkdtemp(prefix="bench-ecospy-")
        try:
            path = os.path.join(folder, "result.csv")
            ids = [v.replace(".", "::", 1) for v in (self.names["rpm"], self.names["I"])]
            with self.EcosSimulation(ssp_path=str(ssp(self.model)), step_size=self.step) as sim:
                sim.add_csv_writer(path, identifiers=ids)
                sim.init()
                sim.step(self.n)
                sim.terminate()
            data = np.genfromtxt(path, delimiter=",", skip_header=1)
            return data[:, 1], data[:, 2], data[:, 3]
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def close(self) -> None:
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.terminate()
            sim.free()


class Libcosim(Tool):
    name = "libcosimpy"

    def __init__(self, model: int, step: float, duration: float) -> None:
        try:
            from libcosimpy.CosimExecution import CosimExecution
            from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        except Exception as e:
            self.unavailable = f"import libcosimpy failed: {type(e).__name__}: {e}"
            return
        log_output_level(CosimLogLevel.WARNING)
        self.CosimExecution = CosimExecution
        self.model, self.step, self.duration = model, step, duration
        self.n = round(duration / step)
        self.step_ns = round(step * 1e9)  # libcosim counts time in integer nanoseconds
        self.names = signal_names(model)
        self._setups: list[float] = []

    def _create(self):
        with Stopwatch() as sw:
            ex = self.CosimExecution.from_ssp_file(str(ssp(self.model)), step_size=self.step_ns)
        self._setups.append(sw.elapsed)
        return ex

    def run(self) -> tuple[float, int]:
        ex = self._create()  # no reset in libcosimpy: a fresh execution per repetition
        with Stopwatch() as sw:
            ex.step(self.n)  # the first step initializes
        status = ex.status()
        if status.current_time != self.n * self.step_ns:
            raise RuntimeError(f"libcosimpy stopped at {status.current_time} ns")
        del ex
        return sw.elapsed, self.n

    def setup_seconds(self) -> float:
        return median(self._setups)

    def trajectory(self):
        """An extra, untimed run with a time-series observer."""
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimObserver import CosimObserver

        ex = self._create()
        obs = CosimObserver.create_time_series(buffer_size=self.n + 10)
        ex.add_observer(obs)
        series = []
        for full in (self.names["rpm"], self.names["I"]):
            component, variable = full.split(".", 1)
            idx = ex.slave_index_from_instance_name(component)
            vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}[variable]
            obs.start_time_series(idx, vr, CosimVariableType.REAL)
            series.append((idx, vr))
        ex.step(self.n)
        out = []
        for idx, vr in series:
            t_ns, _, values = obs.time_series_real_samples(idx, vr, 1, self.n + 5)
            out.append((np.asarray(t_ns) * 1e-9, np.asarray(values)))
        del ex
        return out[0][0], out[0][1], out[1][1]


TOOL_CLASSES: dict[str, type[Tool]] = {"fmpy": FmpySsp, "ecospy": Ecospy, "libcosimpy": Libcosim}


class MasterWorker(OurMaster):
    """This master (crank simulate's options) as a worker-process tool, for ``--baseline``.

    Run twice: once as it is, once with the import path starting at another commit's
    packages, so the current master and an earlier one are timed side by side under the same
    conditions (both in worker processes, interleaved repetitions).
    """

    name = "this master (GS ext1 newton), worker, CPU time"

    def __init__(self, model: int, step: float, duration: float) -> None:
        super().__init__(model, "GS ext1 newton", step, duration)
        self.name = type(self).name

    def run(self) -> tuple[float, int]:
        """CPU seconds of the run (this process: master and FMUs), not wall time: on a
        shared machine the wall time of one run varies by 2-3x, its CPU time far less."""
        start = time.process_time()
        steps = super().run()[1]
        return time.process_time() - start, steps


WORKER_CLASSES: dict[str, type[Tool]] = TOOL_CLASSES | {"master": MasterWorker}


def extract_baseline(rev: str, into: Path) -> Path:
    """The Python packages of commit ``rev`` (git archive) in ``into``; the FMUs stay build/'s."""
    import subprocess

    into.mkdir(parents=True, exist_ok=True)
    wanted = ("orchestrator", "cranking", "crank", "fmus", "estimation", "testcell")
    tree = subprocess.run(
        ["git", "-C", str(REPO), "ls-tree", "--name-only", rev], capture_output=True, check=True
    ).stdout.decode()
    packages = [p for p in wanted if p in tree.split()]  # cranking/ exists from issue 25 on
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev, *packages], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


PINNED = ("ecospy", "libcosimpy")
"""Also run pinned to one CPU: their worker threads then hand the GIL over on one core."""


def _tool_worker(
    kind: str, model: int, step: float, duration: float, conn, cpu: int | None = None
) -> None:
    """Body of a worker process: builds one foreign tool and serves run/trajectory/close.

    With ``cpu`` the worker (and every thread its tool starts) is pinned to that one CPU.
    """
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        tool = WORKER_CLASSES[kind](model, step, duration)
    except Exception as e:
        conn.send(("unavailable", f"{type(e).__name__}: {e}"))
        return
    if tool.unavailable:
        conn.send(("unavailable", tool.unavailable))
        return
    conn.send(("ready", tool.name))
    while True:
        command = conn.recv()
        try:
            if command == "close":
                tool.close()
                conn.send(("ok", None))
                return
            conn.send(("ok", getattr(tool, command)()))
        except Exception as e:
            conn.send(("error", f"{type(e).__name__}: {e}"))


class Isolated(Tool):
    """A foreign tool in its own worker process (multiprocessing, spawn).

    The C++ engines and the Python FMUs they load then share no heap or GIL with this
    process: a crash inside one of them (seen once: "corrupted double-linked list" during a
    full run, not reproduced in isolation) ends the worker, and the tool is reported as
    failed instead of the benchmark dying.  Times are taken inside the worker around the
    stepping only, so the pipe costs nothing in the numbers.
    """

    TIMEOUT = 600.0

    def __init__(
        self,
        kind: str,
        model: int,
        step: float,
        duration: float,
        pin: bool = False,
        path: Path | None = None,
        label: str | None = None,
    ) -> None:
        """``path``: put it first on the worker's import path (another commit's packages)."""
        import multiprocessing

        cpu = min(os.sched_getaffinity(0)) if pin and hasattr(os, "sched_getaffinity") else None
        self.name = (label or WORKER_CLASSES[kind].name) + (" (1 CPU)" if cpu is not None else "")
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(
            target=_tool_worker, args=(kind, model, step, duration, child, cpu), daemon=True
        )
        if path is not None:  # spawn hands the parent's sys.path to the child at start
            sys.path.insert(0, str(path))
        try:
            self._process.start()
        finally:
            if path is not None:
                sys.path.remove(str(path))
        child.close()
        try:
            status, detail = self._receive()
        except RuntimeError as e:
            self.unavailable = str(e)
            return
        if status != "ready":
            self.unavailable = detail
            self._process.join(10)

    def _receive(self) -> tuple[str, Any]:
        if not self._conn.poll(self.TIMEOUT):
            raise RuntimeError(f"{self.name} worker did not answer within {self.TIMEOUT:g} s")
        try:
            return self._conn.recv()
        except EOFError:
            self._process.join(10)
            code = self._process.exitcode
            how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            raise RuntimeError(f"{self.name} worker process died ({how})") from None

    def _call(self, command: str) -> Any:
        self._conn.send(command)
        status, value = self._receive()
        if status != "ok":
            raise RuntimeError(value)
        return value

    def run(self) -> tuple[float, int]:
        return self._call("run")

    def setup_seconds(self) -> float:
        return self._call("setup_seconds")

    def trajectory(self):
        return self._call("trajectory")

    def close(self) -> None:
        if self._process.is_alive() and self.unavailable is None:
            with contextlib.suppress(Exception):
                self._call("close")
        self._process.join(10)
        if self._process.is_alive():
            self._process.terminate()  # our own worker, by its handle
            self._process.join(10)


def _safe(f: Callable[[], float]) -> float:
    try:
        return f()
    except Exception:
        return math.nan


def measure_tools(
    duration: float,
    reps: int,
    step: float = 1e-3,
    pinned: bool = True,
    foreign: tuple[str, ...] = tuple(TOOL_CLASSES),
    baselines: tuple[tuple[str, Path], ...] = (),
) -> list[dict[str, Any]]:
    """Per-step cost of the importers; with ``baselines`` ((rev, extracted packages), ...)
    also this master as it is against itself at those commits, all in worker processes."""
    rows = []
    for model in MODELS:
        log(f"tools: Model {model}: setting up")
        tools: list[Tool] = [
            OurMaster(model, "GS ext0 newton", step, duration),
            OurMaster(model, "Jacobi no loop solve", step, duration),
            OurMaster(model, "GS ext0 newton", step, duration, records_nothing=True),
            OurMaster(model, "Jacobi no loop solve", step, duration, records_nothing=True),
            OurMaster(model, "GS ext0 newton", step, duration, True, tight_loop=True),
            *(Isolated(kind, model, step, duration) for kind in foreign),
            # The C++ engines step the FMUs on several threads, which share one GIL here.
            *(
                Isolated(kind, model, step, duration, pin=True)
                for kind in PINNED
                if pinned and kind in foreign
            ),
        ]
        if baselines:
            label = MasterWorker.name
            tools.append(Isolated("master", model, step, duration, label=label))
        for rev, path in baselines:
            at = label.replace("this master", f"this master at {rev}")
            tools.append(Isolated("master", model, step, duration, path=path, label=at))
        try:
            available = [t for t in tools if t.unavailable is None]
            for t in tools:
                if t.unavailable:
                    log(f"tools: skipping {t.name}: {t.unavailable}")
                    print(f"Model {model}: {t.name} skipped: {t.unavailable}")
            failures: dict[str, str] = {}

            def guarded(tool: Tool, failures: dict[str, str] = failures) -> Callable[[], Any]:
                def task():
                    if tool.name in failures:
                        return None
                    try:
                        return tool.run()
                    except Exception as e:  # a foreign tool failing must not end the run
                        failures[tool.name] = f"{type(e).__name__}: {e}"
                        log(f"tools: {tool.name} failed: {failures[tool.name]}")
                        return None

                return task

            runs = interleaved({t.name: guarded(t) for t in available}, reps, f"tools M{model}: ")
            log(f"tools: Model {model}: reference and trajectories")
            ref = simulate_reference(model, parameters(model, TOOLS_TEMPERATURE), duration, step)
            ours = tools[0].name
            ours_jacobi = tools[1].name
            per_step = {
                name: median(r[0] / r[1] for r in res if r is not None) * 1e6
                for name, res in runs.items()
            }
            for t in tools:
                row: dict[str, Any] = {
                    "model": model,
                    "tool": t.name,
                    "step_s": step,
                    "duration_s": duration,
                    "temperature_C": TOOLS_TEMPERATURE,
                    "repetitions": reps,
                }
                if t.unavailable or t.name in failures:
                    row["skipped"] = t.unavailable or failures[t.name]
                    rows.append(row)
                    continue
                res = [r for r in runs[t.name] if r is not None]
                row.update(
                    {
                        "us_per_step": per_step[t.name],
                        "us_per_step_all": [1e6 * s / n for s, n in res],
                        "steps": res[-1][1],
                        "timed_s": median(s for s, _ in res),
                        "setup_s": _safe(t.setup_seconds),
                        "ratio_to_ours": ratio(per_step[t.name], per_step[ours]),
                        "ratio_to_ours_jacobi": ratio(per_step[t.name], per_step[ours_jacobi]),
                    }
                )
                if isinstance(t, OurMaster):
                    s = t.summaries
                    row["fmu_us_per_step"] = 1e6 * median(x["fmu_time"] / x["steps"] for x in s)
                    row["master_us_per_step"] = 1e6 * median(x["master_time_per_step"] for x in s)
                try:
                    traj = t.trajectory()
                    if traj is not None:
                        row.update(coupling_errors(*traj, ref))
                except Exception as e:
                    row["trajectory_error"] = f"{type(e).__name__}: {e}"
                rows.append(row)
        finally:
            for t in tools:
                t.close()
    return rows


# ------------------------------------------------------------------------------- plots
MARKERS = {
    "GS ext0 newton": "o",
    "GS ext1 newton": "s",
    "Jacobi newton": "^",
    "Jacobi no loop solve": "x",
}


def convergence_figure(path: Path, rows: list[dict[str, Any]], temps: tuple[float, ...]) -> Path:
    plt = pyplot()
    metrics = (
        ("rpm_rms_rel", "rpm RMS error / mean rpm"),
        ("current_rms_rel", "I RMS error / RMS I"),
    )
    panels = [(m, key, label) for m in MODELS for key, label in metrics]
    fig, axes = plt.subplots(
        len(panels),
        len(temps),
        figsize=(4.2 * len(temps) + 0.5, 3.2 * len(panels)),
        squeeze=False,
        constrained_layout=True,
    )
    for i, (model, key, label) in enumerate(panels):
        for j, T in enumerate(temps):
            ax = axes[i][j]
            ys_all = []
            for variant in VARIANTS:
                sel = sorted(
                    (
                        r
                        for r in rows
                        if r["model"] == model
                        and r["temperature_C"] == T
                        and r["variant"] == variant
                        and r.get(key) is not None
                        and math.isfinite(r[key])
                        and r[key] > 0
                    ),
                    key=lambda r: r["step_s"],
                )
                if not sel:
                    continue
                hs = np.array([r["step_s"] for r in sel]) * 1e3
                ys = np.array([r[key] for r in sel])
                ys_all.extend(ys)
                ax.loglog(hs, ys, marker=MARKERS[variant], label=variant)
            if ys_all:
                hs = np.array(sorted({r["step_s"] for r in rows})) * 1e3
                anchor = float(np.median(ys_all))
                h0 = float(np.sqrt(hs[0] * hs[-1]))
                for p, style in ((1, ":"), (2, "--")):
                    ax.loglog(hs, anchor * (hs / h0) ** p, "k" + style, lw=0.8, label=f"slope {p}")
            ax.set_title(f"Model {model}, {T:+.0f} °C")
            _step_ticks(ax, rows)
            ax.set_xlabel("communication step h [ms]")
            ax.set_ylabel(label)
            ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle("Coupling error against the monolithic reference (SOC 0.9)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _step_ticks(ax, rows: list[dict[str, Any]]) -> None:
    from matplotlib.ticker import NullFormatter

    hs = sorted({r["step_s"] * 1e3 for r in rows})
    ax.set_xticks(hs)
    ax.set_xticklabels([f"{h:g}" for h in hs])
    ax.xaxis.set_minor_formatter(NullFormatter())


def _plain_log_ticks(axis) -> None:
    from matplotlib.ticker import LogLocator, NullFormatter, StrMethodFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(StrMethodFormatter("{x:g}"))
    axis.set_minor_formatter(NullFormatter())


def _short(tool: str) -> str:
    return (
        tool.replace("this master (", "ours\n(")
        .replace("fmpy.ssp.simulate_ssp", "fmpy\nsimulate_ssp")
        .replace("Jacobi no loop solve", "Jacobi, none")
    )


def cost_figure(
    path: Path, conv: list[dict[str, Any]], tools: list[dict[str, Any]], T: float
) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), constrained_layout=True)
    for ax, model in zip(axes[:2], MODELS, strict=True):
        for variant in VARIANTS:
            sel = sorted(
                (
                    r
                    for r in conv
                    if r["model"] == model
                    and r["temperature_C"] == T
                    and r["variant"] == variant
                    and r.get("failed") is None
                    and r["rpm_rms_rel"] > 0
                ),
                key=lambda r: r["step_s"],
            )
            if sel:
                ax.loglog(
                    [r["wall_s"] for r in sel],
                    [r["rpm_rms_rel"] for r in sel],
                    marker=MARKERS[variant],
                    label=variant,
                )
        hs = sorted({r["step_s"] * 1e3 for r in conv})
        ax.set_title(
            f"Model {model}, {T:+.0f} °C: error vs cost (h = {hs[0]:g} ... {hs[-1]:g} ms)",
            fontsize=10,
        )
        ax.set_xlabel("wall time of the run [s] (single runs)")
        _plain_log_ticks(ax.xaxis)
        ax.set_ylabel("rpm RMS error / mean rpm")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    ax = axes[2]
    names = list(dict.fromkeys(r["tool"] for r in tools if "us_per_step" in r))
    width = 0.38
    for k, model in enumerate(MODELS):
        found = {r["tool"]: r for r in tools if r["model"] == model and "us_per_step" in r}
        vals = [found[n]["us_per_step"] if n in found else 0.0 for n in names]
        lo = [
            max(0.0, v - min(found[n]["us_per_step_all"])) if n in found else 0.0
            for n, v in zip(names, vals, strict=True)
        ]
        hi = [
            max(0.0, max(found[n]["us_per_step_all"]) - v) if n in found else 0.0
            for n, v in zip(names, vals, strict=True)
        ]
        ax.bar(
            np.arange(len(names)) + (k - 0.5) * width,
            vals,
            width,
            yerr=[lo, hi],
            capsize=3,
            label=f"Model {model}",
        )
    ax.set_xticks(np.arange(len(names)))
    ax.set_xticklabels([_short(n) for n in names], fontsize=7, rotation=30, ha="right")
    ax.set_ylabel("wall time per communication step [µs]")
    ax.set_title(f"Same SSP, h = 1 ms, {TOOLS_TEMPERATURE:+.0f} °C (median, bars: min..max)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------- report
def print_report(cost, construction, conv, orders, tools, temps) -> None:
    if cost:
        print_cost(cost, construction)
    if conv:
        print_convergence(conv, orders, temps)
    if tools:
        print_tools(tools)


def print_cost(cost, construction) -> None:
    print("\n== 1. cost: default master (Gauss-Seidel, Newton loop solver, h = 1 ms) vs reference")
    print(
        table(
            [
                "model",
                "T [C]",
                "FMUs",
                "cosim [s]",
                "RTF",
                "master share",
                "master us/step",
                "loop it/solve",
                "ref [s]",
                "ref RTF",
                "cosim/ref",
            ],
            [
                [
                    r["model"],
                    f"{r['temperature_C']:+.0f}",
                    r["fmus"],
                    r["cosim_wall_s"],
                    r["real_time_factor"],
                    f"{100 * r['master_share']:.1f} %",
                    r["master_us_per_step"],
                    (r["loop_iterations"] / r["loop_solves"]) if r["loop_solves"] else None,
                    r["reference_wall_s"],
                    r["reference_real_time_factor"],
                    r["ratio_cosim_over_reference"],
                ]
                for r in cost
            ],
            ".3g",
        )
    )
    print("   Per FMU: share of the co-simulation wall time and us per step (median):")
    for r in cost:
        shares = ", ".join(
            f"{k} {100 * v:.0f} % ({r['fmu_us_per_step'][k]:.0f} us)"
            for k, v in r["fmu_share"].items()
        )
        print(f"   Model {r['model']} {r['temperature_C']:+.0f} C {r['fmus']}: {shares}")
    for model in sorted({r["model"] for r in cost}):
        rows = {(r["temperature_C"], r["fmus"]): r for r in cost if r["model"] == model}
        ratios = [
            rows[T, "pure"]["cosim_wall_s"] / rows[T, "compiled"]["cosim_wall_s"]
            for T, kind in rows
            if kind == "compiled" and (T, "pure") in rows
        ]
        if ratios:
            print(f"   Model {model}: pure / compiled wall time {median(ratios):.2f} (median)")
    print(
        "   Master construction (extract + instantiate, once): "
        + ", ".join(f"{k} {v:.2f} s" for k, v in construction.items())
    )


def print_convergence(conv, orders, temps) -> None:
    print("\n== 2. coupling error vs the monolithic reference (relative; peak = Model 2 inrush)")
    steps = sorted({r["step_s"] for r in conv})
    for model in MODELS:
        for T in temps:
            print(f"-- Model {model}, {T:+.0f} C")
            hdr = [
                "variant",
                "metric",
                *[f"h={h * 1e3:g}ms" for h in steps],
                "order(fit)",
                "local orders",
            ]
            body = []
            for variant in VARIANTS:
                sel = {
                    r["step_s"]: r
                    for r in conv
                    if r["model"] == model and r["temperature_C"] == T and r["variant"] == variant
                }
                metrics = [("rpm", "rpm_rms_rel"), ("current", "current_rms_rel")]
                if model == 2:
                    metrics.append(("peak", "peak_current_rel"))
                for short, key in metrics:
                    o = orders[f"Model{model} {T:+.0f}C {variant}"][short]
                    body.append(
                        [
                            variant,
                            short,
                            *[sel[h].get(key) if h in sel else None for h in steps],
                            o["fit"],
                            " ".join(f"{x:.2f}" for x in o["local"]),
                        ]
                    )
            print(table(hdr, body, ".2e"))
            failed = [
                r
                for r in conv
                if r["model"] == model and r["temperature_C"] == T and r.get("failed")
            ]
            for r in failed:
                print(f"   FAILED {r['variant']} h={r['step_s'] * 1e3:g} ms: {r['failed']}")


def print_tools(tools) -> None:
    print(f"\n== 3. same SSP under other importers (h = 1 ms, {TOOLS_TEMPERATURE:+.0f} C, medians)")
    print(
        table(
            [
                "model",
                "tool",
                "us/step",
                "/ours GS",
                "/ours Jacobi",
                "min..max",
                "setup [s]",
                "rpm err",
                "I err",
                "peak I [A]",
                "peak ref",
            ],
            [
                [
                    r["model"],
                    r["tool"],
                    r.get("us_per_step"),
                    r.get("ratio_to_ours"),
                    r.get("ratio_to_ours_jacobi"),
                    f"{min(r['us_per_step_all']):.0f}..{max(r['us_per_step_all']):.0f}",
                    r.get("setup_s"),
                    r.get("rpm_rms_rel"),
                    r.get("current_rms_rel"),
                    r.get("peak_current_A"),
                    r.get("peak_current_ref_A"),
                ]
                if "skipped" not in r
                else [r["model"], r["tool"], "skipped", r["skipped"][:60], *[None] * 7]
                for r in tools
            ],
            ".3g",
        )
    )
    now = {r["model"]: r for r in tools if r["tool"] == MasterWorker.name and "us_per_step" in r}
    for r in tools:
        if r["tool"].startswith("this master at ") and "us_per_step" in r and r["model"] in now:
            mine = now[r["model"]]
            print(
                f"   Model {r['model']}: {r['tool']} {r['us_per_step']:.0f} us/step, now "
                f"{mine['us_per_step']:.0f} us/step: now / then = "
                f"{mine['us_per_step'] / r['us_per_step']:.3f}; final rpm then/now "
                f"{r.get('final_rpm', math.nan):.6f} / {mine.get('final_rpm', math.nan):.6f}"
            )
    for r in tools:
        if "master_us_per_step" in r:
            print(
                f"   Model {r['model']} {r['tool']}: FMU calls {r['fmu_us_per_step']:.0f} us/step, "
                f"master's own {r['master_us_per_step']:.0f} us/step"
            )
    print(
        "   us/step: median over repetitions (min..max shown); rpm/I err: RMS error relative to "
        "the reference's mean rpm / RMS current; setup: extract + instantiate (not in us/step)"
    )


# --------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke run of a few seconds")
    parser.add_argument(
        "--reps", type=int, default=None, help="repetitions (default: cost 3, tools 5; quick 1)"
    )
    parser.add_argument(
        "--skip", default="", help="comma list of parts to skip: cost,convergence,tools"
    )
    parser.add_argument(
        "--tools",
        default=",".join(TOOL_CLASSES),
        help=f"comma list of other importers to time (default {','.join(TOOL_CLASSES)}; '' none)",
    )
    parser.add_argument(
        "--baseline",
        metavar="REV[,REV...]",
        default="",
        help="also time this master as of these git commits against the current one (part 3)",
    )
    parser.add_argument(
        "--write-readme",
        action="store_true",
        help="put part 3's table into benchmarks/README.md's current figures",
    )
    args = parser.parse_args(argv)
    if args.write_readme and (args.quick or "tools" in args.skip.split(",")):
        parser.error("--write-readme needs part 3 (tools) measured, without --quick")
    foreign = tuple(filter(None, args.tools.split(",")))
    unknown = sorted(set(foreign) - set(TOOL_CLASSES))
    if unknown:
        choices = ", ".join(TOOL_CLASSES)
        parser.error(f"--tools: unknown {', '.join(unknown)}; choose from {choices}")
    quick = args.quick
    duration = 0.3 if quick else 3.0
    temps = (-20.0,) if quick else TEMPERATURES
    steps = (1e-3, 2e-3, 4e-3) if quick else STEPS
    reps = args.reps or (1 if quick else 3)
    tool_reps = args.reps or (1 if quick else 5)
    skip = set(filter(None, args.skip.split(",")))
    t_start = time.perf_counter()
    machine = machine_info()  # load average at the start; the end's is added below
    for model in MODELS:
        ssp(model)  # build once if build/ is stale, before anything is timed

    cost, construction = (
        ([], {}) if "cost" in skip else measure_cost(temps, duration, reps, args.out)
    )
    conv, orders = (
        ([], {}) if "convergence" in skip else measure_convergence(temps, steps, duration)
    )
    revs = tuple(filter(None, args.baseline.split(",")))
    scratch = Path(tempfile.mkdtemp(prefix="cosim-baseline-")) if revs else None
    try:
        baselines = tuple((rev, extract_baseline(rev, scratch / rev)) for rev in revs)
        tools = (
            []
            if "tools" in skip
            else measure_tools(
                duration, tool_reps, pinned=not quick, foreign=foreign, baselines=baselines
            )
        )
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    written = [
        write_json(
            out / "cosim.json",
            {
                "benchmark": "cosim",
                "quick": quick,
                "machine": machine | {"load_average_end": list(os.getloadavg())},
                "settings": {
                    "soc": SOC,
                    "duration_s": duration,
                    "temperatures_C": temps,
                    "steps_s": steps,
                    "repetitions": reps,
                    "tool_repetitions": tool_reps,
                    "variants": VARIANTS,
                },
                "cost": cost,
                "master_construction_s": construction,
                "convergence": conv,
                "observed_orders": orders,
                "tools": tools,
                "total_wall_s": time.perf_counter() - t_start,
            },
        )
    ]
    if conv:
        keys = [
            "model",
            "temperature_C",
            "variant",
            "step_s",
            "rpm_rms_rel",
            "current_rms_rel",
            "peak_current_rel",
            "peak_current_A",
            "peak_current_ref_A",
            "wall_s",
            "steps",
            "loop_iterations",
            "failed",
        ]
        with open(out / "convergence.csv", "w", newline="") as f:
            w = csv.DictWriter(f, keys, extrasaction="ignore")
            w.writeheader()
            w.writerows(conv)
        written.append(out / "convergence.csv")
        written.append(convergence_figure(out / "convergence.png", conv, temps))
        written.append(cost_figure(out / "cost.png", conv, tools, temps[0]))
    print_report(cost, construction, conv, orders, tools, temps)
    print("\nwritten: " + ", ".join(str(p) for p in written))
    print(f"total {time.perf_counter() - t_start:.0f} s; {load_note(machine)}")
    if args.write_readme:
        log(f"wrote {write_tools_table(tools, tool_reps, duration, machine)}")
    return 0


def _percent(x: float | None) -> str | None:
    return None if x is None else f"{100 * x:.3g} %"


def write_tools_table(tools, reps: int, duration: float, machine) -> Path:
    """Part 3 as benchmarks/README.md's current figures (``--write-readme``)."""
    rows = [
        (
            r["model"],
            r["tool"],
            r.get("us_per_step"),
            r.get("ratio_to_ours"),
            f"{min(r['us_per_step_all']):.0f}–{max(r['us_per_step_all']):.0f}",
            _percent(r.get("rpm_rms_rel")),
            _percent(r.get("current_rms_rel")),
        )
        if "skipped" not in r
        else (r["model"], r["tool"], "skipped", None, r["skipped"][:60], None, None)
        for r in tools
    ]
    md = markdown_table(
        ("model", "importer", "wall µs/step", "/ ours (GS)", "min–max", "rpm err", "I err"), rows
    )
    what = (
        f"part 3, the same SSP under other importers, h = 1 ms, {duration:g} s at "
        f"{TOOLS_TEMPERATURE:+.0f} °C, wall, median of {reps}; errors relative RMS against "
        "the monolithic reference"
    )
    return write_readme_table("cosim", what, md, machine)


if __name__ == "__main__":
    sys.exit(main())
