"""Combining records with shared parameters (estimation.joint, stages' joint fit).

Two records each see only one combination of two parameters, a different one each — the
situation of the cranking stage's friction constants, which trade off differently at each
temperature.  Neither record determines either parameter, so thesis (4.1) has nothing to
weight; the joint fit and the full-covariance (GLS) combination of the two per-record fits
both recover the truth, and the joint fit starts from the best candidate by joint cost.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from curve_problem import CurveProblem

from estimation import final_estimate, joint_fit, progress, stage_inputs, stage_result
from estimation.joint import JointResiduals, choose_start, information_combination
from estimation.optimiser import fit
from estimation.space import ParameterSpace
from estimation.weighting import combine

TRUE_A, TRUE_E = 0.8, 25.0
"""Battery.A_0 and Battery.E_m0: both linearly scaled, so each record's residual is linear
in the scaled parameters and the GLS combination is exact up to the noise."""


class _Combination(CurveProblem):
    """y = (A_0 + sign·(E_m0 − 24))·t + noise: the record sees A_0 ± E_m0 only."""

    arguments = ("A_0", "E_m0")

    def __init__(self, space: ParameterSpace, sign: float, seed: int) -> None:
        self.space, self.sign = space, sign
        self.t = np.linspace(0.0, 1.0, 300)
        noise = 1e-3 * np.random.default_rng(seed).standard_normal(self.t.size)
        self.y = self.model(TRUE_A, TRUE_E) + noise

    def model(self, A_0: float, E_m0: float) -> np.ndarray:
        return (A_0 + self.sign * (E_m0 - 24.0)) * self.t


@pytest.fixture()
def two_records():
    space = ParameterSpace.from_keys(
        ["Battery.A_0", "Battery.E_m0"], {"Battery": {"A_0": 0.5, "E_m0": 25.6}}
    )
    return space, [_Combination(space, 1.0, 1), _Combination(space, -1.0, 2)]


def test_neither_record_alone_nor_thesis_weighting_determines_the_pair(two_records) -> None:
    space, parts = two_records
    fits = [fit(p, space, max_nfev=20) for p in parts]
    for res in fits:
        assert not res.identifiable.any()  # a line of equally good solutions per record
        assert res.fit["U_b"]["fit_percent"] > 95.0  # ... each of which fits its record
    weighted = combine([r.parameter_table() for r in fits], space.names)
    assert all(w["value"] is None for w in weighted.values())


def test_gls_combination_of_the_records_recovers_both(two_records) -> None:
    space, parts = two_records
    fits = [fit(p, space, max_nfev=20) for p in parts]
    values, stds = information_combination(space, fits)
    # the two lines A + (E − 24) = 1.8 and A − (E − 24) = −0.2 cross at the truth
    assert values["Battery.A_0"] == pytest.approx(TRUE_A, abs=2e-3)
    assert values["Battery.E_m0"] == pytest.approx(TRUE_E, abs=2e-3)
    for name, truth in (("Battery.A_0", TRUE_A), ("Battery.E_m0", TRUE_E)):
        assert stds[name] is not None and abs(values[name] - truth) <= 4 * stds[name]


def test_gls_keeps_the_start_where_no_record_sees_a_parameter(two_records) -> None:
    space, parts = two_records
    res = fit(parts[0], space, max_nfev=20)
    values, stds = information_combination(space, [res])
    # one record: the pair is seen along A + E only; the unseen direction stays at the start
    assert stds["Battery.A_0"] is None and stds["Battery.E_m0"] is None
    start = dict(zip(space.names, space.start.tolist(), strict=True))
    dA = values["Battery.A_0"] - start["Battery.A_0"]
    dE = values["Battery.E_m0"] - start["Battery.E_m0"]
    # the step in the scaled space (u = value/start) is along the seen direction, the
    # gradient of A_0 + E_m0 in u: (0.5, 25.6); nothing moves along the unseen one
    du_A, du_E = dA / 0.5, dE / 25.6
    assert du_A / 0.5 == pytest.approx(du_E / 25.6, rel=1e-6)
    assert abs(dE) > 0.1  # it did move: record 0 is fitted far from the start


def test_joint_fit_starts_from_the_best_candidate_and_recovers_both(two_records, tmp_path):
    space, parts = two_records
    joint = JointResiduals(parts, space)
    fits = [fit(p, space, max_nfev=20) for p in parts]
    candidates = {"start values": space.x0(), **{f"r{k}": r.u for k, r in enumerate(fits)}}
    gls, _ = information_combination(space, fits)
    candidates["GLS"] = space.scale([gls[n] for n in space.names])
    chosen, x0, costs = choose_start(joint, candidates, None, tmp_path / "joint.evals")
    assert chosen == "GLS" and costs["GLS"] == min(costs.values())
    res = fit(joint, space, x0=x0, max_nfev=20, checkpoint=tmp_path / "joint.evals")
    assert res.identifiable.all()
    assert res.values["Battery.A_0"] == pytest.approx(TRUE_A, abs=2e-3)
    assert res.values["Battery.E_m0"] == pytest.approx(TRUE_E, abs=2e-3)


def test_final_set_with_a_joint_fit_that_fixed_a_parameter_keeps_its_start() -> None:
    space = ParameterSpace.from_keys(
        ["Battery.A_0", "Battery.E_m0"], {"Battery": {"A_0": 0.5, "E_m0": 25.6}}
    )
    entry = {"value": 0.7, "std": 0.01, "at_bound": False, "identifiable": True}
    tables = [{"Battery.A_0": entry, "Battery.E_m0": {**entry, "value": 25.0}}]
    weighted = combine(tables, space.names)
    joint = {
        "parameters": {"Battery.A_0": {"value": 0.9, "std": 0.02, "identifiable": True}},
        "fixed_undetermined": ["Battery.E_m0"],
    }
    final = final_estimate.final_values(space, weighted, joint, tables)
    assert final["Battery.A_0"] == {"value": 0.9, "std": 0.02, "source": "joint fit"}
    # the joint fit ran with E_m0 at its start: the weighted 25.0 would break the set
    assert final["Battery.E_m0"]["value"] == 25.6
    assert final["Battery.E_m0"]["source"] == "start (undetermined, fixed)"


def test_stage_verdict_with_a_joint_fit_is_the_joint_fits() -> None:
    """Each record alone determines A_0 (and not E_m0); the joint fit, which parameters.json
    then holds, leaves A_0 undetermined and fixes it: the stage reports the joint verdict,
    keeps the records' one apart, and the report's reasons name the joint fit."""
    from estimation import tables

    space = ParameterSpace.from_keys(
        ["Battery.A_0", "Battery.E_m0"], {"Battery": {"A_0": 0.5, "E_m0": 25.6}}
    )
    ident = {"undetermined": ["Battery.E_m0"], "combinations": [], "reasons": {}}
    record = {
        "file": "r1.csv",
        "status": "ok",
        "parameters": {
            "Battery.A_0": {"identifiable": True},
            "Battery.E_m0": {"identifiable": False},
        },
        "identifiability": {
            **ident,
            "singular_values": [1.0],
            "high_correlations": [],
            "rel_std": {},
        },
    }
    combo = {"expression": "Battery.A_0*Battery.E_m0", "value": 20.0, "rel_std": 0.01}
    joint = {
        "status": "ok",
        "files": ["r1.csv", "r2.csv"],
        "parameters": {"Battery.E_m0": {"identifiable": True}},
        "fixed_undetermined": ["Battery.A_0"],
        "identifiability": {"combinations": [combo], "reasons": {}},
        "first_pass": {"identifiability": {"reasons": {"Battery.A_0": ["at a bound"]}}},
    }

    class _Rec:
        stem = "r1"

    entries = {"r1": record}
    verdict = stage_result.stage_identifiability(space, entries, [_Rec()], joint)
    assert verdict["source"] == "joint fit"
    assert verdict["undetermined"] == ["Battery.A_0"]
    assert verdict["undetermined_by_records"] == ["Battery.E_m0"]
    assert verdict["combinations"] == [{**combo, "records": 2}]
    est = {"free": space.names, "identifiability": verdict, "joint": joint, "records": [record]}
    assert tables.undetermined(est) == {
        "Battery.A_0": "joint fit: at a bound; then fixed at its start value"
    }


class _Blind(_Combination):
    """As _Combination, with SOC_0 free but without any effect: undetermined jointly too."""

    def simulate(self, u):
        b = self.space.to_parameters(u)["Battery"]
        return {"time": self.t, "U_b": self.model(b["A_0"], b["E_m0"]) + 0.0 * b["SOC_0"]}


def test_fix_undetermined_refits_the_joint_fit_without_them(tmp_path) -> None:
    base = {"Battery": {"A_0": 0.5, "E_m0": 25.6, "SOC_0": 0.9}}
    space = ParameterSpace.from_keys(["Battery.A_0", "Battery.E_m0", "Battery.SOC_0"], base)
    joint = JointResiduals([_Blind(space, 1.0, 1), _Blind(space, -1.0, 2)], space)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=20, fix_undetermined=True)

    class _Rec:
        file = tmp_path / "r.csv"

    entry = joint_fit.joint_fit(
        joint,
        [_Rec(), _Rec()],
        {"start values": space.x0()},
        options,
        tmp_path,
        None,
        progress.Reporter("test", 1),
    )
    assert entry["status"] == "ok" and entry["fixed_undetermined"] == ["Battery.SOC_0"]
    assert "Battery.SOC_0" in entry["first_pass"]["identifiability"]["undetermined"]
    assert set(entry["parameters"]) == {"Battery.A_0", "Battery.E_m0"}
    assert entry["parameters"]["Battery.A_0"]["value"] == pytest.approx(TRUE_A, abs=2e-3)
    assert all(p["identifiable"] for p in entry["parameters"].values())
    assert (tmp_path / "joint.result.pkl").is_file()  # a rerun resumes it


def test_a_rerun_resumes_the_joint_fit_from_its_checkpoint(tmp_path) -> None:
    """joint.result.pkl holds (outcome, wall, chosen start, costs): a rerun takes it whole
    instead of calling it damaged and fitting again."""
    base = {"Battery": {"A_0": 0.5, "E_m0": 25.6, "SOC_0": 0.9}}
    space = ParameterSpace.from_keys(["Battery.A_0", "Battery.E_m0"], base)
    joint = JointResiduals([_Blind(space, 1.0, 1), _Blind(space, -1.0, 2)], space)
    options = stage_inputs.StageOptions(stage="battery", max_nfev=20)

    class _Rec:
        file = tmp_path / "r.csv"

    def run(stream: io.StringIO) -> dict:
        reporter = progress.Reporter("test", 1, stream)
        points = {"start values": space.x0()}
        return joint_fit.joint_fit(
            joint, [_Rec(), _Rec()], points, options, tmp_path, None, reporter
        )

    first, again = io.StringIO(), io.StringIO()
    entry = run(first)
    assert entry["status"] == "ok" and "resumed" not in first.getvalue()
    assert run(again) == entry
    assert "joint: resumed from checkpoint" in again.getvalue()
    assert "damaged" not in again.getvalue()


def test_joint_fit_through_the_cli_leaves_the_held_out_records_out(tmp_path) -> None:
    """Issue #22 class 10, a mutant the suite missed: the joint fit made over the held-out
    records too (no test ran a joint fit with records held out).  Two temperatures with two
    records each and ``--verify-share 0.5``: one record per temperature is held out, and the
    joint fit's residuals are exactly those of the other two (1619 + 1582 samples on the
    bundled records), never the verification records' as well."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    campaign = Path(__file__).resolve().parent.parent / "data" / "default_campaign"
    data = [str(campaign / f"crank_{t}_{k}.csv") for t in ("-20C", "+10C") for k in ("01", "02")]
    argv = ["estimate", "battery", "--structure", "thesis", "--starts", "1", "--max-nfev", "3"]
    argv += ["--joint", "--verify-share", "0.5", "--workers", "1", "--no-report"]
    result = subprocess.run(
        [sys.executable, "-m", "crank", *argv, "--data", *data, "--out", str(tmp_path / "est")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    doc = json.loads((tmp_path / "est" / "estimates.json").read_text())
    by_role: dict[str, list[dict]] = {"estimation": [], "verification": []}
    for record in doc["records"]:
        by_role[record["role"]].append(record)
    estimation, held_out = by_role["estimation"], by_role["verification"]
    assert len(estimation) == len(held_out) == 2
    assert {r["temperature_C"] for r in held_out} == {-20.0, 10.0}  # one per temperature
    joint = doc["joint"]
    assert joint["status"] == "ok"
    assert sorted(joint["files"]) == sorted(r["file"] for r in estimation)
    assert joint["samples"] == sum(r["samples"] for r in estimation)
    assert joint["samples"] < sum(r["samples"] for r in doc["records"])
