"""Interoperability: Model1.ssp and Model2.ssp run in ecospy and libcosimpy, against our master.

Both tools import the SSP files that ``cranking.artifacts.build`` writes and run them with the
same step (1 ms), duration (1 s) and parameters (the SSP's own: physical defaults, 20 °C,
SOC_0 = 0.9). Their algorithm is plain Jacobi *without* re-evaluating feedthrough outputs at
the communication point (tests/interop_support.py; ``plain_jacobi`` re-implements it on
fmpy and reproduces ecospy bit for bit, libcosim to 5e-15), which is not quite our master's
``jacobi``/``none`` mode. The measured figures and their explanation are in docs/interop.md;
every test prints its figures (CI runs pytest with -rA, which shows them).

Missing tools skip these tests; with CRANK_REQUIRE_INTEROP=1 (for CI) they fail instead.
"""

from __future__ import annotations

import dataclasses
import os
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from interop_support import (
    ToolRun,
    ecospy_values_after_init,
    missing_tools,
    plain_jacobi,
    run_ecospy,
    run_libcosim,
    ssp_parameters,
)

from cranking import artifacts
from cranking.reference import simulate_reference
from cranking.simulate import simulate
from cranking.systems import full_parameters, operating_point
from orchestrator import read_ssp, write_ssp

DURATION = 1.0
STEP = 1e-3
N = round(DURATION / STEP)
TOOLS = ("ecospy", "libcosim")
REQUIRED = os.environ.get("CRANK_REQUIRE_INTEROP") == "1"
EARLY = 50  # steps of the inrush transient (50 ms), for split error figures


def need(*tools: str) -> None:
    missing = missing_tools()
    for tool in tools:
        if tool in missing:
            if REQUIRED:
                pytest.fail(f"CRANK_REQUIRE_INTEROP=1 but {missing[tool]}")
            pytest.skip(missing[tool])


def rel_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS of a − b relative to the RMS of b."""
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


def rel_max(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="session")
def interop_systems(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder with Model1.ssp and Model2.ssp (FMUs under resources/), built once."""
    out = tmp_path_factory.mktemp("interop-systems")
    artifacts.build(out)
    return out


class Runs:
    """Every run the tests compare, computed once per module on first use."""

    def __init__(self, systems: Path, scratch: Path) -> None:
        self.systems = systems
        self.scratch = scratch
        self.tool = cache(self._tool)
        self.emulation = cache(self._emulation)
        self.master = cache(self._master)
        self.reference = cache(self._reference)

    def ssp(self, model: int) -> Path:
        return self.systems / f"Model{model}.ssp"

    def parameters(self, model: int) -> dict:
        p = ssp_parameters(self.ssp(model))
        assert p == full_parameters(model)  # the SSP carries the complete physical defaults
        return p

    def _tool(self, tool: str, model: int) -> ToolRun:
        need(tool)
        if tool == "ecospy":
            return run_ecospy(self.ssp(model), model, DURATION, STEP, scratch=self.scratch)
        return run_libcosim(self.ssp(model), model, DURATION, STEP)

    def _emulation(self, tool: str, model: int, evaluate_at_points: bool = False) -> ToolRun:
        return plain_jacobi(self.ssp(model), model, DURATION, STEP, tool, evaluate_at_points)

    def _master(self, model: int, master: str, loop_solver: str) -> dict[str, np.ndarray]:
        # Held inputs = values at the start of the step, as in both tools (extrapolation 0).
        run = simulate(
            model,
            self.parameters(model),
            DURATION,
            STEP,
            master,
            loop_solver,
            self.ssp(model),
            extrapolation=0,
        )
        return run.columns

    def _reference(self, model: int):
        return simulate_reference(model, self.parameters(model), DURATION, STEP)


@pytest.fixture(scope="module")
def runs(interop_systems: Path, tmp_path_factory: pytest.TempPathFactory) -> Runs:
    return Runs(interop_systems, tmp_path_factory.mktemp("interop-scratch"))


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("tool", TOOLS)
def test_tool_runs_plain_jacobi_without_communication_point_evaluation(
    runs: Runs, tool: str, model: int
) -> None:
    """The tool equals the fmpy re-implementation of its algorithm (interop_support)."""
    run = runs.tool(tool, model)
    emulated = runs.emulation(tool, model)
    assert len(run.time) == N + 1
    np.testing.assert_allclose(run.time, np.arange(N + 1) * STEP, rtol=0, atol=1e-12)
    errors = {k: rel_max(run[k], emulated[k]) for k in ("rpm", "I", "U_b")}
    print(
        f"Model {model} {tool} vs its algorithm on fmpy: max |diff| / max |value| "
        + ", ".join(f"{k} {e:.1e}" for k, e in errors.items())
        + f"; tool {run.wall:.2f} s, fmpy {emulated.wall:.2f} s; {'; '.join(run.notes)}"
    )
    # Measured: 0 (ecos, bit for bit) and <= 5e-15 (libcosim, whose clock is integer ns).
    assert max(errors.values()) < 1e-12


@pytest.mark.parametrize("model", [1, 2])
def test_one_evaluation_sweep_per_point_turns_the_tools_into_our_plain_jacobi(
    runs: Runs, model: int
) -> None:
    """What the tools lack is exactly our master's evaluation at the communication point.

    Needs neither tool: their algorithm on fmpy (equal to them, see above) plus one sweep of
    set-inputs/get-outputs after every step gives our jacobi/none run bit for bit.
    """
    emulated = runs.emulation("libcosim", model, True)
    plain = runs.master(model, "jacobi", "none")
    errors = {k: rel_max(emulated[k], plain[k]) for k in ("rpm", "I")}
    print(
        f"Model {model} tools' algorithm + one sweep per communication point vs our "
        f"jacobi/none: max |diff| / max |value| rpm {errors['rpm']:.1e}, I {errors['I']:.1e}"
    )
    assert max(errors.values()) < 1e-12  # measured <= 5e-15


def test_model1_is_the_same_in_both_tools(runs: Runs) -> None:
    need(*TOOLS)
    ecos, cosim = runs.tool("ecospy", 1), runs.tool("libcosim", 1)
    errors = {k: rel_rms(ecos[k], cosim[k]) for k in ("rpm", "I")}
    print(f"Model 1 ecospy vs libcosim: relative RMS rpm {errors['rpm']:.1e}, I {errors['I']:.1e}")
    # Measured ~1e-15: without a loop the different initialization sweeps change nothing.
    assert max(errors.values()) < 1e-12


@pytest.mark.parametrize("tool", TOOLS)
def test_model1_against_our_master(runs: Runs, tool: str) -> None:
    """Same FMUs, same step; differs from our plain Jacobi only by the U_b lag (docs)."""
    run = runs.tool(tool, 1)
    plain = runs.master(1, "jacobi", "none")
    solved = runs.master(1, "gauss-seidel", "newton")
    ref = runs.reference(1)
    figures = {
        name: (rel_rms(run["rpm"], other["rpm"]), rel_rms(run["I"], other["I"]))
        for name, other in (("jacobi/none", plain), ("gauss-seidel/newton", solved), ("ref", ref))
    }
    ours = (rel_rms(plain["rpm"], ref["rpm"]), rel_rms(plain["I"], ref["I"]))
    print(
        f"Model 1 {tool}: relative RMS (rpm, I) vs "
        + ", ".join(f"{n} ({a:.2e}, {b:.2e})" for n, (a, b) in figures.items())
        + f"; our jacobi/none vs ref ({ours[0]:.2e}, {ours[1]:.2e}); peak I {run['I'].max():.1f}"
        f" A (ours {plain['I'].max():.1f}, ref {ref['I'].max():.1f}); final rpm "
        f"{run['rpm'][-1]:.3f} (ours {plain['rpm'][-1]:.3f}, ref {ref['rpm'][-1]:.3f})"
    )
    # Identical through the first step; the tools then hold the U_b that the battery computed
    # with the previous current (open-circuit 25.39 V over the second step, ours 22.43 V).
    assert abs(run["I"][1] / plain["I"][1] - 1) < 1e-12
    assert run["I"][2] / plain["I"][2] - 1 > 0.05
    # Measured for both tools: rpm 1.51e-3, I 1.47e-2 against our jacobi/none.
    rpm_error, current_error = figures["jacobi/none"]
    assert rpm_error < 3e-3
    assert current_error < 3e-2
    # The extra delay costs accuracy: further from the reference than our plain Jacobi.
    assert figures["ref"][1] > ours[1]


@pytest.mark.parametrize("tool", TOOLS)
def test_model2_inrush_without_loop_iteration(runs: Runs, tool: str) -> None:
    """No loop iteration: the U_b <-> I loop closes with a delay and the inrush is wrong."""
    run = runs.tool(tool, 2)
    plain = runs.master(2, "jacobi", "none")
    solved = runs.master(2, "gauss-seidel", "newton")
    ref = runs.reference(2)
    current = run.aligned("I")  # feedthrough output evaluated with the inputs of t_k
    peak_ref = ref["I"].max()
    peaks = {
        tool: current.max(),
        "jacobi/none": plain["I"].max(),
        "gauss-seidel/newton": solved["I"].max(),
    }
    early, late = slice(0, EARLY), slice(EARLY, N)
    table = {
        name: (
            rel_rms(current[early], other["I"][early]),
            rel_rms(current[late], other["I"][late]),
            rel_rms(run["rpm"][:N], other["rpm"][:N]),
        )
        for name, other in (("jacobi/none", plain), ("gauss-seidel/newton", solved), ("ref", ref))
    }
    print(
        f"Model 2 {tool}: peak I "
        + ", ".join(f"{n} {p:.1f} A ({p / peak_ref - 1:+.1%})" for n, p in peaks.items())
        + f" vs ref {peak_ref:.1f} A; relative RMS (I first {EARLY} ms, I after, rpm) vs "
        + ", ".join(f"{n} ({a:.2e}, {b:.2e}, {c:.2e})" for n, (a, b, c) in table.items())
        + "; for comparison vs ref: "
        + ", ".join(
            f"{n} ({rel_rms(c['I'][early], ref['I'][early]):.2e}, "
            f"{rel_rms(c['I'][late], ref['I'][late]):.2e}, "
            f"{rel_rms(c['rpm'][:N], ref['rpm'][:N]):.2e})"
            for n, c in (("jacobi/none", plain), ("gauss-seidel/newton", solved))
        )
        + f"; final rpm {run['rpm'][-1]:.2f} (ours {plain['rpm'][-1]:.2f}, loop-solved "
        f"{solved['rpm'][-1]:.2f}, ref {ref['rpm'][-1]:.2f})"
    )
    # At t = 0 the loop is not solved either: 674.4 A in both tools and in our plain Jacobi,
    # 1775.4 A when solved.
    assert abs(current[0] / plain["I"][0] - 1) < 1e-12
    assert abs(solved["I"][0] / peak_ref - 1) < 1e-6
    if tool == "libcosim":
        # Same first loop pass as ours (U_b = 21.14 V computed with 674 A drives the starter):
        # the same +43 % peak (2534.7 A), one step later in the battery's input.
        assert abs(peaks[tool] / peaks["jacobi/none"] - 1) < 1e-12
        assert 0.35 < peaks[tool] / peak_ref - 1 < 0.5
    else:
        # One initialization sweep fewer: the first step draws 3174 A from the battery,
        # the loop's oscillation starts in the other phase and the peak is 18 % *low*.
        assert -0.25 < peaks[tool] / peak_ref - 1 < -0.1
    # The inrush is wrong, by far more than the loop-solved run's 1.5 % (measured 27-32 %),
    # and the oscillation (two delays round the loop of gain 0.75: |z| = 0.87 per step)
    # has died out after 50 ms (1.5-1.7 %, loop-solved 0.4 %).
    assert table["ref"][0] > 10 * rel_rms(solved["I"][early], ref["I"][early])
    assert table["ref"][1] < 0.03
    assert table["gauss-seidel/newton"][2] < 0.03


def test_model2_tools_differ_by_their_initialization(runs: Runs) -> None:
    need(*TOOLS)
    ecos, cosim = runs.tool("ecospy", 2), runs.tool("libcosim", 2)
    a, b = ecos.aligned("I"), cosim.aligned("I")
    print(
        f"Model 2 ecospy vs libcosim: relative RMS I {rel_rms(a, b):.2e}, "
        f"rpm {rel_rms(ecos['rpm'], cosim['rpm']):.2e}; peak I {a.max():.1f} vs {b.max():.1f} A"
    )
    assert a[0] == pytest.approx(b[0], rel=1e-12)  # same values recorded at t = 0 ...
    assert abs(a.max() / b.max() - 1) > 0.3  # ... but different inputs held over step 1


@pytest.fixture(scope="module")
def cold_model1(interop_systems: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Model1.ssp with the bindings changed to −20 °C, SOC_0 = 0.8 (FMU start values differ)."""
    out = tmp_path_factory.mktemp("interop-cold")
    system = read_ssp(interop_systems / "Model1.ssp", cache_dir=out / "cache")
    op = operating_point(1, -20.0, 0.8)
    components = [
        dataclasses.replace(c, parameters={**c.parameters, **op.get(c.name, {})})
        for c in system.components
    ]
    return write_ssp(out / "Model1.ssp", dataclasses.replace(system, components=components))


@pytest.mark.parametrize("tool", TOOLS)
def test_ssp_parameter_bindings_reach_the_fmus(runs: Runs, cold_model1: Path, tool: str) -> None:
    need(tool)
    duration = 0.02
    bound = plain_jacobi(cold_model1, 1, duration, STEP, tool)  # applies the bindings
    default = plain_jacobi(runs.ssp(1), 1, duration, STEP, tool)
    assert rel_max(bound["U_b"], default["U_b"]) > 1e-3  # the operating point matters
    if tool == "ecospy":
        after_init = ecospy_values_after_init(
            cold_model1, ["Battery::T_amb", "Battery::SOC_0", "Engine1::T_amb"], runs.scratch
        )
        print(f"ecospy after init() of a -20 °C / SOC 0.8 SSP: {after_init}")
        # ecos ignores ParameterBindings unless init(parameter_set=name) names one set; all
        # of ours carry the system's name, so naming it applies every component's values.
        assert after_init == {"Battery::T_amb": 293.15, "Battery::SOC_0": 0.9,
                              "Engine1::T_amb": 293.15}  # fmt: skip
        named = ecospy_values_after_init(
            cold_model1, list(after_init), runs.scratch, parameter_set="Model1"
        )
        assert named == pytest.approx({"Battery::T_amb": 253.15, "Battery::SOC_0": 0.8,
                                       "Engine1::T_amb": 253.15}, rel=1e-15)  # fmt: skip
        ignored = run_ecospy(cold_model1, 1, duration, STEP, False, runs.scratch)
        assert rel_max(ignored["U_b"], default["U_b"]) < 1e-12
        run = run_ecospy(cold_model1, 1, duration, STEP, True, runs.scratch)
    else:
        run = run_libcosim(cold_model1, 1, duration, STEP)
    errors = {k: rel_max(run[k], bound[k]) for k in ("rpm", "I", "U_b")}
    print(f"{tool} on the -20 °C SSP vs fmpy with its bindings: {errors}; {run.notes}")
    assert max(errors.values()) < 1e-12
