"""Estimation benchmark (issue 8, item 7): recovery of known parameters, speed, speed-up.

    .venv/bin/python benchmarks/estimation.py [--out out/benchmarks/estimation] [--quick]
                                              [--parts 1,2,3,4]

Everything runs through the real ``crank`` commands in subprocesses, as a user runs them, and
is read back from the ``estimates.json`` they write (``estimation.outputs``):

1. **bundled battery** — ``crank estimate battery`` on ``data/default_campaign`` (14 records,
   1 kHz) with ``--workers 1`` and ``--workers 2``, one after the other in this run, each in a
   fresh folder (the stage resumes from checkpoints otherwise): wall time per record against
   its length, the speed-up 1 → 2 workers of the whole command, and the target *≤ 20 s per
   1 kHz record*;
2. **known truth, battery** — a campaign made with perturbed battery and engine parameters
   (``crank campaign --truth``, −20/0/+20 °C, SOC 1 and drained records, sensor noise):
   relative error of each weighted parameter, of each determined combination (e.g.
   R_10/tau_1) against the same combination of the truth, the share of (record, determined
   parameter) pairs whose ±2σ interval holds the truth, and the held-out U_b Fit %;
3. **known truth, Model 2 cranking** — the cranking stage on four records of that campaign
   (``CRANKING_TEMPERATURES``; the battery fixed at part 2's estimate): held-out rpm Fit %,
   per-parameter error, the undetermined parameters, and wall time per record against the
   target *≤ 5 min per record including the global phase*;
4. **PyBaMM** (optional) — when ``pybamm`` imports, ``scripts/pybamm_battery_data.py`` makes
   battery records from PyBaMM's lead-acid model and the battery stage is fitted on them:
   held-out U_b Fit % of the thesis's battery model on a battery it was not made from.
   Skipped with the reason printed when PyBaMM is not installed.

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
    load_note,
    log,
    machine_info,
    ratio,
    table,
    write_json,
)

from estimation.outputs import load_estimates

BUNDLED = REPO / "data" / "default_campaign"

CRANKING_TEMPERATURES = (-20, 20)
"""Part 3 fits the first two records (full and drained battery) of these temperatures [°C]:
per temperature one is fitted and one held out (the stages' default split)."""

TARGET_BATTERY_S = 20.0
TARGET_CRANKING_S = 300.0
TARGET_SPEEDUP = 1.7

#: the truth of parts 2 and 3: physical defaults with these factors (MODEL.md §1.5, §3.6)
PERTURBATION = {
    "Battery": {"K_E": 0.9, "R_00": 1.15, "A_0": 1.2, "R_10": 1.2, "tau_1": 0.8},
    "Engine2": {"J": 1.1, "K_1": 0.8, "C_1": 1.15, "C_2": 0.9, "C_3": 1.1, "C_4": 0.9, "C_5": 1.2},
}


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


def truth_file(out: Path) -> Path:
    """Write the perturbed truth (physical defaults × PERTURBATION) as a parameter file."""
    from fmus.parameters import physical_defaults, save

    defaults = physical_defaults()
    truth = {
        fmu: {name: defaults[fmu][name] * factor for name, factor in group.items()}
        for fmu, group in PERTURBATION.items()
    }
    path = out / "truth.json"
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
        value, std, true = w.get("value"), w.get("std"), truth.get(name)
        err = (value - true) / true if value is not None and true else math.nan
        params[name] = {
            "truth": true,
            "estimate": value,
            "std": std,
            "rel_error": err,
            "determined": name not in undetermined,
        }
    inside = total = 0
    for r in est["records"]:
        if r.get("role", "estimation") != "estimation" or r.get("status") != "ok":
            continue
        for name, p in (r.get("parameters") or {}).items():
            if name in truth and p.get("identifiable", True) and not p.get("at_bound"):
                total += 1
                inside += abs(p["value"] - truth[name]) <= 2 * p["std"]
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
    from crank import artifacts
    from estimation import stages
    from estimation.space import ParameterSpace
    from fmus.parameters import load

    (rec,) = stages.prepare([record], "battery", 0.0)
    out = {}
    battery_fmu = (artifacts.ssp_path(2).parent / "fmus" / "Battery.fmu").resolve()
    kinds = {
        "battery": (stages.StageOptions(stage="battery"), {"fmu": battery_fmu}),
        "cranking": (
            stages.StageOptions(
                stage="cranking", model=2, free=stages.CRANKING_FREE[2], outputs=("rpm",),
                battery=load(BUNDLED / "truth.json"),
            ),
            {"ssp": artifacts.ssp_path(2).resolve()},
        ),
    }  # fmt: skip
    for kind, (options, paths) in kinds.items():
        space = ParameterSpace.from_keys(options.free, stages.base_parameters(options, rec))
        residuals = stages.make_residuals(options, rec, space, paths)
        u = space.x0()
        residuals(u)  # instantiation and first run outside the timing
        t0 = time.process_time()
        for k in range(repetitions):
            residuals(u + 1e-6 * (k + 1))
        out[kind] = (time.process_time() - t0) / repetitions
    return out


def bundled_battery(out: Path, workers: list[int]) -> dict[str, Any]:
    """Part 1: the battery stage on the bundled campaign with each worker count."""
    result: dict[str, Any] = {"runs": {}}
    for n in workers:
        folder = fresh(out / f"bundled_battery_w{n}")
        wall, cpu = crank(
            "estimate", "battery", "--data", str(BUNDLED), "--out", str(folder), "--workers", str(n)
        )
        est = load_estimates(folder)
        times = per_record_times(est)
        result["runs"][n] = {
            "wall_s": wall,
            "cpu_s": cpu,
            "records": times,
            "max_record_s": max((t["wall_time_s"] for t in times), default=math.nan),
            "s_per_1000_samples": slope_per_1000(times),
        }
    if 1 in result["runs"] and 2 in result["runs"]:
        one, two = result["runs"][1], result["runs"][2]
        result["speedup_1_to_2"] = ratio(one["wall_s"], two["wall_s"])
        # the parallel overhead: CPU seconds of 2 workers per CPU second of 1 (ideal 1)
        result["cpu_ratio_2_to_1"] = ratio(two["cpu_s"], one["cpu_s"])
    return result


def campaign(out: Path, truth: Path, quick: bool) -> Path:
    folder = out / "truth_campaign"
    temps = "--temperatures=-20,20" if quick else "--temperatures=-20,0,20"
    per = "1" if quick else "3"
    crank(
        "campaign",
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
        ]
        for name, p in rec["parameters"].items()
    ]
    print(table(["parameter", "truth", "estimate", "std", "error [%]", "determined"], rows))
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
        "parameter) pairs"
    )
    fits = rec["heldout_fit_percent"]
    if fits:
        print(f"  held-out Fit: {min(fits):.1f} … {max(fits):.1f} % on {len(fits)} records")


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
    crank("estimate", "battery", "--data", str(data), "--out", str(folder))
    est = load_estimates(folder)
    return recovery(est, {})


def _parts(text: str) -> set[int]:
    parts = {int(x) for x in text.split(",") if x.strip()}
    if not parts or not parts <= {1, 2, 3, 4}:
        raise argparse.ArgumentTypeError(f"--parts: comma-separated from 1,2,3,4, got {text!r}")
    return parts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "estimation")
    p.add_argument("--quick", action="store_true", help="smoke run, not a measurement")
    p.add_argument(
        "--parts", type=_parts, default={1, 2, 3, 4}, help="parts to run (default 1,2,3,4)"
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
        results["bundled_battery"] = bundled_battery(out, [2] if args.quick else [1, 2])
    if parts & {2, 3}:
        log("part 2: battery stage on a campaign with known truth")
        data = campaign(out, truth_file(out), args.quick)
        truth = flat_truth(data)
        battery = fresh(out / "truth_battery")
        crank("estimate", "battery", "--data", str(data), "--out", str(battery), "--workers", "2")
        results["truth_battery"] = recovery(load_estimates(battery), truth)
    if 3 in parts:
        log("part 3: Model 2 cranking stage on the known-truth campaign")
        files = [data / f"crank_{t:+g}C_{k:02d}.csv" for t in CRANKING_TEMPERATURES for k in (1, 2)]
        folder = fresh(out / "truth_cranking")
        wall, cpu = crank(
            "estimate", "cranking", "--model", "2", "--data", *map(str, files),
            "--battery", str(battery / "parameters.json"), "--out", str(folder), "--workers", "2",
        )  # fmt: skip
        est = load_estimates(folder)
        results["truth_cranking"] = {
            **recovery(est, truth),
            "wall_s": wall,
            "cpu_s": cpu,
            "records": per_record_times(est),
        }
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
            print(
                f"  speed-up 1 -> 2 workers: {s:.2f}x (target {TARGET_SPEEDUP}x: "
                f"{ratio(s, TARGET_SPEEDUP):.2f} of it); CPU seconds 2 workers / 1 worker: "
                f"{bundled['cpu_ratio_2_to_1']:.2f}"
            )
    if "truth_battery" in results:
        print_recovery("Battery stage, known truth", results["truth_battery"])
    if "truth_cranking" in results:
        c = results["truth_cranking"]
        print_recovery("Model 2 cranking stage, known truth", c)
        slowest = max((t["wall_time_s"] for t in c["records"]), default=math.nan)
        free_core = _free_core_s(c["records"], cps["cranking"])
        print(
            f"  slowest record {slowest:.1f} s wall, {free_core:.1f} s on a free core (target "
            f"{TARGET_CRANKING_S:.0f} s incl. the global phase: ratio "
            f"{ratio(free_core, TARGET_CRANKING_S):.2f}); command {c['wall_s']:.1f} s wall, "
            f"{c['cpu_s']:.1f} s CPU"
        )
        print(f"  undetermined: {', '.join(c['undetermined']) or 'none'}")
    pybamm = results.get("pybamm")
    if pybamm and "skipped" in pybamm:
        print(f"\nPyBaMM part skipped: {pybamm['skipped']}")
    elif pybamm:
        fits = pybamm["heldout_fit_percent"]
        print(f"\nPyBaMM lead-acid records: held-out U_b Fit {min(fits):.1f} … {max(fits):.1f} %")
    print(f"\n{load_note(machine)}")


if __name__ == "__main__":
    sys.exit(main())
