"""Cranking stage (thesis §4.3) through the Model 2 co-simulation, on records made from a
perturbed engine truth: the global phase plus local fit recovers the inertia and the held-out
record's speed is reproduced; starting from the thesis preset the fit moves and improves.
"""

from __future__ import annotations

import numpy as np
import pytest
from estimation_synth import make_records

from cranking import artifacts
from estimation import stage_inputs, stages
from estimation.space import ParameterSpace
from fmus.parameters import physical_defaults

TRUTH = physical_defaults()
TRUTH["Engine2"]["J"] *= 1.25
TRUTH["Engine2"]["C_1"] *= 0.7
FREE = ("Engine2.J", "Engine2.C_1")


@pytest.fixture(scope="module")
def cranking_run(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("cranking")
    files = make_records(
        folder / "data",
        [(-20.0, 1.0), (-20.0, 0.8)],
        truth={k: TRUTH[k] for k in ("Battery", "StarterMotor2", "Engine2")},
        sample_rate=200.0,
        dwell=0.4,
    )
    inputs = stage_inputs.prepare(files, "cranking", 0.5)
    options = stage_inputs.StageOptions(
        stage="cranking",
        model=2,
        free=FREE,
        outputs=("rpm",),
        max_nfev=8,
        starts=4,
        fd_step=1e-2,
    )
    paths = {"ssp": artifacts.ssp_path(2).resolve()}
    return stages.run_stage(inputs, options, folder / "out", paths)


def test_inertia_recovered_and_held_out_speed_fitted(cranking_run) -> None:
    result = cranking_run
    (est,) = [r for r in result.records if r["role"] == "estimation"]
    J = est["parameters"]["Engine2.J"]
    assert J["identifiable"]
    assert abs(J["value"] - TRUTH["Engine2"]["J"]) <= 0.05 * TRUTH["Engine2"]["J"]
    assert abs(J["value"] - TRUTH["Engine2"]["J"]) <= 2 * J["std"] + 1e-3 * J["value"]
    assert est["fit"]["rpm"]["fit_percent"] > est["start_fit"]["rpm"]["fit_percent"]
    (held_out,) = result.verification
    assert held_out["fit"]["rpm"]["fit_percent"] >= 90.0
    assert held_out["fit"]["rpm"]["fit_percent"] > held_out["start_fit"]["rpm"]["fit_percent"]
    phase = est["global_phase"]
    assert 2 <= phase["starts"] <= 4 and phase["stopped"] in ("hits", "start budget")
    assert phase["best_cost"] <= phase["start_cost_short_fit"]
    assert est["ssr"] / 2 <= phase["best_cost"]  # the fit went on from the phase's best


def test_parameters_file_holds_the_fitted_fmus(cranking_run) -> None:
    params = cranking_run.parameters()
    assert set(params) == {"Engine2"}
    assert params["Engine2"]["J"] == pytest.approx(cranking_run.final["Engine2.J"]["value"])
    assert "T_amb" not in params["Engine2"]
    assert np.isfinite(params["Engine2"]["C_1"])


def test_model_1_stage_fits_its_inertia(tmp_path) -> None:
    """Model 1 through its own co-simulation (inductive starter, friction set 3.41): the
    thesis's 14 parameters are valid free parameters and a perturbed inertia is recovered."""
    truth = physical_defaults()
    truth["Engine1"]["J_e"] *= 0.8
    files = make_records(
        tmp_path / "data",
        [(0.0, 1.0)],
        truth={k: truth[k] for k in ("Battery", "StarterMotor1", "Engine1")},
        model=1,
        sample_rate=1000.0,
        dwell=0.3,
    )
    inputs = stage_inputs.prepare(files, "cranking", 0.0)
    base = stage_inputs.base_parameters(
        stage_inputs.StageOptions(stage="cranking", model=1), inputs[0]
    )
    assert ParameterSpace.from_keys(stage_inputs.CRANKING_FREE[1], base).p == 14
    options = stage_inputs.StageOptions(
        stage="cranking", model=1, free=("Engine1.J_e",), max_nfev=6, fd_step=1e-2
    )
    paths = {"ssp": artifacts.ssp_path(1).resolve()}
    result = stages.run_stage(inputs, options, tmp_path / "out", paths)
    (est,) = result.records
    J_e = est["parameters"]["Engine1.J_e"]
    assert abs(J_e["value"] - truth["Engine1"]["J_e"]) <= 0.05 * truth["Engine1"]["J_e"]
    assert est["fit"]["rpm"]["fit_percent"] > est["start_fit"]["rpm"]["fit_percent"]


def test_thesis_start_moves_the_parameters_and_improves_the_fit(tmp_path) -> None:
    """``crank estimate cranking --start thesis`` (Table 4.4: J = 17.2 kg·m², kappa_em =
    0.003 V·s/(A·rad), friction constants ~0.1, i.e. 82 rpm at −20 °C against the record's
    163): the optimiser leaves the preset, the Fit of the fitted and the held-out record
    improves, and the report shows start and final values and Fits side by side."""
    import json
    import subprocess
    import sys

    from fmus.parameters import save

    data = tmp_path / "data"
    make_records(data, [(-20.0, 1.0), (-20.0, 0.8)], sample_rate=200.0, dwell=0.3)
    battery = tmp_path / "battery.json"
    save({"Battery": physical_defaults()["Battery"]}, battery)
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "crank", "estimate", "cranking", "--model", "2",
         "--data", str(data), "--battery", str(battery), "--out", str(out),
         "--start", "thesis", "--free", "StarterMotor2.kappa_em,Engine2.J",
         "--starts", "2", "--max-nfev", "6", "--workers", "1", "--verify-share", "0.5"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    est = json.loads((out / "estimates.json").read_text())
    assert est["start"] == {"StarterMotor2.kappa_em": 0.003, "Engine2.J": 17.1965}
    assert est["settings"]["start_label"].startswith("thesis preset")
    final = {n: e["value"] for n, e in est["final"].items()}
    assert final["StarterMotor2.kappa_em"] < 0.5 * 0.003  # towards the physical 1.5e-4
    assert abs(final["Engine2.J"] / 17.1965 - 1.0) > 0.1
    (fitted,) = [r for r in est["records"] if r["role"] == "estimation"]
    assert fitted["fit"]["rpm"]["fit_percent"] > fitted["start_fit"]["rpm"]["fit_percent"] + 20
    (held,) = est["verification"]
    assert held["fit"]["rpm"]["fit_percent"] > held["start_fit"]["rpm"]["fit_percent"] + 20
    page = (out / "report.html").read_text()
    assert 'alt="start vs final"' in page and "Fit at start" in page
    rows = (out / "table_verification.csv").read_text().splitlines()
    assert rows[0].split(",")[:7] == [
        "file", "temperature_C", "SOC_0", "status", "error", "rpm fit [%]", "rpm fit start [%]"
    ]  # fmt: skip


STIFF_EVALUATION = """
import json, sys, time
from pathlib import Path
import numpy as np
from cranking import artifacts
from estimation import stage_inputs
from estimation.optimiser import fit
from estimation.residuals import PENALTY
from estimation.space import ParameterSpace

record = Path("data/default_campaign/crank_-20C_01.csv")
(rec,) = stage_inputs.prepare([record], "cranking", 0.0)
free = ("StarterMotor1.kappa_em", "StarterMotor1.R_em", "StarterMotor1.L_em")
start = {"StarterMotor1": {"kappa_em": 1.0, "R_em": 0.137, "L_em": 1e-7}}
options = stage_inputs.StageOptions(
    stage="cranking", model=1, free=free, outputs=("rpm",), start=start
)
space = ParameterSpace.from_keys(free, stage_inputs.base_parameters(options, rec))
res = stage_inputs.make_residuals(options, rec, space, {"ssp": artifacts.ssp_path(1).resolve()})
healthy = space.scale([0.001975, 0.008, 5e-5])  # the physical defaults
before = res.evaluate(healthy)
t0 = time.process_time()
ev = res.evaluate(space.x0())
cpu = time.process_time() - t0
result = fit(res, max_nfev=2)
after = res.evaluate(healthy)
penalty = PENALTY * res._weights()["rpm"] * float(np.std(res.measured()["rpm"]))
json.dump({
    "error": ev.error, "cpu_s": cpu, "duration_s": float(res.t[-1] - res.t[0]),
    "penalised": bool(np.allclose(ev.r, penalty)),
    "healthy_ok": before.error is None and after.error is None,
    "healthy_same": bool(np.array_equal(before.r, after.r)),
    "failed": result.failures, "too_stiff": result.too_stiff,
    "reported": result.to_dict()["too_stiff_simulations"],
}, sys.stdout)
"""


def test_a_start_too_stiff_to_simulate_is_stopped_early_and_penalised_with_its_reason() -> None:
    """Issue 21: a multi-start trial point of Model 1 with L_em = 1e-7 H (the box's lower
    bound) made one simulation of a fit run for more than 12 minutes: the starter current's
    time constant L_em/(R_em + kappa_em·omega) falls to nanoseconds and each 1 ms step takes
    tens of thousands of internal substeps.  Started at L_em = 1e-7 H, R_em = 0.137 Ω and
    kappa_em = 1 H (the box's bound), the evaluation must come back within the first few
    milliseconds of the 1.2 s record, stopped by the FMUs' substep budget (a count, not a
    clock), as the failure penalty with the FMU's reason; the fit counts it apart and the
    master stays usable.  Run in a child process with a timeout, so that a missing guard
    fails the test (the unguarded run is about 17 million substeps, minutes of CPU) instead
    of hanging it."""
    import json
    import re
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    done = subprocess.run(
        [sys.executable, "-c", STIFF_EVALUATION],
        cwd=repo, capture_output=True, text=True, timeout=180, check=True,
    )  # fmt: skip
    out = json.loads(done.stdout)
    error = out["error"]
    assert error is not None and "StarterMotor1" in error and "too stiff to simulate: " in error
    assert "more than 20000 + 1e+06 per simulated second beyond one per step" in error
    stopped = float(re.search(r"up to t = ([0-9.e+-]+) s", error).group(1))
    assert stopped < 0.02 * out["duration_s"]  # stopped in its first 2 %, every run alike
    assert out["penalised"]  # the penalty of a failed simulation, on every sample
    assert out["healthy_ok"] and out["healthy_same"]  # the master is reusable, unchanged
    assert out["failed"] >= 1 and out["too_stiff"] == out["failed"] == out["reported"]
