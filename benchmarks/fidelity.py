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
* **diagnosis** — ``crank diagnose`` (``diagnosis.pipeline.diagnose``, as the CLI runs it) on
  records the calibration's model did not make, with known battery condition.  (a) The cross
  part's calibrations (its ``fit_model<N>_on_<campaign>`` folders, their ``estimates.json``
  giving the σ and the joint fit's correlations) on a small fleet (``CROSS_FLEET``: six
  batteries at 0 °C and below) made by the *records'* test cell — Model 1's engine and
  starter, Model 2's, Model 2's with compression spread (``benchmarks/diagnosis.py``'s
  ``diagnose_entry``) — each mismatched calibration and the matched one as control; the
  start/no-start truth is that test cell's own start.  (b) A fleet with PyBaMM's battery in
  the loop at 0 °C and below (``PYBAMM_DIAGNOSIS``, ``crank campaign --battery pybamm``),
  diagnosed with the battery stage's result on the pybamm part's campaign as the new battery
  and that campaign's true engine and starter; the truth is PyBaMM's own SOC and a direct
  in-loop PyBaMM start at each forecast temperature.  (c) ``--diagnosis pybamm_no_start``: a
  fleet of the same kind with true no-starts (``PYBAMM_NO_START``: 0 to −25 °C, PyBaMM SOC
  0.75 to 0.25, forecast at −25 and −30 °C), diagnosed as (b) but with PyBaMM's own cold-capacity
  law: the new battery carries the K_t table of PyBaMM's capacity test
  (``testcell.pybamm_capacity`` → ``crank estimate capacity --battery``).  Reported: SOC_0 and
  R_00-ratio error, the share of truths inside the reported interval, forecast agreement
  (per class of the truth: true starts, true no-starts), and the coverage with and without
  the σ terms that stand for the calibration's and the model's error.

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
from benchlib import (
    DEFAULT_OUT,
    REPO,
    jsonl_rows,
    load_note,
    log,
    machine_info,
    pyplot,
    script_module,
    table,
    write_json,
)

# benchmarks/estimation.py would shadow the package of that name: drop this folder from the
# path again (as benchmarks/diagnosis.py does) and import the package's readers now.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(REPO))
from cranking.systems import system  # noqa: E402
from diagnosis.calibration import load_calibration  # noqa: E402
from diagnosis.condition import prepare_record  # noqa: E402
from diagnosis.pipeline import diagnose  # noqa: E402
from estimation import load_record  # noqa: E402
from estimation.execution import executor  # noqa: E402
from estimation.outputs import OutputError, load_estimates, load_signals, signals_path  # noqa: E402
from fmus.parameters import load as load_parameters  # noqa: E402
from fmus.parameters import save as save_parameters  # noqa: E402
from testcell.campaign import (  # noqa: E402
    CampaignOptions,
    make_record,
    record_name,
    truth_parameters,
)
from testcell.cell import CellSettings  # noqa: E402
from testcell.pybamm_capacity import capacity_test, write_csv  # noqa: E402

bench_diagnosis = script_module("diagnosis")
"""benchmarks/diagnosis.py: its fleet records, diagnosis and forecast truth are reused."""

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


def _truth_file(campaign: Path, out: Path, kind: str = "battery") -> Path:
    """The campaign's true battery (``kind`` "battery": a battery-stage parameter file) or
    true engine and starter ("calibration": a cranking-stage parameters.json without an
    estimates.json beside it, so a diagnosis takes it as exact) as a parameter file."""
    truth = json.loads((campaign / "truth.json").read_text())
    if kind == "battery":
        sections = ["Battery"]
    else:
        sections = [k for k in truth if k.startswith(("Engine", "StarterMotor"))]
    path = out / f"{kind}_truth_{campaign.name}.json"
    doc = {"_comment": f"true {kind} of {campaign}", **{k: truth[k] for k in sections}}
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
            "--battery", str(_truth_file(data, out)), "--out", str(folder), "--no-report",
        )  # fmt: skip
        results[f"model{fit_model}_on_{data_name}"] = {
            "wall_s": wall,
            "stage": stage_summary(folder, "rpm"),
        }
    return results


CROSS_FLEET = (
    ("new", 1.0, 0.0, 0.9),
    ("R×1.5", 1.5, 0.0, 0.6),
    ("new", 1.0, -10.0, 0.7),
    ("R×2.0", 2.0, -10.0, 0.6),
    ("new", 1.0, -20.0, 0.5),
    ("R×1.5", 1.5, -20.0, 0.8),
)
"""(battery, R_00 ratio, record temperature [°C], SOC_0) of the diagnosis part's fleet: new
and worn batteries at 0 °C and below, part-charged (C_0 as new: one crank cannot see its
fade); the R × 2.0 at −10 °C is one of benchmarks/diagnosis.py's borderline batteries."""

CROSS_DIAGNOSES = (("model1", 2), ("model1", 1), ("model2", 1), ("model2", 2), ("model2_spread", 2))
"""(campaign whose test cell makes the records, model of the calibration): each mismatched
calibration of the cross part, then the matched one as its control; the spread engine's
control is the uniform engine's matched case (the same batteries and seeds)."""

PYBAMM_DIAGNOSIS = [
    "--battery", "pybamm", "--temperatures=0,-10,-20", "--max-per-temperature", "3",
    "--drain", "80", "--sample-rate", "1000", "--seed", "21",
]  # fmt: skip
"""The in-loop PyBaMM fleet the diagnosis is judged on: at 0/−10/−20 °C three starts each
from PyBaMM SOC 1.0, 0.74, 0.47 (80 A·h drained between starts), another seed than the
pybamm part's estimation campaign (seed 20, SOC 1.0/0.80/0.61)."""

DIAGNOSIS_SENSORS = ("speed", "speed+voltage")
PYBAMM_CELL = CellSettings(sample_rate=1000.0, battery="pybamm")


def _record_cell(campaign: str) -> CellSettings:
    """The test cell of a cross campaign (``CAMPAIGNS``): its model, and the spread engine."""
    argv = CAMPAIGNS[campaign]
    spread = () if "spread" not in campaign else tuple(float(x) for x in SPREAD.split(","))
    return CellSettings(model=int(argv[1]), sample_rate=1000.0, compression_spread=spread)


def _cross_fleet() -> list[dict]:
    return [
        bench_diagnosis._entry(label, r, 1.0, T, soc, 400 + j, "cross")
        for j, (label, r, T, soc) in enumerate(CROSS_FLEET)
    ]


def _without(row: dict, name: str, source: str) -> float:
    """σ of ``name`` without the budget term ``source`` (the terms add as variances)."""
    std, part = row["estimates"][name]["std"], row["budget"][source][name]
    return math.sqrt(max(std * std - part * part, 0.0))


def _inside(rows: list[dict], names: tuple[str, ...], sigma=None, key: str = "") -> float:
    """Share of (record, quantity) truths inside the reported interval_2sigma (``key``
    "without_model_error": the interval the diagnosis reports it would have had without the
    model-error term, where that term widened it), or inside value ± 2·``sigma(row, name)``."""
    hits = []
    for r in rows:
        for n in names:
            e = r["estimates"][n]
            if e["value"] is None or not math.isfinite(r[n]):
                continue
            if sigma is None:
                lo, hi = (e.get(key) or e)["interval_2sigma"]
                hits.append(lo <= r[n] <= hi)
            else:
                hits.append(abs(e["value"] - r[n]) <= 2.0 * sigma(r, n))
    return float(np.mean(hits)) if hits else math.nan


def _coverage(rows: list[dict], names: tuple[str, ...]) -> dict[str, float]:
    """Coverage with the whole budget and without the σ terms of the errors the records'
    foreign model brings: the calibration's σ, and all but the noise."""
    return {
        "reported_interval": _inside(rows, names),
        "without_model_error_term": _inside(rows, names, key="without_model_error"),
        "value_pm_2std": _inside(rows, names, lambda r, n: r["estimates"][n]["std"]),
        "without_calibration_term": _inside(
            rows, names, lambda r, n: _without(r, n, "calibration")
        ),
        "noise_term_only": _inside(rows, names, lambda r, n: r["estimates"][n]["std_noise"]),
    }


def _soc_figures(rows: list[dict]) -> dict[str, Any]:
    err = np.array([r["estimates"]["SOC_0"]["value"] - r["SOC_0"] for r in rows])
    return {
        "records": len(rows),
        "soc_within_0.1": float(np.mean(np.abs(err) <= 0.1)),
        "soc_error_mean": float(np.mean(err)),
        "soc_abs_error_median": float(np.median(np.abs(err))),
        "soc_abs_error_max": float(np.max(np.abs(err))),
        "soc_std_median": float(np.median([r["estimates"]["SOC_0"]["std"] for r in rows])),
        "fit_rpm_median": float(np.median([r["fit_rpm"] for r in rows])),
        **bench_diagnosis.forecast_and_cost(rows),
    }


def _run_rows(checkpoint: Path, todo: list[tuple[tuple, Any]], workers: int) -> dict:
    """Rows of the diagnosis part by key: those in the JSON-lines ``checkpoint``, then each
    ``(key, make_row(ex))`` of ``todo`` not yet there (written as it is made: resumable)."""
    done = {tuple(r["key"]): r for r in jsonl_rows(checkpoint)}
    todo = [(k, make) for k, make in todo if k not in done]
    log(f"diagnosis part: {len(done)} rows in {checkpoint}, {len(todo)} to go")
    with executor(workers) as ex, checkpoint.open("a") as fh:
        for i, (key, make) in enumerate(todo, 1):
            row = {**make(ex), "key": list(key)}
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            done[key] = row
            soc = row["estimates"]["SOC_0"]
            log(
                f"[{i}/{len(todo)}] {' '.join(map(str, key))}: SOC {soc['value']:.3f} ± "
                f"{soc['std']:.3f} (true {row['SOC_0']:.3f}), {row['wall_s']:.0f} s"
            )
    return done


def _needs(*paths: Path, part: str) -> None:
    """Stop in one line when the diagnosis part's inputs, another part's outputs, are missing."""
    for path in paths:
        if not path.exists():
            raise SystemExit(f"fidelity: --parts diagnosis needs {path}: run --parts {part} first")


def cross_diagnosis(out: Path, samples: int, workers: int) -> dict[str, Any]:
    """(a) of the diagnosis part: the cross part's calibrations on the other model's records."""
    fleet, todo, cases = _cross_fleet(), [], {}
    for campaign, model in CROSS_DIAGNOSES:
        folder = out / f"fit_model{model}_on_{campaign}"
        _needs(folder / "parameters.json", out / campaign / "truth.json", part="cross --matched")
        cal = load_calibration(folder / "parameters.json", _truth_file(out / campaign, out), model)
        case = f"Model {model} calibration on {campaign}'s records"
        cases[case] = {
            "calibration": str(folder),
            "records_made_by": campaign,
            "calibration_correlations": cal.uncertainty.correlation is not None,
            "calibration_sigmas": len(cal.uncertainty.sigma),
        }
        cell = _record_cell(campaign)
        for e in fleet:
            todo.append(
                (
                    (case, e["id"]),
                    lambda ex, e=e, cal=cal, cell=cell: bench_diagnosis.diagnose_entry(
                        e, "speed", samples, cal, ex, cell
                    ),
                )
            )
    done = _run_rows(out / "diagnosis_cross.jsonl", todo, workers)
    for case, info in cases.items():
        rows = [done[(case, e["id"])] for e in fleet if (case, e["id"]) in done]
        if rows:
            s = bench_diagnosis.summary_of(rows)
            info.update(
                summary=s,
                coverage=_coverage(rows, ("SOC_0",)),
                coverage_soc_and_r=_coverage(rows, ("SOC_0", "R_00_ratio")),
            )
            info["r_error_mean"] = float(
                np.mean([r["estimates"]["R_00_ratio"]["value"] / r["R_00_ratio"] - 1 for r in rows])
            )
            info.update(_soc_figures(rows))
        info["rows"] = rows
    return cases


def _pybamm_calibration(out: Path):
    """The battery stage's result on the pybamm part's campaign (``out/pybamm_fleet_battery``)
    as the new battery, with that campaign's true engine and starter."""
    stage = out / "pybamm_fleet_battery"
    _needs(stage / "parameters.json", out / "pybamm_fleet" / "truth.json", part="pybamm")
    cal = load_calibration(
        _truth_file(out / "pybamm_fleet", out, "calibration"), stage / "parameters.json", 2
    )
    return cal, load_estimates(stage)


def _pybamm_cases(
    data: Path, cal, checkpoint: Path, forecast_C: tuple[float, ...], samples: int, workers: int
) -> dict[str, Any]:
    """Each record at 0 °C and below of the in-loop PyBaMM campaign in ``data`` diagnosed with
    ``cal`` per sensor case (``DIAGNOSIS_SENSORS``), forecast at ``forecast_C``; the truth is
    PyBaMM's own SOC and a direct in-loop PyBaMM start at each forecast temperature."""
    n_cyl = cal.parameters[system(2).engine]["n_cyl"]
    truth = load_parameters(data / "truth.json")
    manifest = json.loads((data / "manifest.json").read_text())
    entries = [
        {
            "id": Path(m["file"]).stem,
            "file": m["file"],
            "temperature_C": m["temperature_C"],
            "SOC_0": m["SOC_start"],
            "R_00_ratio": math.nan,  # PyBaMM's battery has no R_00: no truth
            "outcome": m["outcome"],
        }
        for m in manifest["records"]
        if m["temperature_C"] <= 0.0
    ]

    def row(entry: dict, sensors: str, ex) -> dict:
        path = data / entry["file"]
        t0, c0 = time.perf_counter(), bench_diagnosis.cpu_seconds(ex)
        prep = prepare_record(load_record(path), path, None, sensors, None, n_cyl)
        d = diagnose(prep, cal, sensors, forecast_C, samples, ex)
        wall, cpu = time.perf_counter() - t0, bench_diagnosis.cpu_seconds(ex) - c0
        keep = (
            "value", "std", "std_noise", "interval_2sigma", "interval_method",
            "without_model_error",
        )  # fmt: skip
        return {
            **entry,
            "sensors": sensors,
            "estimates": {k: {kk: v.get(kk) for kk in keep} for k, v in d["estimates"].items()},
            "budget": {k: v["std"] for k, v in d["uncertainty"].items()},
            "fit_rpm": d["fit"]["rpm"]["fit_percent"],
            "fit_U_b": (d["fit"].get("U_b") or {}).get("fit_percent"),
            "warnings": d["warnings"],
            "forecast": bench_diagnosis.forecast_against_truth(
                d["forecast"], entry, truth, cal, ("mean_rpm_std",), cell=PYBAMM_CELL
            ),
            "wall_s": wall,
            "cpu_s": cpu,
        }

    todo = [
        ((sensors, e["id"]), lambda ex, e=e, sensors=sensors: row(e, sensors, ex))
        for sensors in DIAGNOSIS_SENSORS
        for e in entries
    ]
    done = _run_rows(checkpoint, todo, workers)
    cases = {}
    for sensors in DIAGNOSIS_SENSORS:
        rows = [done[(sensors, e["id"])] for e in entries if (sensors, e["id"]) in done]
        if rows:
            cases[sensors] = {
                **_soc_figures(rows),
                "coverage": _coverage(rows, ("SOC_0",)),
                "rows": rows,
            }
    return cases


def pybamm_diagnosis(out: Path, samples: int, workers: int) -> dict[str, Any]:
    """(b) of the diagnosis part: the in-loop PyBaMM fleet (``PYBAMM_DIAGNOSIS``) diagnosed
    with the battery stage's result on the pybamm part's campaign and that campaign's true
    engine and starter."""
    cal, stage_est = _pybamm_calibration(out)
    data = out / "pybamm_diagnosis"
    wall_campaign = crank("campaign", *PYBAMM_DIAGNOSIS, "--out", str(data))
    result = {
        "campaign": str(data),
        "campaign_wall_s": wall_campaign,
        "calibration": cal.sources,
        "battery_model_error": {
            k: v for k, v in (stage_est.get("model_error") or {}).items() if k != "records"
        },
    }
    result["cases"] = _pybamm_cases(
        data, cal, out / "diagnosis_pybamm.jsonl", bench_diagnosis.FORECAST_C, samples, workers
    )
    return result


PYBAMM_NO_START = (24, (0.0, -10.0, -20.0, -25.0), (0.75, 0.55, 0.35, 0.25))
"""(seed, record temperatures [°C], PyBaMM SOC) of the in-loop PyBaMM fleet with true
no-starts (issue 20, benchmarks/README.md round 14): every temperature from every SOC, each
record made as ``crank campaign --battery pybamm --sample-rate 1000`` makes one
(``testcell.campaign.make_record``) but started at its SOC, not drained down from full."""
NO_START_FORECAST_C = (-25.0, -30.0)
"""Forecast temperatures of that fleet: PyBaMM's string (isothermal, docs/foreign-battery.md)
starts the engine from SOC 0.15 at −20 and −25 °C; at −30 °C it fails below SOC ≈ 0.55."""


PYBAMM_FLEETS = {
    "pybamm": "PyBaMM in the loop",
    "pybamm_no_start": "PyBaMM in the loop, no-start fleet",
}
"""The diagnosis part's in-loop PyBaMM fleets (``--diagnosis``) and their titles."""


def make_no_start_fleet(folder: Path) -> float:
    """The records of ``PYBAMM_NO_START`` in ``folder`` (those listed in its manifest.json
    kept: resumable), with ``manifest.json`` and ``truth.json``; the wall time [s]."""
    seed, temperatures, socs = PYBAMM_NO_START
    folder.mkdir(parents=True, exist_ok=True)
    truth, _ = truth_parameters(2, None)
    save_parameters(truth, folder / "truth.json", "true parameters of the PyBaMM no-start fleet")
    options = CampaignOptions(cell=PYBAMM_CELL, seed=seed)
    path = folder / "manifest.json"
    records = json.loads(path.read_text())["records"] if path.is_file() else []
    have = {r["file"] for r in records}
    t0 = time.perf_counter()
    for T in temperatures:
        for lapse, soc in enumerate(socs, 1):
            if record_name(T, lapse) in have:
                continue
            log(f"fidelity: PyBaMM no-start fleet: {T:+g} °C, SOC {soc:g}")
            key = f"no-start {seed} {T:+g} {lapse}"
            entry = make_record(str(folder), options, truth, key, T, lapse, soc)
            if "file" not in entry:  # PyBaMM cannot make a cell at this SOC
                raise SystemExit(f"fidelity: {next(iter(entry.values()))}")
            records.append(entry)
            path.write_text(json.dumps({"records": records}, indent=1) + "\n")
    return time.perf_counter() - t0


def _capacity_tested_battery(out: Path) -> Path:
    """The pybamm part's battery stage result with the K_t table of PyBaMM's capacity test put
    in (``crank estimate capacity --battery``), its estimates.json beside it (made once)."""
    stage, folder = out / "pybamm_fleet_battery", out / "pybamm_fleet_battery_kt"
    battery = folder / "parameters.json"
    if not battery.is_file():
        fresh(folder).mkdir(parents=True)
        data = write_csv(capacity_test(), folder / "pybamm_capacity.csv")
        crank("estimate", "capacity", "--data", str(data), "--battery",
              str(stage / "parameters.json"), "--out", str(battery))  # fmt: skip
        shutil.copy(stage / "estimates.json", folder / "estimates.json")
    return battery


def pybamm_no_start_diagnosis(out: Path, samples: int, workers: int) -> dict[str, Any]:
    """(c) of the diagnosis part: ``PYBAMM_NO_START`` diagnosed as (b), forecast at
    ``NO_START_FORECAST_C``, with the capacity-tested new battery
    (``_capacity_tested_battery``); the forecast is judged per class of the truth."""
    _pybamm_calibration(out)  # the pybamm part's results are there
    cal = load_calibration(
        _truth_file(out / "pybamm_fleet", out, "calibration"), _capacity_tested_battery(out), 2
    )
    data = out / "pybamm_no_start"
    wall_campaign = make_no_start_fleet(data)
    result = {
        "campaign": str(data),
        "campaign_wall_s": wall_campaign,
        "calibration": cal.sources,
        "forecast_temperatures_C": NO_START_FORECAST_C,
    }
    result["cases"] = _pybamm_cases(
        data, cal, out / "diagnosis_pybamm_no_start_kt.jsonl", NO_START_FORECAST_C, samples, workers
    )
    return result


def print_diagnosis(results: dict[str, Any]) -> None:
    def line(name: str, c: dict) -> None:
        cov = c["coverage"]
        print(
            f"{name}: {c['records']} records; SOC error mean {c['soc_error_mean']:+.3f}, |…| "
            f"median {c['soc_abs_error_median']:.3f}, max {c['soc_abs_error_max']:.3f}, within "
            f"±0.1 {c['soc_within_0.1']:.0%}; median σ {c['soc_std_median']:.4f}; true SOC_0 "
            f"inside: reported interval {cov['reported_interval']:.0%} (without the model-"
            f"error term {cov['without_model_error_term']:.0%}), value ± 2σ "
            f"{cov['value_pm_2std']:.0%}, without the calibration term "
            f"{cov['without_calibration_term']:.0%}, noise term (with t_0) only "
            f"{cov['noise_term_only']:.0%}; forecast agrees {c['forecast_agreement']:.0%} of "
            f"{c['forecast_cases']} (true no-starts {c['true_no_starts_right']}/"
            f"{c['true_no_starts']} right, true starts {c['true_starts_right']}/"
            f"{c['forecast_cases'] - c['true_no_starts']}); rpm Fit median "
            f"{c['fit_rpm_median']:.1f} %; wall median {c['wall_s_median']:.0f} s, CPU "
            f"{c['cpu_s_median']:.0f} s"
        )

    def rows_table(rows: list[dict]) -> str:
        body = []
        for r in rows:
            s, q = r["estimates"]["SOC_0"], r["estimates"]["R_00_ratio"]
            fc = " ".join(
                f"{f['temperature_C']:+.0f}:{'S' if f['starts'] else 'n'}/"
                f"{'S' if f['true_starts'] else 'n'}"
                for f in r["forecast"]
            )
            body.append(
                [r["id"], f"{r['SOC_0']:.3f}", f"{s['value']:.3f} ± {s['std']:.3f}",
                 f"[{s['interval_2sigma'][0]:.3f}, {s['interval_2sigma'][1]:.3f}]",
                 f"{r['R_00_ratio']:.2f}", f"{q['value']:.3f} ± {q['std']:.3f}",
                 f"{r['fit_rpm']:.1f}", fc]
            )  # fmt: skip
        head = ["record", "SOC true", "SOC est ± σ", "interval", "R true", "R est ± σ",
                "rpm Fit", "start fc/true"]  # fmt: skip
        return table(head, body)

    for case, c in (results.get("cross") or {}).items():
        if c.get("rows"):
            print(f"\n## {case}\n\n{rows_table(c['rows'])}")
            line(case, c)
            both = c["coverage_soc_and_r"]
            print(
                f"  R_00 ratio: error mean {100 * c['r_error_mean']:+.1f} %, |…| median "
                f"{100 * c['summary']['r_rel_error_median']:.1f} %, max "
                f"{100 * c['summary']['r_rel_error_max']:.1f} %; SOC ±0.1 and R ±20 %: "
                f"{c['summary']['share_within_soc_0.1_and_r_20pct_cold']:.0%}; SOC_0 and R_00 "
                f"truths inside: reported {both['reported_interval']:.0%}, value ± 2σ "
                f"{both['value_pm_2std']:.0%}, without the calibration term "
                f"{both['without_calibration_term']:.0%}, noise term only "
                f"{both['noise_term_only']:.0%}"
            )
    for fleet, title in PYBAMM_FLEETS.items():
        for sensors, c in (results.get(fleet) or {}).get("cases", {}).items():
            print(f"\n## {title}, sensors {sensors}\n\n{rows_table(c['rows'])}")
            line(f"{title}, {sensors}", c)


def plot_diagnosis(results: dict[str, Any], path: Path) -> Path:
    """Estimated against true SOC_0 with the reported interval: per cross case, and the PyBaMM
    fleet per sensor case (the ±0.1 band shaded)."""
    plt = pyplot()
    panels = [(c, v["rows"]) for c, v in (results.get("cross") or {}).items() if v.get("rows")]
    panels += [
        (f"{title}, {s}", v["rows"])
        for fleet, title in PYBAMM_FLEETS.items()
        for s, v in ((results.get(fleet) or {}).get("cases") or {}).items()
    ]
    cols = 3
    nrows = max(1, math.ceil(len(panels) / cols))
    fig, axes = plt.subplots(
        nrows, cols, figsize=(5 * cols, 4.4 * nrows), squeeze=False, layout="constrained"
    )
    for ax, (title, rows) in zip(axes.flat, panels, strict=False):
        x = np.array([r["SOC_0"] for r in rows])
        y = np.array([r["estimates"]["SOC_0"]["value"] for r in rows])
        lo = np.array([r["estimates"]["SOC_0"]["interval_2sigma"][0] for r in rows])
        hi = np.array([r["estimates"]["SOC_0"]["interval_2sigma"][1] for r in rows])
        T = np.array([r["temperature_C"] for r in rows])
        ax.fill_between([0.3, 1.05], [0.2, 0.95], [0.4, 1.15], color="C2", alpha=0.12)
        ax.plot([0.3, 1.05], [0.3, 1.05], "k:", lw=1)
        ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="none", ecolor="0.5", zorder=2)
        sc = ax.scatter(x, y, c=T, cmap="coolwarm", vmin=-25, vmax=5, edgecolors="k", zorder=3)
        ax.set(xlabel="true SOC_0", ylabel="estimated SOC_0 (reported interval)", ylim=(0, 1.1))
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    if panels:
        fig.colorbar(sc, ax=axes, label="record temperature [°C]", shrink=0.6)
    fig.suptitle("crank diagnose on records its calibration's model did not make (green: ±0.1)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT / "fidelity")
    p.add_argument(
        "--parts",
        default="pybamm,cross",
        help="pybamm, script, cross and/or diagnosis (the last reads the pybamm part's "
        "battery stage and the cross part's --matched calibrations from --out)",
    )
    p.add_argument("--matched", action="store_true", help="cross: also the matched fits")
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="worker processes of the battery stage and the diagnosis",
    )
    p.add_argument(
        "--resume", action="store_true", help="keep the battery stages' folders (resume them)"
    )
    p.add_argument(
        "--samples",
        type=int,
        default=0,
        help="diagnosis: forecast draws per temperature (default 0: the run at the estimate "
        "decides start/no-start)",
    )
    p.add_argument(
        "--diagnosis",
        default="pybamm,cross",
        help="which diagnosis fleets of the diagnosis part: pybamm, pybamm_no_start and/or cross",
    )
    args = p.parse_args(argv)
    parts = {x.strip() for x in args.parts.split(",") if x.strip()}
    if not parts or not parts <= {"pybamm", "script", "cross", "diagnosis"}:
        p.error(f"--parts: pybamm, script, cross and/or diagnosis, got {args.parts!r}")
    fleets = {x.strip() for x in args.diagnosis.split(",") if x.strip()}
    if not fleets or not fleets <= {*PYBAMM_FLEETS, "cross"}:
        p.error(f"--diagnosis: pybamm, pybamm_no_start and/or cross, got {args.diagnosis!r}")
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
    if "diagnosis" in parts:
        results["diagnosis"] = {}
        if "pybamm" in fleets:
            results["diagnosis"]["pybamm"] = pybamm_diagnosis(args.out, args.samples, args.workers)
        if "pybamm_no_start" in fleets:
            results["diagnosis"]["pybamm_no_start"] = pybamm_no_start_diagnosis(
                args.out, args.samples, args.workers
            )
        if "cross" in fleets:
            results["diagnosis"]["cross"] = cross_diagnosis(args.out, args.samples, args.workers)
        print_diagnosis(results["diagnosis"])
        print("\n" + load_note(results["machine"]))
        log(f"wrote {plot_diagnosis(results['diagnosis'], args.out / 'diagnosis.png')}")
    name = "fidelity.json" if parts != {"diagnosis"} else "fidelity_diagnosis.json"
    write_json(args.out / name, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
