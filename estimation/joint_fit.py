"""The stage's joint fit (``--joint``) and its equal-cost check.

All estimation records are fitted at once with shared parameters (``joint.JointResiduals``),
started from the best candidate by joint cost (``joint.choose_start``) and again from the
``ALTERNATIVE_STARTS`` next best.  The lowest-cost fit is the joint fit; the others show
whether equally good minima lie elsewhere (``identifiability.valley_verdict``), and the
records' disagreement (``identifiability.record_disagreement``) adds what no Jacobian sees.
The result is checkpointed in ``joint.result.pkl``.
"""

from __future__ import annotations

import math
import pickle
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .fit_tasks import (
    FitTask,
    RecordError,
    failure_line,
    refit_without_undetermined,
    run_task,
    saved_result,
)
from .identifiability import RECORDS, floor_gap, record_disagreement, valley_verdict
from .joint import choose_start
from .optimiser import RANK_RCOND, EvaluationCache, FitResult
from .progress import outcome_summary
from .stage_result import first_pass_entry

JOINT_FTOL = 1e-4
"""The joint fit stops when an iteration lowers the cost by less than 0.01 %: it starts
from the best per-record estimate, already near the joint minimum, and on a Model 2 campaign
its last two thirds of iterations at 1e-8 moved the cost by 0.1 % (parameters along
undetermined directions only)."""


ALTERNATIVE_STARTS = 2
"""Joint refits from the next-best candidates after the chosen start (``_alternative_fits``).
On the Model 2 benchmark campaign one would not have been enough: the fit from the GLS set
ended 41.7 s² above the best (not equally good), the one from the (4.1) set 21.3 s² (equally
good: it showed the friction constants' valley).  Each cost 0.8–1.1× the first pass."""


def joint_fit(joint, fitted, candidates, options, ckpt, executor, reporter, records=None):
    """The joint fit of the estimation records (shared parameters), started from the best
    of ``candidates`` by joint cost and again from the ``ALTERNATIVE_STARTS`` next best; the
    lowest-cost of these fits is the joint fit, its verdict the Jacobian's plus what the
    equal-cost minima and the records' disagreement (``records``: ({label: parameter table},
    {label: temperature °C})) show.  Its entry for estimates.json (status "ok" or "failed").  With
    ``fix_undetermined`` it is refitted with its undetermined parameters at the start."""
    done = ckpt / "joint.result.pkl"
    evals = ckpt / "joint.evals"
    saved = saved_result(done, reporter, width=4)
    if saved is not None and "valley" not in saved[0]:
        saved = None  # written before the equal-cost check: redo it (the fits' evals remain)
    if saved is not None:
        outcome, wall, chosen, costs = saved
        reporter.finished("joint", "resumed from checkpoint")
    else:
        t0 = time.perf_counter()
        try:
            chosen, x0, costs = choose_start(joint, candidates, executor, evals)
            reporter.note(f"joint fit starts from {chosen} (cost {costs[chosen]:.4g})")
            opts = replace(options, starts=1, ftol=JOINT_FTOL)
            task = FitTask("joint", joint, opts, evals, False, x0)
            first = run_task(task, executor, reporter.live("joint"))["result"]
            others = _alternative_fits(
                joint, candidates, costs, chosen, opts, ckpt, executor, reporter
            )
            fits = [(chosen, first, evals), *others]
            outcome = _judge_joint(fits, records or ({}, {}))
            if options.fix_undetermined:
                outcome = _fix_joint(task, outcome, executor, reporter)
        except Exception as e:
            reporter.finished("joint", f"FAILED: {failure_line(e)}")
            return {"status": "failed", "error": failure_line(e)}
        wall = time.perf_counter() - t0
        done.write_bytes(pickle.dumps((outcome, wall, chosen, costs)))
        reporter.finished("joint", outcome_summary(outcome))
    res: FitResult = outcome["result"]
    d = res.to_dict()
    nfev = res.nfev + (outcome["first_pass"].nfev if outcome["first_pass"] else 0)
    entry = {
        "status": "ok",
        "error": None,
        "files": [str(i.file) for i in fitted],
        "samples": res.N,
        "nfev": nfev + sum(m["nfev"] for m in outcome["valley"]["minima"]),
        "wall_time_s": wall,
        "start_candidates": costs,
        "started_from": chosen,
        "best_of_starts": outcome["valley"]["best"],
        "fixed_undetermined": outcome["fixed"],
        **{k: d[k] for k in ("parameters", "correlation", "fit", "start_fit", "fpe", "ssr")},
        "identifiability": d["identifiability"],
        "equal_cost_minima": outcome["valley"],
        "record_disagreement": outcome["records"],
    }
    entry.update(first_pass_entry(outcome))
    return entry


def _alternative_fits(joint, candidates, costs, chosen, opts, ckpt, executor, reporter):
    """The joint fit again from the ``ALTERNATIVE_STARTS`` lowest-cost other candidates
    (points that differ from the chosen one): [(label, FitResult, its checkpoint)].  Run side
    by side from threads that share the executor, like the records' fits, so that both
    workers stay busy."""
    ranked = sorted(
        (k for k in candidates if k != chosen and math.isfinite(costs[k])), key=lambda k: costs[k]
    )
    starts = [k for k in ranked if not np.array_equal(candidates[k], candidates[chosen])]
    starts = starts[:ALTERNATIVE_STARTS]
    if not starts:
        return []
    reporter.note("joint fit again from " + ", ".join(starts) + " (equal-cost minima check)")

    def one(k: int, label: str) -> tuple[str, FitResult, Path] | None:
        """One refit; a failing one is reported and left out, not the joint fit's end."""
        evals = ckpt / f"joint.alt{k}.evals"
        task = FitTask(f"joint {label}", joint, opts, evals, False, candidates[label])
        try:
            res = run_task(task, executor, reporter.live(f"joint from {label}"))["result"]
        except RecordError as e:
            reporter.note(f"joint fit from {label} left out of the equal-cost check: {e}")
            return None
        return label, res, evals

    if executor is None or len(starts) == 1:
        fits = [one(k, label) for k, label in enumerate(starts, 1)]
    else:
        with ThreadPoolExecutor(len(starts), thread_name_prefix="joint") as threads:
            futures = [threads.submit(one, k, label) for k, label in enumerate(starts, 1)]
            fits = [f.result() for f in futures]
    return [f for f in fits if f is not None]


def _judge_joint(fits: list[tuple[str, FitResult, Path]], records) -> dict[str, Any]:
    """The lowest-cost of the joint ``fits`` (label, result, checkpoint) as the result, its
    verdict extended by the equal-cost minima among the others and by the records'
    disagreement (``identifiability.valley_verdict``, ``record_disagreement``); marks what
    they find as not identifiable."""
    label, best, evals = min(fits, key=lambda f: f[1].ssr)
    table = best.parameter_table()
    summary = {"label": label, "values": best.values, "ssr": best.ssr, "N": best.N, "p": best.p}
    summary["std"] = {n: t["std"] if t["std"] is not None else math.inf for n, t in table.items()}
    summary["floor_gap"] = _floor_gap(best, evals)
    minima = [
        {"label": k, "values": r.values, "ssr": r.ssr, "nfev": r.nfev}
        for k, r, _ in fits
        if r is not best
    ]
    valley = valley_verdict(summary, minima, best.verdict)
    for m, shown in zip(minima, valley["minima"], strict=True):
        shown["nfev"] = m["nfev"]
    disagree = {n: why for n, why in record_disagreement(*records).items() if n in table}
    for name, why in disagree.items():
        best.verdict.add(name, why, RECORDS)
    for i, name in enumerate(best.names):
        if name in best.verdict.undetermined:
            best.identifiable[i] = False
    return {"result": best, "first_pass": None, "fixed": [], "valley": valley, "records": disagree}


def _floor_gap(res: FitResult, checkpoint: Path) -> float:
    """How far below a fit's cost the Gauss–Newton model at its end puts the floor, ΔSSR/s²
    (``identifiability.floor_gap``), from the residuals its checkpoint holds (0 without)."""
    cache = EvaluationCache(checkpoint)
    ev = cache.get(res.u)
    cache.close()
    if ev is None or ev.error is not None:
        return 0.0
    return floor_gap(res.jac, ev.r, res.ssr / max(res.N - res.p, 1), RANK_RCOND)


def _fix_joint(task, outcome, executor, reporter) -> dict[str, Any]:
    """``--fix-undetermined`` on the joint fit, whose verdict includes every method's."""
    fixed = refit_without_undetermined(task, outcome["result"], executor, reporter.live("joint"))
    return {**outcome, **fixed} if fixed["fixed"] else outcome
