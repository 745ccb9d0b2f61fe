"""Virtual fleet check of ``crank diagnose`` (issue #12): batteries of known condition.

    .venv/bin/python benchmarks/diagnosis.py [--quick] [--out out/benchmarks] [--samples N]

The fleet: four battery conditions — new, R_00 × 1.5, C_0 × 0.7, both — each cranked at three
of the temperatures +10, 0, −10, −20 and −25 °C (rotating, so that every temperature occurs
two or three times; 12 records, 9 of them at 0 °C and below) and at each of the SOC levels
0.9, 0.7 and 0.5.  Records come from the virtual test cell
(``testcell.cell.make_cranking``: the monolithic reference ODE, 1 kHz, sensor noise, offsets and
quantisation), i.e. not from the co-simulation the diagnosis fits with.  The calibration is
perfect (engine and starter at their true values; the new battery is the physical default), so
what is measured is the diagnosis itself, not the calibration's error.

Each record is diagnosed per sensor case (speed only; speed + voltage) exactly as the CLI does
(``diagnosis.pipeline.diagnose``: start grid, least squares through the co-simulation, the C_0
verdict, HAC covariance, forecast at −20 and −25 °C with ``--samples`` draws, 2 workers).  The
"truth" of the forecast is the same start attempt on the monolithic reference with the *true*
battery, from the same charge.

Printed per sensor case and temperature: SOC error, R_00-ratio error, share of truths inside
±2σ, the C_0 verdict, forecast agreement, wall time per diagnosis; then the acceptance items.
Writes ``diagnosis_fleet.jsonl`` (one line per diagnosis: the checkpoint — a rerun skips what
is there), ``diagnosis.json`` and ``diagnosis.png`` into --out.  ``--quick`` (two records,
speed + voltage only, 4 draws) is a smoke run, not a measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import DEFAULT_OUT, load_note, log, machine_info, pyplot, table, write_json

# This file is called diagnosis.py, like the package it measures: drop its folder from the
# path again so that ``import diagnosis`` finds the package, not this script.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

CONDITIONS = (
    ("new", 1.0, 1.0),
    ("R×1.5", 1.5, 1.0),
    ("C×0.7", 1.0, 0.7),
    ("R×1.5 C×0.7", 1.5, 0.7),
)
TEMPERATURES_C = (10.0, 0.0, -10.0, -20.0, -25.0)
SOC_LEVELS = (0.9, 0.7, 0.5)
SENSOR_CASES = ("speed", "speed+voltage")
FORECAST_C = (-20.0, -25.0)


def fleet(quick: bool) -> list[dict]:
    """The fleet's records: each condition at three temperatures and three SOC levels, the
    temperatures rotating so that all five occur (module docstring)."""
    out = []
    for i, (label, r, c) in enumerate(CONDITIONS):
        for k in range(3):
            T = TEMPERATURES_C[(3 * i + k) % len(TEMPERATURES_C)]
            out.append(
                {
                    "id": f"{label.replace('×', 'x').replace(' ', '_')}_{T:+.0f}C",
                    "condition": label,
                    "R_00_ratio": r,
                    "C_0_ratio": c,
                    "temperature_C": T,
                    "SOC_0": SOC_LEVELS[(i + k) % len(SOC_LEVELS)],
                    "seed": 100 + 10 * i + k,
                }
            )
    if quick:
        return [out[2], out[4]]
    return out


def true_battery(entry: dict, new: dict) -> dict:
    return {
        "Battery": {
            "R_00": entry["R_00_ratio"] * new["R_00"],
            "C_0": entry["C_0_ratio"] * new["C_0"],
        }
    }


def fleet_record(entry: dict, cal):
    """The test cell's record of ``entry`` (monolithic reference, 1 kHz, sensor noise)."""
    from diagnosis.condition import prepare_record
    from testcell.cell import CellSettings, make_cranking

    made = make_cranking(
        CellSettings(sample_rate=1000.0),
        true_battery(entry, cal.new_battery),
        entry["temperature_C"],
        entry["SOC_0"],
        np.random.default_rng(entry["seed"]),
    )
    return made, prepare_record(made.record, Path(f"{entry['id']}.csv"))


def diagnose_entry(entry: dict, sensors: str, samples: int, cal, ex) -> dict:
    from diagnosis.forecast import simulate_start, soc_when_cooled
    from diagnosis.pipeline import diagnose

    truth = true_battery(entry, cal.new_battery)
    made, prep = fleet_record(entry, cal)
    t0 = time.perf_counter()
    d = diagnose(prep, cal, sensors, FORECAST_C, samples, ex)
    wall = time.perf_counter() - t0
    forecast = []
    for f in d["forecast"]:
        soc = soc_when_cooled(
            entry["SOC_0"], entry["temperature_C"], f["temperature_C"], cal.new_battery
        )
        ref = simulate_start(2, truth, f["temperature_C"], soc, simulator="reference")
        forecast.append(
            {
                "temperature_C": f["temperature_C"],
                "starts": f["starts"],
                "p_start": f["p_start"],
                "mean_rpm": f["mean_rpm"],
                "mean_rpm_std": f["mean_rpm_std"],
                "true_starts": ref.starts,
                "true_outcome": ref.outcome,
                "true_mean_rpm": ref.mean_rpm,
            }
        )
    est = d["estimates"]
    return {
        **entry,
        "sensors": sensors,
        "outcome": made.outcome,
        "estimates": {
            k: {kk: v.get(kk) for kk in ("value", "std", "identifiable", "std_white_residuals")}
            for k, v in est.items()
        },
        "capacity_rel_std": est["C_0_ratio"]["verdict"]["rel_std"],
        "fit_rpm": d["fit"]["rpm"]["fit_percent"],
        "simulations": d["optimiser"]["simulations"],
        "forecast": forecast,
        "wall_s": wall,
        "wall_fit_s": d["wall_time_s"]["fit"],
    }


def _err(row: dict, name: str, truth_key: str) -> tuple[float, float | None]:
    e = row["estimates"][name]
    if e["value"] is None:
        return np.nan, None
    return e["value"] - row[truth_key], e["std"]


def summarise(rows: list[dict]) -> dict:
    """Per sensor case: the acceptance numbers."""
    out = {}
    for sensors in SENSOR_CASES:
        sel = [r for r in rows if r["sensors"] == sensors]
        if not sel:
            continue
        cold = [r for r in sel if r["temperature_C"] <= 0.0]
        soc_err = np.array([_err(r, "SOC_0", "SOC_0")[0] for r in sel])
        r_err = np.array([_err(r, "R_00_ratio", "R_00_ratio")[0] / r["R_00_ratio"] for r in sel])

        def within(rs):
            ok = [
                abs(_err(r, "SOC_0", "SOC_0")[0]) <= 0.1
                and abs(_err(r, "R_00_ratio", "R_00_ratio")[0] / r["R_00_ratio"]) <= 0.2
                for r in rs
            ]
            return float(np.mean(ok)) if ok else np.nan

        inside = []
        for r in sel:
            for name in ("SOC_0", "R_00_ratio"):
                e, s = _err(r, name, name)
                if s is not None:
                    inside.append(abs(e) <= 2 * s)
        agree = [f["starts"] == f["true_starts"] for r in sel for f in r["forecast"]]
        out[sensors] = {
            "records": len(sel),
            "records_cold": len(cold),
            "share_within_soc_0.1_and_r_20pct_cold": within(cold),
            "share_within_all": within(sel),
            "soc_abs_error_median": float(np.nanmedian(np.abs(soc_err))),
            "soc_abs_error_max": float(np.nanmax(np.abs(soc_err))),
            "r_rel_error_median": float(np.nanmedian(np.abs(r_err))),
            "r_rel_error_max": float(np.nanmax(np.abs(r_err))),
            "soc_std_median": float(np.median([r["estimates"]["SOC_0"]["std"] for r in sel])),
            "r_std_median": float(np.median([r["estimates"]["R_00_ratio"]["std"] for r in sel])),
            "share_inside_2sigma": float(np.mean(inside)) if inside else np.nan,
            "c0_reported": int(sum(r["estimates"]["C_0_ratio"]["identifiable"] for r in sel)),
            "forecast_agreement": float(np.mean(agree)) if agree else np.nan,
            "forecast_cases": len(agree),
            "true_no_starts": int(sum(not f["true_starts"] for r in sel for f in r["forecast"])),
            "wall_s_median": float(np.median([r["wall_s"] for r in sel])),
            "wall_s_max": float(np.max([r["wall_s"] for r in sel])),
        }
    return out


def _yes(starts: bool) -> str:
    return "S" if starts else "n"


def print_tables(rows: list[dict], summary: dict) -> None:
    for sensors in SENSOR_CASES:
        sel = [r for r in rows if r["sensors"] == sensors]
        if not sel:
            continue
        print(f"\n## sensors: {sensors}\n")
        body = []
        for r in sorted(sel, key=lambda r: (-r["temperature_C"], r["condition"])):
            s, r_ = r["estimates"]["SOC_0"], r["estimates"]["R_00_ratio"]
            fc = " ".join(
                f"{f['temperature_C']:+.0f}:{_yes(f['starts'])}/{_yes(f['true_starts'])}"
                for f in r["forecast"]
            )
            body.append(
                [
                    f"{r['temperature_C']:+.0f}",
                    r["condition"],
                    f"{r['SOC_0']:.2f}",
                    f"{s['value']:.3f} ± {s['std']:.3f}",
                    f"{r['R_00_ratio']:.2f}",
                    f"{r_['value']:.3f} ± {r_['std']:.3f}",
                    "yes" if r["estimates"]["C_0_ratio"]["identifiable"] else "no",
                    fc,
                    f"{r['wall_s']:.0f}",
                ]
            )
        print(
            table(
                [
                    "T °C",
                    "battery",
                    "SOC true",
                    "SOC est ± σ",
                    "R true",
                    "R ratio est ± σ",
                    "C_0 rep.",
                    "start fc/true",
                    "wall s",
                ],
                body,
            )
        )
        s = summary[sensors]
        print(
            f"\n{sensors}: {s['share_within_soc_0.1_and_r_20pct_cold']:.0%} of {s['records_cold']} "
            f"records at ≤ 0 °C within SOC ±0.1 and R_00 ±20 % (all: {s['share_within_all']:.0%}); "
            f"|SOC error| median {s['soc_abs_error_median']:.3f}, "
            f"max {s['soc_abs_error_max']:.3f}; |R error| median "
            f"{100 * s['r_rel_error_median']:.1f} %, max {100 * s['r_rel_error_max']:.1f} %; "
            f"median σ: SOC {s['soc_std_median']:.4f}, R {s['r_std_median']:.4f}; "
            f"truth inside ±2σ {s['share_inside_2sigma']:.0%}; C_0 reported {s['c0_reported']}×; "
            f"forecast agrees {s['forecast_agreement']:.0%} of {s['forecast_cases']} "
            f"({s['true_no_starts']} true no-starts); wall median {s['wall_s_median']:.0f} s, "
            f"max {s['wall_s_max']:.0f} s"
        )


def plot(rows: list[dict], path: Path) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for k, sensors in enumerate(SENSOR_CASES):
        sel = [r for r in rows if r["sensors"] == sensors]
        for ax, name in zip(axes[:, k], ("SOC_0", "R_00_ratio"), strict=True):
            if not sel:
                continue
            x = np.array([r[name] for r in sel])
            y = np.array([r["estimates"][name]["value"] for r in sel])
            e = np.array([2 * r["estimates"][name]["std"] for r in sel])
            T = np.array([r["temperature_C"] for r in sel])
            jitter = (np.argsort(np.argsort(T)) / len(T) - 0.5) * (
                0.04 if name == "SOC_0" else 0.08
            )
            sc = ax.scatter(x + jitter, y, c=T, cmap="coolwarm", zorder=3)
            ax.errorbar(x + jitter, y, yerr=e, fmt="none", ecolor="0.5", zorder=2)
            lo, hi = (0.4, 1.0) if name == "SOC_0" else (0.8, 1.8)
            ax.plot([lo, hi], [lo, hi], "k:", lw=1)
            band = 0.1 if name == "SOC_0" else None
            if band:
                ax.fill_between(
                    [lo, hi], [lo - band, hi - band], [lo + band, hi + band], color="C2", alpha=0.1
                )
            else:
                ax.fill_between(
                    [lo, hi], [0.8 * lo, 0.8 * hi], [1.2 * lo, 1.2 * hi], color="C2", alpha=0.1
                )
            ax.set(
                xlabel=f"true {name}",
                ylabel=f"estimated {name} (±2σ)",
                title=f"{name}, sensors: {sensors}",
            )
            ax.grid(alpha=0.3)
            fig.colorbar(sc, ax=ax, label="record temperature [°C]")
    fig.suptitle("Virtual fleet: estimated vs true battery condition (green: acceptance band)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def timed_diagnosis(cal, ex_workers: int, samples: int) -> dict:
    """One full diagnosis with the CLI's defaults, timed (fleet record ``R×1.5`` at −25 °C)."""
    from diagnosis.pipeline import diagnose
    from estimation.execution import executor

    entry = fleet(False)[4]
    _, prep = fleet_record(entry, cal)
    t0 = time.perf_counter()
    with executor(ex_workers) as ex:  # the pool's start-up is part of a diagnosis
        d = diagnose(prep, cal, "speed", FORECAST_C, samples, ex)
    return {
        "record": entry["id"],
        "samples": samples,
        "wall_s": time.perf_counter() - t0,
        "fit_s": d["wall_time_s"]["fit"],
        "simulations": d["optimiser"]["simulations"],
        "load_average_after": list(os.getloadavg()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument(
        "--samples",
        type=int,
        default=0,
        help="forecast draws per temperature in the fleet (default 0: the run at the estimate "
        "decides start/no-start; the timed diagnosis uses the CLI's default 16)",
    )
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    from crank.systems import full_parameters
    from diagnosis.calibration import Calibration
    from estimation.execution import executor

    machine = machine_info()
    args.out.mkdir(parents=True, exist_ok=True)
    checkpoint = args.out / (
        "diagnosis_fleet_quick.jsonl" if args.quick else "diagnosis_fleet.jsonl"
    )
    done = {}
    if checkpoint.exists():
        for line in checkpoint.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a kill
            done[(row["id"], row["sensors"])] = row
    cal = Calibration(
        2, full_parameters(2), {"engine": "truth", "starter": "truth", "new_battery": "defaults"}
    )
    entries = fleet(args.quick)
    cases = ("speed+voltage",) if args.quick else SENSOR_CASES
    samples = 4 if args.quick else args.samples
    todo = [(e, s) for e in entries for s in cases if (e["id"], s) not in done]
    log(
        f"diagnosis fleet: {len(entries)} records × {len(cases)} sensor cases, {len(done)} done, "
        f"{len(todo)} to go"
    )
    with executor(args.workers) as ex, checkpoint.open("a") as fh:
        for k, (entry, sensors) in enumerate(todo, 1):
            t0 = time.perf_counter()
            row = diagnose_entry(entry, sensors, samples, cal, ex)
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            done[(entry["id"], sensors)] = row
            log(
                f"[{k}/{len(todo)}] {entry['id']} {sensors}: "
                f"SOC {row['estimates']['SOC_0']['value']:.3f} (true {entry['SOC_0']}), "
                f"R {row['estimates']['R_00_ratio']['value']:.3f} "
                f"(true {entry['R_00_ratio']}), {time.perf_counter() - t0:.0f} s"
            )
    rows = [done[(e["id"], s)] for s in cases for e in entries if (e["id"], s) in done]
    timing = timed_diagnosis(cal, ex_workers=args.workers, samples=4 if args.quick else 16)
    summary = summarise(rows)
    print_tables(rows, summary)
    print("\n" + load_note(machine))
    print(
        f"one diagnosis as `crank diagnose` runs it (speed only, forecast at -20/-25 °C with "
        f"{timing['samples']} draws, {args.workers} workers): {timing['wall_s']:.1f} s "
        f"(fit {timing['fit_s']:.1f} s), {timing['simulations']} fit simulations"
    )
    data = {"machine": machine, "summary": summary, "timing": timing, "rows": rows}
    write_json(args.out / "diagnosis.json", data)
    png = plot(rows, args.out / "diagnosis.png")
    log(f"wrote {checkpoint}, {args.out / 'diagnosis.json'}, {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
