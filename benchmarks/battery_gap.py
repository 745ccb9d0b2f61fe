"""What keeps the battery stage's held-out U_b Fit below the per-record fits (issue 20, item 2).

``battery_joint.py`` showed that a joint fit of the estimation records is what the stage's
final set should be; this script asks, at that joint set, *which* part of the model the
held-out records need to be different.  Records split as ``crank estimate battery`` splits
them (``stage_inputs.prepare``), structure ``--structure`` (default kinetic+E_m0):

1. the joint fit (``battery_joint.JointFit``, started from ``--start``), or ``--at`` a given
   parameters.json without a fit;
2. per record at that set: the U_b Fit, and the Fit with the EMF level **anchored on the
   record's rest before the switch-on** (E_m0 shifted so that the simulated rest equals the
   measured one: at rest U_b = E_m (B10 with I = 0, V_c = 0), so that shift moves the whole
   simulated U_b by the mean rest residual and needs no simulation);
3. per record, each parameter of ``--one-at-a-time`` refitted *alone* on that record (all
   others at the set): the Fit it gains is how much of the record's misfit that parameter's
   record-to-record variation explains (a law of SOC or temperature the structure lacks);
4. optionally (``--anchored``) the joint fit again with every record's EMF anchored on its
   rest (each record's residual minus its rest-window mean), held-out records anchored alike.

Nothing is asserted; the table goes to stdout and ``--json``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(1, str(Path(__file__).resolve().parent))

from battery_joint import JointFit  # noqa: E402

from cranking import artifacts  # noqa: E402
from estimation import stage_inputs, structure  # noqa: E402
from estimation.residuals import fit_figures  # noqa: E402
from estimation.space import ParameterSpace  # noqa: E402


class Anchored:
    """A record's residuals with the EMF level anchored on its rest: r − mean(r on the rest
    before the switch-on), i.e. E_m0 of this record shifted by that mean (module docstring)."""

    def __init__(self, residuals: Any, t_switch: float) -> None:
        self.inner, self.rest = residuals, residuals.t < t_switch - 5e-3

    def evaluate(self, u: np.ndarray) -> Any:
        ev = self.inner.evaluate(u)
        ev.r = ev.r - np.mean(ev.r[self.rest])
        return ev


T_REF = 298.15
"""[K] Reference temperature of the ``--scale`` laws."""


class Scaled:
    """A record's residuals with free parameters scaled per record: ``factors`` {column:
    factor}, e.g. K_E·T_REF/T (an EMF slope without the absolute temperature of (B1)) —
    a candidate law emulated without changing the FMU."""

    def __init__(self, residuals: Any, factors: dict[int, float]) -> None:
        self.inner, self.factors = residuals, factors
        self.space, self.t, self.U_b = residuals.space, residuals.t, residuals.U_b

    def point(self, u: np.ndarray) -> np.ndarray:
        x = self.space.unscale(u)
        for j, f in self.factors.items():
            x[j] *= f
        return self.space.scale(x)

    def evaluate(self, u: np.ndarray) -> Any:
        return self.inner.evaluate(self.point(u))

    def simulate(self, u: np.ndarray) -> Any:
        return self.inner.simulate(self.point(u))

    def fit(self, u: np.ndarray) -> Any:
        return self.inner.fit(self.point(u))


def scale_factors(law: str, space: ParameterSpace, T: float) -> dict[int, float]:
    """``--scale`` NAME*T (∝ T/T_REF) or NAME/T (∝ T_REF/T), comma-separated."""
    out = {}
    for term in filter(None, law.split(",")):
        name, op = (term[:-2], term[-2:])
        j = space.names.index(f"Battery.{name}")
        out[j] = T / T_REF if op == "*T" else T_REF / T
    return out


def record_figures(res: Any, u: np.ndarray, t_switch: float) -> dict[str, Any]:
    """Fit at ``u`` and with the rest anchoring; the rest residual's mean (the EMF offset)."""
    sim = res.simulate(u)["U_b"]
    r = res.U_b - sim
    rest = res.t < t_switch - 5e-3
    offset = float(np.mean(r[rest]))
    return {
        "fit_percent": fit_figures(res.U_b, sim)["fit_percent"],
        "anchored_fit_percent": fit_figures(res.U_b, sim + offset)["fit_percent"],
        "rest_offset_V": offset,
        "rms_V": float(np.sqrt(np.mean(r * r))),
        "offset_share_of_ssr": float(offset**2 * r.size / np.sum(r * r)),
    }


def one_alone(res: Any, space: ParameterSpace, u: np.ndarray, name: str) -> dict[str, float]:
    """``name`` refitted alone on this record (the rest of ``u`` kept): its value and Fit."""
    j = space.names.index(name)
    lo, hi = space.bounds

    def r(x: np.ndarray) -> np.ndarray:
        v = u.copy()
        v[j] = x[0]
        return res.evaluate(v).r

    s = least_squares(r, u[j : j + 1], bounds=(lo[j : j + 1], hi[j : j + 1]), max_nfev=12)
    v = u.copy()
    v[j] = s.x[0]
    return {
        "value": float(space.unscale(v)[j]),
        "fit_percent": res.fit(v)["U_b"]["fit_percent"],
    }


def joint_fit(parts: list[Any], space: ParameterSpace, u0: np.ndarray, nfev: int) -> np.ndarray:
    """One least-squares fit of the shared parameters over ``parts`` (battery_joint's)."""
    joint = JointFit(parts, space, 0)
    lo, hi = joint.bounds()
    s = least_squares(
        joint.residuals, np.clip(u0, lo, hi), jac=joint.jacobian, bounds=(lo, hi),
        method="trf", x_scale=1.0, max_nfev=nfev, ftol=1e-10, xtol=1e-10,
    )  # fmt: skip
    return s.x


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--start", type=Path, help="parameters.json to start the joint fit from")
    p.add_argument("--at", type=Path, help="parameters.json to judge, without a fit")
    p.add_argument("--structure", default="kinetic+E_m0", choices=list(structure.BY_NAME))
    p.add_argument("--max-nfev", type=int, default=30)
    p.add_argument("--max-lapse", type=int, default=99, help="records *_01 … *_NN only")
    p.add_argument("--one-at-a-time", default="E_m0,K_E,I_k0,R_00,R_10,tau_1")
    p.add_argument("--anchored", action="store_true", help="joint fit with anchored EMF too")
    p.add_argument("--scale", default="", help="per-record laws, e.g. K_E/T,R_10*T")
    p.add_argument(
        "--hold",
        default="",
        help="free parameters of --structure held at the structure's start values, e.g. "
        "w_E,R_1f: kinetic+E_m0 as it was before (B1′)/(B8′), for a side-by-side run",
    )
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if args.at is None and args.start is None:
        p.error("give --at or --start (the parameters.json to judge or to start from)")
    lapse = re.compile(r"_(\d+)$")
    files = sorted(
        f
        for f in args.data.glob("*.csv")
        if (m := lapse.search(f.stem)) and int(m.group(1)) <= args.max_lapse
    )
    if not files:
        p.error(f"--data {args.data}: no campaign records (*_NN.csv) in that folder")
    try:
        inputs = stage_inputs.prepare(files, "battery", 1.0 / 3.0)
    except (stage_inputs.StageError, OSError, ValueError) as e:
        p.error(str(e))
    options = structure.candidate_options(
        stage_inputs.StageOptions("battery"), structure.BY_NAME[args.structure]
    )
    held = {f"Battery.{n.removeprefix('Battery.')}" for n in filter(None, args.hold.split(","))}
    if held - set(options.free):
        p.error(
            f"--hold {args.hold}: not free in {args.structure}: {sorted(held - set(options.free))}"
        )
    options = replace(options, free=tuple(n for n in options.free if n not in held))
    space = ParameterSpace.from_keys(options.free, stage_inputs.base_parameters(options, inputs[0]))
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    res = {i.stem: stage_inputs.make_residuals(options, i, space, paths) for i in inputs}
    if args.scale:
        res = {
            i.stem: Scaled(res[i.stem], scale_factors(args.scale, space, i.temperature_C + 273.15))
            for i in inputs
        }
    given = json.loads((args.at or args.start).read_text())["Battery"]
    physical = space.unscale(space.x0())
    u0 = space.scale(
        [given.get(n.split(".")[1], x) for n, x in zip(space.names, physical, strict=True)]
    )
    est = [i for i in inputs if i.role == "estimation"]
    out: dict[str, Any] = {
        "data": str(args.data),
        "structure": args.structure,
        "scale": args.scale,
        "hold": sorted(held),
    }
    sets = {}
    t0 = time.perf_counter()
    parts = [res[i.stem] for i in est]
    sets["joint"] = u0 if args.at else joint_fit(parts, space, u0, args.max_nfev)
    out["joint_wall_s"] = time.perf_counter() - t0
    if args.anchored:
        parts = [Anchored(res[i.stem], i.t_switch) for i in est]
        sets["anchored joint"] = joint_fit(parts, space, sets["joint"], args.max_nfev)
    names = [f"Battery.{n}" for n in args.one_at_a_time.split(",") if f"Battery.{n}" in space.names]
    for label, u in sets.items():
        values = dict(zip(space.names, space.unscale(u).tolist(), strict=True))
        rows = {}
        for i in inputs:
            row = {"role": i.role, "T_C": i.temperature_C, "SOC_0": i.SOC_0}
            row.update(record_figures(res[i.stem], u, i.t_switch))
            row["alone"] = {n: one_alone(res[i.stem], space, u, n) for n in names}
            rows[i.stem] = row
        out[label] = {"values": values, "records": rows}
        print(f"{label}: " + ", ".join(f"{n.split('.')[1]} {v:.5g}" for n, v in values.items()))
        print(
            f"  {'record':16s} role  T[°C] SOC_0  Fit    anchored offset[mV] "
            + " ".join(f"{n.split('.')[1]:>8s}" for n in names)
        )
        for stem, r in sorted(rows.items(), key=lambda kv: (kv[1]["role"], kv[0])):
            alone = " ".join(f"{r['alone'][n]['fit_percent']:8.2f}" for n in names)
            print(
                f"  {stem:16s} {r['role'][:4]} {r['T_C']:+5.0f} {r['SOC_0']:.3f} "
                f"{r['fit_percent']:6.2f} {r['anchored_fit_percent']:6.2f} "
                f"{1e3 * r['rest_offset_V']:+8.1f}    {alone}",
                flush=True,
            )
        for role in ("estimation", "verification"):
            v = [r for r in rows.values() if r["role"] == role]
            if not v:  # e.g. --max-lapse 1 holds out nothing
                continue
            print(
                f"  mean {role}: Fit {np.mean([r['fit_percent'] for r in v]):.2f}, anchored "
                f"{np.mean([r['anchored_fit_percent'] for r in v]):.2f}"
            )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
