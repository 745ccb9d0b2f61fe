"""Algebraic loops: detection from the declared dependencies, solution, and failure reports.

Source (U = E - R·I, E' = -I/C) feeds a resistive load (I = U/R_L): both outputs depend
directly on the other FMU's output, a loop with gain R/R_L = 0.75 like the cranking system's
battery/starter loop at standstill. Its exact solution at every instant is I = E/(R + R_L).
"""

from __future__ import annotations

import shutil
import warnings
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)

from orchestrator import (
    Component,
    ComponentInterface,
    Connection,
    ConvergenceError,
    ConvergenceWarning,
    CouplingGraph,
    Master,
    MasterOptions,
    System,
)
from orchestrator.slave import Slave

E0, R, C, R_L = 24.0, 3.0, 1.0, 4.0
RECORD = ("Source.E", "Source.U", "Source.I", "Load.U", "Load.I")


def loop_system(fmus: dict) -> System:
    return System(
        "loop",
        [
            Component("Source", fmus["source"], {"E0": E0, "R": R, "C": C}),
            Component("Load", fmus["load"], {"R_L": R_L}),
        ],
        [Connection("Source", "U", "Load", "U"), Connection("Load", "I", "Source", "I")],
    )


def run(fmus: dict, stop: float = 1.0, **options):
    with Master(loop_system(fmus), MasterOptions(record=RECORD, **options)) as m:
        return m.run(stop)


@pytest.mark.parametrize("solver", ["newton", "fixed-point"])
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_loop_is_solved_at_initialization_and_every_point(master_fmus, solver, algorithm):
    tol = 1e-10
    result = run(
        master_fmus, step=0.01, algorithm=algorithm, loop_solver=solver, loop_rtol=tol,
        loop_atol=tol,
    )  # fmt: skip
    exact_current = result["Source.E"] / (R + R_L)
    assert result["Load.I"][0] == pytest.approx(E0 / (R + R_L), rel=1e-9)  # at t = 0 too
    np.testing.assert_allclose(result["Load.I"], exact_current, rtol=1e-8)
    np.testing.assert_allclose(result["Load.U"], result["Source.U"], rtol=1e-8)  # inputs = outputs
    np.testing.assert_allclose(result["Source.I"], result["Load.I"], rtol=1e-8)
    summary = result.summary
    assert summary["loops"] == [
        "Source.U -> Load.U, Load.I -> Source.I (iterated: Source.U -> Load.U)"
    ]
    # Twice at initialization (in and after initialization mode), then once per step.
    assert summary["loop_solves"] == summary["steps"] + 2
    # The loop is linear: Newton reuses its Jacobian (one update per solve), Aitken's
    # relaxation is a secant step (two updates); plain fixed point would need ~80 (0.75^k).
    limit = 1 if solver == "newton" else 2
    assert 1 <= summary["max_loop_iterations"] <= limit
    # The remaining error is the dynamics' first-order coupling error (explicit in E).
    assert abs(result["Source.E"][-1] - E0 * np.exp(-1.0 / (C * (R + R_L)))) < 5e-3


def test_plain_jacobi_without_loop_solving_is_measurably_off(master_fmus):
    result = run(master_fmus, step=0.01, algorithm="jacobi", loop_solver="none")
    error = result["Load.I"] - result["Source.E"] / (R + R_L)
    # One pass from the start values: Load sees U = E0, so I = E0/R_L instead of E0/(R+R_L).
    assert error[0] == pytest.approx(E0 / R_L - E0 / (R + R_L), rel=1e-9)  # 2.57 A, 75 %
    # Each later point repeats one pass: the error shrinks only by the loop gain -R/R_L.
    np.testing.assert_allclose(error[1:6] / error[:5], -R / R_L, rtol=0.05)
    assert np.abs(result["Load.U"] - result["Source.U"])[0] > 10.0  # inputs inconsistent
    assert result.summary["loop_iterations"] == 0


def test_strong_coupling_and_adaptive_steps_with_a_loop(master_fmus):
    for options in (
        dict(algorithm="jacobi", strong_coupling=True, step=0.02, extrapolation=1),
        dict(adaptive=True, step=0.1, rtol=1e-6, atol=1e-6, extrapolation=1),
    ):
        result = run(master_fmus, **options)
        np.testing.assert_allclose(result["Load.I"], result["Source.E"] / (R + R_L), rtol=1e-8)
        assert abs(result["Source.E"][-1] - E0 * np.exp(-1.0 / (C * (R + R_L)))) < 1e-3


def test_nonconvergence_raises_a_clear_error(master_fmus):
    options = dict(loop_solver="fixed-point", loop_max_iterations=1, loop_rtol=1e-15, loop_atol=0)
    with pytest.raises(ConvergenceError) as info:
        run(master_fmus, **options)
    error = info.value
    text = str(error)
    assert "algebraic loop Source.U -> Load.U, Load.I -> Source.I" in text
    assert "at t = 0 s" in text and "scaled residual" in text and "F(x) =" in text
    assert error.time == 0.0 and error.iterations == 1 and error.error > 1.0


def test_nonconvergence_can_warn_and_record(master_fmus):
    options = dict(
        loop_solver="fixed-point", loop_max_iterations=1, loop_rtol=1e-15, loop_atol=0,
        on_nonconvergence="warn", step=0.1,
    )  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run(master_fmus, **options)
    assert any(issubclass(w.category, ConvergenceWarning) for w in caught)
    events = result.summary["events"]
    assert len(events) >= result.summary["steps"]
    assert {"time", "what", "error", "iterations", "detail"} <= set(events[0])
    assert result.time[-1] == 1.0


def _interface(inputs, outputs, feedthrough):
    return ComponentInterface(
        tuple(inputs), tuple(outputs), {o: frozenset(d) for o, d in feedthrough.items()}
    )


def cranking_graph(starter_feedthrough: bool) -> CouplingGraph:
    """The cranking system's structure (MODEL.md section A), without FMUs."""
    inputs = ("U_b", "omega") if starter_feedthrough else ()
    interfaces = {
        "Battery": _interface(["I"], ["U_b", "SOC"], {"U_b": ["I"], "SOC": []}),
        "Starter": _interface(["U_b", "omega"], ["I", "T_em"], {"I": inputs, "T_em": inputs}),
        "Engine": _interface(["T_em"], ["omega", "rpm"], {"omega": [], "rpm": []}),
    }
    connections = [
        Connection("Battery", "U_b", "Starter", "U_b"),
        Connection("Starter", "I", "Battery", "I"),
        Connection("Starter", "T_em", "Engine", "T_em"),
        Connection("Engine", "omega", "Starter", "omega"),
    ]
    return CouplingGraph(interfaces, connections)


def test_graph_finds_the_cranking_loop_and_gauss_seidel_order():
    model2 = cranking_graph(starter_feedthrough=True)
    assert len(model2.loops) == 1
    loop = model2.loops[0]
    assert sorted(loop.connections) == [0, 1] and len(loop.tears) == 1
    assert model2.gauss_seidel_order()[0] == "Engine"  # no feedthrough: steps first
    assert model2.feedthrough_components == {"Battery", "Starter"}
    model1 = cranking_graph(starter_feedthrough=False)  # the starter current is a state
    assert model1.loops == ()
    assert model1.gauss_seidel_order() == ("Starter", "Battery", "Engine")


def test_undeclared_dependencies_mean_feedthrough(master_fmus, tmp_path):
    """FMI 2.0: an output without a `dependencies` attribute depends on every input."""
    unpacked = tmp_path / "lag"
    with zipfile.ZipFile(master_fmus["lag"]) as zf:
        zf.extractall(unpacked)
    declared = Slave("declared", unpacked)
    try:
        assert declared.interface.feedthrough == {"x": frozenset()}
    finally:
        declared.close()
    md = unpacked / "modelDescription.xml"
    root = ET.parse(md).getroot()
    for unknown in root.iter("Unknown"):
        del unknown.attrib["dependencies"]
    ET.ElementTree(root).write(md)
    undeclared = Slave("undeclared", unpacked)
    try:
        assert undeclared.interface.feedthrough == {"x": frozenset({"u"})}
    finally:
        undeclared.close()
    shutil.rmtree(unpacked)


def test_scalar_newton_takes_the_iterates_of_the_general_one_bit_for_bit():
    """`newton` on one variable runs a float-only copy of the algorithm: same bits, all paths.

    A nonlinear loop x = F(x) whose gain drifts from solve to solve, as the cranking loop's
    does with the speed: the first solve builds the Jacobian by finite differences, later
    ones reuse and Broyden-update it, and a jump in the drift makes an iteration miss the
    halving test, so the Jacobian is rebuilt there.
    """
    from orchestrator.loops import Tolerance, _newton_scalar, _newton_vector

    tol = Tolerance(rtol=1e-12, atol=1e-12)
    paths = {"scalar": _newton_scalar, "vector": _newton_vector}
    inverse = dict.fromkeys(paths)
    x0 = {name: [20.0] for name in paths}
    rebuilt = 0
    for k in range(60):
        gain = -0.15 - 0.002 * k - (0.5 if k == 30 else 0.0)

        def F(x: list[float], gain: float = gain, k: int = k) -> list[float]:
            return [24.0 + 0.1 * k + gain * x[0] + 1e-3 * x[0] ** 2]

        out = {}
        for name, solve in paths.items():
            out[name] = solve(F, x0[name], tol, 50, inverse[name])
            inverse[name] = out[name][1]
            x0[name] = out[name][0].x
        (scalar, h_scalar), (vector, h_vector) = out["scalar"], out["vector"]
        assert scalar.converged
        assert scalar.x == vector.x and scalar.fx == vector.fx  # floats compared exactly
        assert (scalar.iterations, scalar.evaluations) == (vector.iterations, vector.evaluations)
        assert np.array_equal(h_scalar, h_vector)
        assert abs(scalar.fx[0] - scalar.x[0]) <= 1e-12 * (1 + abs(scalar.x[0]))
        rebuilt += scalar.evaluations > scalar.iterations + 1  # finite differences taken
    assert rebuilt >= 2  # the first solve and at least one missed halving


def test_loop_tolerance_default_and_under_strong_coupling() -> None:
    """1e-6 by default; under strong coupling 100x tighter than the coupling test, because the
    outer iteration cannot converge below the inner loop's noise; a given value always wins."""
    tol = MasterOptions().loop_tolerance
    assert (tol.rtol, tol.atol) == (1e-6, 1e-6)
    strong = MasterOptions(strong_coupling=True, coupling_rtol=1e-8, coupling_atol=1e-10)
    assert strong.loop_tolerance.rtol == pytest.approx(1e-10)
    assert strong.loop_tolerance.atol == pytest.approx(1e-12)
    given = MasterOptions(strong_coupling=True, loop_rtol=1e-7, loop_atol=0.0).loop_tolerance
    assert (given.rtol, given.atol) == (1e-7, 0.0)
