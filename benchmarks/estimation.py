"""Estimation benchmark (issue 8, item 7): recovery of known parameters, speed, speed-up.

    .venv/bin/python benchmarks/estimation.py [--out out/benchmarks/estimation] [--quick]
                                              [--parts 1,2,3,4,5,6] [--rounds 3]

Everything runs through the real ``crank`` commands in subprocesses, as a user runs them, and
is read back from the ``estimates.json`` they write (``estimation.outputs``):

1. **bundled battery** — ``crank estimate battery --no-report`` on ``data/default_campaign``
   (14 records, 1 kHz) with ``--workers 1`` and ``--workers 2``, side by side in this run,
   ``--rounds`` times in rotated order (1, 2 / 2, 1 / 1, 2), each in a fresh folder (the
   stage resumes from checkpoints otherwise): wall time per record against its length, the
   speed-up 1 → 2 workers of the whole command as the ratio of the median walls (and per
   round), and the target *≤ 20 s per 1 kHz record*;
2. **known truth, battery** — a campaign made with perturbed battery and engine parameters
   (``crank campaign --truth``, −20/0/+20 °C, SOC 1 and drained records, sensor noise):
   relative error of each parameter of parameters.json ((4.1), or the final joint refit for
   those no record determines alone), of each determined combination (e.g. R_10/tau_1)
   against the same combination of the truth, the share of (record, determined parameter)
   pairs whose ±2σ interval holds the truth — with the full σ (noise and the records' declared
   sensor offsets) and with the white-noise σ alone — and the held-out U_b Fit %;
3. **known truth, Model 2 cranking** — the cranking stage with ``--joint`` on six records of
   that campaign (``CRANKING_TEMPERATURES``, one fitted and one held out per temperature; the
   battery fixed at part 2's estimate): held-out rpm Fit % per temperature with the joint
   fit (parameters.json), the thesis's (4.1) set and the GLS combination; per-parameter
   error; the undetermined parameters (joint fit and per record); wall and CPU time per
   record against the target *≤ 5 min per record including the global phase*;
4. **PyBaMM** (optional) — when ``pybamm`` imports, ``scripts/pybamm_battery_data.py`` makes
   battery records from PyBaMM's lead-acid model and the battery stage is fitted on them:
   held-out U_b Fit % of the thesis's battery model on a battery it was not made from.
   Skipped with the reason printed when PyBaMM is not installed.
5. **known truth, Model 1 cranking** — a Model 1 campaign (``crank campaign --model 1
   --truth``, ``PERTURBATION_MODEL1``) at the same temperatures, its battery stage, then the
   Model 1 cranking stage (14 free parameters) with ``--joint``: the same figures as part 3;
6. **thesis start** — the cranking stage of Models 2 and 1 from ``--start thesis`` (Table 4.4)
   on one estimation and one held-out record at ``THESIS_START_TEMPERATURE``: how far the
   optimiser moves each parameter and the Fit at the start and at the estimate.

Targets are printed as measured values and ratios to the target; nothing asserts a time.
Each fit's wall time is measured, and so is the CPU time of one simulation of each stage (part
0, ``time.process_time`` in this process): on a machine shared with other work the wall time
says more about the neighbours than about the fit, so the per-record targets are also given
as "on a free core" = the record's simulations (nfev) × CPU per simulation.
Writes ``estimation.json`` and every stage's folder (with its report.html) into --out.
``--quick`` (two temperatures, one record per temperature, no cranking, one worker count) is a
smoke run, not a measurement.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import operator
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

# This script is named like the package it measures, and Python puts benchmarks/ first on the
# path: put the repository before it so that ``import estimation`` is the package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchlib import (
    DEFAULT_OUT,
    REPO,
    interleaved,
    load_note,
    log,
    machine_info,
    median,
    ratio,
    table,
    write_json,
)

from estimation.identifiability import VALLEY_REL
from estimation.outputs import load_estimates

BUNDLED = REPO / "data" / "default_campaign"

CRANKING_TEMPERATURES = (-20, 0, 20)
"""Parts 3 and 5 use the first two records (full and drained battery) of these temperatures
[°C]: per temperature one is fitted and one held out (the stages' default split)."""

THESIS_START_TEMPERATURE = 0
"""Part 6 fits one record of this temperature [°C] and holds out the other."""

PARTS = (1, 2, 3, 4, 5, 6)

TARGET_BATTERY_S = 20.0
TARGET_CRANKING_S = 300.0
TARGET_SPEEDUP = 1.7

#: the truth of parts 2 and 3: physical defaults with these factors (MODEL.md §1.5, §3.6)
PERTURBATION = {
    "Battery": {"K_E": 0.9, "R_00": 1.15, "A_0": 1.2, "R_10": 1.2, "tau_1": 0.8},
    "Engine2": {"J": 1.1, "K_1": 0.8, "C_1": 1.15, "C_2": 0.9, "C_3": 1.1, "C_4": 0.9, "C_5": 1.2},
}

#: the truth of part 5: the same battery; Model 1's engine (friction set 3.41) perturbed alike
PERTURBATION_MODEL1 = {
    "Battery": PERTURBATION["Battery"],
    "Engine1": {
        "J_e": 1.1, "K_1": 0.8, "C_1": 1.15, "C_2": 0.9, "C_3": 1.1, "C_4": 0.9, "C_5": 1.2,
        "C_6": 0.9, "C_7": 1.1,
    },
}  # fmt: skip


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def crank(*args: str) -> tuple[float, float]:
    """Run ``crank ARGS`` (progress passes through to stderr); return (wall, CPU) seconds.

    The CPU time (the command and its worker processes) hardly depends on how busy the
    machine is; the wall time does, so both are reported.
    """
    cmd = [sys.executable, "-m", "crank", *args]
    log("$ crank " + " ".join(args))
    cpu0, t0 = _children_cpu(), time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if done.returncode != 0:
        sys.stdout.write(done.stdout)
        raise SystemExit(f"benchmark: 'crank {' '.join(args)}' failed (exit {done.returncode})")
    return wall, cpu


def fresh(path: Path) -> Path:
    """An empty folder: a stage resumes from its checkpoints, a timing must not."""
    shutil.rmtree(path, ignore_errors=True)
    return path


def truth_file(out: Path, perturbation: dict | None = None, name: str = "truth.json") -> Path:
    """Write the perturbed truth (physical defaults × PERTURBATION) as a parameter file."""
    from fmus.parameters import physical_defaults, save

    defaults = physical_defaults()
    truth = {
        fmu: {name: defaults[fmu][name] * factor for name, factor in group.items()}
        for fmu, group in (perturbation or PERTURBATION).items()
    }
    path = out / name
    out.mkdir(parents=True, exist_ok=True)
    save(truth, path, comment="benchmarks/estimation.py: physical defaults x PERTURBATION")
    return path


def flat_truth(campaign_dir: Path) -> dict[str, float]:
    """The complete truth the campaign wrote (its truth.json) as ``{"FMU.name": value}``."""
    data = json.loads((campaign_dir / "truth.json").read_text())
    return {
        f"{fmu}.{name}": float(v)
        for fmu, group in data.items()
        if isinstance(group, dict)
        for name, v in group.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool)
    }


# ------------------------------------------------------------------------- reading results

_OPS = {
    ast.Div: operator.truediv,
    ast.Mult: operator.mul,
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Pow: operator.pow,
}


def evaluate(expression: str, values: dict[str, float]) -> float:
    """Value of a combination like ``Battery.R_10/Battery.tau_1`` at ``values`` (no eval)."""

    def walk(node: ast.AST) -> float:
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](walk(node.left), walk(node.right))
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -walk(node.operand)
        name = ast.unparse(node)
        if name in values:
            return float(values[name])
        raise KeyError(name)

    try:
        return walk(ast.parse(expression.replace("^", "**"), mode="eval").body)
    except (KeyError, SyntaxError, ZeroDivisionError):
        return math.nan


def per_record_times(est: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        {
            "file": r["file"],
            "samples": r.get("samples"),
            "wall_time_s": r.get("wall_time_s"),
            "nfev": r.get("nfev"),
        }
        for r in est["records"]
        if r.get("role", "estimation") == "estimation" and r.get("status") == "ok"
    ]


def slope_per_1000(times: list[dict[str, Any]]) -> float:
    """Least-squares seconds per 1000 samples through the origin (thesis Fig. 4.2's line)."""
    pairs = [
        (float(t["samples"]), float(t["wall_time_s"]))
        for t in times
        if t["samples"] and t["wall_time_s"] is not None
    ]
    den = sum(n * n for n, _ in pairs)
    return 1000 * sum(n * w for n, w in pairs) / den if den else math.nan


def recovery(est: dict[str, Any], truth: dict[str, float]) -> dict[str, Any]:
    """Errors against the truth, ±2σ coverage, combinations and held-out fit of one stage."""
    undetermined = {
        (u["name"] if isinstance(u, dict) else u)
        for u in (est.get("identifiability") or {}).get("undetermined") or []
    }
    params = {}
    for name in est["free"]:
        w = (est.get("weighted") or {}).get(name) or {}
        # what parameters.json holds: (4.1) where records determine it, else the joint refit
        value, std = w.get("final", w.get("value")), w.get("final_std", w.get("std"))
        true = truth.get(name)
        err = (value - true) / true if value is not None and true else math.nan
        params[name] = {
            "truth": true,
            "estimate": value,
            "std": std,
            "rel_error": err,
            "determined": name not in undetermined,
            "source": w.get("source"),
        }
    # ±2σ coverage of the (record, identifiable parameter) pairs: with the full σ (noise and
    # sensor offsets) and with the white-noise part alone (what s²(JᵀJ)⁻¹ says)
    counts = {"std": [0, 0], "std_noise": [0, 0]}
    for r in est["records"]:
        if r.get("role", "estimation") != "estimation" or r.get("status") != "ok":
            continue
        for name, p in (r.get("parameters") or {}).items():
            if name in truth and p.get("identifiable", True) and not p.get("at_bound"):
                for key, c in counts.items():
                    sd = p.get(key, p["std"])
                    c[1] += 1
                    c[0] += sd is not None and abs(p["value"] - truth[name]) <= 2 * sd
    inside, total = counts["std"]
    combos = []
    for c in (est.get("identifiability") or {}).get("combinations") or []:
        terms = c.get("terms")
        if isinstance(terms, dict) and all(n in truth for n in terms):
            true = math.prod(truth[n] ** k for n, k in terms.items())
        else:
            true = evaluate(str(c.get("expression")), truth)
        value = c.get("value")
        combos.append(
            {
                **c,
                "truth": true,
                "rel_error": (value - true) / true if value is not None and true else None,
            }
        )
    fits = [
        v["fit"][o]["fit_percent"]
        for v in est.get("verification") or []
        for o in (est.get("outputs") or [])[:1]
        if (v.get("fit") or {}).get(o)
    ]
    return {
        "parameters": params,
        "inside_2sigma": inside / total if total else math.nan,
        "inside_2sigma_noise_only": counts["std_noise"][0] / total if total else math.nan,
        "pairs": total,
        "combinations": combos,
        "undetermined": sorted(undetermined),
        "heldout_fit_percent": fits,
    }


# ------------------------------------------------------------------------------- the parts


def cpu_per_simulation(record: Path, repetitions: int) -> dict[str, float]:
    """Part 0: CPU seconds of one residual evaluation (one simulation of the record's fit
    window) for each stage, measured in this process with ``time.process_time``.

    On a machine shared with other work the wall time of a fit says more about the neighbours
    than about the fit; the CPU time per simulation does not.  nfev x this is what a record's
    fit costs on a free core.
    """
    from cranking import artifacts
    from estimation import stage_inputs
    from estimation.space import ParameterSpace
    from fmus.parameters import load

    (rec,) = stage_inputs.prepare([record], "battery", 0.0)
    out = {}
    battery_fmu = (artifacts.ssp_path(2).parent / "fmus" / "Battery.fmu").resolve()
    kinds = {
        "battery": (stage_inputs.StageOptions(stage="battery"), {"fmu": battery_fmu}),
        "cranking": (
            stage_inputs.StageOptions(
                stage="cranking", model=2, free=stage_inputs.CRANKING_FREE[2], outputs=("rpm",),
                battery=load(BUNDLED / "truth.json"),
            ),
            {"ssp": artifacts.ssp_path(2).resolve()},
        ),
    }  # fmt: skip
    for kind, (options, paths) in kinds.items():
        space = ParameterSpace.from_keys(options.free, stage_inputs.base_parameters(options, rec))
        residuals = stage_inputs.make_residuals(options, rec, space, paths)
        u = space.x0()
        residuals(u)  # instantiation and first run outside the timing
        t0 = time.process_time()
        for k in range(repetitions):
            residuals(u + 1e-6 * (k + 1))
        out[kind] = (time.process_time() - t0) / repetitions
    return out


def _bundled_run(folder: Path, n: int) -> dict[str, Any]:
    """One ``crank estimate battery`` on the bundled campaign with ``n`` workers."""
    wall, cpu = crank(
        "estimate", "battery", "--data", str(BUNDLED), "--out", str(fresh(folder)),
        "--workers", str(n), "--no-report",
    )  # fmt: skip
    est = load_estimates(folder)
    times = per_record_times(est)
    settings = est.get("settings") or {}
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "stage_wall_s": settings.get("wall_time_s"),
        "main_process_cpu_s": settings.get("main_process_cpu_s"),
        "records": times,
        "max_record_s": max((t["wall_time_s"] for t in times), default=math.nan),
        "s_per_1000_samples": slope_per_1000(times),
    }


def bundled_battery(out: Path, workers: list[int], rounds: int) -> dict[str, Any]:
    """Part 1: the battery stage on the bundled campaign with each worker count, ``rounds``
    times in rotated order (1, 2 / 2, 1 / ...): the speed-up is the ratio of the median wall
    times, and each round's own ratio is listed (a neighbour's burst shows as an outlier)."""
    tasks = {n: (lambda n=n: _bundled_run(out / f"bundled_battery_w{n}", n)) for n in workers}
    measured = interleaved(tasks, rounds, "part 1: ")
    result: dict[str, Any] = {"rounds": rounds, "runs": {}, "all_runs": measured}
    for n, runs in measured.items():
        wall = median(r["wall_s"] for r in runs)
        typical = min(runs, key=lambda r: abs(r["wall_s"] - wall))
        result["runs"][n] = {
            **typical,  # the run with the median wall time: its records, its CPU
            "wall_s": wall,
            "cpu_s": median(r["cpu_s"] for r in runs),
            "main_process_cpu_s": median(r["main_process_cpu_s"] for r in runs),  # None: left out
            "walls_s": [r["wall_s"] for r in runs],
        }
    if 1 in result["runs"] and 2 in result["runs"]:
        one, two = result["runs"][1], result["runs"][2]
        result["speedup_1_to_2"] = ratio(one["wall_s"], two["wall_s"])
        result["speedup_per_round"] = [
            ratio(a["wall_s"], b["wall_s"]) for a, b in zip(measured[1], measured[2], strict=True)
        ]
        # the parallel overhead: CPU seconds of 2 workers per CPU second of 1 (ideal 1)
        result["cpu_ratio_2_to_1"] = ratio(two["cpu_s"], one["cpu_s"])
        # What 2 free cores would give, from CPU seconds (the wall time on a shared machine
        # measures the neighbours): one worker's run is serial, so its wall on a free core is
        # its CPU; with two, the main process's CPU counts in full (taken as serial, the
        # pessimistic case) and the workers' CPU is halved (the shared pool keeps both busy).
        main2 = two["main_process_cpu_s"] or 0.0
        result["projected_speedup_free_cores"] = ratio(
            one["cpu_s"], main2 + (two["cpu_s"] - main2) / 2
        )
    return result


def campaign(out: Path, truth: Path, quick: bool, model: int = 2, per: str | None = None) -> Path:
    folder = out / ("truth_campaign" if model == 2 else f"truth_campaign_model{model}")
    temps = "--temperatures=-20,20" if quick else "--temperatures=-20,0,20"
    per = per or ("1" if quick else "3")
    crank(
        "campaign",
        "--model",
        str(model),
        "--out",
        str(folder),
        "--truth",
        str(truth),
        "--seed",
        "7",
        "--sample-rate",
        "1000",
        "--drain",
        "60",
        "--max-per-temperature",
        per,
        temps,
    )
    return folder


def print_recovery(title: str, rec: dict[str, Any]) -> None:
    print(f"\n{title}")
    rows = [
        [
            name,
            p["truth"],
            p["estimate"],
            p["std"],
            100 * p["rel_error"] if p["rel_error"] is not None else math.nan,
            "yes" if p["determined"] else "NO",
            p.get("source") or "",
        ]
        for name, p in rec["parameters"].items()
    ]
    head = ["parameter", "truth", "estimate", "std", "error [%]", "determined", "source"]
    print(table(head, rows))
    within = [abs(p["rel_error"]) <= 0.05 for p in rec["parameters"].values() if p["determined"]]
    print(f"  determined parameters within 5 %: {sum(within)} of {len(within)}")
    for c in rec["combinations"]:
        err = c.get("rel_error")
        print(
            f"  combination {c['expression']}: {c.get('value'):.4g} (truth {c['truth']:.4g}, "
            f"error {100 * err:+.2f} %)"
            if err is not None
            else f"  {c}"
        )
    print(
        f"  truth inside ±2σ: {rec['inside_2sigma']:.0%} of {rec['pairs']} (record, determined "
        f"parameter) pairs (target 90 %); with the white-noise σ alone "
        f"{rec.get('inside_2sigma_noise_only', math.nan):.0%}"
    )
    fits = rec["heldout_fit_percent"]
    if fits:
        print(
            f"  held-out Fit: {min(fits):.1f} … {max(fits):.1f} % on {len(fits)} records "
            "(target ≥ 95 % battery, ≥ 90 % rpm)"
        )


# ---------------------------------------------------------------- cranking parts 3, 5, 6


def cranking_files(data: Path, temperatures: tuple[int, ...]) -> list[Path]:
    """The first two records (full, then drained battery) at each temperature."""
    return [data / f"crank_{t:+g}C_{k:02d}.csv" for t in temperatures for k in (1, 2)]


def cranking_part(
    folder: Path,
    model: int,
    files: list[Path],
    battery: Path,
    truth: dict[str, float],
    *extra: str,
    workers: int = 2,
) -> dict[str, Any]:
    """``crank estimate cranking`` on ``files`` in a fresh ``folder``; its numbers."""
    wall, cpu = crank(
        "estimate", "cranking", "--model", str(model), "--data", *map(str, files),
        "--battery", str(battery), "--out", str(fresh(folder)), "--workers", str(workers),
        *extra,
    )  # fmt: skip
    return {"wall_s": wall, "cpu_s": cpu, **cranking_summary(load_estimates(folder), truth)}


def _fit(fit: dict[str, Any] | None, output: str) -> float:
    entry = (fit or {}).get(output) or {}
    value = entry.get("fit_percent")
    return float(value) if value is not None else math.nan


def _error(value: float | None, true: float | None) -> float:
    return (value - true) / true if value is not None and true else math.nan


def cranking_summary(est: dict[str, Any], truth: dict[str, float]) -> dict[str, Any]:
    """What parts 3, 5 and 6 print, from one cranking stage's estimates.json."""
    out = est["outputs"][0]
    by_file = {r["file"]: r for r in est["records"]}
    sets = list(est.get("comparison") or {})
    held_out = []
    for v in est.get("verification") or []:
        r = by_file.get(v["file"], {})
        held_out.append(
            {
                "file": Path(v["file"]).name,
                "temperature_C": r.get("temperature_C"),
                "SOC_0": r.get("SOC_0"),
                "start": _fit(v.get("start_fit"), out),
                **{label: _fit((v.get("compared_fit") or {}).get(label), out) for label in sets},
                "final": _fit(v.get("fit"), out),
            }
        )
    fitted = [
        r for r in est["records"] if r.get("role") == "estimation" and r.get("status") == "ok"
    ]
    joint = est.get("joint") or {}
    nfev = sum(r.get("nfev") or 0 for r in fitted) + (joint.get("nfev") or 0)
    comparison = est.get("comparison") or {}
    parameters = {}
    for name in est["free"]:
        final = (est.get("final") or {}).get(name) or {}
        std, true = final.get("std"), truth.get(name)
        parameters[name] = {
            "truth": true,
            "start": (est.get("start") or {}).get(name),
            "final": final.get("value"),
            "std": std,
            "inside_2sigma": (
                abs(final["value"] - true) <= 2 * std if std is not None and true else None
            ),
            "source": final.get("source"),
            "error_final": _error(final.get("value"), truth.get(name)),
            **{
                f"error_{label}": _error((comparison.get(label) or {}).get(name), truth.get(name))
                for label in sets
            },
        }
    ident = est.get("identifiability") or {}
    return {
        "output": out,
        "sets": sets,
        "held_out": held_out,
        "records": [
            {
                "file": Path(r["file"]).name,
                "samples": r.get("samples"),
                "nfev": r.get("nfev"),
                "global_starts": (r.get("global_phase") or {}).get("starts", 0),
                "wall_time_s": r.get("wall_time_s"),
                "start_fit": _fit(r.get("start_fit"), out),
                "fit": _fit(r.get("fit"), out),
            }
            for r in fitted
        ],
        "joint": {
            k: joint.get(k) for k in ("nfev", "wall_time_s", "started_from", "status", "fit")
        },
        "simulations": nfev,
        "parameters": parameters,
        "verdict_source": ident.get("source"),
        "undetermined": ident.get("undetermined") or [],
        "undetermined_by_records": ident.get("undetermined_by_records") or [],
        "combinations": [
            {k: c.get(k) for k in ("expression", "value", "rel_std")}
            for c in ident.get("combinations") or []
        ],
        "methods": ident.get("methods") or {},
        "rejected_combinations": ident.get("rejected_combinations") or {},
        "determined_but_wrong": _determined_but_wrong(parameters, ident),
    }


def _determined_but_wrong(parameters: dict[str, Any], ident: dict[str, Any]) -> list[str]:
    """The acceptance test of the verdict against the truth (which the stage never sees): a
    parameter the report calls determined must lie within 2σ or within 10 % of the truth."""
    undetermined = set(ident.get("undetermined") or [])
    return [
        n
        for n, p in parameters.items()
        if n not in undetermined
        and p["truth"] is not None
        and not p["inside_2sigma"]
        and not abs(p["error_final"]) <= VALLEY_REL
    ]


def print_cranking(title: str, c: dict[str, Any]) -> None:
    """Held-out Fit per set, parameter errors, verdicts, time per record (CPU and wall)."""
    print(f"\n{title}")
    sets = c["sets"]
    rows = [
        [h["file"], h["temperature_C"], h["SOC_0"], h["start"], *(h[s] for s in sets), h["final"]]
        for h in c["held_out"]
    ]
    out = c["output"]
    head = ["held-out record", "T [°C]", "SOC_0", f"{out} Fit start [%]"]
    head += [f"{s} set [%]" for s in sets] + ["parameters.json [%]"]
    print(table(head, rows, ".3g"))
    rows = [
        [n, p["truth"], p["start"], p["final"], 100 * p["error_final"],
         *(100 * p[f"error_{s}"] for s in sets), p["source"]]
        for n, p in c["parameters"].items()
    ]  # fmt: skip
    head = ["parameter", "truth", "start", "parameters.json", "error [%]"]
    head += [f"{s} error [%]" for s in sets] + ["source"]
    print(table(head, rows))
    judged = [p["inside_2sigma"] for p in c["parameters"].values()]
    judged = [j for j in judged if j is not None]
    if judged:
        print(
            f"  truth inside the final estimate's ±2σ: {sum(judged)} of {len(judged)} parameters "
            "(σ: white-noise s²(JᵀJ)⁻¹ of the fit that parameters.json holds)"
        )
    line = f"  undetermined ({c['verdict_source']}): {', '.join(c['undetermined']) or 'none'}"
    if c["verdict_source"] == "joint fit":
        line += f"; by the per-record fits: {', '.join(c['undetermined_by_records']) or 'none'}"
    print(line)
    for name, methods in c.get("methods", {}).items():
        print(f"    {name}: found by {', '.join(methods)}")
    for combo in c["combinations"]:
        print(f"  determined combination {combo['expression']} = {combo['value']:.4g}")
    for expression, why in c.get("rejected_combinations", {}).items():
        print(f"  combination {expression} not determined: {why}")
    wrong = c.get("determined_but_wrong", [])
    print(
        "  called determined but neither within 2σ nor within 10 % of the truth: "
        + (", ".join(wrong) or "none")
    )
    cps = ratio(c["cpu_s"], c["simulations"])
    rows = [
        [r["file"], r["samples"], r["global_starts"], r["nfev"], r["wall_time_s"],
         r["nfev"] * cps, ratio(r["nfev"] * cps, TARGET_CRANKING_S), r["start_fit"], r["fit"]]
        for r in c["records"]
    ]  # fmt: skip
    j = c["joint"]
    if j.get("nfev"):
        rows.append(
            ["joint fit", "", "", j["nfev"], j["wall_time_s"], j["nfev"] * cps, "", "",
             _fit(j.get("fit"), out)]
        )  # fmt: skip
    head = ["fit", "samples", "global starts", "simulations", "wall [s]", "free core [s]"]
    head += ["/ 300 s", f"{out} Fit start [%]", f"{out} Fit [%]"]
    print(table(head, rows, ".4g"))
    print(
        f"  command: {c['wall_s']:.0f} s wall, {c['cpu_s']:.0f} s CPU for {c['simulations']} "
        f"simulations = {cps:.3f} CPU-s each (free core = simulations x that); joint fit "
        f"started from {j.get('started_from') or '-'}"
    )


def pybamm_part(out: Path) -> dict[str, Any]:
    """Part 4, when PyBaMM is installed: the battery stage on PyBaMM lead-acid records."""
    try:
        import pybamm  # noqa: F401
    except ImportError as e:
        return {"skipped": f"pybamm is not installed ({e}); pip install pybamm to run this part"}
    data = fresh(out / "pybamm_data")
    subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "pybamm_battery_data.py"),
            "--source",
            str(BUNDLED),
            "--out",
            str(data),
        ],
        cwd=REPO,
        check=True,
    )
    folder = fresh(out / "pybamm_battery")
    # PyBaMM's U_b is a model output, not a probe's reading: no voltage offset to propagate
    crank(
        "estimate", "battery", "--data", str(data), "--out", str(folder),
        "--sensor-accuracy", "U_b=0",
    )  # fmt: skip
    est = load_estimates(folder)
    return recovery(est, {})


def _parts(text: str) -> set[int]:
    parts = {int(x) for x in text.split(",") if x.strip()}
    if not parts or not parts <= set(PARTS):
        raise argparse.ArgumentTypeError(f"--parts: comma-separated from 1,...,6, got {text!r}")
    return parts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "estimation")
    p.add_argument("--quick", action="store_true", help="smoke run, not a measurement")
    p.add_argument(
        "--parts", type=_parts, default=set(PARTS), help="parts to run (default 1,...,6)"
    )
    p.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="part 1: runs per worker count, in rotated order (default 3; medians)",
    )
    args = p.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    results: dict[str, Any] = {"machine": machine}
    parts = {1, 2} if args.quick else args.parts

    log("part 0: CPU time of one simulation, per stage")
    results["cpu_per_simulation_s"] = cpu_per_simulation(
        BUNDLED / "crank_-20C_01.csv", 3 if args.quick else 10
    )
    if 1 in parts:
        log("part 1: battery stage on the bundled campaign")
        results["bundled_battery"] = bundled_battery(
            out, [2] if args.quick else [1, 2], 1 if args.quick else args.rounds
        )
    if parts & {2, 3, 6}:
        log("part 2: battery stage on a campaign with known truth")
        data = campaign(out, truth_file(out), args.quick)
        truth = flat_truth(data)
        battery = fresh(out / "truth_battery")
        crank("estimate", "battery", "--data", str(data), "--out", str(battery), "--workers", "2")
        results["truth_battery"] = recovery(load_estimates(battery), truth)
    if 3 in parts:
        log("part 3: Model 2 cranking stage (--joint) on the known-truth campaign")
        files = cranking_files(data, CRANKING_TEMPERATURES)
        results["truth_cranking"] = cranking_part(
            out / "truth_cranking", 2, files, battery / "parameters.json", truth, "--joint"
        )
    if parts & {5, 6}:
        log("part 5: Model 1 campaign with known truth and its battery stage")
        truth_path = truth_file(out, PERTURBATION_MODEL1, "truth_model1.json")
        data1 = campaign(out, truth_path, False, model=1, per="2")
        truth1 = flat_truth(data1)
        battery1 = fresh(out / "truth_battery_model1")
        crank("estimate", "battery", "--data", str(data1), "--out", str(battery1), "--workers", "2")
    if 5 in parts:
        log("part 5: Model 1 cranking stage (--joint) on its known-truth campaign")
        files = cranking_files(data1, CRANKING_TEMPERATURES)
        results["truth_cranking_model1"] = cranking_part(
            out / "truth_cranking_model1", 1, files, battery1 / "parameters.json", truth1, "--joint"
        )
    if 6 in parts:
        for model, d, b, t in ((2, data, battery, truth), (1, data1, battery1, truth1)):
            log(f"part 6: Model {model} cranking stage from --start thesis")
            files = cranking_files(d, (THESIS_START_TEMPERATURE,))
            results[f"thesis_start_model{model}"] = cranking_part(
                out / f"thesis_start_model{model}", model, files, b / "parameters.json", t,
                "--start", "thesis",
            )  # fmt: skip
    if 4 in parts:
        log("part 4: PyBaMM lead-acid records (optional)")
        results["pybamm"] = pybamm_part(out)
    report(results)
    write_json(out / "estimation.json", results)
    log(f"wrote {out / 'estimation.json'}")
    return 0


def _free_core_s(records: list[dict[str, Any]], cpu_per_simulation: float) -> float:
    """The slowest record's fit on a free core: its simulations x CPU per simulation."""
    return max((r["nfev"] * cpu_per_simulation for r in records if r["nfev"]), default=math.nan)


def report(results: dict[str, Any]) -> None:
    """Print every part's numbers, the targets as measured ratios."""
    machine = results["machine"]
    print(f"Estimation benchmark, {machine['date']}; {load_note(machine)}")
    cps = results["cpu_per_simulation_s"]
    print(
        f"\nCPU per simulation (crank_-20C_01, fit window): battery {cps['battery']:.3f} s, "
        f"Model 2 cranking {cps['cranking']:.3f} s"
    )
    bundled = results.get("bundled_battery")
    if bundled:
        rows = []
        for n, run in bundled["runs"].items():
            free_core = _free_core_s(run["records"], cps["battery"])
            rows.append(
                [n, run["wall_s"], run["cpu_s"], run["max_record_s"], free_core,
                 ratio(free_core, TARGET_BATTERY_S), run["s_per_1000_samples"]]
            )  # fmt: skip
        print("\nBattery stage, bundled campaign (14 records at 1 kHz)")
        head = ["workers", "command wall [s]", "command CPU [s]", "slowest record wall [s]"]
        head += ["slowest record on a free core [s]", "/ 20 s target", "wall s per 1000 samples"]
        print(table(head, rows))
        if "speedup_1_to_2" in bundled:
            s = bundled["speedup_1_to_2"]
            rounds = ", ".join(f"{r:.2f}x" for r in bundled["speedup_per_round"])
            walls = "; ".join(
                f"{n} worker(s) " + ", ".join(f"{w:.1f}" for w in run["walls_s"]) + " s"
                for n, run in bundled["runs"].items()
            )
            print(
                f"  SPEED-UP 1 -> 2 WORKERS: {s:.2f}x (median wall of {bundled['rounds']} "
                f"rotated rounds; target {TARGET_SPEEDUP}x: {ratio(s, TARGET_SPEEDUP):.2f} of "
                f"it); per round {rounds}\n  command walls: {walls}\n"
                f"  CPU seconds 2 workers / 1 worker: {bundled['cpu_ratio_2_to_1']:.2f}; "
                f"projected on 2 free cores from CPU time: "
                f"{bundled['projected_speedup_free_cores']:.2f}x"
            )
    if "truth_battery" in results:
        print_recovery("Battery stage, known truth", results["truth_battery"])
    for key, title in (
        ("truth_cranking", "Part 3: Model 2 cranking stage (--joint), known truth"),
        ("truth_cranking_model1", "Part 5: Model 1 cranking stage (--joint), known truth"),
        ("thesis_start_model2", "Part 6: Model 2 cranking stage from --start thesis"),
        ("thesis_start_model1", "Part 6: Model 1 cranking stage from --start thesis"),
    ):
        if key in results:
            print_cranking(title, results[key])
    pybamm = results.get("pybamm")
    if pybamm and "skipped" in pybamm:
        print(f"\nPyBaMM part skipped: {pybamm['skipped']}")
    elif pybamm:
        fits = pybamm["heldout_fit_percent"]
        print(f"\nPyBaMM lead-acid records: held-out U_b Fit {min(fits):.1f} … {max(fits):.1f} %")
    print(f"\n{load_note(machine)}")


if __name__ == "__main__":
    sys.exit(main())
