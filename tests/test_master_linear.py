"""Coupling error of the master on a linear system with a known solution.

x1' = -0.5 x1 + 2 x2,  x2' = -2 x1 - x2, split into two FMUs that integrate their own state
exactly for an input held over the step. All error left is the master's: it must fall with the
communication step at the order each algorithm promises, and the adaptive step must keep each
step's true local error within its tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)
from scipy.linalg import expm

from orchestrator import (
    Component,
    ConfigurationError,
    Connection,
    ConvergenceError,
    ConvergenceWarning,
    Master,
    MasterOptions,
    System,
)

MATRIX = np.array([[-0.5, 2.0], [-2.0, -1.0]])
X0 = np.array([1.0, 0.0])
STEPS = (0.1, 0.05, 0.025, 0.0125)


def linear_system(fmus: dict) -> System:
    return System(
        "linear",
        [
            Component("A", fmus["lag"], {"a": 0.5, "b": 2.0, "x0": X0[0]}),
            Component("B", fmus["lag"], {"a": 1.0, "b": -2.0, "x0": X0[1]}),
        ],
        [Connection("B", "x", "A", "u"), Connection("A", "x", "B", "u")],
    )


def states(result) -> np.ndarray:
    return np.column_stack([result["A.x"], result["B.x"]])


def exact(t: float, x: np.ndarray = X0) -> np.ndarray:
    return expm(MATRIX * t) @ x


def final_error(system: System, stop: float = 2.0, **options) -> float:
    with Master(system, MasterOptions(**options)) as m:
        result = m.run(stop)
    return float(np.max(np.abs(states(result)[-1] - exact(stop))))


def observed_order(system: System, steps=STEPS, **options) -> tuple[float, np.ndarray]:
    errors = np.array([final_error(system, step=h, **options) for h in steps])
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0]), errors


@pytest.mark.parametrize(
    ("algorithm", "extrapolation", "expected"),
    [("jacobi", 0, 1), ("jacobi", 1, 2), ("gauss-seidel", 0, 1), ("gauss-seidel", 1, 2)],
)
def test_global_error_falls_at_the_expected_order(master_fmus, algorithm, extrapolation, expected):
    slope, errors = observed_order(
        linear_system(master_fmus), algorithm=algorithm, extrapolation=extrapolation
    )
    assert abs(slope - expected) < 0.15, (slope, errors)


def test_gauss_seidel_beats_jacobi_at_order_zero(master_fmus):
    system = linear_system(master_fmus)
    jacobi = final_error(system, step=0.05, algorithm="jacobi")
    gauss_seidel = final_error(system, step=0.05, algorithm="gauss-seidel")
    assert gauss_seidel < 0.3 * jacobi


@pytest.mark.parametrize(("extrapolation", "expected"), [(0, 1), (1, 2)])
def test_strong_coupling_converges_at_the_expected_order(master_fmus, extrapolation, expected):
    system = linear_system(master_fmus)
    slope, errors = observed_order(
        system, steps=STEPS[1:], algorithm="jacobi", strong_coupling=True,
        extrapolation=extrapolation,
    )  # fmt: skip
    assert abs(slope - expected) < 0.2, (slope, errors)
    with Master(system, MasterOptions(step=0.05, strong_coupling=True)) as m:
        summary = m.run(1.0).summary
    assert summary["coupling_iterations"] >= summary["steps"]  # it really iterated


def test_fixed_step_grid_and_exact_stop_time(master_fmus):
    calls = []
    with Master(linear_system(master_fmus), MasterOptions(step=0.03)) as m:
        result = m.run(0.1, progress=lambda t, stop: calls.append((t, stop)))
    np.testing.assert_allclose(result.time, [0.0, 0.03, 0.06, 0.09, 0.1], rtol=0, atol=1e-15)
    assert result.time[-1] == 0.1
    assert calls == [(t, 0.1) for t in result.time[1:]]
    assert result.summary["steps"] == 4


def test_adaptive_step_keeps_local_error_within_tolerance_and_rejects(master_fmus):
    rtol = atol = 1e-5
    options = MasterOptions(adaptive=True, step=0.5, rtol=rtol, atol=atol, extrapolation=1)
    with Master(linear_system(master_fmus), options) as m:
        result = m.run(4.0)
    summary = result.summary
    assert result.time[-1] == 4.0
    assert summary["rejected_steps"] >= 1  # the initial 0.5 s step is far too large
    h = np.diff(result.time)
    assert h[0] < 0.5 and h.max() > 4 * h.min()  # the step adapts
    # True local error of every accepted step: exact solution restarted from the master's state.
    x = states(result)
    local = np.array([exact(dt, xi) for dt, xi in zip(h, x[:-1], strict=True)]) - x[1:]
    scaled = np.abs(local) / (atol + rtol * np.abs(x[1:]))
    assert scaled.max() <= 1.0, scaled.max()
    # Tighter tolerance: more steps and a smaller global error.
    tight = MasterOptions(
        adaptive=True, step=0.5, rtol=rtol / 100, atol=atol / 100, extrapolation=1
    )
    with Master(linear_system(master_fmus), tight) as m:
        tighter = m.run(4.0)
    errors = [np.abs(states(r)[-1] - exact(4.0)).max() for r in (result, tighter)]
    assert tighter.summary["steps"] > 2 * summary["steps"]
    assert errors[1] < 0.2 * errors[0]


def test_adaptive_step_respects_h_max_and_intermediate_stops(master_fmus):
    options = MasterOptions(adaptive=True, step=0.01, rtol=1e-3, atol=1e-3, h_max=0.05)
    with Master(linear_system(master_fmus), options) as m:
        m.start()
        m.advance_to(0.333)
        assert m.time == 0.333
        m.advance_to(1.0)
        result = m.result()
    assert np.diff(result.time).max() <= 0.05 + 1e-15
    assert 0.333 in result.time and result.time[-1] == 1.0


def test_result_since_gives_the_rows_from_there_on(master_fmus):
    """``result(since=k)``: row k onwards of the whole recording, the same values (a chunked
    caller reads each chunk once)."""
    with Master(linear_system(master_fmus), MasterOptions(step=0.05)) as m:
        m.start()
        m.advance_to(0.5)
        k = m.result().time.size - 1  # the first chunk's end
        m.advance_to(1.0)
        chunk, whole = m.result(since=k), m.result()
    assert chunk.time[0] == 0.5 and chunk.time.size == whole.time.size - k == 11
    assert np.array_equal(chunk.values, whole.values[k:])
    assert np.array_equal(chunk["A.x"], whole["A.x"][k:])


def test_adaptive_step_at_h_min_raises_or_warns(master_fmus):
    strict = dict(adaptive=True, step=0.1, rtol=1e-12, atol=1e-12, h_min=0.05)
    with (
        Master(linear_system(master_fmus), MasterOptions(**strict)) as m,
        pytest.raises(ConvergenceError, match=r"step size control.*h_min"),
    ):
        m.run(1.0)
    options = MasterOptions(**strict, on_nonconvergence="warn")
    with (
        Master(linear_system(master_fmus), options) as m,
        pytest.warns(ConvergenceWarning, match="step size control"),
    ):
        result = m.run(0.2)
    assert result.time[-1] == 0.2
    assert result.summary["events"] and result.summary["events"][0]["what"] == "step size control"


def test_summary_reports_timing_and_counts(master_fmus):
    with Master(linear_system(master_fmus), MasterOptions(step=0.01)) as m:
        summary = m.run(1.0).summary
    assert summary["steps"] == 100
    for name in ("A", "B"):
        fmu = summary["fmus"][name]
        assert fmu["calls"]["fmi2DoStep"] == 100
        assert fmu["time"]["fmi2DoStep"] > 0 and fmu["total_time"] > 0
    assert 0 < summary["fmu_time"] < summary["wall_time"]
    assert 0 < summary["master_share"] < 1
    assert summary["real_time_factor"] > 0
    assert summary["order"] == ["A", "B"] and summary["loops"] == []


def test_explicit_gauss_seidel_order_and_result_access(master_fmus):
    system = linear_system(master_fmus)
    with Master(system, MasterOptions(step=0.05, order=("B", "A"))) as m:
        result = m.run(1.0)
    assert result.summary["order"] == ["B", "A"]
    columns = result.as_dict()
    assert list(columns) == ["time", "A.x", "B.x"] and "B.x" in result
    np.testing.assert_array_equal(columns["B.x"], result["B.x"])
    with pytest.raises(KeyError, match=r"did you mean A\.x"):
        result["A.y"]
    with pytest.raises(ConfigurationError, match="must list every component once"):
        Master(system, MasterOptions(order=("A",)))
