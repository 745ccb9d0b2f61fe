"""Battery stage (thesis §4.2): recovery of known parameters, identifiability, (4.1)/(4.2).

Records are made by the virtual test cell from the physical defaults (the truth) with white
sensor noise (tests/estimation_synth.py).  What the issue's first look found must come out:
K_E and R_00 recovered; at SOC_0 = 1 K_E is not determined (the EMF term changes by
millivolts); R_10 and tau_1 are undetermined alone from a crank much shorter than tau_1 while
their ratio is determined; the truth lies inside ±2σ of the identifiable estimates.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from estimation_synth import make_records

from cranking import artifacts
from estimation import final_estimate, fit_tasks, progress, stage_inputs, stages
from estimation.identifiability import assess
from estimation.joint import JointResiduals
from estimation.optimiser import covariance, fit
from estimation.residuals import Evaluation, fit_figures
from estimation.space import ParameterSpace
from estimation.weighting import combine, inverse_variance
from fmus.parameters import load, physical_defaults

TRUTH = physical_defaults()["Battery"]

POINTS = [(-20.0, 1.0), (-20.0, 0.6), (10.0, 1.0), (10.0, 0.7)]
"""(°C, SOC_0): full and drained batteries at two temperatures; one of each held out."""


@pytest.fixture(scope="module")
def battery_run(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("battery")
    files = make_records(folder / "data", POINTS, sample_rate=500.0)
    inputs = stage_inputs.prepare(files, "battery", 0.5)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=15)
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    out = folder / "out"
    result = stages.run_stage(inputs, options, out, paths)
    return result, out


def test_split_holds_out_full_and_drained_batteries(battery_run) -> None:
    result, _ = battery_run
    roles = {(r["temperature_C"], r["SOC_0"]): r["role"] for r in result.records}
    assert sorted(roles.values()) == ["estimation"] * 2 + ["verification"] * 2
    assert {soc for (_, soc), role in roles.items() if role == "estimation"} != {1.0}
    assert {soc for (_, soc), role in roles.items() if role == "verification"} != {1.0}


def test_K_E_and_R_00_recovered_within_5_percent(battery_run) -> None:
    result, out = battery_run
    for name in ("K_E", "R_00"):
        w = result.weighted[f"Battery.{name}"]
        assert w["records_used"] >= 1
        assert abs(w["value"] - TRUTH[name]) <= 0.05 * TRUTH[name], (name, w)
    written = load(out / "parameters.json")["Battery"]
    assert written["K_E"] == pytest.approx(result.weighted["Battery.K_E"]["value"], rel=1e-12)
    assert "SOC_0" not in written and "T_amb" not in written


def test_K_E_undetermined_at_full_charge_determined_when_drained(battery_run) -> None:
    result, _ = battery_run
    est = [r for r in result.records if r["role"] == "estimation"]
    for r in est:
        K_E = r["parameters"]["Battery.K_E"]
        assert K_E["identifiable"] == (r["SOC_0"] < 1.0), r["identifiability"]["reasons"]


def test_R_10_tau_1_alone_undetermined_their_ratio_recovered(battery_run) -> None:
    result, _ = battery_run
    ident = result.identifiability
    assert "Battery.R_10" in ident["undetermined"]
    assert "Battery.tau_1" in ident["undetermined"]
    ratio = {c["expression"]: c for c in ident["combinations"]}["Battery.R_10/Battery.tau_1"]
    true = TRUTH["R_10"] / TRUTH["tau_1"]
    assert abs(ratio["value"] - true) <= max(0.05, 2 * ratio["rel_std"]) * true, ratio
    assert ratio["rel_std"] < 0.3


def test_truth_inside_two_sigma_for_identifiable_estimates(battery_run) -> None:
    result, _ = battery_run
    pairs = [
        (p["value"], p["std"], TRUTH[name.split(".")[1]])
        for r in result.records
        if r["role"] == "estimation"
        for name, p in r["parameters"].items()
        if p["identifiable"]
    ]
    assert len(pairs) >= 2
    inside = [abs(v - t) <= 2 * s for v, s, t in pairs]
    assert np.mean(inside) >= 0.9, pairs


def test_held_out_records_fit_and_signals_written(battery_run) -> None:
    result, out = battery_run
    for v in result.verification:
        assert v["status"] == "ok"
        assert v["fit"]["U_b"]["fit_percent"] >= 95.0
        signals = np.genfromtxt(
            out / "signals" / f"{Path(v['file']).stem}.csv", delimiter=",", names=True
        )
        assert len(signals) == v["samples"]


# -- the pieces on problems with known answers (no FMU) --------------------------------------


class _Line:
    """y = R_00·t + (R_10/tau_1)·t² on a grid with noise: the last two only as a ratio."""

    outputs = ("U_b",)

    def __init__(self, space: ParameterSpace, noise: float, seed: int = 1) -> None:
        self.space = space
        self.t = np.linspace(0.0, 1.0, 200)
        self.y = self.model(np.array([0.006, 0.01, 25.0])) + noise * np.random.default_rng(
            seed
        ).standard_normal(self.t.size)

    def model(self, x: np.ndarray) -> np.ndarray:
        R_00, R_10, tau_1 = x
        return R_00 * self.t + R_10 / tau_1 * self.t**2

    def measured(self):
        return {"time": self.t, "U_b": self.y}

    def simulate(self, u):
        b = self.space.to_parameters(u)["Battery"]
        return {"time": self.t, "U_b": self.model(np.array([b["R_00"], b["R_10"], b["tau_1"]]))}

    def evaluate(self, u):
        return Evaluation(self.y - self.simulate(u)["U_b"])

    def fit(self, u):
        return {"U_b": fit_figures(self.y, self.simulate(u)["U_b"])}


def test_ratio_only_problem_is_reported_as_such() -> None:
    base = {"Battery": {"R_00": 0.004, "R_10": 0.02, "tau_1": 10.0}}
    space = ParameterSpace.from_keys(["Battery.R_00", "Battery.R_10", "Battery.tau_1"], base)
    res = fit(_Line(space, 1e-5), space, max_nfev=50)
    assert res.values["Battery.R_00"] == pytest.approx(0.006, rel=0.02)
    assert res.identifiable.tolist() == [True, False, False]
    (combo,) = res.verdict.combinations
    assert combo["expression"] == "Battery.R_10/Battery.tau_1"
    assert combo["value"] == pytest.approx(0.01 / 25.0, rel=0.02)


def test_covariance_matches_linear_regression_formula() -> None:
    rng = np.random.default_rng(3)
    X = np.column_stack([np.ones(50), np.linspace(0, 1, 50)])
    r = 0.1 * rng.standard_normal(50)
    cov, s = covariance(X, float(r @ r))
    expected = (r @ r) / (50 - 2) * np.linalg.inv(X.T @ X)
    np.testing.assert_allclose(cov, expected, rtol=1e-10)
    assert s == pytest.approx(np.linalg.svd(X, compute_uv=False))


def test_rank_deficient_direction_has_infinite_variance() -> None:
    X = np.column_stack([np.ones(10), np.ones(10), np.arange(10.0)])
    cov, _ = covariance(X, 1.0)
    assert math.isinf(cov[0, 0]) and math.isinf(cov[1, 1]) and math.isfinite(cov[2, 2])


def test_inverse_variance_weighting_by_hand() -> None:
    # (4.1): (1/1 + 3/4)/(1 + 1/4) = 1.4; (4.2): sqrt(1/1.25)
    value, std = inverse_variance([(1.0, 1.0), (3.0, 2.0)])
    assert value == pytest.approx(1.4) and std == pytest.approx(math.sqrt(0.8))
    tables = [
        {"a": {"value": 1.0, "std": 1.0, "identifiable": True}},
        {"a": {"value": 3.0, "std": 2.0, "identifiable": True}},
        {"a": {"value": 100.0, "std": 1e-9, "identifiable": False}},
    ]
    w = combine(tables, ["a"])["a"]
    assert w["value"] == pytest.approx(1.4)
    assert (w["records_used"], w["records_excluded"]) == (2, 1)


def test_at_bound_parameter_is_undetermined() -> None:
    base = {"Battery": {"R_00": 0.006, "R_10": 0.01}}
    space = ParameterSpace.from_keys(["Battery.R_00", "Battery.R_10"], base)
    u = space.x0()
    cov = np.diag([1e-6, 1e-6])
    corr = np.eye(2)
    verdict = assess(
        space, u, cov, corr, np.array([False, True]), np.array([1.0, 1.0]), np.ones(2), 0.1
    )
    assert list(verdict.undetermined) == ["Battery.R_10"]


@pytest.mark.parametrize("at_bound", [(True, False), (False, True), (True, True)])
def test_a_ratio_at_its_valleys_end_is_reported_unless_both_are_pinned(at_bound) -> None:
    """R_10 and tau_1 along R_10/tau_1 = const (ln-correlation 0.999): with one of them at its
    bound the other followed it there, and the ratio is still the data's (its relative std
    from the log covariance, √(σ²(2 − 2·0.999)) = 4.5 % for σ = 1 in ln); with both at bounds
    the pair is a degenerate corner and reports nothing."""
    base = {"Battery": {"R_10": 0.99, "tau_1": 2200.0}}
    space = ParameterSpace.from_keys(["Battery.R_10", "Battery.tau_1"], base)
    u = space.x0()
    d_ln = space.dvalue_du(u) / space.unscale(u)  # d ln x / du
    cov_ln = np.array([[1.0, 0.999], [0.999, 1.0]])
    cov = cov_ln / np.outer(d_ln, d_ln)
    corr = cov_ln.copy()
    verdict = assess(space, u, cov, corr, np.array(at_bound), np.ones(2), np.ones(2), 0.1)
    assert {"Battery.R_10", "Battery.tau_1"} <= set(verdict.undetermined)
    ratios = {c["expression"]: c for c in verdict.combinations}
    if all(at_bound):
        assert ratios == {}
    else:
        ratio = ratios["Battery.R_10/Battery.tau_1"]
        assert ratio["value"] == pytest.approx(0.99 / 2200.0, rel=1e-12)
        assert ratio["rel_std"] == pytest.approx(np.sqrt(2 - 2 * 0.999), rel=1e-9)


def test_fix_undetermined_refits_with_them_at_their_start_values(tmp_path) -> None:
    base = {"Battery": {"R_00": 0.004, "R_10": 0.01, "tau_1": 25.0}}
    space = ParameterSpace.from_keys(["Battery.R_00", "Battery.R_10", "Battery.tau_1"], base)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=30)
    task = fit_tasks.FitTask("line", _Line(space, 1e-5), options, tmp_path / "line.evals", True)
    outcome = fit_tasks.run_task(task)
    assert outcome["fixed"] == ["Battery.R_10", "Battery.tau_1"]
    refit = outcome["result"]
    assert refit.names == ["Battery.R_00"] and refit.identifiable.tolist() == [True]
    assert refit.values["Battery.R_00"] == pytest.approx(0.006, rel=0.01)
    assert outcome["first_pass"].names == space.names


class _Shifted(_Line):
    """y = (R_00 ± R_10)·t: each record alone sees one combination, both records see both."""

    def __init__(self, space: ParameterSpace, sign: float, seed: int) -> None:
        self.sign = sign
        super().__init__(space, 1e-5, seed)

    def model(self, x: np.ndarray) -> np.ndarray:
        return (x[0] + self.sign * x[1]) * self.t


def test_joint_fit_determines_what_single_records_cannot() -> None:
    base = {"Battery": {"R_00": 0.004, "R_10": 0.004, "tau_1": 25.0}}
    space = ParameterSpace.from_keys(["Battery.R_00", "Battery.R_10"], base)
    parts = [_Shifted(space, 1.0, 1), _Shifted(space, -1.0, 2)]
    alone = fit(parts[0], space, max_nfev=30)
    assert not alone.identifiable.any()
    joint = fit(JointResiduals(parts, space), space, max_nfev=30)
    assert joint.identifiable.all()
    assert joint.values["Battery.R_00"] == pytest.approx(0.006, rel=0.01)
    assert joint.values["Battery.R_10"] == pytest.approx(0.01, rel=0.01)
    assert 2 * parts[0].t.size == joint.N


def test_final_value_of_an_undetermined_parameter_comes_from_the_records() -> None:
    base = {"Battery": {"R_10": 0.2152, "K_E": 0.0072}}
    space = ParameterSpace.from_keys(["Battery.R_10", "Battery.K_E"], base)
    tables = [
        {
            "Battery.R_10": {"value": v, "at_bound": b},
            "Battery.K_E": {"value": 0.007, "at_bound": 0},
        }
        for v, b in ((0.01, False), (0.012, False), (1e-5, True), (0.009, False))
    ]
    weighted = combine(
        [
            {n: {**e, "std": 1e-4, "identifiable": n.endswith("K_E")} for n, e in t.items()}
            for t in tables
        ],
        space.names,
    )
    final = final_estimate.final_values(space, weighted, None, tables)
    assert final["Battery.K_E"]["source"] == "weighted (4.1)"
    assert final["Battery.R_10"]["value"] == pytest.approx(0.01)  # median of 0.01, 0.012, 0.009
    assert "undetermined" in final["Battery.R_10"]["source"]
    joint = {"parameters": {"Battery.R_10": {"value": 0.0101, "std": None, "identifiable": False}}}
    with_joint = final_estimate.final_values(space, weighted, joint, tables)
    assert with_joint["Battery.R_10"]["value"] == 0.0101
    assert with_joint["Battery.K_E"]["source"] == "weighted (4.1)"  # not in the joint fit


# -- sensor offsets: σ that holds the truth on records measured like the test cell's --------

OFFSET_POINTS = [(T, soc) for T in (-20.0, 0.0, 20.0) for soc in (0.55, 0.75)] + [
    (-10.0, 0.65),
    (10.0, 0.65),
]
"""Drained batteries (K_E and R_00 both determined), one per-record sensor offset each."""


@pytest.fixture(scope="module")
def offset_run(tmp_path_factory: pytest.TempPathFactory):
    from estimation_synth import make_cell_records

    folder = tmp_path_factory.mktemp("offsets")
    files = make_cell_records(folder / "data", OFFSET_POINTS, seed=12)
    inputs = stage_inputs.prepare(files, "battery", 0.0)
    options = stage_inputs.StageOptions(
        stage="battery", free=("Battery.K_E", "Battery.R_00"), max_nfev=15
    )
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    return stages.run_stage(inputs, options, folder / "out", paths)


def _coverage(result, key: str) -> tuple[float, int]:
    inside = [
        abs(p["value"] - TRUTH[name.split(".")[1]]) <= 2 * p[key]
        for r in result.records
        for name, p in r["parameters"].items()
        if p["identifiable"]
    ]
    return float(np.mean(inside)), len(inside)


def test_sensor_offsets_in_sigma_make_two_sigma_hold_the_truth(offset_run) -> None:
    """The test cell's per-record offsets (U_b 10 mV, I 2 A at 1σ) are absorbed by K_E and
    R_00; with the declared offsets propagated (and the current's zero reading removed) ±2σ
    holds the truth for ≥ 90 % of the pairs, with the white-noise σ alone it does not.

    16 pairs: one miss is allowed.  Seeds 11, 12, 13 give 88, 94, 94 % with the offsets and
    56 % without (seed 11); the misses are R_00's (its z-scores scatter with RMS ≈ 1.3 over those
    seeds, K_E's with ≈ 0.7 — docs/estimation.md §4)."""
    full, n = _coverage(offset_run, "std")
    noise_only, _ = _coverage(offset_run, "std_noise")
    assert n >= 14
    assert full >= 0.9
    assert noise_only < 0.9
    for r in offset_run.records:
        sources = r["uncertainty_sources"]["offsets"]
        assert sources["U_b"] == {"sigma": 0.01, "unit": "V", "source": "record", "role": "output"}
        assert sources["I"]["source"] == "zero reading" and sources["I"]["role"] == "input"
        assert 0 < sources["I"]["sigma"] < 1.0  # the clamp's 2 A offset measured at standstill
        assert abs(r["zero_offsets"]["I_A"]) < 3 * 2.0 + 1.0
        for p in r["parameters"].values():
            assert p["std"] > p["std_noise"] > 0


def test_a_failing_final_refit_is_reported_and_keeps_the_values(tmp_path, monkeypatch) -> None:
    """PyBaMM records: the refit's start emptied a drained battery; the stage must go on."""
    import io
    import types

    base = {"Battery": dict(TRUTH)}
    space = ParameterSpace.from_keys(stage_inputs.BATTERY_FREE, base)
    final = {
        n: {"value": v, "std": None, "source": "start"}
        for n, v in zip(space.names, space.start, strict=True)
    }
    final["Battery.K_E"]["source"] = "weighted (4.1)"
    before = {n: dict(e) for n, e in final.items()}
    part = types.SimpleNamespace(space=space, outputs=("U_b",))

    def fails(*args, **kwargs):
        raise fit_tasks.RecordError("the simulation fails even at the best point: battery empty")

    monkeypatch.setattr(final_estimate, "timed_task", fails)
    out = io.StringIO()
    entry = final_estimate.refit_undetermined(
        space, final, [part], stage_inputs.StageOptions(stage="battery"), tmp_path, None,
        progress.Reporter("battery", 1, out),
    )  # fmt: skip
    assert entry["status"] == "failed" and "battery empty" in entry["error"]
    assert final == before
    assert "final refit FAILED" in out.getvalue()


def test_a_model_battery_that_runs_empty_is_a_penalised_fit_with_a_reason(tmp_path) -> None:
    """A sub-second tau_1 at SOC_0 0.4 lets C(I_avg) follow the crank current (half at 500 A; issue
    #20's "battery empty" records): the residual is finite (U_b = 0 V once empty), larger
    than at the truth, and the Fit figures say why; the next simulation starts afresh."""
    (file,) = make_records(tmp_path / "data", [(10.0, 0.4)], sample_rate=250.0)
    (rec,) = stage_inputs.prepare([file], "battery", 0.0)
    options = stage_inputs.StageOptions(stage="battery")
    base = stage_inputs.base_parameters(options, rec)
    space = ParameterSpace.from_keys(("Battery.tau_1",), base)
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    res = stage_inputs.make_residuals(options, rec, space, paths)
    fast, truth = space.scale([0.2]), space.scale([TRUTH["tau_1"]])
    ev = res.evaluate(fast)
    assert ev.error is None and np.all(np.isfinite(ev.r))
    sim = res.simulate(fast)
    reason = sim["battery_empty"]
    assert reason.startswith("battery empty at t = ") and "DOC = -" in reason, reason
    empty = np.nonzero(sim["U_b"] == 0.0)[0]
    assert empty.size > 0 and np.all(sim["U_b"][empty[0] :] == 0.0)
    assert np.all(sim["U_b"][:20] > 24.0)  # the rest voltage before the switch-on (0.1 s)
    assert "battery empty" in res.fit(fast)["U_b"]["battery_empty"]
    good = res.evaluate(truth)
    assert float(good.r @ good.r) < 1e-3 * float(ev.r @ ev.r)
    assert "battery_empty" not in res.fit(truth)["U_b"]
    assert res.fit(truth)["U_b"]["fit_percent"] > 95.0


def test_selection_keeps_the_thesis_structure_on_thesis_truth(tmp_path) -> None:
    """Records made by the thesis structure: the kinetic candidates fit about as well (their
    extra term can go linear), gain less AIC than the margin (then they stop before their
    joint fit) or no held-out Fit, and the thesis structure is kept; the comparison reaches
    estimates.json, parameters.json keeps the thesis switches, and the report shows the
    table (issue #20 item 2)."""
    from estimation import structure
    from estimation.outputs import load_estimates
    from estimation.report import write_report

    files = make_records(tmp_path / "data", POINTS, sample_rate=250.0)
    inputs = stage_inputs.prepare(files, "battery", 0.5)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=15)
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    out = tmp_path / "out"
    names = [c.name for c in structure.CANDIDATES]
    result = structure.run_structure(inputs, options, out, paths, names)
    est = load_estimates(out)
    sel = est["structure_selection"]
    assert sel["structure"] == "thesis", sel
    rows = sel["candidates"]
    assert set(rows) == set(names)
    assert rows["kinetic"]["free"] == [*stage_inputs.BATTERY_FREE, "Battery.I_k0", "Battery.A_k"]
    for name, row in rows.items():
        assert row["records_failed"] == 0 and row["battery_empty"] == []
        assert row["fit_mean"] > 95.0
        joint_done = (out / "structures" / name / "checkpoints" / "joint.result.pkl").exists()
        if row["stopped"] is None:  # carried on to its final set and the held-out records
            assert row["held_out_fit_mean"] > 95.0
        else:  # lost on the records' AIC alone: no joint fit, no held-out Fit spent on it
            assert "AIC" in row["stopped"] and row["held_out_fit_mean"] is None, row
            assert not joint_done
    assert rows["thesis"]["stopped"] is None
    # the chosen (thesis) set passes on no model error to a diagnosis: every record's SOC_0/
    # R_00 refit at the noise and within its σ (measured: Q 2.35 on 8, RMS/σ_w 0.47-0.88)
    inherited = est["model_error"]["diagnosis"]
    assert inherited["records_used"] == 4 and inherited["misfit_records"] == 0
    assert not inherited["misfit"] and inherited["p_value"] > 0.05
    assert inherited["covariance"] == [[0.0, 0.0], [0.0, 0.0]]
    # the nested candidates start at the simpler one's optimum: a local fit, no Sobol design
    for name, parent in (("kinetic", "thesis"), ("kinetic+E_m0", "kinetic")):
        nested = load_estimates(out / "structures" / name)
        assert nested["nested_start"] == parent and nested["settings"]["starts"] == 1
        assert all(not r.get("global_phase") for r in nested["records"] if "nfev" in r)
    # a kinetic fit is no worse than the thesis's on the records' own data
    assert rows["kinetic"]["fit_mean"] > rows["thesis"]["fit_mean"] - 0.2
    for name in ("K_E", "R_00"):
        value = result.final[f"Battery.{name}"]["value"]
        assert abs(value - TRUTH[name]) <= 0.05 * TRUTH[name], (name, value)
    written = load(out / "parameters.json")["Battery"]
    assert written["charge_transfer"] is False and written["tau_avg"] == 0.0
    assert (out / "structures" / "kinetic" / "estimates.json").is_file()
    assert sorted(p.name for p in (out / "signals").iterdir()) == sorted(
        f"{f.stem}.csv" for f in files
    )
    assert not est["model_error"]["misfit"], est["model_error"]
    page = write_report(out).read_text()
    assert "Battery structure" in page and "<code>kinetic+E_m0</code>" in page
    for row in rows.values():  # a stopped candidate's row says why it has no held-out Fit
        assert row["stopped"] is None or f"– (not needed: {row['stopped']})" in page


@pytest.mark.parametrize("richer_wins", [False, True])
def test_selection_on_500_hz_records_compares_on_half_of_the_samples(
    tmp_path, monkeypatch, richer_wins
) -> None:
    """500 Hz records (1 kHz: 1 in 4): the simplest candidate is fitted at the records' rate,
    then every candidate (it too, from that fit) on 1 in 2 samples in structures/screen/, where the
    choice is made; a thesis choice keeps the full-rate thesis stage as the result, a richer
    one is fitted again at the records' rate from its screen optimum (a local fit, no second
    start) and must win there too (with the margins switched off it does)."""
    from estimation import structure
    from estimation.outputs import load_estimates

    if richer_wins:
        monkeypatch.setattr(structure, "AIC_MARGIN", -math.inf)
        monkeypatch.setattr(structure, "HELD_OUT_GAIN", -math.inf)
    files = make_records(tmp_path / "data", POINTS, sample_rate=500.0, dwell=0.6)
    inputs = stage_inputs.prepare(files, "battery", 0.5)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=3, starts=2)
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    out = tmp_path / "out"
    names = [c.name for c in structure.CANDIDATES]
    result = structure.run_structure(inputs, options, out, paths, names)
    sel = load_estimates(out)["structure_selection"]
    screen = sel["screen"]
    assert screen["decimation"] == 2 and set(sel["candidates"]) == set(names)
    samples = {Path(r["file"]).stem: r["samples"] for r in result.records if "samples" in r}
    for name in names:
        kept = load_estimates(out / "structures" / "screen" / name)
        for r in kept["records"]:
            assert abs(r["samples"] - samples[Path(r["file"]).stem] / 2) <= 1, (name, r)
    thesis = load_estimates(out / "structures" / "thesis")
    assert [r["samples"] for r in thesis["records"]] == [
        samples[Path(r["file"]).stem] for r in thesis["records"]
    ]
    assert load_estimates(out / "structures" / "screen" / "thesis")["nested_start"] == (
        "thesis at the records' rate"
    )
    written = load(out / "parameters.json")["Battery"]
    if not richer_wins:
        assert sel["structure"] == screen["chosen"] == "thesis" and set(screen["full_rate"]) == {
            "thesis"
        }
        assert not (out / "structures" / "kinetic").exists()
        assert written == load(out / "structures" / "thesis" / "parameters.json")["Battery"]
        return
    assert sel["structure"] == screen["chosen"] == "kinetic+E_m0", sel["reason"]
    assert set(screen["full_rate"]) == {"thesis", "kinetic+E_m0"}
    again = out / "structures" / "kinetic+E_m0"
    assert load_estimates(again)["nested_start"] == "kinetic+E_m0 at 1 in 2 samples"
    assert not list((again / "checkpoints").glob("*.start1.evals"))
    assert not (out / "structures" / "kinetic").exists()
    assert written["charge_transfer"] is True
    assert written == load(again / "parameters.json")["Battery"]


KINETIC_TRUTH = {
    "Battery": {
        "charge_transfer": True,
        "I_k0": 150.0,
        "A_k": 0.3,
        "tau_avg": 25.0,
        "E_m0": 25.95,
        "R_00": 0.002,
    }
}
"""A battery with the charge-transfer term (B12): the structure of the kinetic candidates."""


def test_kinetic_final_set_fits_the_records_it_comes_from(tmp_path) -> None:
    """Issue #20: one crank determines few of the kinetic structure's 8 parameters, so each
    record's fit lies elsewhere in its valley; the final set must still fit the estimation
    records about as well as their own fits do (a mixture of their values fitted 64-97 %
    against 99-99.8 % on PyBaMM's records), and the held-out ones as well: it is the joint
    fit of all estimation records."""
    from estimation import structure

    files = make_records(
        tmp_path / "data", POINTS, truth=KINETIC_TRUTH, sample_rate=250.0, dwell=0.6
    )
    inputs = stage_inputs.prepare(files, "battery", 0.5)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=15)
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    result = structure.run_structure(inputs, options, tmp_path / "out", paths, ["kinetic+E_m0"])
    final_u = result.space.scale([result.final[n]["value"] for n in result.space.names])
    for rec in inputs:
        entry = next(r for r in result.records if Path(r["file"]).stem == rec.stem)
        residuals = stage_inputs.make_residuals(result.options, rec, result.space, paths)
        at_final = residuals.fit(final_u)["U_b"]
        assert "battery_empty" not in at_final
        if rec.role == "estimation":
            assert at_final["fit_percent"] > entry["fit"]["U_b"]["fit_percent"] - 1.0, rec.stem
        else:
            assert entry["fit"]["U_b"]["fit_percent"] == pytest.approx(at_final["fit_percent"])
        assert at_final["fit_percent"] > 95.0, rec.stem
    assert result.joint["status"] == "ok"
    assert {v["source"].split(" (")[0] for v in result.final.values()} == {"joint fit"}


def test_a_battery_fits_short_starts_descend_on_a_quarter_of_a_1_khz_records_samples(
    tmp_path,
) -> None:
    """The battery stage's multi-start short fits (8 evaluations, ``SHORT_NFEV``) run on every
    4th sample of a 1 kHz record, its every sample at 250 Hz and in the cranking stage (whose
    co-simulation does not get cheaper with the record's rate): the thinned residuals
    simulate U_b on the samples they keep within 1 mV of every sample's run (0.76 mV here, at
    the end of the window: the capacity's current average sees every 4th noisy sample),
    a twentieth of the voltage sensor's 20 mV noise."""
    (fast,) = make_records(tmp_path / "k", [(10.0, 0.7)], sample_rate=1000.0)
    (slow,) = make_records(tmp_path / "q", [(10.0, 0.7)], sample_rate=250.0)
    options = stage_inputs.StageOptions(stage="battery")
    assert options.short_nfev == 8
    assert stage_inputs.StageOptions(stage="cranking", model=2).short_nfev == 4
    paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    (rec,) = stage_inputs.prepare([fast], "battery", 0.0)
    (rec250,) = stage_inputs.prepare([slow], "battery", 0.0)
    space = ParameterSpace.from_keys(
        stage_inputs.BATTERY_FREE, stage_inputs.base_parameters(options, rec)
    )
    assert stage_inputs.short_residuals(options, rec250, space, paths) is None
    one_start = dataclasses.replace(options, starts=1)  # no short fits to descend on them
    assert stage_inputs.short_residuals(one_start, rec, space, paths) is None
    thin = stage_inputs.short_residuals(options, rec, space, paths)
    full = stage_inputs.make_residuals(options, rec, space, paths)
    u = space.x0()
    a, b = thin.simulate(u), full.simulate(u)
    assert 3.9 < b["time"].size / a["time"].size < 4.1
    on_kept = np.interp(a["time"], b["time"], b["U_b"])
    assert np.max(np.abs(a["U_b"] - on_kept)) < 1e-3
