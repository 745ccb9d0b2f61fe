"""Multi-start global phase: short local fits from space-filling starts, the best refined.

A local least-squares fit from one guess ends in the basin it starts in; the thesis's
estimator "struggled ... to reach a sufficient level of model fit" (§4.3.3) for that reason,
and ours, started from the thesis's tables, stays in their basin.  So a fit first runs

1. **starts**: the user's start plus scrambled-Sobol points (``scipy.stats.qmc``, seeded) in
   the scaled parameter space (``estimation.space``) within the bounds, drawn in batches;
2. **a short local fit from each** (the same trust-region least squares, ``short_nfev``
   evaluations): the starts of a batch run side by side from threads of this process, as the
   records of a stage do; on an executor each short fit is one task run whole in a worker
   (``optimiser.short_fit_task``: a round trip per simulation cost the main process as much
   CPU as the workers lost to it), the refinements send their simulations (trial points,
   Jacobian columns) one by one, so that every worker has queued work.  A short
   fit may descend on cheaper residuals than the refinement (``short``: a battery record's
   every 4th sample) as long as the cost it reports, which ranks it, is the full one at its
   end point;
3. **the best few refined** (``refine`` per batch, up to the fit's ``max_nfev``): the first
   to convergence; once one has converged, each later refinement only until it *reaches the
   best* (below) and its last step gained less than the tolerance, which is all the stop rule
   asks of it (``Run.at_hit``; one still descending faster may be heading below the best);
4. **the stop rule**: a start *reaches the best* when its final cost lies within the
   equal-cost tolerance of the lowest, ΔSSR/s² ≤ χ²_{p,0.95} with s² = SSR_best/(N − p)
   (``identifiability.equal_cost_tolerance``, the tolerance of the equal-cost minima).
   Batches are added until ``hits`` starts reach the best ("hits"), or the user's start is
   at its minimum ("start at its minimum": its short fit already ended within the tolerance
   of the best cost, which is its own refined one and which no other start of the batches
   reached), or the starts (``starts``) or the wall time (``budget_s``) are spent ("start
   budget" / "time budget").  A best reached by one start only is reported as possibly not
   global, whichever rule stopped the search;
5. **the cut refinements finished** (``finish``): a refinement ends at its fit's
   ``max_nfev``, which in a Model 1 cranking record's 14 parameters is not a minimum, so the
   lowest of them need not lie in the lowest basin.  Where the start budget ended the search
   with the best reached once, the ``finish`` lowest refinements are continued from their end
   points (another ``max_nfev``, side by side) and the best is chosen among the continued
   ones (from ``--start thesis`` the lowest, 3.24e-4, went on to a minimum 203 s² above the
   truth's cost, the second, 3.33e-4, to 16 s² above it: benchmarks/README.md, issue 21,
   25 Dec).  Not after "hits" or "start at its minimum"
   (the best is confirmed or the start sits at it) nor the time budget (spent).

Every finished short or refined fit is appended to a ledger next to the fit's evaluation
cache (``<checkpoint>.starts``): a stopped run resumes with the finished starts skipped and
the same batches, so it ends with the same result (the time budget counts the time the
earlier run had spent).  The fit's evaluations themselves are in its evaluation cache.
"""

from __future__ import annotations

import math
import pickle
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .identifiability import equal_cost_tolerance
from .pickle_log import read_records

HITS = 2
"""Starts that must reach the best cost before the search stops: one more than the fit that
found it, so that a minimum found once is never taken as the global one without notice."""


MAX_STARTS = 1000
"""Most starts a command accepts (``--starts``): each is a short local fit per record, so a
million would run for days."""


@dataclass(frozen=True)
class MultiStart:
    """How many starts, how long, and when the best counts as found (see the module)."""

    starts: int = 16
    """Most starts, the user's included; 1 is a local fit from the user's start only."""
    batch: int = 8
    """Starts per batch (the first holds the user's start and batch − 1 Sobol points)."""
    hits: int = HITS
    short_nfev: int = 4
    """Function evaluations of each start's short local fit."""
    refine: int = 2
    """Short fits refined to convergence after each batch (the lowest-cost ones not yet)."""
    budget_s: float | None = None
    """Wall-time budget of the phase [s]; None: only ``starts`` limits it."""
    seed: int = 0
    start_minimum_stops: bool = True
    """Whether "start at its minimum" ends the search (off where every start must run: a
    benchmark's fixed amount of work, the reference of many starts)."""
    finish: int = 2
    """Refinements continued once more when the start budget ends the search with the best
    reached once (the module's step 5); 0: none."""

    @property
    def active(self) -> bool:
        return self.starts > 1


@dataclass
class Run:
    """One start: where it began, where its (short, then maybe refined) fit ended."""

    index: int
    origin: str
    """"start" (the fit's own), "sobol", or the label of a seeded point (``search``'s
    ``seeds``: the joint fit's candidate starts)."""
    u_start: np.ndarray
    u_end: np.ndarray
    cost: float
    nfev: int
    refined: bool = False
    at_hit: bool = False
    """A refinement stopped where it reached the best within the tolerance, not converged:
    its cost is an upper bound on its minimum's, and as low as the stop rule needs."""
    finished: bool = False
    """A refinement continued from its end point after the batches (the module's step 5)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "origin": self.origin,
            "u_start": self.u_start.tolist(),
            "u_end": self.u_end.tolist(),
            "cost": self.cost if math.isfinite(self.cost) else None,
            "nfev": self.nfev,
            "refined": self.refined,
            "at_hit": self.at_hit,
            "finished": self.finished,
        }


LocalFit = Callable[[np.ndarray, int, tuple[float, float] | None], tuple[np.ndarray, float, int]]
"""(u_start, max_nfev, target) -> (u_end, cost ½‖r‖², simulations it made); with a target
(level, step) the fit ends at the first point it accepts whose cost is at most ``level`` and
at most ``step`` below the point before (no longer descending faster than that)."""


class Ledger:
    """Finished runs appended as pickled records; a record cut short by a kill is ignored."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.short: dict[int, Run] = {}
        self.refined: dict[int, Run] = {}
        self.finished: dict[int, Run] = {}
        self.elapsed = 0.0
        self._lock = threading.Lock()
        self._good_end = 0
        if path is not None:
            records, self._good_end = read_records(path, 3)
            for kind, run, elapsed in records:
                self._book(kind)[run.index] = run
                self.elapsed = max(self.elapsed, elapsed)
        self.resumed = len(self.short) + len(self.refined) + len(self.finished)

    def _book(self, kind: str) -> dict[int, Run]:
        return {"refined": self.refined, "finished": self.finished}.get(kind, self.short)

    def add(self, kind: str, run: Run, elapsed: float) -> None:
        with self._lock:
            self._book(kind)[run.index] = run
            if self.path is None:
                return
            with self.path.open("r+b" if self.path.exists() else "wb") as f:
                f.seek(self._good_end)
                f.truncate()
                pickle.dump((kind, run, elapsed), f)
                self._good_end = f.tell()


def sobol_points(dimensions: int, n: int, seed: int) -> np.ndarray:
    """The first ``n`` points of the scrambled Sobol sequence (seeded) in the unit cube.

    Drawn as the smallest power of 2 that holds them and cut (the same points as
    ``Sobol.random(n)``): scipy warns that a count other than 2^m loses the balance
    properties, and ``warnings.catch_warnings`` cannot silence that reliably here, since it
    swaps process-wide state while the records' fits draw their starts from threads (the
    warning reached the user as a "warning:" line).  A prefix is still space-filling."""
    from scipy.stats import qmc

    m = max(n - 1, 0).bit_length()
    return qmc.Sobol(d=dimensions, scramble=True, seed=seed).random_base2(m)[:n]


def design(settings: MultiStart, lower: np.ndarray, upper: np.ndarray, n: int) -> np.ndarray:
    """The first ``n`` scrambled-Sobol points (seeded) in the box [lower, upper]."""
    return lower + sobol_points(lower.size, n, settings.seed) * (upper - lower)


def tolerance(best_cost: float, n_residuals: int, p: int) -> float:
    """The equal-cost tolerance as a cost difference: Δ(½SSR) ≤ ½χ²_{p,0.95}·s²,
    s² = SSR_best/(N − p) = 2·cost_best/(N − p)."""
    if not math.isfinite(best_cost):
        return 0.0
    return equal_cost_tolerance(p) * best_cost / max(n_residuals - p, 1)


def search(
    local: LocalFit,
    u0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    settings: MultiStart,
    n_residuals: int,
    max_nfev: int,
    *,
    executor: Executor | None = None,
    ledger: Path | None = None,
    progress: Callable[[str], None] | None = None,
    seeds: Sequence[tuple[str, np.ndarray]] = (),
    short: LocalFit | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """(the best end point, the phase's record for estimates.json); see the module.

    ``seeds``: (label, point) starts placed right after ``u0``, before the Sobol points (the
    joint fit's other candidate starts: the records' own end points, GLS, ...); at most
    ``starts`` − 1 of them are used.  ``short``: the short fits' local fit (default
    ``local``), returning the cost of ``local``'s residuals at its end point."""
    t0 = time.perf_counter()
    book = Ledger(ledger)
    offset = book.elapsed
    p = u0.size
    seeded = [(label, np.clip(np.asarray(u, float), lower, upper)) for label, u in seeds]
    seeded = seeded[: max(settings.starts - 1, 0)]
    sobol = design(settings, lower, upper, settings.starts - 1 - len(seeded))
    points = [np.asarray(u0, float), *(u for _, u in seeded), *sobol]
    origins = ["start", *(label for label, _ in seeded), *(["sobol"] * len(sobol))]

    def elapsed() -> float:
        return offset + time.perf_counter() - t0

    short_fit = short or local

    def short_run(i: int) -> Run:
        u, cost, nfev = short_fit(points[i], settings.short_nfev, None)
        run = Run(i, origins[i], points[i], u, cost, nfev)
        book.add("short", run, elapsed())
        return run

    def refine(i: int, target: tuple[float, float] | None) -> Run:
        first = book.short[i]
        u, cost, nfev = local(first.u_end, max_nfev, target)
        at_hit = target is not None and cost <= target[0]
        run = Run(i, first.origin, first.u_start, u, cost, first.nfev + nfev, True, at_hit)
        book.add("refined", run, elapsed())
        return run

    def finish(i: int) -> Run:
        first = book.refined[i]
        u, cost, nfev = local(first.u_end, max_nfev, None)
        run = Run(i, first.origin, first.u_start, u, cost, first.nfev + nfev, True, False, True)
        book.add("finished", run, elapsed())
        return run

    def refine_all(indices: list[int], target: tuple[float, float] | None) -> None:
        todo = [i for i in indices if i not in book.refined]
        _each(executor, lambda i: refine(i, target), todo)

    stopped = "start budget"
    n = 0
    chosen: set[int] = set()
    # costs of the refinements run to convergence, in the order the batches made them (a
    # resumed ledger may hold later ones, which the targets must not see)
    converged: list[float] = []
    while n < settings.starts:
        batch = list(range(n, min(n + settings.batch, settings.starts)))
        n = batch[-1] + 1
        _each(executor, short_run, [i for i in batch if i not in book.short])
        # the choice depends on the batches so far only, not on what a ledger holds beyond
        waiting = sorted(
            (i for i in range(n) if i not in chosen and math.isfinite(book.short[i].cost)),
            key=lambda i: (book.short[i].cost, i),
        )[: settings.refine]
        chosen.update(waiting)
        if waiting and not converged:  # the lowest short fit to convergence, alone
            refine_all(waiting[:1], None)
            converged.append(book.refined[waiting[0]].cost)
            waiting = waiting[1:]
        if waiting:  # the others only until they reach the best so far (a hit), side by side
            best_so_far = min(converged)
            tol_so_far = tolerance(best_so_far, n_residuals, p)
            refine_all(waiting, (best_so_far + tol_so_far, tol_so_far))
            converged += [book.refined[i].cost for i in waiting if not book.refined[i].at_hit]
        runs = _final_runs(book, n, chosen)
        best = min(r.cost for r in runs)
        tol = tolerance(best, n_residuals, p)
        hits = sum(r.cost <= best + tol for r in runs)
        if progress is not None:
            progress(f"{n} starts, best cost {best:.6g} reached by {hits}")
        if hits >= settings.hits:
            stopped = "hits"
            break
        at_minimum = settings.start_minimum_stops and n < settings.starts
        if at_minimum and _start_at_its_minimum(book, runs, best, tol, chosen):
            stopped = "start at its minimum"
            break
        if settings.budget_s is not None and elapsed() >= settings.budget_s and n < settings.starts:
            stopped = "time budget"
            break
    finished: list[int] = []
    # only where the best was reached once (the fit is then flagged possibly not global),
    # not merely fewer times than ``hits`` asks: a fixed amount of work (``hits`` beyond the
    # starts, ``benchmarks/multistart.py`` part 3) whose best 4 starts reach needs no more
    if stopped == "start budget" and hits < 2 and settings.finish > 0:
        # ``at_hit`` ones too: a refinement ends "at a hit" once it is below the best so far
        # and its step gains less than the tolerance, also far below that best and still
        # descending (a random start's record: 3.1e-4 under a best of 2.0e-3)
        lowest = sorted(
            (i for i in chosen if math.isfinite(book.refined[i].cost)),
            key=lambda i: (book.refined[i].cost, i),
        )
        finished = lowest[: settings.finish]
        _each(executor, finish, [i for i in finished if i not in book.finished])
    runs = _final_runs(book, n, chosen, finished)
    costs = [r.cost for r in runs]
    best_run = min(runs, key=lambda r: (r.cost, r.index))
    tol = tolerance(best_run.cost, n_residuals, p)
    hits = sum(c <= best_run.cost + tol for c in costs)
    if progress is not None and finished:
        progress(f"{len(finished)} refinements continued: best cost {best_run.cost:.6g}")
    info = {
        "method": "multi-start (scrambled Sobol, seeded) + short trust-region fits",
        "starts": len(runs),
        "max_starts": settings.starts,
        "budget_s": settings.budget_s,
        "short_nfev": settings.short_nfev,
        "stopped": stopped,
        "finished": finished,
        "hits": int(hits),
        "hits_required": settings.hits,
        "possibly_not_global": bool(hits < 2),
        "best_cost": best_run.cost,
        "best_start": best_run.index,
        "start_cost_short_fit": book.short[0].cost if 0 in book.short else None,
        "tolerance_cost": tol,
        "chi2_p_95": equal_cost_tolerance(p),
        "n_residuals": int(n_residuals),
        "lower": lower.tolist(),
        "upper": upper.tolist(),
        "wall_time_s": elapsed(),
        "resumed_runs": book.resumed,
        "nfev": int(sum(r.nfev for r in runs)),
        "runs": [r.to_dict() for r in runs],
    }
    return best_run.u_end, info


def _start_at_its_minimum(
    book: Ledger, runs: list[Run], best: float, tol: float, chosen: set[int]
) -> bool:
    """Whether the user's start's refined fit is the best of ``runs`` and its short fit had
    already ended within the tolerance ``tol`` of it: the start sits at a minimum, and no
    start of the batches so far found a lower one nor reached it.  More starts are then
    spent on finding whether another start reaches it, which on a cranking record's
    12-parameter valleys none does (on the bundled campaign's two records, 8 more starts
    and 610-720 simulations each ended their closest 24 % and 160 % above it:
    benchmarks/README.md, issue 21, "Stopping rules that cut the main job"); the fit is
    flagged possibly not global all the same."""
    start = book.refined.get(0) if 0 in chosen else None
    best_run = min(runs, key=lambda r: (r.cost, r.index))
    return (
        start is not None
        and best_run is start
        and not start.at_hit
        and book.short[0].cost <= best + tol
    )


def _final_runs(book: Ledger, n: int, chosen: set[int], finished: Sequence[int] = ()) -> list[Run]:
    """Each of the first ``n`` starts' last word: its continued refinement where the search
    continued it (``finished``), else its refined fit where the batches so far refined it
    (``chosen``; a resumed ledger may hold refinements of later batches), else its short
    fit."""
    return [
        book.finished[i] if i in finished else book.refined[i] if i in chosen else book.short[i]
        for i in range(n)
    ]


def _each(executor: Executor | None, fn: Callable[[int], Run], indices: list[int]) -> None:
    """``fn`` for every index: one after another without an executor, else side by side
    from threads that share it (each fit's simulations go to the executor's workers)."""
    if executor is None or len(indices) <= 1:
        for i in indices:
            fn(i)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(indices), thread_name_prefix="start") as threads:
        for fut in [threads.submit(fn, i) for i in indices]:
            fut.result()
