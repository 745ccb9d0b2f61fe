"""The master on the real cranking FMUs against the monolithic reference (issue "master").

Two independent paths compute the same crank: the co-simulation of Battery + StarterMotorN +
EngineN FMUs through ``orchestrator.Master``, and ``cranking.reference`` integrating the same
physics functions as one ODE at rtol 1e-10.  Their difference is the coupling error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cranking.reference import ReferenceModel, simulate_reference
from cranking.simulate import signal_names, simulate
from cranking.systems import full_parameters, operating_point
from fmus.physics import engine
from orchestrator import FMUError, Master, MasterOptions, live_instances, read_ssp

DURATION = 3.0
STEP = 1e-3


@pytest.fixture(scope="module")
def runs(crank_runs) -> dict:
    """(model, °C) -> (co-simulation, reference, plain-Jacobi co-simulation) for 3 s at 1 ms."""
    return {
        (model, T): (
            crank_runs.cosim(model, T),
            crank_runs.reference(model, T),
            crank_runs.cosim(model, T, "jacobi", "none"),
        )
        for model in (1, 2)
        for T in (-20, 20)
    }


def rms_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("T", [-20, 20])
def test_cosimulation_matches_reference(runs: dict, model: int, T: int) -> None:
    gs, ref, _ = runs[model, T]
    c = gs.columns
    np.testing.assert_allclose(c["time"], ref.time, atol=1e-12)
    rpm_error = rms_error(c["rpm"], ref["rpm"]) / np.mean(ref["rpm"])
    current_error = rms_error(c["I"], ref["I"]) / np.sqrt(np.mean(ref["I"] ** 2))
    # Measured with extrapolation 0: rpm 0.22-0.55 %, current 0.33-0.58 % at h = 1 ms;
    # extrapolation 1 (the default of cranking.simulate) is several times better.
    assert rpm_error < 0.01, f"rpm RMS error {rpm_error:.2%} of mean rpm"
    assert current_error < 0.02, f"current RMS error {current_error:.2%}"


@pytest.mark.parametrize("T", [-20, 20])
def test_loop_solving_gets_the_model2_inrush_right(runs: dict, T: int) -> None:
    gs, ref, plain = runs[2, T]
    peak_ref = ref["I"].max()
    assert abs(gs.columns["I"].max() / peak_ref - 1) < 0.02
    # A master that closes the U_b <-> I loop with a one-step delay overshoots the inrush by
    # ~43 % (loop gain 0.75, MODEL.md §A): measured 2535 A against 1775 A.
    assert plain.columns["I"].max() / peak_ref - 1 > 0.3
    # one solve per communication point, plus the two of initialization (in and after init mode)
    assert gs.summary["loop_solves"] == round(DURATION / STEP) + 2


@pytest.mark.parametrize("model", [1, 2])
def test_physical_defaults_crank_plausibly(runs: dict, model: int) -> None:
    cold, _, _ = runs[model, -20]
    warm, _, _ = runs[model, 20]
    assert cold.summary["mean_cranking_rpm"] < warm.summary["mean_cranking_rpm"]
    for run in (cold, warm):
        c = run.columns
        inrush = c["time"] < 0.05
        assert c["I"].max() > 1000.0
        assert c["U_b"][inrush].min() < 20.0
        assert 100 < run.summary["mean_cranking_rpm"] < 350


def test_model2_reproduces_model_md_check_with_full_friction_set(runs: dict) -> None:
    """MODEL.md §A quotes 163 rpm / 1777 A / 531 A at -20 °C for 'Model 2'.

    Those figures come from the Model 1 friction set (3.41); with the Model 2 set (3.43) our
    engine cranks faster.  Check both: the reference with Engine1's friction and the
    StarterMotor2 circuit reproduces MODEL.md's numbers within 1 %.
    """
    _, ref, _ = runs[2, -20]
    late = ref.time >= 1.5
    assert abs(ref["I"].max() - 1777) < 0.01 * 1777
    assert abs(ref["U_b"].min() - 14.2) < 0.1
    assert np.mean(ref["rpm"][late]) > 163  # set 3.43 has less friction than 3.41

    p = full_parameters(2, operating_point(2, -20, 0.9))
    m = ReferenceModel(2, p)
    m.friction_set = 1  # the Model 1 set, with Engine1's valve-train/auxiliary constants
    for name in ("C_6", "C_7", "c_3"):
        setattr(m.pe, name, full_parameters(1)["Engine1"][name])
    m.const = engine.EngineConstants(m.pe, m.friction_set)  # constants are copied once
    t = np.linspace(0, 3, 3001)
    sol = solve_ivp(m.rhs, (0, 3), m.initial_state(), "DOP853", t_eval=t, rtol=1e-9)
    currents = np.array([m.algebraic(x)["I"] for x in sol.y.T.tolist()])
    rpm = sol.y[-1] * 60 / (2 * np.pi)
    assert abs(np.mean(rpm[t > 1.5]) - 163) < 0.01 * 163
    assert abs(np.mean(currents[t > 1.5]) - 531) < 0.01 * 531


@pytest.mark.parametrize(("extrapolation", "lowest", "highest"), [(0, 0.8, 1.5), (1, 1.6, 3.0)])
def test_error_falls_with_the_step(
    systems_dir: Path, extrapolation: int, lowest: float, highest: float
) -> None:
    """Inputs held at the step's start value: first order; at the extrapolated midpoint: second.

    Measured on Model 2 at 0 °C over 1 s: orders 1.1 and 2.1 from h = 4, 2, 1 ms.
    """
    p = full_parameters(2, operating_point(2, 0, 0.9))
    ref = simulate_reference(2, p, 1.0, 1e-3)
    errors = []
    steps = (4e-3, 2e-3, 1e-3)
    for h in steps:
        run = simulate(
            2,
            p,
            1.0,
            h,
            "gauss-seidel",
            "newton",
            systems_dir / "Model2.ssp",
            extrapolation=extrapolation,
        )
        k = round(h / 1e-3)
        errors.append(rms_error(run.columns["rpm"], ref["rpm"][::k]))
    order = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert lowest < order < highest, f"observed order {order:.2f}, errors {errors}"


def test_checkpoint_restore_continues_identically(systems_dir: Path) -> None:
    names = signal_names(2)
    p = full_parameters(2, operating_point(2, -10, 0.8))
    options = MasterOptions(step=1e-3, record=tuple(names.values()))
    system = read_ssp(systems_dir / "Model2.ssp")
    with Master(system, options) as m:
        whole = m.run(1.0, parameters=p)
        m.start(parameters=p)
        m.advance_to(0.4)
        cp = m.checkpoint()
        m.advance_to(0.7)  # wander off, then come back
        m.restore(cp)
        m.advance_to(1.0)
        resumed = m.result()
    for name in names.values():
        np.testing.assert_array_equal(resumed[name], whole[name])


def test_empty_battery_stops_the_run_naming_battery_and_time(systems_dir: Path) -> None:
    p = full_parameters(2, operating_point(2, 20, 0.9), {"Battery": {"C_0": 800.0}})
    before = len(live_instances())
    with pytest.raises(FMUError) as info, Master(read_ssp(systems_dir / "Model2.ssp")) as m:
        m.run(3.0, parameters=p)
    err = info.value
    assert err.component == "Battery"
    assert 0.0 < err.time < 3.0
    assert any("empty" in record.message for record in err.log)
    assert len(live_instances()) == before


def test_repeated_runs_reuse_instances_and_equal_fresh_masters(systems_dir: Path) -> None:
    """The estimator's pattern: one Master, many runs with new parameters (no re-instantiation).

    Also keeps Model 1's and Model 2's masters alive together: pythonfmu FMUs of both models,
    and two instances of Battery.fmu, in one process.
    """
    names = signal_names(2)
    options = MasterOptions(step=1e-3, extrapolation=1, record=tuple(names.values()))
    sets = [
        full_parameters(2, operating_point(2, T, soc), {"Engine2": {"J": J}})
        for T, soc, J in ((-20, 0.9, 5.0), (10, 0.6, 6.0), (-20, 0.9, 5.0))
    ]
    with (
        Master(read_ssp(systems_dir / "Model2.ssp"), options) as reused,
        Master(read_ssp(systems_dir / "Model1.ssp")) as other,
    ):
        alive = len(live_instances())
        runs = [reused.run(0.3, parameters=p) for p in sets]
        other.run(0.1)
        assert len(live_instances()) == alive  # nothing instantiated again
    for p, run in zip(sets, runs, strict=True):
        with Master(read_ssp(systems_dir / "Model2.ssp"), options) as fresh:
            expected = fresh.run(0.3, parameters=p)
        for name in names.values():
            np.testing.assert_array_equal(run[name], expected[name])
    assert not np.array_equal(runs[0][names["rpm"]], runs[1][names["rpm"]])
    np.testing.assert_array_equal(runs[0][names["rpm"]], runs[2][names["rpm"]])
