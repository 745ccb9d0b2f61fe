"""One fit of a stage as a task: a record's own fit (with its further starts), the joint fit
or a refit, and ``--fix-undetermined``'s second pass; the finished fits' checkpoints.

A task runs in a thread of the main process and sends its simulations to the stage's shared
executor (``optimiser.fit``); its evaluations go to its ``*.evals`` checkpoint, its result to
``*.result.pkl`` (``saved_result`` reads one back when a stopped run resumes).
"""

from __future__ import annotations

import copy
import pickle
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .joint import JointResiduals
from .multistart import MultiStart
from .optimiser import FitResult, fit
from .progress import Reporter
from .space import ParameterSpace
from .stage_inputs import StageOptions


class RecordError(RuntimeError):
    """One record could not be fitted; it is reported and the other records go on."""


@dataclass
class FitTask:
    """Picklable description of one fit (one record, or the joint fit), run by ``run_task``."""

    label: str
    residuals: Any
    options: StageOptions
    checkpoint: Path
    fix_undetermined: bool
    x0: np.ndarray | None = None
    """Scaled start (default: the space's start values)."""
    own_fit: bool = False
    """A record's own fit: ``options.extra_starts`` are tried too, over its start (joint fits
    and refits start from one chosen point)."""
    seeds: tuple[tuple[str, np.ndarray], ...] = ()
    """Labelled scaled points the multi-start phase starts from after ``x0``, before its
    Sobol points (the joint fit's other candidates)."""
    short_residuals: Any = None
    """Cheaper residuals the multi-start's short fits descend on (``optimiser.fit``)."""


def _fit_kwargs(options: StageOptions) -> dict[str, Any]:
    return {
        "max_nfev": options.max_nfev,
        "fd_step": options.fd_step,
        "multistart": MultiStart(
            starts=options.starts,
            budget_s=options.budget_s,
            seed=options.seed,
            short_nfev=options.short_nfev,
        ),
        "ftol": options.ftol,
    }


def run_task(
    task: FitTask, executor: Executor | None = None, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Fit; with ``fix_undetermined`` refit with the undetermined parameters fixed at their
    start values.

    Returns {"result": FitResult, "first_pass": FitResult | None, "fixed": [...]}.
    """
    kwargs = {**_fit_kwargs(task.options), "short_residuals": task.short_residuals}
    first = fit(
        task.residuals,
        x0=task.x0,
        executor=executor,
        checkpoint=task.checkpoint,
        progress=progress,
        seeds=task.seeds,
        **kwargs,
    )
    if task.own_fit:
        first = _other_starts(task, first, kwargs, executor, progress)
    if not first.fit:
        raise RecordError(f"the simulation fails even at the best point: {first.last_error}")
    if not task.fix_undetermined:
        return {"result": first, "first_pass": None, "fixed": []}
    return refit_without_undetermined(task, first, executor, progress)


def _other_starts(task, first: FitResult, kwargs, executor, progress) -> FitResult:
    """``first`` or the lowest-cost fit from ``options.extra_starts`` over the task's start
    (each with its own checkpoint), whichever simulates and has the lower cost."""
    space = task.residuals.space
    own = space.start if task.x0 is None else space.unscale(task.x0)
    for k, values in enumerate(task.options.extra_starts, 1):
        start = dict(zip(space.names, np.asarray(own).tolist(), strict=True))
        start.update({n: v for n, v in values.items() if n in start})
        other = fit(
            task.residuals,
            x0=space.scale([start[n] for n in space.names]),
            executor=executor,
            checkpoint=task.checkpoint.with_suffix(f".start{k}.evals"),
            progress=progress,
            **kwargs,
        )
        if other.fit and (not first.fit or other.ssr < first.ssr):
            first = other
    return first


def refit_without_undetermined(task, first: FitResult, executor, progress) -> dict[str, Any]:
    """``--fix-undetermined``: ``first`` again with its undetermined parameters fixed at their
    start values, from its values of the others ({"result", "first_pass", "fixed"})."""
    keep = [n for n in first.names if n not in first.verdict.undetermined]
    fixed = [n for n in first.names if n in first.verdict.undetermined]
    if not fixed or not keep:
        return {"result": first, "first_pass": None, "fixed": []}
    kwargs = {**_fit_kwargs(task.options), "multistart": None}  # no short fits either
    second = _refit(task, first, keep, ".refit.evals", kwargs, executor, progress)
    return {"result": second, "first_pass": first, "fixed": fixed}


def _refit(task, first, keep, suffix, kwargs, executor, progress) -> FitResult:
    """Fit again with only ``keep`` free (the others at their start values), from ``first``."""
    sub = task.residuals.space.subset(keep)
    x0 = sub.scale([first.values[n] for n in keep])
    return fit(
        _with_space(task.residuals, sub),
        x0=x0,
        executor=executor,
        checkpoint=task.checkpoint.with_suffix(suffix),
        progress=progress,
        **kwargs,
    )


def _with_space(residuals: Any, space: ParameterSpace) -> Any:
    """A copy of ``residuals`` over ``space`` (each record keeps its own operating point)."""
    clone = copy.copy(residuals)
    if isinstance(residuals, JointResiduals):
        clone.parts = [_with_space(p, space) for p in residuals.parts]
        clone.space = space
    else:
        clone.space = space.with_base(residuals.space.base)
    return clone


def timed_task(task: FitTask, executor=None, progress=None):
    """``run_task`` and its wall time [s]: (outcome, seconds), as a checkpoint keeps them."""
    t0 = time.perf_counter()
    outcome = run_task(task, executor, progress)
    return outcome, time.perf_counter() - t0


def failure_line(e: BaseException) -> str:
    """A failed fit or simulation in estimates.json: the exception's type and first line."""
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"


def saved_result(done: Path, reporter: Reporter, width: int = 2) -> tuple[Any, ...] | None:
    """A fit's finished result from its checkpoint ``done`` (outcome, wall time, and for the
    joint fit its start and the candidates' costs: ``width`` fields), or None when there is
    none.  A damaged one (empty or truncated by a kill or a full disk, or not such a tuple)
    is said and redone: its evaluations are in the ``*.evals`` file beside it, so the refit
    replays them instead of simulating again."""
    if not done.exists():
        return None
    try:
        saved = pickle.loads(done.read_bytes())
        if not (isinstance(saved, tuple) and len(saved) == width and isinstance(saved[0], dict)):
            raise TypeError(f"holds a {type(saved).__name__}, not (outcome, wall, …)")
    except (OSError, EOFError, pickle.UnpicklingError, ValueError, TypeError, AttributeError) as e:
        reporter.note(f"checkpoint {done} is damaged ({type(e).__name__}); redoing that fit")
        return None
    return saved
