"""Where simulations run: in this process, in worker processes, or on a Dask cluster.

pythonfmu FMUs hold the GIL while they step, so parallel work needs processes, never threads.
``executor(workers, scheduler)`` yields a ``concurrent.futures.Executor`` (or None for serial
work in this process): a ``ProcessPoolExecutor`` with ``workers`` processes (started with
"spawn": a forked child would inherit the parent's loaded FMU libraries mid-state), or with
``scheduler`` the executor of a ``distributed.Client`` — ``"local"`` starts a ``LocalCluster``
of ``workers`` single-threaded worker processes, anything else is a scheduler address.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait

from orchestrator.console import check_interrupt, start_worker, stop_workers


class SchedulerError(ValueError):
    """The Dask scheduler cannot be used (extra not installed, address unreachable)."""


def map_interruptible(executor: Executor | None, fn: Callable, *iterables: Iterable) -> list:
    """``list(executor.map(fn, ...))`` (or the built-in map without an executor) that honours a
    Ctrl-C between two results: under an `orchestrator.console.InterruptGuard` the signal only
    sets a flag, so a blocking wait on the workers would otherwise run to the end."""
    results = []
    for r in executor.map(fn, *iterables) if executor is not None else map(fn, *iterables):
        check_interrupt()
        results.append(r)
    return results


def completed_interruptibly(futures: Iterable[Future], poll: float = 0.5) -> Iterator[Future]:
    """``as_completed(futures)`` that honours a Ctrl-C within ``poll`` seconds: whole-record
    fits take minutes each, and a plain wait would hold the command until one ends (the
    fits themselves stop at their next simulation, ``check_interrupt``)."""
    pending = set(futures)
    while pending:
        done, pending = wait(pending, timeout=poll, return_when=FIRST_COMPLETED)
        check_interrupt()
        yield from done


def default_workers() -> int:
    return os.cpu_count() or 1


def _start_worker(parent: int, scratch: str, warm: Callable[[], None] | None) -> None:
    """Worker-process initializer: Ctrl-C / SIGHUP are the parent's, temporary files go under
    ``scratch``, the worker ends when the parent is gone (`orchestrator.console.start_worker`);
    then ``warm`` (e.g. make the FMU instances, ``estimation.residuals.warm_up``)."""
    start_worker(parent, scratch)
    if warm is not None:
        warm()


def _started() -> None:
    """A task that does nothing: submitted once per worker, it starts the pool at once."""


@contextlib.contextmanager
def executor(
    workers: int = 1, scheduler: str | None = None, warm: Callable[[], None] | None = None
) -> Iterator[Executor | None]:
    """The executor for ``workers`` / ``scheduler``; shut down (cluster closed) on exit.

    With ``warm`` (picklable, must not raise) the process pool's workers start at once and
    run it first, so that their start-up (interpreter, imports, FMU instances) overlaps what
    the caller does next instead of delaying the first simulations (Dask workers are left
    to start as they do).
    """
    if scheduler is None:
        if workers <= 1:
            yield None
            return
        # The workers' temporary files (extracted FMUs) go into one folder removed here: a
        # worker stopped by an interrupt runs no clean-up of its own.
        scratch = tempfile.mkdtemp(prefix="estimation-workers-")
        pool = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker,
            initargs=(os.getpid(), scratch, warm),
        )
        try:
            if warm is not None:
                for _ in range(workers):  # a worker is spawned per task while none is idle
                    pool.submit(_started)
            yield pool
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM, SIGHUP) or failed: the workers end now, not after
            # their current task (a whole-record fit takes minutes; its checkpoint is on disk).
            stop_workers(pool)
            raise
        else:
            pool.shutdown(wait=True, cancel_futures=True)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        return
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise SchedulerError(
            f"--scheduler {scheduler}: Dask distributed is not installed "
            "(pip install 'crank-cosim[dask]')"
        ) from None
    with contextlib.ExitStack() as stack:
        if scheduler == "local":
            # The workers' files (Dask's scratch space) go into a folder removed at the end,
            # also after an interrupt (as the process pool's).
            scratch = tempfile.mkdtemp(prefix="estimation-dask-")
            stack.callback(shutil.rmtree, scratch, ignore_errors=True)
            stack.enter_context(dask.config.set({"temporary-directory": scratch}))
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=max(workers, 1),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    # The scheduler's HTTP server (metrics) listens anyway, by default on the
                    # dashboard's 8787: a free port instead, not a warning when it is taken.
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                    # Distributed's own log lines (a task cancelled by an interrupt, a worker
                    # stopped with its nanny) are no message for the user: a task's failure
                    # reaches the caller as its exception, an interrupt as one line.
                    silence_logs=logging.CRITICAL,
                    # The workers' own temporary files (extracted FMUs) go there too: a
                    # worker its nanny stops in the middle of a task (a whole short fit,
                    # ``optimiser.short_fit_task``) runs no clean-up of its own.
                    env={"TMPDIR": scratch},
                )
            )
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=5))
            except (OSError, TimeoutError, ValueError) as e:
                raise SchedulerError(f"--scheduler {scheduler}: cannot connect: {e}") from None
        yield client.get_executor()
