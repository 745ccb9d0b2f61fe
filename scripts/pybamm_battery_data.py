"""Battery voltage records from PyBaMM's lead-acid model, driven by campaign cranking currents.

MODEL.md §5: an independent *model* (not a measurement, and no part of this project) as a second
source of battery data. PyBaMM's ``pybamm.lead_acid.Full`` (porous-electrode model of Sulzer et
al. 2019, parameter set ``"Sulzer2019"``: one 2 V cell of 17 A·h nominal) is driven by the
battery current of each record of a campaign folder (``crank campaign``, e.g. the bundled
``data/default_campaign``), scaled to the truck's 12-cell, 225 A·h string (MODEL.md §1.5):

* cell current = string current × 17 A·h / ``--capacity`` (225 A·h): the same C-rate;
* string voltage U_b = ``--cells`` (12) × cell voltage.

PyBaMM's lead-acid cell starts full; a record's SOC_0 < 1 is reached by discharging
(1 − SOC_0) × 17 A·h at C/5 and resting 2 h first (PyBaMM's own, electrolyte-concentration
based "State of Charge" at the crank goes into the manifest). The records written have the
source's time, current (its clamp offset, the median over the rest before the crank, removed)
and speed, and PyBaMM's U_b; metadata T_amb, SOC_0, series and lapse are the source's. Same
format as every record (``estimation.formats`` CSV, speed in rpm), plus ``manifest.json``
(source file, minimum and rest voltage of PyBaMM and of the source). PyBaMM runs at the
record's T_amb ("Ambient temperature [K]" = "Initial temperature [K]" = T_amb): its lead-acid
model is isothermal and in the Sulzer2019 set temperature enters only the thermal voltage RT/F
of its kinetics and concentration overpotential, as in the test cell's in-loop PyBaMM battery
(``testcell.pybamm_battery``). (Earlier versions left PyBaMM at the set's 294.85 K and T_amb a
mere label, which the battery stage's physics, b = n_s·2RT/F of (B12) among them, took at its
word: benchmarks/README.md, issue 20.) For a PyBaMM battery *in* the loop (not a replayed
current) see
``crank campaign --battery pybamm`` (docs/foreign-battery.md).

PyBaMM is an optional extra of the package (``pybamm``: it pulls in CasADi, SymPy and
pybammsolvers); install it in the environment that runs this script::

    pip install -e '.[pybamm]'
    python scripts/pybamm_battery_data.py --source data/default_campaign --out out/pybamm

About 4 s per record (1 kHz, ~2 s long).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SULZER_CAPACITY_AH = 17.0
"""Nominal cell capacity of the Sulzer2019 parameter set [A·h]."""

STRING_CAPACITY_AH = 225.0
"""Truck string (2 × 12 V, 225 A·h in series) of MODEL.md §1.5."""

CELLS = 12
"""Cells in the 24 V string."""

CUT_OFF_V = 1.0
"""Lower cell-voltage cut-off for the solver [V] (Sulzer2019's 1.75 V would stop a cranking)."""

REST_H = 2.0
"""Rest [h] between the discharge to SOC_0 and the crank."""


def _project():
    """The package's record API (the repository root on the path if it is not installed)."""
    try:
        import estimation  # noqa: F401
    except ImportError:
        sys.path.insert(0, str(ROOT))
    from estimation import CrankingRecord, RecordMeta, load_record, save_record

    return CrankingRecord, RecordMeta, load_record, save_record


def _pybamm():
    os.environ.setdefault("PYBAMM_DISABLE_TELEMETRY", "true")
    try:
        import pybamm
    except ImportError:
        raise SystemExit(
            "pybamm_battery_data: PyBaMM is not installed here: pip install pybamm"
        ) from None
    return pybamm


def cell_voltage(
    t: np.ndarray, I_cell: np.ndarray, SOC_0: float, T_amb: float
) -> tuple[np.ndarray, float]:
    """PyBaMM lead_acid.Full (Sulzer2019) cell voltage [V] on the grid ``t`` [s] for the cell
    current I_cell(t) [A] (discharge positive) at the temperature ``T_amb`` [K], and PyBaMM's
    own state of charge [%] when the profile starts.

    PyBaMM's lead-acid models start from a full cell ("Initial State of Charge" is not used by
    them), so a cell at ``SOC_0`` < 1 is first discharged by (1 - SOC_0) x 17 A·h at C/5 and
    rested for ``REST_H`` hours, like the campaign's drain between starts.
    """
    pybamm = _pybamm()
    values = pybamm.ParameterValues("Sulzer2019")
    values.update(
        {
            "Lower voltage cut-off [V]": CUT_OFF_V,
            "Ambient temperature [K]": T_amb,
            "Initial temperature [K]": T_amb,
        }
    )
    steps: list = []
    if SOC_0 < 1.0:
        current = SULZER_CAPACITY_AH / 5.0
        hours = (1.0 - SOC_0) * SULZER_CAPACITY_AH / current
        steps += [f"Discharge at {current:g} A for {hours:.6g} hours", f"Rest for {REST_H:g} hours"]
    profile = np.column_stack([t - t[0], I_cell])
    steps.append(pybamm.step.current(profile))
    sim = pybamm.Simulation(
        pybamm.lead_acid.Full(),
        parameter_values=values,
        experiment=pybamm.Experiment(steps),
        solver=pybamm.IDAKLUSolver(),
    )
    crank = sim.solve().sub_solutions[-1]
    t_crank = crank.t - crank.t[0]
    if t_crank[-1] < t[-1] - t[0] - 1e-6:
        raise RuntimeError(
            f"PyBaMM stopped at t = {t_crank[-1]:.3f} s of {t[-1] - t[0]:.3f} s "
            f"(cut-off {CUT_OFF_V} V per cell)"
        )
    V = np.interp(t - t[0], t_crank, np.asarray(crank["Voltage [V]"].entries, dtype=float))
    return V, float(crank["State of Charge"].entries[0])


def convert(source: Path, out: Path, capacity_Ah: float, cells: int) -> dict:
    """One source record → one PyBaMM voltage record in ``out``; returns its manifest entry."""
    CrankingRecord, RecordMeta, load_record, save_record = _project()
    rec = load_record(source)
    if rec.meta.SOC_0 is None or rec.meta.T_amb is None:
        raise ValueError(f"{source}: needs SOC_0 and T_amb metadata")
    rest = rec.t < rec.t[0] + 0.1
    I_string = rec.I - float(np.median(rec.I[rest]))
    scale = SULZER_CAPACITY_AH / capacity_Ah
    V, pybamm_soc = cell_voltage(rec.t, I_string * scale, rec.meta.SOC_0, rec.meta.T_amb)
    U_b = cells * V
    meta = RecordMeta(
        T_amb=rec.meta.T_amb,
        SOC_0=rec.meta.SOC_0,
        fs=rec.meta.fs,
        U_nom=rec.meta.U_nom,
        engine=rec.meta.engine,
        series=rec.meta.series,
        lapse=rec.meta.lapse,
        notes=(
            f"U_b from PyBaMM lead_acid.Full, Sulzer2019 ({cells} cells; cell current = string "
            f"current x {SULZER_CAPACITY_AH:g}/{capacity_Ah:g}; isothermal at T_amb); current "
            f"and speed from {source.name}"
        ),
        extra={"source": source.name, "current_scale": repr(scale)},
    )
    new = CrankingRecord(t=rec.t, I=I_string, U_b=U_b, omega=rec.omega, meta=meta)
    name = f"pybamm_{source.name}"
    save_record(new, out / name, units={"omega": "rpm"})
    return {
        "file": name,
        "source": source.name,
        "SOC_0": rec.meta.SOC_0,
        "T_amb_K": rec.meta.T_amb,
        "pybamm_state_of_charge_percent": pybamm_soc,
        "U_b_rest_V": float(U_b[0]),
        "U_b_min_V": float(np.min(U_b)),
        "source_U_b_rest_V": float(np.median(rec.U_b[rest])),
        "source_U_b_min_V": float(np.min(rec.U_b)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--source",
        type=Path,
        default=ROOT / "data" / "default_campaign",
        help="campaign folder with manifest.json (default: data/default_campaign)",
    )
    p.add_argument("--files", nargs="*", help="only these record files of the source")
    p.add_argument("--capacity", type=float, default=STRING_CAPACITY_AH, help="string [A·h]")
    p.add_argument("--cells", type=int, default=CELLS, help="cells in series")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    args = p.parse_args(argv)
    if not args.capacity > 0:
        p.error(f"--capacity must be > 0 A·h, got {args.capacity}")
    if args.cells < 1:
        p.error(f"--cells must be >= 1, got {args.cells}")
    try:
        manifest = json.loads((args.source / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        p.error(f"--source {args.source}: no readable manifest.json ({e})")
    names = [e["file"] for e in manifest["records"]]
    if args.files:
        unknown = sorted(set(args.files) - set(names))
        if unknown:
            p.error(f"--files: not in {args.source / 'manifest.json'}: {', '.join(unknown)}")
        names = [n for n in names if n in args.files]
    _pybamm()
    args.out.mkdir(parents=True, exist_ok=True)
    entries, failed = [], []
    for k, name in enumerate(names, 1):
        t0 = time.perf_counter()
        try:
            entry = convert(args.source / name, args.out, args.capacity, args.cells)
        except Exception as e:  # one record PyBaMM cannot solve must not stop the others
            failed.append({"source": name, "error": f"{type(e).__name__}: {e}"})
            print(f"pybamm: {k}/{len(names)} {name}: failed: {e}", file=sys.stderr)
            continue
        entries.append(entry)
        print(
            f"pybamm: {k}/{len(names)} {name}: U_b rest {entry['U_b_rest_V']:.2f} V, min "
            f"{entry['U_b_min_V']:.2f} V (source: {entry['source_U_b_min_V']:.2f} V) "
            f"[{time.perf_counter() - t0:.1f} s]",
            file=sys.stderr,
        )
    doc = {
        "model": "pybamm.lead_acid.Full",
        "parameter_set": "Sulzer2019",
        "pybamm_version": _pybamm().__version__,
        "cells": args.cells,
        "string_capacity_Ah": args.capacity,
        "cell_capacity_Ah": SULZER_CAPACITY_AH,
        "records": entries,
        "failed": failed,
    }
    (args.out / "manifest.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    print(f"pybamm: {len(entries)} records in {args.out}, {len(failed)} failed")
    return 1 if failed and not entries else 0


if __name__ == "__main__":
    sys.exit(main())
