"""Estimation on data its own model did not make (issue 20, items 3 and 4): fits and held-out Fit.

Three parts, each through the real ``crank`` commands in subprocesses, read back from the
``estimates.json`` they write (``--out``, default ``out/benchmarks/fidelity``):

* **pybamm** — a small fleet with PyBaMM's lead-acid battery in the loop (``crank campaign
  --battery pybamm``: +25/0/−10/−20 °C, three starts each from PyBaMM SOC 1.0, 0.80, 0.61 —
  60 A·h drained between starts — at 1 kHz, seed 20; resumed if the folder holds it), then the
  package's battery stage on it (``crank estimate battery``, default options: ``--structure
  select``): per-record U_b Fit of the estimation records and the held-out U_b Fit at the
  chosen structure's final set, failures with their reason, the structures' comparison.
* **script** — the issue's 15 records: a campaign of the package's own model (+25/0/−20 °C,
  five starts each, 25 A·h drained between starts, 1 kHz, seed 1), its currents replayed
  through PyBaMM by ``scripts/pybamm_battery_data.py`` (PyBaMM at each record's temperature),
  then the battery stage on those records, reported as the pybamm part.
* **cross** — Model 1 and Model 2 campaigns with the same settings (+20/0/−20 °C, two starts
  each, 1 kHz, seed 5) and a Model 2 campaign whose engine has compression spread (``SPREAD``),
  then the cranking stage of the *other* model on each (``crank estimate cranking --model 2``
  on Model 1's records and the reverse; Model 2, uniform, on the spread engine's) with the true
  battery, and the matched fits beside them (``--matched``): held-out rpm Fit and the rpm bias
  (mean of measured − simulated rpm over the fit window).

Nothing here asserts a number; the figures go to stdout and ``fidelity.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import DEFAULT_OUT, REPO, log, machine_info, table, write_json

# benchmarks/estimation.py would shadow the package of that name: drop this folder from the
# path again (as benchmarks/diagnosis.py does) and import the package's readers now.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(REPO))
from estimation.outputs import OutputError, load_estimates, load_signals, signals_path  # noqa: E402

FLEET = [
    "--battery", "pybamm", "--temperatures=25,0,-10,-20", "--max-per-temperature", "3",
    "--drain", "60", "--sample-rate", "1000", "--seed", "20",
]  # fmt: skip
SCRIPT_SOURCE = [
    "--temperatures=25,0,-20", "--max-per-temperature", "5", "--drain", "25",
    "--sample-rate", "1000", "--seed", "1",
]  # fmt: skip
CROSS = [
    "--temperatures=20,0,-20", "--max-per-temperature", "2", "--drain", "60",
    "--sample-rate", "1000", "--seed", "5",
]  # fmt: skip


def crank(*args: str) -> float:
    """Run ``crank ARGS`` (its progress passes through to stderr); the wall time [s]."""
    log("$ crank " + " ".join(args))
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "crank", *args], cwd=REPO, stdout=subprocess.PIPE)
    if done.returncode != 0:
        raise SystemExit(f"fidelity: 'crank {' '.join(args)}' failed (exit {done.returncode})")
    return time.perf_counter() - t0


def fresh(path: Path) -> Path:
    shutil.rmtree(path, ignore_errors=True)
    return path


def _fit(record: dict[str, Any], output: str) -> float:
    fit = (record.get("fit") or {}).get(output) or {}
    value = fit.get("fit_percent")
    return math.nan if value is None else float(value)


def _bias(folder: Path, record: dict[str, Any], output: str) -> float:
    """Mean measured − simulated ``output`` over the record's fit window (signals/*.csv)."""
    try:
        s = load_signals(signals_path(folder, record["file"]))
    except OutputError:
        return math.nan
    measured, simulated = s.measured.get(output), s.simulated.get(output)
    if measured is None or simulated is None:
        return math.nan
    return float(np.mean(np.asarray(measured) - np.asarray(simulated)))


def stage_summary(folder: Path, output: str) -> dict[str, Any]:
    """Per-record Fit of a stage's records (role estimation or verification = held out) at the
    stage's final parameters, and the held-out rpm bias."""
    est = load_estimates(folder)
    rows = []
    for r in est["records"]:
        rows.append(
            {
                "file": Path(r["file"]).name,
                "role": r.get("role", "estimation"),
                "status": r.get("status"),
                "reason": r.get("reason") or r.get("error"),
                "fit_percent": _fit(r, output),
                "bias": _bias(folder, r, output) if output == "rpm" else math.nan,
            }
        )
    selection = est.get("structure_selection") or {}
    return {
        "records": rows,
        "parameters": est.get("final") or est.get("weighted"),
        "free": est["free"],
        "structure": selection.get("structure"),
        "candidates": selection.get("candidates"),
    }


def print_stage(title: str, s: dict[str, Any], output: str) -> None:
    print(f"\n{title}")
    for name, c in (s.get("candidates") or {}).items():
        chosen = " (chosen)" if name == s.get("structure") else ""
        print(
            f"  {name}{chosen}: AIC {c['aic']:.6g}, mean Fit {c['fit_mean']:.2f} %, held out "
            f"{c['held_out_fit_mean']:.2f} % (lowest {c['held_out_fit_min']:.2f} %), "
            f"battery empty: {c['battery_empty'] or 'none'}"
        )
    head = ["record", "role", "status", f"{output} Fit [%]", "bias [rpm]", "reason"]
    rows = [
        [r["file"], r["role"], r["status"], r["fit_percent"], r["bias"], r["reason"] or ""]
        for r in s["records"]
    ]
    print(table(head, rows, ".4g"))


def battery_stage(data: Path, folder: Path, workers: int, resume: bool) -> tuple[float, dict]:
    """``crank estimate battery`` on ``data`` into ``folder`` (kept with ``resume``, so that
    the stage resumes from its checkpoints): its wall time and ``stage_summary``."""
    if not resume:
        fresh(folder)
    wall = crank(
        "estimate", "battery", "--data", str(data), "--out", str(folder),
        "--workers", str(workers),
    )  # fmt: skip
    return wall, stage_summary(folder, "U_b")


def pybamm_part(out: Path, workers: int, resume: bool) -> dict[str, Any]:
    data = out / "pybamm_fleet"
    wall_campaign = crank("campaign", *FLEET, "--out", str(data))
    wall_fit, stage = battery_stage(data, out / "pybamm_fleet_battery", workers, resume)
    manifest = json.loads((data / "manifest.json").read_text())
    return {
        "campaign": str(data),
        "campaign_wall_s": wall_campaign,
        "battery": manifest["generation"]["pybamm"],
        "stage_wall_s": wall_fit,
        "stage": stage,
    }


def script_part(out: Path, workers: int, resume: bool) -> dict[str, Any]:
    source = out / "script_source"
    crank("campaign", *SCRIPT_SOURCE, "--out", str(source))
    data = out / "pybamm_script"
    if not (data / "manifest.json").is_file():
        log(f"$ python scripts/pybamm_battery_data.py --source {source} --out {data}")
        script = REPO / "scripts" / "pybamm_battery_data.py"
        done = subprocess.run(
            [sys.executable, str(script), "--source", str(source), "--out", str(data)]
        )
        if done.returncode != 0:
            raise SystemExit(f"fidelity: pybamm_battery_data.py failed (exit {done.returncode})")
    wall_fit, stage = battery_stage(data, out / "pybamm_script_battery", workers, resume)
    return {"records": str(data), "stage_wall_s": wall_fit, "stage": stage}


def _battery_file(campaign: Path, out: Path) -> Path:
    """The campaign's true battery as a battery-stage parameter file (Battery only)."""
    truth = json.loads((campaign / "truth.json").read_text())
    path = out / f"battery_truth_{campaign.name}.json"
    doc = {"_comment": f"true battery of {campaign}", "Battery": truth["Battery"]}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


SPREAD = "0.03,-0.02,0,0.01,-0.02"
"""Per-cylinder compression-ratio deviations of the spread engine (E2)."""

CAMPAIGNS = {
    "model1": ["--model", "1"],
    "model2": ["--model", "2"],
    "model2_spread": ["--model", "2", f"--compression-spread={SPREAD}"],
}
FITS = [(2, "model1"), (1, "model2"), (2, "model2_spread")]
MATCHED = [(1, "model1"), (2, "model2")]


def cross_part(out: Path, matched: bool) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for name, argv in CAMPAIGNS.items():
        crank("campaign", *argv, *CROSS, "--out", str(out / name))
    for fit_model, data_name in FITS + (MATCHED if matched else []):
        data = out / data_name
        folder = fresh(out / f"fit_model{fit_model}_on_{data_name}")
        wall = crank(
            "estimate", "cranking", "--model", str(fit_model), "--data", str(data),
            "--battery", str(_battery_file(data, out)), "--out", str(folder), "--no-report",
        )  # fmt: skip
        results[f"model{fit_model}_on_{data_name}"] = {
            "wall_s": wall,
            "stage": stage_summary(folder, "rpm"),
        }
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "fidelity")
    p.add_argument("--parts", default="pybamm,cross", help="pybamm, script and/or cross")
    p.add_argument("--matched", action="store_true", help="cross: also the matched fits")
    p.add_argument("--workers", type=int, default=2, help="battery stage worker processes")
    p.add_argument(
        "--resume", action="store_true", help="keep the battery stages' folders (resume them)"
    )
    args = p.parse_args(argv)
    parts = {x.strip() for x in args.parts.split(",") if x.strip()}
    if not parts or not parts <= {"pybamm", "script", "cross"}:
        p.error(f"--parts: pybamm, script and/or cross, got {args.parts!r}")
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"machine": machine_info()}
    if "pybamm" in parts:
        results["pybamm"] = pybamm_part(args.out, args.workers, args.resume)
        print_stage("PyBaMM in the loop, battery stage", results["pybamm"]["stage"], "U_b")
    if "script" in parts:
        results["script"] = script_part(args.out, args.workers, args.resume)
        print_stage(
            "PyBaMM records of scripts/pybamm_battery_data.py, battery stage",
            results["script"]["stage"],
            "U_b",
        )
    if "cross" in parts:
        results["cross"] = cross_part(args.out, args.matched)
        for name, r in results["cross"].items():
            print_stage(f"cranking stage {name}", r["stage"], "rpm")
    write_json(args.out / "fidelity.json", results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
