"""Where a parallel phase's wall time goes: every task's start, end and CPU, taken in the worker.

On a shared machine a 1 → 2 workers wall-time ratio moves with the other users' load, but the
shape of the work does not: how many tasks were in flight when, and how much of it could have
run side by side.  ``TimedExecutor`` wraps any ``concurrent.futures.Executor`` (the process
pool, a Dask client's executor) and runs each task inside ``_timed``, which takes the worker's
own monotonic clock (``time.perf_counter``: CLOCK_MONOTONIC, one clock for all processes on
Linux) and CPU time (``time.process_time``) around it; ``summary`` turns the records into

* the time with 0, 1, 2, … tasks in flight, and each worker's CPU;
* **epochs**: stretches in which some submitted task has not yet come back, separated by the
  main process's own work (no task in flight: the optimiser's linear algebra, the dispatch);
* **the figure the timeline supports**: T₁ = Σ task CPU + the main process's gaps, against
  T_w = Σ over epochs of max(longest task, Σ task CPU / w) + the same gaps — what w workers
  would take with every task at its CPU cost and no dispatch latency (a lower bound on T_w
  where tasks within an epoch depend on each other: then an upper bound on the speed-up).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import Any


def _timed(fn: Callable, args: tuple, kwargs: dict) -> tuple[Any, float, float, float, int]:
    """Worker side: (fn's result, start, end, CPU seconds, the worker's pid)."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn(*args, **kwargs)
    return out, t0, time.perf_counter(), time.process_time() - c0, os.getpid()


@dataclass
class Task:
    name: str
    submitted: float
    received: float = float("nan")
    start: float = float("nan")
    end: float = float("nan")
    cpu: float = float("nan")
    pid: int = 0


class TimedExecutor(Executor):
    """``inner`` with every task timed in its worker (``_timed``); ``tasks`` holds them."""

    def __init__(self, inner: Executor) -> None:
        self.inner = inner
        self.tasks: list[Task] = []
        self._lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        task = Task(getattr(fn, "__name__", str(fn)), time.perf_counter())
        with self._lock:
            self.tasks.append(task)
        outer: Future = Future()
        inner = self.inner.submit(_timed, fn, args, kwargs)

        def done(f: Future) -> None:
            task.received = time.perf_counter()
            try:
                out, task.start, task.end, task.cpu, task.pid = f.result()
            except BaseException as e:  # handed on to the caller's future
                outer.set_exception(e)
            else:
                outer.set_result(out)

        inner.add_done_callback(done)
        return outer

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self.inner.shutdown(wait=wait, cancel_futures=cancel_futures)


def summary(tasks: list[Task], t0: float, t1: float, workers: int) -> dict[str, Any]:
    """The window [t0, t1]'s timeline of ``tasks`` (see the module)."""
    done = [t for t in tasks if t.end == t.end and t0 <= t.submitted <= t1]
    events = sorted(
        [(min(max(t.start, t0), t1), 1) for t in done]
        + [(min(max(t.end, t0), t1), -1) for t in done]
    )
    in_flight: dict[int, float] = {}
    level, last = 0, t0
    for when, step in events:
        in_flight[level] = in_flight.get(level, 0.0) + when - last
        level, last = level + step, when
    in_flight[0] = in_flight.get(0, 0.0) + t1 - last
    # epochs: a task is out from its submission to its result's arrival in the main process
    epochs: list[list[Task]] = []
    gaps, reach = 0.0, t0
    for task in sorted(done, key=lambda t: (t.submitted, t.received)):
        if not epochs or task.submitted > reach:
            gaps += max(task.submitted - reach, 0.0)
            epochs.append([])
        epochs[-1].append(task)
        reach = max(reach, task.received)
    gaps += max(t1 - reach, 0.0)
    cpu = [t.cpu for t in done]
    t_1 = sum(cpu) + gaps
    t_w = sum(max(max(e.cpu for e in ep), sum(e.cpu for e in ep) / workers) for ep in epochs)
    per_worker: dict[int, float] = {}
    for t in done:
        per_worker[t.pid] = per_worker.get(t.pid, 0.0) + t.cpu
    names: dict[str, list[float]] = {}
    for t in done:
        names.setdefault(t.name, []).append(t.cpu)
    single = [ep for ep in epochs if len(ep) == 1]
    return {
        "wall_s": t1 - t0,
        "tasks": len(done),
        "task_cpu_s": sum(cpu),
        "by_function": {k: {"tasks": len(v), "cpu_s": sum(v)} for k, v in names.items()},
        "in_flight_s": dict(sorted(in_flight.items())),
        "cpu_per_worker_s": sorted(per_worker.values(), reverse=True),
        "epochs": len(epochs),
        "single_task_epochs": len(single),
        "single_task_epochs_cpu_s": sum(ep[0].cpu for ep in single),
        "main_gaps_s": gaps,
        "supported_t1_s": t_1,
        f"supported_t{workers}_s": t_w + gaps,
        "supported_speed_up": t_1 / (t_w + gaps) if t_w + gaps > 0 else float("nan"),
        "first_start_per_worker_s": sorted(
            min(t.start for t in done if t.pid == pid) - t0 for pid in per_worker
        ),
        "raw": [
            [t.name, t.submitted - t0, t.start - t0, t.end - t0, t.received - t0, t.cpu, t.pid]
            for t in done
        ],
    }
