"""Why the battery stage's held-out Fit fell short (issue 20): its final set against a joint fit.

On records a battery structure can follow, a set of parameters that fits the estimation
records should fit the held-out ones about as well.  This script takes the battery stage's
records as ``crank estimate battery`` splits them (``stage_inputs.prepare``), one candidate
structure (``estimation.structure``, default kinetic+E_m0) and compares, record by record:

* **stage**: a ``parameters.json`` the stage wrote (``--stage``), simulated on every record;
* **joint**: one least-squares fit of the structure's free parameters over all estimation
  records at once (the package's ``BatteryResiduals``: the Battery FMU driven by each
  record's measured current, each record at its own SOC_0 and T_amb), started from the
  stage's set; optionally with each record's SOC_0 free as well (``--per-record-soc``),
  the held-out records' SOC_0 then anchored on their rest voltage before the crank;
* ``--temperature C``: every record taken at that temperature instead of its label (the
  records of an isothermal battery labelled with other temperatures).

Held-out Fit at each set, and the estimation records' Fit at the set (not their own fits).
The Jacobian is block-sparse (a record's SOC_0 moves only its own residuals) and is built by
forward differences in the scaled space, one simulation per column and record.  Nothing is
asserted; the table goes to stdout and ``--json``.  ~0.1 s per 1.5 s record simulation;
a joint fit of 9 records is a few hundred simulations (minutes on one idle core).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cranking import artifacts  # noqa: E402
from estimation import stage_inputs, structure  # noqa: E402
from estimation.space import ParameterSpace  # noqa: E402

SOC_0 = "Battery.SOC_0"
FD_STEP = 1e-4
"""Forward-difference step in the scaled space (the stage's ``fd_step``)."""


class JointFit:
    """Shared parameters (the space's first ``n_shared``) plus per-record ones (the rest):
    the scaled vector z = [shared, record 1's, record 2's, ...]."""

    def __init__(self, parts: list[Any], space: ParameterSpace, per_record: int) -> None:
        self.parts, self.space, self.k = parts, space, per_record
        self.n_shared = space.p - per_record

    def record_points(self, z: np.ndarray) -> list[np.ndarray]:
        shared, own = z[: self.n_shared], z[self.n_shared :].reshape(len(self.parts), self.k)
        return [np.concatenate([shared, own[i]]) for i in range(len(self.parts))]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.space.bounds
        n = len(self.parts)
        own_lo, own_hi = lo[self.n_shared :], hi[self.n_shared :]
        return (
            np.concatenate([lo[: self.n_shared], *[own_lo] * n]),
            np.concatenate([hi[: self.n_shared], *[own_hi] * n]),
        )

    def residuals(self, z: np.ndarray) -> np.ndarray:
        points = self.record_points(z)
        return np.concatenate([p.evaluate(u).r for p, u in zip(self.parts, points, strict=True)])

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        points = self.record_points(z)
        base = [p.evaluate(u).r for p, u in zip(self.parts, points, strict=True)]
        rows = np.cumsum([0, *(r.size for r in base)])
        _, hi = self.bounds()
        J = np.zeros((rows[-1], z.size))
        for j in range(z.size):
            h = FD_STEP if z[j] + FD_STEP <= hi[j] else -FD_STEP
            if j < self.n_shared:
                touched = range(len(self.parts))
                column = j
            else:
                touched = [(j - self.n_shared) // self.k]
                column = self.n_shared + (j - self.n_shared) % self.k
            for i in touched:
                u = points[i].copy()
                u[column] += h
                J[rows[i] : rows[i + 1], j] = (self.parts[i].evaluate(u).r - base[i]) / h
        return J


def rest_anchored(residuals: Any, u: np.ndarray, column: int, t_switch: float) -> np.ndarray:
    """``u`` with its ``column`` (SOC_0) fitted to the record's rest before the switch-on."""
    rest = copy.copy(residuals)
    inside = residuals.t < t_switch - 5e-3
    rest.t, rest.I, rest.U_b = residuals.t[inside], residuals.I[inside], residuals.U_b[inside]
    lo, hi = residuals.space.bounds

    def r(x: np.ndarray) -> np.ndarray:
        return rest.evaluate(np.concatenate([u[:column], x, u[column + 1 :]])).r

    out = u.copy()
    out[column] = least_squares(r, u[column : column + 1], bounds=(lo[column], hi[column])).x[0]
    return out


def fits(inputs, residuals, points: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per record: role and U_b Fit % at its point (and whether its battery ran empty)."""
    out = {}
    for i in inputs:
        figures = residuals[i.stem].fit(points[i.stem])["U_b"]
        out[i.stem] = {
            "role": i.role,
            "T_C": i.temperature_C,
            "SOC_0": i.SOC_0,
            "fit_percent": figures["fit_percent"],
            "battery_empty": figures.get("battery_empty"),
        }
    return out


def summary(name: str, rows: dict[str, dict[str, Any]]) -> str:
    def span(role: str) -> str:
        v = [r["fit_percent"] for r in rows.values() if r["role"] == role]
        return f"{min(v):.2f}-{max(v):.2f} % (mean {np.mean(v):.2f} %)"

    empty = [k for k, r in rows.items() if r["battery_empty"]]
    return (
        f"{name}: estimation records {span('estimation')}, held out {span('verification')}, "
        f"battery empty: {', '.join(empty) or 'none'}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="folder of battery records")
    p.add_argument("--stage", type=Path, required=True, help="the stage's parameters.json")
    p.add_argument("--structure", default="kinetic+E_m0", choices=list(structure.BY_NAME))
    p.add_argument("--per-record-soc", action="store_true", help="each record's SOC_0 free")
    p.add_argument("--temperature", type=float, help="[°C] every record at this temperature")
    p.add_argument("--max-nfev", type=int, default=40)
    p.add_argument("--json", type=Path, help="write the figures here")
    args = p.parse_args(argv)
    files = sorted(f for f in args.data.glob("*.csv") if not f.name.startswith("manifest"))
    inputs = stage_inputs.prepare(files, "battery", 1.0 / 3.0)
    if args.temperature is not None:
        for i in inputs:
            i.temperature_C = args.temperature
    options = structure.candidate_options(
        stage_inputs.StageOptions("battery"), structure.BY_NAME[args.structure]
    )
    keys = (*options.free, *((SOC_0,) if args.per_record_soc else ()))
    space = ParameterSpace.from_keys(keys, stage_inputs.base_parameters(options, inputs[0]))
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    residuals = {i.stem: stage_inputs.make_residuals(options, i, space, paths) for i in inputs}
    stage_set = json.loads(args.stage.read_text())["Battery"]

    def point(rec, values: dict[str, float]) -> np.ndarray:
        """The scaled point of ``values`` for ``rec``, at its own SOC_0 where that is free."""
        values = {**values, "SOC_0": rec.SOC_0}
        chosen = [values.get(n.split(".")[1]) for n in space.names]
        physical = space.unscale(space.x0())
        return space.scale([x if v is None else v for v, x in zip(chosen, physical, strict=True)])

    results: dict[str, Any] = {"data": str(args.data), "structure": args.structure}
    shown = {i.stem: point(i, stage_set) for i in inputs}
    results["stage"] = fits(inputs, residuals, shown)
    print(summary("stage's final set", results["stage"]), flush=True)

    est = [i for i in inputs if i.role == "estimation"]
    joint = JointFit([residuals[i.stem] for i in est], space, int(args.per_record_soc))
    starts = [point(i, stage_set) for i in est]
    z0 = np.concatenate([starts[0][: joint.n_shared], *[u[joint.n_shared :] for u in starts]])
    lo, hi = joint.bounds()
    t0 = time.perf_counter()
    solved = least_squares(
        joint.residuals,
        np.clip(z0, lo, hi),
        jac=joint.jacobian,
        bounds=(lo, hi),
        method="trf",
        x_scale=1.0,
        max_nfev=args.max_nfev,
        ftol=1e-10,
        xtol=1e-10,
    )
    shared = solved.x[: joint.n_shared]
    first = space.unscale(joint.record_points(solved.x)[0])
    values = dict(zip(space.names[: joint.n_shared], first[: joint.n_shared], strict=False))
    results["joint_fit"] = {
        "cost": float(solved.cost),
        "nfev": int(solved.nfev),
        "njev": int(solved.njev),
        "status": int(solved.status),
        "wall_s": time.perf_counter() - t0,
        "shared": {n: float(v) for n, v in values.items()},
    }
    own = dict(zip([i.stem for i in est], joint.record_points(solved.x), strict=True))
    column = space.p - 1
    held = {}
    for i in inputs:
        if i.stem in own:
            continue
        u = np.concatenate([shared, point(i, {})[joint.n_shared :]])
        held[i.stem] = rest_anchored(residuals[i.stem], u, column, i.t_switch) if joint.k else u
    if joint.k:
        results["joint_fit"]["SOC_0"] = {
            k: float(space.unscale(u)[column]) for k, u in {**own, **held}.items()
        }
    results["joint"] = fits(inputs, residuals, {**own, **held})
    what = "joint fit" + (", held-out SOC_0 from the rest voltage" if joint.k else "")
    print(f"{what}: {json.dumps(results['joint_fit'])}")
    print(summary(what, results["joint"]))
    for stem, r in results["joint"].items():
        print(
            f"  {stem:28s} {r['role'][:4]} {r['T_C']:+6.1f} °C SOC_0 {r['SOC_0']:.3f}: "
            f"stage {results['stage'][stem]['fit_percent']:7.2f} %, joint {r['fit_percent']:7.2f} %"
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
