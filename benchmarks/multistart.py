"""The multi-start phase (issue 21): pyPESTO against ``estimation.multistart``; 1 → 2 workers.

    python benchmarks/multistart.py [--parts 1,2,3] [--seeds 10] [--out out/benchmarks/multistart]

* **Part 1 — a multi-modal curve** (tests/test_multistart.py's wave: a local fit from the
  given start ends in a wrong basin).  For each seed: ``fit`` with ``MultiStart(starts=16)``
  and pyPESTO 0.7.0 (``optimize.minimize``, ``ScipyOptimizer("ls_trf")`` on the same
  residuals and bounds in the same scaled space, 16 uniform starts from the same seed, each
  run to convergence: pyPESTO's multi-start has no short-fit/refine stage): share of seeds
  that find the global minimum (SSR within 2× the noise's), residual evaluations, CPU s.
* **Part 2 — one battery record through Battery.fmu** (bundled ``crank_-20C_01``, thesis
  Table 4.2's five parameters, from the physical defaults, serial): the same two, pyPESTO
  with the package's forward-difference Jacobian (same step), 8 starts.  Best cost, starts
  that reach it (equal-cost tolerance), simulations, CPU s.
* **Part 3 — 1 → 2 workers on the multi-start phase** (same record and fit, the phase's wall
  time from ``global_phase["wall_time_s"]``): process pool of 1 and 2 workers and a Dask
  LocalCluster of 2, side by side (rounds interleaved, the order reversed every other round),
  and their estimates compared with the 1-worker run's; each run's CPU, and the 2-worker
  runs' timelines (``timeline.py``: tasks in flight, CPU per worker, the 1 → 2 ratio the
  tasks' CPU and dependencies support), the workers all started before the timing.
* **Part 4 — thesis start, reduced** (``benchmarks/estimation.py`` part 6 on less): its
  perturbed-truth campaigns of Model 2 and Model 1, but only the two 0 °C records (one
  fitted, one held out) and the battery fixed at the campaign's true battery instead of a
  battery stage's estimate; the cranking stage from ``--start thesis`` with its defaults
  (multi-start on): held-out rpm Fit, each parameter against the truth.  ``--records 3``:
  the first three 0 °C records, the two drained ones fitted with ``--joint`` (its multi-start
  over the joint cost) and the full one held out — the record held out with two.
  Parts 4 and 5 also give the fitted records' SSR at the truth against the estimate's, in
  units of the noise variance (``_truth_cost``): below zero, the search stopped short of a
  lower point; within χ²_{p,0.95}, the data cannot tell the truth from the estimate, so a
  parameter called determined but far off has a σ the cost's curvature does not support.
* **Part 5 — random starts, reduced**: the same Model 2 records and battery, the cranking
  stage from ``--random`` starts drawn uniformly in the scaled space within the bounds
  (seeded; ``--first-random k`` skips the first k draws): how many reach held-out rpm Fit
  ≥ 95 %.

* **Part 6 — battery stage against 50 starts, reduced**: bundled records (``--battery-records``,
  default three), each fitted as the battery stage fits it (its ``MultiStart``: short fits of
  ``stage_inputs.SHORT_NFEV`` evaluations on the screened samples) and with 50 starts (all
  run: batches of 10, short fits of 8 evaluations on every sample, the 3 best of each batch
  refined to convergence): the difference of their U_b Fit, target ≤ 0.5 Fit points.

* **Part 7 — a cranking record's phase on 2 workers** (``part7``): the timeline of part 3 on
  the main job's Model 2 record, where the refinements are most of the work.

Nothing here asserts a time; the machine may be shared (the load is printed).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import timeline
from benchlib import (
    DEFAULT_OUT,
    REPO,
    load_note,
    log,
    machine_info,
    median,
    script_module,
    write_json,
)

from estimation import execution, stage_inputs
from estimation.multistart import MultiStart, tolerance
from estimation.optimiser import FD_STEP, fit
from estimation.space import FreeParameter, ParameterSpace

RECORD = REPO / "data" / "default_campaign" / "crank_-20C_01.csv"


class _Counted:
    """Residuals with a count of evaluations (pyPESTO and ours, the same objects)."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.space, self.count = inner, inner.space, 0

    def evaluate(self, u):
        self.count += 1
        return self.inner.evaluate(u)

    def fit(self, u):
        return self.inner.fit(u)


def _pypesto(residuals: Any, n_starts: int, seed: int) -> dict[str, Any]:
    """pyPESTO's multi-start on ``residuals`` in the scaled space (serial engine)."""
    try:
        import pypesto
        import pypesto.optimize as optimize
    except ImportError:
        raise SystemExit(
            "benchmarks/multistart.py parts 1-2 need pyPESTO: pip install 'crank-cosim[pypesto]'"
        ) from None

    lo, hi = residuals.space.bounds

    def res(u):
        return residuals.evaluate(np.asarray(u, float)).r

    def sres(u):
        u = np.asarray(u, float)
        r0 = res(u)
        cols = []
        for j in range(u.size):
            h = FD_STEP if u[j] + FD_STEP <= hi[j] else -FD_STEP
            v = u.copy()
            v[j] += h
            cols.append((res(v) - r0) / h)
        return np.column_stack(cols)

    objective = pypesto.Objective(res=res, sres=sres)
    problem = pypesto.Problem(objective, lb=lo, ub=hi, x_guesses=[residuals.space.x0()])
    np.random.seed(seed)  # pyPESTO's uniform start points draw from numpy's global state
    t0 = time.process_time()
    result = optimize.minimize(
        problem,
        optimize.ScipyOptimizer(method="ls_trf"),
        n_starts=n_starts,
        progress_bar=False,
    )
    costs = sorted(float(r.fval) for r in result.optimize_result.list)
    best = result.optimize_result.list[0]
    return {
        "cpu_s": time.process_time() - t0,
        "costs": costs,
        "best_cost": costs[0],
        "x": np.asarray(best.x, float),
    }


def _ours(residuals: Any, settings: MultiStart, executor=None, max_nfev: int = 50):
    t0 = time.process_time()
    res = fit(residuals, max_nfev=max_nfev, multistart=settings, executor=executor)
    return res, time.process_time() - t0


def part1(seeds: int) -> dict[str, Any]:
    from test_multistart import SIGMA, _Wave

    free = [
        FreeParameter("Battery", "A_0", -2.0, 2.0, False),
        FreeParameter("Battery", "tau_1", 0.5, 8.0, False),
    ]
    space = ParameterSpace(free, {"Battery": {"A_0": 0.5, "tau_1": 6.0}})
    noise_ssr = 400 * SIGMA**2
    rows = []
    for seed in range(seeds):
        ours_r = _Counted(_Wave(space))
        res, cpu = _ours(ours_r, MultiStart(starts=16, seed=seed))
        theirs_r = _Counted(_Wave(space))
        pp = _pypesto(theirs_r, 16, seed)
        rows.append(
            {
                "seed": seed,
                "ours_found": bool(res.ssr < 2 * noise_ssr),
                "ours_evaluations": ours_r.count,
                "ours_cpu_s": cpu,
                "ours_starts": res.global_phase["starts"],
                "pypesto_found": bool(2 * pp["best_cost"] < 2 * noise_ssr),
                "pypesto_evaluations": theirs_r.count,
                "pypesto_cpu_s": pp["cpu_s"],
            }
        )
        log(f"part 1 seed {seed}: {rows[-1]}")
    return {"rows": rows}


def _battery_inputs(record: Path):
    """(options, the prepared record, its space, the FMU paths) of a battery-stage fit."""
    (rec,) = stage_inputs.prepare([record], "battery", 0.0)
    options = stage_inputs.StageOptions(stage="battery")
    space = ParameterSpace.from_keys(options.free, stage_inputs.base_parameters(options, rec))
    paths = {"fmu": (REPO / "build" / "fmus" / "Battery.fmu").resolve()}
    if not paths["fmu"].exists():
        from cranking import artifacts

        paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    return options, rec, space, paths


def _battery_residuals(record: Path = RECORD):
    options, rec, space, paths = _battery_inputs(record)
    return stage_inputs.make_residuals(options, rec, space, paths), paths


def _battery_short_residuals(record: Path):
    """The residuals the battery stage's short fits descend on (None: every sample)."""
    return stage_inputs.short_residuals(*_battery_inputs(record))


def part2() -> dict[str, Any]:
    residuals, _ = _battery_residuals()
    ours_r = _Counted(residuals)
    res, cpu = _ours(ours_r, MultiStart(starts=8, batch=8), max_nfev=30)
    phase = res.global_phase
    theirs_r = _Counted(residuals)
    pp = _pypesto(theirs_r, 8, 0)
    tol = tolerance(pp["best_cost"], res.N, res.p)
    out = {
        "ours": {
            "best_cost": res.ssr / 2,
            "reached": phase["hits"],
            "starts": phase["starts"],
            "simulations": ours_r.count,
            "cpu_s": cpu,
            "fit_percent": res.fit["U_b"]["fit_percent"],
        },
        "pypesto": {
            "best_cost": pp["best_cost"],
            "reached": int(sum(c <= pp["best_cost"] + tol for c in pp["costs"])),
            "starts": 8,
            "simulations": theirs_r.count,
            "cpu_s": pp["cpu_s"],
            "fit_percent": residuals.fit(pp["x"])["U_b"]["fit_percent"],
            "costs": pp["costs"],
        },
    }
    log(f"part 2: {out}")
    return out


PART3_RUNS = {"pool 1": (1, None), "pool 2": (2, None), "dask 2": (2, "local")}
"""Part 3's executors: (workers, scheduler) of ``execution.executor``."""


def part3(rounds: int) -> dict[str, Any]:
    residuals, paths = _battery_residuals()
    thin = _battery_short_residuals(RECORD)  # the stage's short fits, on the screened samples
    # all 16 starts: a fixed amount of work
    short = stage_inputs.StageOptions(stage="battery").short_nfev
    settings = MultiStart(starts=16, batch=8, hits=99, start_minimum_stops=False, short_nfev=short)
    walls: dict[str, list[float]] = {k: [] for k in PART3_RUNS}
    timelines: dict[str, list[dict[str, Any]]] = {k: [] for k in PART3_RUNS}
    ends: dict[str, list[float]] = {}
    order = list(PART3_RUNS)
    for r in range(rounds):
        for label in order if r % 2 == 0 else order[::-1]:
            n, scheduler = PART3_RUNS[label]
            warm = stage_inputs.warm_up(stage_inputs.StageOptions(stage="battery"), paths)
            with execution.executor(n, scheduler, warm) as pool:
                if scheduler is not None:  # the Dask workers cannot import benchmarks/
                    import cloudpickle

                    cloudpickle.register_pickle_by_value(timeline)
                before = {} if pool is None else _all_started(pool, n)
                ex = None if pool is None else timeline.TimedExecutor(pool)
                c0, t0 = time.process_time(), time.perf_counter()
                res = fit(
                    residuals, max_nfev=30, multistart=settings, short_residuals=thin, executor=ex
                )
                main_cpu, t1 = time.process_time() - c0, time.perf_counter()
                after = {} if pool is None else _all_started(pool, n)
            phase = res.global_phase
            walls[label].append(phase["wall_time_s"])
            ends[label] = [*res.x.tolist(), res.ssr]
            seen: dict[str, Any] = {
                "main_cpu_s": main_cpu,
                "workers_cpu_s": sum(after[k] - before.get(k, 0.0) for k in after),
                "simulations": res.nfev,
            }
            line = f"part 3 round {r}: {label} {walls[label][-1]:.1f} s, SSR {res.ssr:.10g}, "
            line += f"CPU of this process {main_cpu:.2f} s, "
            line += f"of the workers {seen['workers_cpu_s']:.2f} s"
            if ex is not None:  # the start's evaluation, then the phase
                start = min(t.submitted for t in ex.tasks)
                seen["fit"] = timeline.summary(ex.tasks, t0, t1, 2)
                seen["phase"] = timeline.summary(ex.tasks, start, start + phase["wall_time_s"], 2)
                line += f"; phase {_timeline_line(seen['phase'])}"
            timelines[label].append(seen)
            log(line)
    ref = np.asarray(ends["pool 1"])
    return {
        "walls_s": walls,
        "timelines": timelines,
        "speed_up": median(walls["pool 1"]) / median(walls["pool 2"]),
        "speed_up_dask": median(walls["pool 1"]) / median(walls["dask 2"]),
        "estimates": ends,
        "max_rel_difference": {
            k: float(np.max(np.abs(np.asarray(v) - ref) / np.abs(ref))) for k, v in ends.items()
        },
    }


def _timeline_line(t: dict[str, Any]) -> str:
    """One line of a window's timeline (``timeline.summary``)."""
    flight = ", ".join(f"{k}: {v:.1f}" for k, v in t["in_flight_s"].items())
    return (
        f"{t['wall_s']:.1f} s wall, {t['tasks']} tasks, {t['task_cpu_s']:.1f} task CPU-s "
        f"(per worker {[round(c, 1) for c in t['cpu_per_worker_s']]}), in flight [s] {flight}; "
        f"{t['epochs']} epochs ({t['single_task_epochs']} of one task, "
        f"{t['single_task_epochs_cpu_s']:.1f} CPU-s), main gaps {t['main_gaps_s']:.1f} s; "
        f"supported 1 -> 2: {t['supported_speed_up']:.2f}x"
    )


def _campaign_and_battery(
    out: Path, model: int, records: int = 2
) -> tuple[list[Path], Path, dict[str, float]]:
    """The perturbed-truth campaign's first ``records`` 0 °C records (full battery, then
    drained), a file of its true battery, the truth.  With 2 the stage fits one and holds out
    the other; with 3 it fits two (the drained ones: the joint fit's multi-start runs) and
    holds out the full one, the record held out with 2."""
    from fmus.parameters import load, save

    eb = script_module("estimation")
    if model == 2:
        truth_path = eb.truth_file(out)
    else:
        truth_path = eb.truth_file(out, eb.PERTURBATION_MODEL1, "truth_model1.json")
    folder = out / (f"campaign_model{model}" + ("" if records == 2 else f"_{records}"))
    if not (folder / "truth.json").exists():
        eb.crank(
            "campaign", "--model", str(model), "--out", str(folder), "--truth", str(truth_path),
            "--seed", "7", "--sample-rate", "1000", "--drain", "60",
            "--max-per-temperature", str(records), f"--temperatures={eb.THESIS_START_TEMPERATURE}",
        )  # fmt: skip
    battery = out / f"battery_model{model}.json"
    save({"Battery": load(folder / "truth.json")["Battery"]}, battery)
    t = eb.THESIS_START_TEMPERATURE
    files = [folder / f"crank_{t:+g}C_{k:02d}.csv" for k in range(1, records + 1)]
    return files, battery, eb.flat_truth(folder)


WORKERS = 2
"""Worker processes of parts 4 and 5's cranking stages (``--workers``)."""


def _cranking(out: Path, model: int, files, battery, truth, *extra) -> dict[str, Any]:
    """The cranking stage on ``files`` (``--joint`` with two or more fitted) and its numbers,
    with each multi-start phase's starts, stop, hits and simulations (the records', then the
    joint fit's), and its profile check (``identifiability.profile_check``)."""
    eb = script_module("estimation")
    result = eb.cranking_part(out, model, files, battery, truth, *extra, workers=WORKERS)
    est = eb.load_estimates(out)
    phases = {
        Path(r["file"]).stem: r.get("global_phase") or {}
        for r in est["records"]
        if r.get("role") == "estimation"
    }
    phases["joint"] = (est.get("joint") or {}).get("global_phase") or {}
    result["truth_cost"] = _truth_cost(est, model, battery, truth)
    check = (est.get("identifiability") or {}).get("profile_check") or {}
    result["profile_check"] = {
        "simulations": check.get("simulations"),
        "found": sorted(check.get("found") or {}),
        "points": {
            n: [(q["side"], q.get("delta_ssr_over_s2")) for q in e["points"]]
            for n, e in (check.get("parameters") or {}).items()
        },
    }
    keys = ("starts", "stopped", "hits", "finished", "nfev", "best_start")
    result["multistart"] = {k: {f: v.get(f) for f in keys} for k, v in phases.items() if v}
    if phases["joint"]:
        best = phases["joint"]["runs"][phases["joint"]["best_start"]]
        result["multistart"]["joint"]["best_origin"] = best["origin"]
    return result


def _truth_cost(
    est: dict[str, Any], model: int, battery: Path, truth: dict[str, float]
) -> dict[str, float]:
    """The fitted records' SSR at the stage's final set and at the truth, and their difference
    in units of the noise variance s² = SSR/(N − p) at the final set, beside χ²_{p,0.95}: a
    negative difference is a search that stopped short of a lower point (the truth's); one
    within χ² is a truth the data cannot tell from the estimate, whatever its σ says."""
    from scipy.stats import chi2

    from cranking.artifacts import ssp_path
    from fmus.parameters import load

    free = tuple(est["free"])
    fitted = [Path(r["file"]) for r in est["records"] if r.get("role") == "estimation"]
    inputs = stage_inputs.prepare(fitted, "cranking", 0.0)
    options = stage_inputs.StageOptions(stage="cranking", model=model, free=free)
    options.battery = load(battery)
    paths = {"ssp": ssp_path(model)}
    sets = {
        "final": {k: float(v["value"]) for k, v in est["final"].items()},
        "truth": {k: truth[k] for k in free},
    }
    ssr = dict.fromkeys(sets, 0.0)
    n = 0
    for rec in inputs:
        space = ParameterSpace.from_keys(free, stage_inputs.base_parameters(options, rec))
        residuals = stage_inputs.make_residuals(options, rec, space, paths)
        for name, values in sets.items():
            r = residuals(space.scale([values[k] for k in space.names]))
            ssr[name] += float(r @ r)
        n += residuals.n
    s2 = ssr["final"] / (n - len(free))
    return {
        "ssr_final": ssr["final"],
        "ssr_truth": ssr["truth"],
        "delta_over_s2": (ssr["truth"] - ssr["final"]) / s2,
        "chi2_p_95": float(chi2.ppf(0.95, len(free))),
    }


def _truth_line(t: dict[str, float]) -> str:
    return (
        f"truth's SSR − the estimate's = {t['delta_over_s2']:+.1f} s² "
        f"(χ²_p,0.95 = {t['chi2_p_95']:.1f})"
    )


def part4(out: Path, records: int = 2, models: tuple[int, ...] = (2, 1)) -> dict[str, Any]:
    results = {}
    joint = ("--joint",) if records > 2 else ()
    for model in models:
        files, battery, truth = _campaign_and_battery(out, model, records)
        r = _cranking(
            out / f"thesis_model{model}_{records}", model, files, battery, truth,
            "--start", "thesis", *joint,
        )  # fmt: skip
        results[f"model{model}"] = r
        log(f"part 4 Model {model}: held out {r['held_out']}, wrong {r['determined_but_wrong']}")
    return results


def part5(out: Path, n: int, records: int = 2, first: int = 0) -> dict[str, Any]:
    from fmus.parameters import physical_defaults, save

    files, battery, truth = _campaign_and_battery(out, 2, records)
    joint = ("--joint",) if records > 2 else ()
    space = ParameterSpace.from_keys(stage_inputs.CRANKING_FREE[2], physical_defaults())
    lo, hi = space.bounds
    rng = np.random.default_rng(2026)
    runs = []
    for k in range(n):
        u = lo + rng.random(lo.size) * (hi - lo)
        if k < first:
            continue  # the same draws as a run from 0: start k is always the same point
        start: dict[str, dict[str, float]] = {}
        for key, value in space.values(u).items():
            fmu, name = key.split(".", 1)
            start.setdefault(fmu, {})[name] = value
        path = out / f"random_start_{k}.json"
        save(start, path)
        r = _cranking(
            out / f"random_{k}_{records}", 2, files, battery, truth, "--start", str(path), *joint
        )
        r["start_u"] = u.tolist()
        r["start_index"] = k
        runs.append(r)
        log(f"part 5 start {k}: held out {r['held_out']}")
    return {"runs": runs}


def part6(names: list[str]) -> dict[str, Any]:
    rows = []
    paths = None
    options = stage_inputs.StageOptions(stage="battery")
    for name in names:
        record = REPO / "data" / "default_campaign" / name
        residuals, paths = _battery_residuals(record)
        warm = stage_inputs.warm_up(options, paths)
        with execution.executor(2, None, warm) as ex:
            own = MultiStart(short_nfev=options.short_nfev)  # the stage's own phase
            thin = _battery_short_residuals(record)
            default = fit(residuals, max_nfev=30, multistart=own, short_residuals=thin, executor=ex)
            many = MultiStart(
                starts=50, batch=10, refine=3, hits=999, start_minimum_stops=False, short_nfev=8
            )  # the reference: short fits on every sample
            best = fit(residuals, max_nfev=30, multistart=many, executor=ex)
        rows.append(
            {
                "record": name,
                "default_fit": default.fit["U_b"]["fit_percent"],
                "default_starts": default.global_phase["starts"],
                "default_simulations": default.nfev,
                "best_of_50_fit": best.fit["U_b"]["fit_percent"],
                "best_of_50_simulations": best.nfev,
                "default_cost": default.ssr / 2,
                "best_of_50_cost": best.ssr / 2,
            }
        )
        log(f"part 6: {rows[-1]}")
    return {"rows": rows}


def _pid(_: int) -> tuple[int, float]:
    """A task that answers once its worker has started (and made its FMU instances): the
    worker's pid and CPU time so far."""
    time.sleep(0.05)  # so that one worker cannot answer them all while another starts
    return os.getpid(), time.process_time()


def _all_started(pool, n: int) -> dict[int, float]:
    """Wait until each of the ``n`` workers has run a task, and return each one's CPU time so
    far: a pool starts its workers one by one, and a phase timed while the second still
    imports and makes its FMU instances counts its start-up (seen: the second worker's first
    task 1.2 s into the phase, ``first_start_per_worker_s``).  Called again after a fit, the
    difference is the workers' whole CPU over it, their tasks' and what the tasks' own
    timing leaves out (arguments unpickled, results pickled, the pool's pipes)."""
    seen: dict[int, float] = {}
    while len(seen) < n:
        seen.update(pool.map(_pid, range(n)))
    return seen


PART7_RECORD = REPO / "data" / "default_campaign" / "crank_-20C_02.csv"
PART7_MAX_NFEV = 8
"""Part 7's refinement budget: 8 evaluations instead of the stage's 25, so that a run costs
about 40 CPU-s (loaded); the phase's shape (short fits, the first refinement alone, the rest
side by side) is the stage's."""


def part7() -> dict[str, Any]:
    """Part 7 — where a cranking record's multi-start phase spends its time on 2 workers: the
    main job's Model 2 record ``crank_-20C_02`` (physical defaults, the stage's 12 free
    parameters), 16 starts all run, ``PART7_MAX_NFEV`` evaluations per refinement; a
    refinement is 13 simulations an evaluation here, so unlike part 3's battery record the
    refinements are a large share of the work."""
    options = stage_inputs.StageOptions(stage="cranking", model=2)
    (rec,) = stage_inputs.prepare([PART7_RECORD], "cranking", 0.0)
    space = ParameterSpace.from_keys(options.free, stage_inputs.base_parameters(options, rec))
    from cranking.artifacts import ssp_path

    paths = {"ssp": ssp_path(2)}
    residuals = stage_inputs.make_residuals(options, rec, space, paths)
    settings = MultiStart(starts=16, batch=8, hits=99, start_minimum_stops=False)
    with execution.executor(2, None, stage_inputs.warm_up(options, paths)) as pool:
        _all_started(pool, 2)
        ex = timeline.TimedExecutor(pool)
        c0, t0 = time.process_time(), time.perf_counter()
        res = fit(residuals, max_nfev=PART7_MAX_NFEV, multistart=settings, executor=ex)
        main_cpu, t1 = time.process_time() - c0, time.perf_counter()
    phase = res.global_phase
    start = min(t.submitted for t in ex.tasks)
    out = {
        "fit": timeline.summary(ex.tasks, t0, t1, 2),
        "phase": timeline.summary(ex.tasks, start, start + phase["wall_time_s"], 2),
        "main_cpu_s": main_cpu,
        "simulations": res.nfev,
        "ssr": res.ssr,
        "x": res.x.tolist(),
        "finished": phase["finished"],
    }
    log(f"part 7: SSR {res.ssr:.10g}, {res.nfev} simulations; phase {_timeline_line(out['phase'])}")
    return out


def main(argv: list[str] | None = None) -> int:
    global WORKERS
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "multistart")
    p.add_argument("--parts", default="1,2,3")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--random", type=int, default=10, help="part 5: random starts")
    p.add_argument(
        "--first-random", type=int, default=0, help="part 5: skip the random starts before this"
    )
    p.add_argument(
        "--records",
        type=int,
        default=2,
        choices=(2, 3),
        help="parts 4, 5: 0 C records (2: one fitted, one held out; 3: two fitted with --joint)",
    )
    p.add_argument("--models", default="2,1", help="part 4: the models, in order")
    p.add_argument(
        "--workers", type=int, default=WORKERS, help="parts 4, 5: worker processes (default 2)"
    )
    p.add_argument(
        "--battery-records",
        default="crank_-20C_01.csv,crank_+10C_01.csv,crank_+35C_02.csv",
        help="part 6: bundled records",
    )
    args = p.parse_args(argv)
    WORKERS = args.workers
    parts = {int(x) for x in args.parts.split(",")}
    args.out.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    results: dict[str, Any] = {"machine": machine}
    if 1 in parts:
        results["curve"] = part1(args.seeds)
    if 2 in parts:
        results["battery_record"] = part2()
    if 3 in parts:
        results["workers"] = part3(args.rounds)
    if 4 in parts:
        models = tuple(int(m) for m in args.models.split(","))
        results["thesis_start"] = part4(args.out, args.records, models)
    if 5 in parts:
        results["random_starts"] = part5(args.out, args.random, args.records, args.first_random)
    if 6 in parts:
        results["battery_50"] = part6(args.battery_records.split(","))
    if 7 in parts:
        results["cranking_timeline"] = part7()
    print(f"multi-start benchmark, {machine['date']}; {load_note(machine)}")
    if "curve" in results:
        rows = results["curve"]["rows"]
        for who in ("ours", "pypesto"):
            found = sum(r[f"{who}_found"] for r in rows)
            ev = median(r[f"{who}_evaluations"] for r in rows)
            cpu = median(r[f"{who}_cpu_s"] for r in rows)
            print(
                f"  curve, {who}: global minimum found {found}/{len(rows)} seeds, "
                f"median {ev:.0f} evaluations, {cpu:.3f} CPU-s"
            )
    if "battery_record" in results:
        for who, d in results["battery_record"].items():
            print(
                f"  battery record, {who}: best cost {d['best_cost']:.6g} reached by "
                f"{d['reached']}/{d['starts']}, U_b Fit {d['fit_percent']:.2f} %, "
                f"{d['simulations']} simulations, {d['cpu_s']:.1f} CPU-s"
            )
    if "workers" in results:
        w = results["workers"]
        walls = {k: median(v) for k, v in w["walls_s"].items()}
        print(
            f"  multi-start phase, pool 1 -> 2 workers: {walls['pool 1']:.1f} -> "
            f"{walls['pool 2']:.1f} s wall, {w['speed_up']:.2f}x; Dask LocalCluster of 2: "
            f"{walls['dask 2']:.1f} s, {w['speed_up_dask']:.2f}x; estimates and SSR against "
            f"pool 1, largest relative difference: {w['max_rel_difference']}"
        )
        for label, runs in w["timelines"].items():
            cpu = [r["main_cpu_s"] + r["workers_cpu_s"] for r in runs]
            tasks = [r.get("fit", {}).get("task_cpu_s", 0.0) for r in runs]
            line = f"    {label}: CPU of the fit (this process + workers) {median(cpu):.1f} s"
            line += f", of it in the tasks {median(tasks):.1f} s"
            if "phase" in runs[-1]:
                line += f"; last round's phase {_timeline_line(runs[-1]['phase'])}"
            print(line)
    for model, r in (results.get("thesis_start") or {}).items():
        fits = [h["final"] for h in r["held_out"]]
        print(
            f"  thesis start, {model}: held-out rpm Fit {fits} %, multi-start {r['multistart']}, "
            f"determined but off (> 2σ and > 10 %): {r['determined_but_wrong'] or 'none'}, "
            f"{r['cpu_s']:.0f} CPU-s, {_truth_line(r['truth_cost'])}; profile check: "
            f"{r['profile_check']['simulations']} points, flat {r['profile_check']['found']}"
        )
    if "random_starts" in results:
        runs = results["random_starts"]["runs"]
        good = sum(all(h["final"] >= 95.0 for h in r["held_out"]) for r in runs)
        fits = [round(h["final"], 1) for r in runs for h in r["held_out"]]
        print(f"  random starts: {good}/{len(runs)} reach held-out rpm Fit >= 95 % ({fits})")
        for r in runs:
            print(f"    start {r['start_index']}: {_truth_line(r['truth_cost'])}")
    for row in (results.get("battery_50") or {}).get("rows", []):
        print(
            f"  battery {row['record']}: U_b Fit {row['default_fit']:.3f} % (default, "
            f"{row['default_starts']} starts, {row['default_simulations']} simulations) against "
            f"{row['best_of_50_fit']:.3f} % (best of 50 starts, {row['best_of_50_simulations']}); "
            f"difference {row['best_of_50_fit'] - row['default_fit']:+.3f} points"
        )
    if "cranking_timeline" in results:
        t = results["cranking_timeline"]
        print(f"  cranking record's phase on 2 workers: {_timeline_line(t['phase'])}")
    write_json(args.out / "multistart.json", results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
