"""``benchmarks/timeline.py``: the timeline of a parallel phase from its tasks' own clocks
(tasks in flight, the main process's gaps, the 1 → 2 workers ratio the tasks' CPU supports),
and the wrapper that times each task in its worker without changing what the caller gets."""

from __future__ import annotations

import importlib.util
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def timeline():
    spec = importlib.util.spec_from_file_location("timeline", ROOT / "benchmarks" / "timeline.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["timeline"] = module  # the wrapped tasks pickle by reference
    spec.loader.exec_module(module)
    return module


def test_a_parallel_pair_then_a_lone_task_supports_1_5x(timeline):
    """Two 1 s tasks side by side, 0.5 s of the main process's own work, then one 1 s task:
    1 s with two running, 1 s with one, 0.5 s with none; 2 workers could do at best
    (1 + 1 + 0.5) s what one worker does in (3 + 0.5) s."""
    Task = timeline.Task
    tasks = [
        Task("a", 0.0, 1.0, 0.0, 1.0, 1.0, 1),
        Task("b", 0.0, 1.0, 0.0, 1.0, 1.0, 2),
        Task("c", 1.5, 2.5, 1.5, 2.5, 1.0, 1),
    ]
    out = timeline.summary(tasks, 0.0, 2.5, 2)
    assert out["in_flight_s"] == pytest.approx({0: 0.5, 1: 1.0, 2: 1.0})
    assert (out["epochs"], out["single_task_epochs"]) == (2, 1)
    assert out["main_gaps_s"] == pytest.approx(0.5)
    assert out["supported_speed_up"] == pytest.approx(3.5 / 2.5)
    assert out["cpu_per_worker_s"] == pytest.approx([2.0, 1.0])


def _fails(x: int) -> int:
    raise ValueError(f"no {x}")


def test_the_wrapper_hands_on_results_and_errors_and_times_each_task(timeline):
    with ThreadPoolExecutor(2) as pool:
        ex = timeline.TimedExecutor(pool)
        assert list(ex.map(abs, [-1, -2, 3])) == [1, 2, 3]
        with pytest.raises(ValueError, match="no 4"):
            ex.submit(_fails, 4).result()
    assert [t.name for t in ex.tasks] == ["abs", "abs", "abs", "_fails"]
    done = ex.tasks[:3]
    assert all(t.submitted <= t.start <= t.end <= t.received for t in done)
