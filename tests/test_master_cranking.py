"""Master features on the real cranking FMUs (issue #13, item 4).

* The Gauss-Seidel order the master computes is the order in which it calls fmi2DoStep
  (recorded per call), and that order is the one derived by hand from the rule of
  ``orchestrator.graph.Graph.gauss_seidel_order``.
* The algebraic-loop tolerance changes the Model 2 result measurably, and the tight one is the
  one that agrees with the independent model.
* Strong coupling and adaptive steps on Model 2 agree with the monolithic reference.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cranking.simulate import signal_names
from cranking.systems import full_parameters, operating_point
from orchestrator import Master, MasterOptions, read_ssp
from orchestrator.slave import Slave

# Hand-derived from the rule (take, in declaration order, a component whose providers are all
# stepped; in a cycle the first without feedthrough; else the one with most providers stepped):
# Model 1: Battery (U_b <- I) has feedthrough, StarterMotor1 and Engine1 do not -> cut at
#   StarterMotor1; then Battery and Engine1 are both ready (their one provider is
#   StarterMotor1): declaration order puts Battery first.
# Model 2: Battery and StarterMotor2 have feedthrough -> cut at Engine2, then StarterMotor2
#   (one of its two providers done) before Battery (none done).
EXPECTED_ORDER = {
    1: ("StarterMotor1", "Battery", "Engine1"),
    2: ("Engine2", "StarterMotor2", "Battery"),
}


@pytest.mark.parametrize("model", [1, 2])
def test_gauss_seidel_steps_the_fmus_in_the_computed_order(
    systems_dir: Path, monkeypatch: pytest.MonkeyPatch, model: int
) -> None:
    calls: list[tuple[str, float]] = []
    original = Slave.do_step

    def recording(self: Slave, t: float, h: float) -> None:
        calls.append((self.name, t))
        original(self, t, h)

    monkeypatch.setattr(Slave, "do_step", recording)
    # Slave.do_step is the Python step's; the compiled step calls fmi2DoStep itself, in the
    # same order: it gives the same values bit for bit (where another order would not, see
    # the next test). Where the compiled step is not built, both runs take the Python step:
    # only the first run's calls are checked.
    results = []
    for compiled in (False, True):
        options = MasterOptions(algorithm="gauss-seidel", step=1e-3, compiled_step=compiled)
        with Master(read_ssp(systems_dir / f"Model{model}.ssp"), options) as m:
            results.append(m.run(5e-3, parameters=full_parameters(model)))
        if not compiled:
            python_calls = list(calls)
    calls = python_calls
    result, fast = results
    assert np.array_equal(result.values, fast.values)
    assert result.summary["order"] == list(EXPECTED_ORDER[model])
    assert len(calls) == 5 * 3
    for k in range(5):
        step = calls[3 * k : 3 * k + 3]
        assert tuple(name for name, _ in step) == EXPECTED_ORDER[model], calls
        assert all(t == pytest.approx(k * 1e-3) for _, t in step)


def test_jacobi_and_gauss_seidel_differ_only_by_the_order(
    systems_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An explicit ``order`` is obeyed too; reversing it changes the result (the coupling)."""
    names = signal_names(2)
    p = full_parameters(2, operating_point(2, -20, 0.9))
    runs = {}
    for order in (EXPECTED_ORDER[2], tuple(reversed(EXPECTED_ORDER[2]))):
        options = MasterOptions(step=1e-3, order=order, record=(names["rpm"],))
        with Master(read_ssp(systems_dir / "Model2.ssp"), options) as m:
            runs[order] = m.run(0.2, parameters=p)[names["rpm"]]
    a, b = runs.values()
    assert not np.array_equal(a, b)
    assert np.max(np.abs(a - b)) > 1e-3


def test_loop_tolerance_changes_the_model2_result(systems_dir: Path, crank_runs) -> None:
    """loop_rtol/atol 1e-10 and 1e-6 (default) against 1e-2: after the inrush (t > 50 ms) the
    tight loop's current is within 0.08 A RMS of the monolithic reference (measured), the loose
    one 0.28 A, with 600 against 9 loop iterations in 0.3 s. The default 1e-6 keeps 1e-10's
    error (the step's coupling error dominates) with fewer iterations: why it is the default."""
    names = signal_names(2)
    p = full_parameters(2, operating_point(2, -20, 0.9))
    ref = crank_runs.reference(2, -20)
    errors = {}
    iterations = {}
    for tol in (1e-10, 1e-6, 1e-2):
        options = MasterOptions(
            step=1e-3, extrapolation=1, loop_rtol=tol, loop_atol=tol, record=(names["I"],)
        )
        with Master(read_ssp(systems_dir / "Model2.ssp"), options) as m:
            r = m.run(0.3, parameters=p)
        d = r[names["I"]] - ref["I"][: r.time.size]
        errors[tol] = float(np.sqrt(np.mean(d[50:] ** 2)))
        iterations[tol] = r.summary["loop_iterations"]
    assert iterations[1e-2] < iterations[1e-10] / 10, iterations
    assert errors[1e-10] < 0.12, errors
    assert errors[1e-2] > 2 * errors[1e-10], errors
    assert iterations[1e-6] < iterations[1e-10], iterations
    assert abs(errors[1e-6] - errors[1e-10]) < 1e-3 * errors[1e-10], errors


@pytest.mark.parametrize("extrapolation", [0, 1])
def test_strong_coupling_on_model2_against_the_reference(
    systems_dir: Path, crank_runs, extrapolation: int
) -> None:
    """Strong coupling iterates each step to consistent end values: at h = 2 ms it is closer to
    the reference than the explicit scheme with the same extrapolation."""
    names = signal_names(2)
    p = full_parameters(2, operating_point(2, -20, 0.9))
    ref = crank_runs.reference(2, -20)
    errors = {}
    for strong in (False, True):
        options = MasterOptions(
            step=2e-3,
            extrapolation=extrapolation,
            strong_coupling=strong,
            record=(names["rpm"], names["I"]),
        )
        with Master(read_ssp(systems_dir / "Model2.ssp"), options) as m:
            r = m.run(0.5, parameters=p)
        rpm = r[names["rpm"]]
        errors[strong] = float(np.sqrt(np.mean((rpm - ref["rpm"][: 2 * rpm.size - 1 : 2]) ** 2)))
        if strong:
            assert r.summary["coupling_iterations"] > r.summary["steps"]
    # measured RMS rpm error over 0.5 s: extrapolation 0: 2.08 -> 1.68, 1: 0.34 -> 0.18
    bound = {0: 2.0, 1: 0.25}[extrapolation]
    assert errors[True] < bound, errors
    assert errors[True] < 0.9 * errors[False], errors


def test_adaptive_steps_on_model2_against_the_reference(systems_dir: Path, crank_runs) -> None:
    """Step doubling between 10 µs and 5 ms: small steps at the inrush, large while cranking,
    and the rpm within 0.1 % RMS of the reference (measured 0.05 %)."""
    names = signal_names(2)
    p = full_parameters(2, operating_point(2, -20, 0.9))
    ref = crank_runs.reference(2, -20)
    options = MasterOptions(
        step=1e-3,
        extrapolation=1,
        adaptive=True,
        h_min=1e-5,
        h_max=5e-3,
        rtol=1e-4,
        atol=1e-3,
        record=(names["rpm"], names["I"]),
    )
    with Master(read_ssp(systems_dir / "Model2.ssp"), options) as m:
        r = m.run(1.0, parameters=p)
    t = r.time
    steps = np.diff(t)
    assert steps[: np.searchsorted(t, 0.02)].min() < 1e-3  # refined at the inrush
    assert steps.max() > 2e-3  # coarser while cranking
    assert t[-1] == pytest.approx(1.0, abs=1e-12)
    rpm_ref = np.interp(t, ref.time, ref["rpm"])
    rms = np.sqrt(np.mean((r[names["rpm"]] - rpm_ref) ** 2)) / np.mean(rpm_ref[t > 0.5])
    assert rms < 1e-3, f"adaptive rpm differs by {rms:.3%} RMS from the reference"


def test_model2_loop_that_cannot_converge_names_loop_time_and_residual(systems_dir: Path) -> None:
    """One fixed-point iteration cannot close a loop of gain 0.75 to 1e-10: ConvergenceError
    naming the loop's signals, the time and the residual; with "warn" the run goes on."""
    from orchestrator import ConvergenceError, ConvergenceWarning

    p = full_parameters(2, operating_point(2, -20, 0.9))
    options = MasterOptions(step=1e-3, loop_solver="fixed-point", loop_max_iterations=1)
    with (
        Master(read_ssp(systems_dir / "Model2.ssp"), options) as m,
        pytest.raises(ConvergenceError) as info,
    ):
        m.run(0.01, parameters=p)
    text = str(info.value)
    assert "algebraic loop" in text and "did not converge at t = 0 s" in text, text
    assert "after 1 iteration(s)" in text
    assert "Battery.U_b" in text or "StarterMotor2.I" in text, text  # the torn signal
    assert info.value.error > 1.0
    warn = MasterOptions(
        step=1e-3, loop_solver="fixed-point", loop_max_iterations=1, on_nonconvergence="warn"
    )
    with (
        Master(read_ssp(systems_dir / "Model2.ssp"), warn) as m,
        pytest.warns(ConvergenceWarning, match="algebraic loop"),
    ):
        r = m.run(0.01, parameters=p)
    assert r.time[-1] == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("algorithm", "gauss", "MasterOptions.algorithm = 'gauss'; choose one of"),
        ("extrapolation", 2, "MasterOptions.extrapolation = 2; choose one of"),
        ("loop_solver", "broyden", "MasterOptions.loop_solver = 'broyden'"),
        ("coupling_solver", "none", "MasterOptions.coupling_solver = 'none'"),
        ("on_nonconvergence", "ignore", "MasterOptions.on_nonconvergence = 'ignore'"),
        ("loop_rtol", 0.0, "MasterOptions.loop_rtol must be > 0"),
        ("coupling_rtol", -1.0, "MasterOptions.coupling_rtol must be > 0"),
        ("rtol", 0.0, "MasterOptions.rtol must be > 0"),
        ("h_min", 0.0, "MasterOptions.h_min must be > 0"),
        ("h_max", -1.0, "MasterOptions.h_max must be > 0"),
        ("safety", 0.0, "MasterOptions.safety must be > 0"),
        ("step", 0.0, "MasterOptions.step = 0.0 must be > 0"),
        ("step", float("inf"), "MasterOptions.step = inf must be > 0"),
        ("loop_atol", -1e-9, "MasterOptions.loop_atol must be >= 0"),
        ("coupling_atol", -1.0, "MasterOptions.coupling_atol must be >= 0"),
        ("atol", -1.0, "MasterOptions.atol must be >= 0"),
        ("loop_max_iterations", 0, "MasterOptions.loop_max_iterations must be >= 1"),
        ("coupling_max_iterations", 0, "MasterOptions.coupling_max_iterations must be >= 1"),
        ("min_factor", 1.5, "need 0 < min_factor < 1 < max_factor"),
        ("max_factor", 1.0, "need 0 < min_factor < 1 < max_factor"),
    ],
)
def test_every_master_option_check(field: str, value: object, message: str) -> None:
    from orchestrator import ConfigurationError

    with pytest.raises(ConfigurationError) as info:
        MasterOptions(**{field: value})
    assert message in str(info.value)


def test_h_min_above_h_max_is_refused() -> None:
    from orchestrator import ConfigurationError

    with pytest.raises(ConfigurationError, match=r"MasterOptions: h_min > h_max"):
        MasterOptions(h_min=1e-2, h_max=1e-3)
