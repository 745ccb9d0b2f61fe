"""The stage's final estimate, written to parameters.json, parameter by parameter.

From the joint fit where there is one, else the records' (4.1) combination, else a joint
refit of what no record determines alone (``refit_undetermined``); with one record, its own
fit.  The (4.1) and GLS sets are kept for comparison on the held-out records.
"""

from __future__ import annotations

import copy
import pickle
from dataclasses import replace
from typing import Any

import numpy as np

from .fit_tasks import FitTask, RecordError, failure_line, saved_result, timed_task
from .joint import JointResiduals, information_combination
from .optimiser import FitResult
from .progress import outcome_summary
from .space import ParameterSpace

JOINTLY = "joint refit (determined jointly)"
"""Source of a parameter no record determines alone but the final joint refit does; its std
is conditional on the (4.1) values of the determined parameters, held fixed there."""


def final_values(space, weighted, joint, tables) -> dict[str, dict[str, Any]]:
    """The estimate written to parameters.json, per parameter:

    1. with a joint fit (``--joint``), its value (or the start value of a parameter it fixed
       with ``--fix-undetermined``): one coherent set that fits all records at once
       (per-record friction constants trade off against each other differently at each
       temperature, and their (4.1) mixture need not fit any record: held-out rpm fits of
       37-93 % against 96-98 % per record on a Model 2 campaign);
    2. else the weighted (4.1) value where any record determines it;
    3. else the median of the records' values that are not at a bound (each of them fits its
       record; a far-off start such as the thesis preset would not);
    4. else the start value.
    """
    out = {}
    for n, start in zip(space.names, space.start.tolist(), strict=True):
        w = weighted[n]
        j = (joint or {}).get("parameters", {}).get(n)
        free = [t[n]["value"] for t in tables if n in t and not t[n]["at_bound"]]
        if n in (joint or {}).get("fixed_undetermined", ()):
            # the joint fit was refitted with it at its start: keep the set coherent
            out[n] = {"value": start, "std": None, "source": "start (undetermined, fixed)"}
        elif j is not None:
            what = "joint fit" if j["identifiable"] else "joint fit (undetermined)"
            out[n] = {"value": j["value"], "std": j["std"], "source": what}
        elif w["value"] is not None:
            out[n] = {"value": w["value"], "std": w["std"], "source": "weighted (4.1)"}
        elif free:
            out[n] = {
                "value": float(np.median(free)),
                "std": None,
                "source": f"median of {len(free)} records (undetermined)",
            }
        else:
            out[n] = {"value": start, "std": None, "source": "start (undetermined)"}
    return out


def own_fit(space: ParameterSpace, res: FitResult) -> dict[str, dict[str, Any]]:
    """A record's estimate as the final set (parameters it kept fixed at their start)."""
    values = space.values(full_u(res, space))
    table = res.parameter_table()
    return {
        n: {
            "value": values[n],
            "std": table[n]["std"] if n in table else None,
            "source": "the record's fit"
            if table.get(n, {}).get("identifiable")
            else "the record's fit (undetermined)",
        }
        for n in space.names
    }


def gls_combination(
    space: ParameterSpace, fits: list[FitResult]
) -> dict[str, dict[str, Any]] | None:
    """The GLS (full-covariance) combination of the records' fits, or None without fits."""
    if not fits:
        return None
    values, stds = information_combination(space, fits)
    return {n: {"value": values[n], "std": stds[n], "source": "GLS"} for n in space.names}


def full_u(res: FitResult, space: ParameterSpace) -> np.ndarray:
    """The record's estimate over the whole space (parameters fixed by a refit at start)."""
    values = dict(zip(space.names, space.start.tolist(), strict=True))
    values.update(res.values)
    return space.scale([values[n] for n in space.names])


def table_point(space: ParameterSpace, values: dict[str, dict[str, Any]]) -> np.ndarray:
    """The scaled point of a per-parameter table ``{name: {"value": ...}}``."""
    return space.scale([values[n]["value"] for n in space.names])


def refit_undetermined(space, final, parts, options, ckpt, executor, reporter):
    """Fit the parameters no record determines jointly over all estimation records, with the
    determined ones fixed at their (4.1) values, so that the final set honours what the data
    do determine (e.g. R_10/tau_1, R_00·(1 + A_0·(1 − SOC_0))) instead of mixing values of
    different records or keeping a far-off start.  Updates ``final``; returns the entry for
    estimates.json (None when everything is determined)."""
    names = [n for n in space.names if final[n]["source"] != "weighted (4.1)"]
    if not names:
        return None
    fixed = {}
    for n in space.names:
        fmu, name = n.split(".", 1)
        fixed.setdefault(fmu, {})[name] = final[n]["value"]
    sub = space.subset(names)
    clones = []
    for p in parts:
        base = {fmu: {**values, **fixed.get(fmu, {})} for fmu, values in p.space.base.items()}
        clone = copy.copy(p)  # not fit_tasks._with_space: keeps the record's base, i.e. the start
        clone.space = sub.with_base(base)  # values of the determined parameters
        clones.append(clone)
    joint = JointResiduals(clones, sub.with_base(clones[0].space.base))
    x0 = sub.scale([final[n]["value"] for n in names])  # records' median, not a far-off start
    task = FitTask(
        "undetermined", joint, replace(options, starts=1), ckpt / "final.evals", False, x0
    )
    done = ckpt / "final.result.pkl"
    saved = saved_result(done, reporter)
    if saved is not None:
        outcome, wall = saved
        reporter.note("final refit resumed from checkpoint")
    else:
        try:
            outcome, wall = timed_task(task, executor, reporter.live("final refit"))
        except RecordError as e:  # e.g. a drained record's battery runs empty at the start
            reporter.note(f"final refit FAILED, parameters.json keeps the values above: {e}")
            return {"free": names, "status": "failed", "error": failure_line(e)}
        done.write_bytes(pickle.dumps((outcome, wall)))
        reporter.note(
            f"final refit of {len(names)} undetermined parameter(s): {outcome_summary(outcome)}"
        )
    res: FitResult = outcome["result"]
    table = res.parameter_table()
    for n, v in res.values.items():
        if table[n]["identifiable"]:  # e.g. A_0 across records of different SOC_0
            final[n] = {"value": v, "std": table[n]["std"], "source": JOINTLY}
        else:
            final[n] = {"value": v, "std": None, "source": "joint refit (undetermined alone)"}
    return {
        "free": names,
        "status": "ok",
        "values": res.values,
        "parameters": table,
        "identifiability": res.verdict.to_dict(),
        "fit": res.fit,
        "nfev": res.nfev,
        "wall_time_s": wall,
    }
