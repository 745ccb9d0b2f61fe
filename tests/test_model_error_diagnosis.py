"""The model error a diagnosis inherits from its battery calibration (issue #20, item 5).

``estimation.model_error.inherited_error`` (the χ² test and Σ_me), the diagnosis's budget term
and its effect on the interval (``diagnosis.uncertainty.model_error_term``,
``diagnosis.profile.interval_of``), checked by hand; the calibration reads it from the
battery stage's estimates.json; and on records of the thesis structure made by the
package's own test cell, at their true battery, no model error is declared (so own-model
diagnoses keep their intervals).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2, t

from cranking import artifacts
from diagnosis.calibration import load_calibration
from diagnosis.profile import COVERAGE, interval_of
from diagnosis.uncertainty import ModelError, model_error_of, model_error_term
from estimation import model_error, stage_inputs
from estimation.checks import DataError

REPO = Path(__file__).resolve().parents[1]


def _row(e, c, misfit=True) -> dict:
    return {"error": list(e), "covariance": np.diag(c).tolist(), "misfit": misfit}


def test_inherited_model_error_by_hand() -> None:
    """Two records, errors (±0.03, 0.01), covariance diag(1e-4, 1e-5): Q = 9 + 10 + 9 + 10
    = 38 on 4 degrees of freedom; mean e eᵀ = diag(9e-4, 1e-4) (the cross terms cancel), less
    C: Σ_me = diag(8e-4, 9e-5), σ 0.0283 and 0.00949, uncorrelated."""
    rows = [_row((0.03, 0.01), (1e-4, 1e-5)), _row((-0.03, 0.01), (1e-4, 1e-5), False)]
    got = model_error.inherited_error(rows)
    assert got["chi2"] == pytest.approx(38.0)
    assert got["dof"] == 4
    assert got["p_value"] == pytest.approx(chi2.sf(38.0, 4))
    assert got["misfit"] and got["misfit_records"] == 1
    np.testing.assert_allclose(got["covariance"], [[8e-4, 0.0], [0.0, 9e-5]], atol=1e-15)
    assert got["std"] == pytest.approx([math.sqrt(8e-4), math.sqrt(9e-5)])
    assert got["correlation"] == pytest.approx(0.0, abs=1e-12)
    assert got["rms_error"] == pytest.approx([0.03, 0.01])


def test_no_model_error_without_both_the_test_and_a_misfit() -> None:
    """Errors beyond their σ but residuals at the noise on every record (the test cell's own
    systematic errors): none declared; a misfitting record with errors within σ: none."""
    big = [_row((0.03, 0.01), (1e-4, 1e-5), False), _row((-0.03, 0.01), (1e-4, 1e-5), False)]
    got = model_error.inherited_error(big)
    assert got["p_value"] < 0.05 and not got["misfit"]
    assert got["covariance"] == [[0.0, 0.0], [0.0, 0.0]]
    small = [_row((0.01, 0.003), (1e-4, 1e-5)), _row((-0.01, 0.0), (1e-4, 1e-5))]
    got = model_error.inherited_error(small)
    assert got["chi2"] == pytest.approx(1.0 + 0.9 + 1.0) and not got["misfit"]
    assert not model_error.inherited_error([])["misfit"]


def test_model_error_term_in_the_scaled_space() -> None:
    """Σ_me in reported units → Cov_u = Σ_me/(g gᵀ), zero for what Σ_me does not hold."""
    me = ModelError(("SOC_0", "R_00_ratio"), np.array([[4e-4, 1e-4], [1e-4, 9e-4]]), 12, "x")
    g = np.array([1.0, 2.0, 0.5])  # SOC_0 linear, R_00 ratio per log10-u, t_0
    cov, details = model_error_term(["SOC_0", "R_00_ratio", "t_0"], g, me)
    np.testing.assert_allclose(
        cov, [[4e-4, 0.5e-4, 0.0], [0.5e-4, 2.25e-4, 0.0], [0.0, 0.0, 0.0]], atol=1e-18
    )
    assert details["records"] == 12 and details["dof"] == 12.0


def test_model_error_widens_the_interval_by_hand() -> None:
    """SOC_0 0.50, noise σ 0.006 (HAC, 14 degrees of freedom), model error σ 0.018 from 12
    records: σ_total = √(0.006² + 0.018²) = 0.018974; Welch–Satterthwaite
    ν = σ⁴/(0.006⁴/14 + 0.018⁴/12) = 14.66, k = t_ν(97.725 %) = 2.186: 0.50 ± 0.0415 against
    0.50 ± 2.195·0.006 = ± 0.0132 without the term (t_14), 3.15 times as wide."""
    sn, sm = 0.006, 0.018
    st = math.hypot(sn, sm)
    assert st == pytest.approx(0.018974, abs=1e-6)
    nu = st**4 / (sn**4 / 14 + sm**4 / 12)
    assert nu == pytest.approx(14.66, abs=0.01)
    k = t.ppf(0.5 + COVERAGE / 2, nu)
    assert k == pytest.approx(2.186, abs=0.001)
    wide = interval_of(0.5, st, sn, 14.0, None, sm, 12.0)
    assert wide["coverage_factor"] == pytest.approx(k)
    assert wide["interval_2sigma"] == pytest.approx([0.5 - k * st, 0.5 + k * st])
    assert wide["interval_2sigma"][1] - 0.5 == pytest.approx(0.0415, abs=1e-4)
    narrow = interval_of(0.5, sn, sn, 14.0)
    k0 = t.ppf(0.5 + COVERAGE / 2, 14.0)
    assert k0 == pytest.approx(2.195, abs=0.001)
    assert narrow["interval_2sigma"] == pytest.approx([0.5 - k0 * sn, 0.5 + k0 * sn])
    ratio = np.diff(wide["interval_2sigma"])[0] / np.diff(narrow["interval_2sigma"])[0]
    assert ratio == pytest.approx(3.15, abs=0.01)
    # a profile that is the parabola of the noise term gives the same interval
    values = 0.5 + sn * np.array([-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0])
    prof = {"values": values.tolist(), "deviance": (((values - 0.5) / sn) ** 2).tolist()}
    via_profile = interval_of(0.5, st, sn, 14.0, prof, sm, 12.0)
    assert via_profile["interval_method"].startswith("profile")
    assert via_profile["interval_2sigma"] == pytest.approx(wide["interval_2sigma"], rel=1e-9)


def _estimates(folder: Path, entry: dict) -> Path:
    folder.mkdir()
    (folder / "estimates.json").write_text(json.dumps({"model_error": {"diagnosis": entry}}))
    battery = folder / "parameters.json"
    battery.write_text(json.dumps({"Battery": {"R_00": 0.002}}))
    return battery


def test_the_calibration_reads_the_battery_stages_model_error(tmp_path: Path) -> None:
    declared = {
        "names": ["SOC_0", "R_00_ratio"], "covariance": [[4e-4, 0.0], [0.0, 1e-4]],
        "records_used": 12, "misfit": True, "note": "n",
    }  # fmt: skip
    battery = _estimates(tmp_path / "a", declared)
    engine = tmp_path / "engine.json"
    engine.write_text(json.dumps({"Engine2": {"J": 5.1}}))
    cal = load_calibration(engine, battery)
    assert cal.model_error is not None and cal.model_error.records == 12
    np.testing.assert_array_equal(cal.model_error.covariance, [[4e-4, 0.0], [0.0, 1e-4]])
    assert load_calibration(engine).model_error is None  # no battery stage beside it
    none = _estimates(tmp_path / "b", {**declared, "misfit": False})
    assert model_error_of(none) is None
    bad = _estimates(tmp_path / "c", {**declared, "covariance": [[1.0]]})
    with pytest.raises(DataError, match=r"model_error\.diagnosis"):
        model_error_of(bad)


def test_no_model_error_on_own_model_records_at_their_true_battery() -> None:
    """Three records of the bundled campaign (thesis structure, the package's test cell, 1 kHz
    with its sensor noise and offsets), refitted in SOC_0 and R_00 at the campaign's true
    battery: every residual at the noise (RMS/σ_w < 1.5, ρ₁ < 0.5), errors of a few 0.001,
    no model error declared — a diagnosis with such a calibration keeps its intervals."""
    data = REPO / "data" / "default_campaign"
    truth = json.loads((data / "truth.json").read_text())["Battery"]
    final = {"Battery": {k: v for k, v in truth.items() if k not in ("SOC_0", "T_amb")}}
    names = ("crank_-20C_02.csv", "crank_+0C_02.csv", "crank_+35C_02.csv")
    inputs = stage_inputs.prepare([data / n for n in names], "battery", 0.0)
    result = SimpleNamespace(
        records=[{"file": str(i.file), "status": "ok"} for i in inputs],
        parameters=lambda: final,
        options=stage_inputs.StageOptions(stage="battery"),
    )
    got = model_error.diagnosis_error(result, inputs, artifacts.fmu_path("Battery").resolve())
    assert got["records_used"] == 3 and not got["misfit"]
    assert got["covariance"] == [[0.0, 0.0], [0.0, 0.0]]
    for row in got["records"].values():
        assert not row["misfit"]
        assert row["residual_rms_V"] < 1.2 * row["white_sigma_V"]
        assert abs(row["error"][0]) < 0.01 and abs(row["error"][1]) < 0.01


def test_crank_diagnose_says_how_much_the_model_error_widened(tmp_path: Path) -> None:
    """The real CLI with a --battery whose battery stage declared a model error (Σ_me =
    diag(0.02², 0.05²) from 12 records): exit 0, the term in the budget at exactly its σ (g
    cancels), σ_total² = σ_without² + 0.02², the interval holds the one without it, and the
    one line on stdout with both σ and the interval without the term."""
    from estimation.formats import save_record
    from fmus.parameters import physical_defaults, save
    from testcell.cell import CellSettings, make_cranking

    made = make_cranking(CellSettings(sample_rate=1000.0), {}, -10.0, 0.6, np.random.default_rng(3))
    record = tmp_path / "crank.csv"
    save_record(made.record, record, units={"omega": "rpm"})
    defaults = physical_defaults()
    calibration = tmp_path / "calibration.json"
    save({k: defaults[k] for k in ("Engine2", "StarterMotor2")}, calibration)
    declared = {
        "names": ["SOC_0", "R_00_ratio"], "covariance": [[4e-4, 0.0], [0.0, 2.5e-3]],
        "records_used": 12, "misfit": True, "note": "test",
    }  # fmt: skip
    battery = tmp_path / "battery" / "parameters.json"
    battery.parent.mkdir()
    save({"Battery": defaults["Battery"]}, battery)
    (battery.parent / "estimates.json").write_text(
        json.dumps({"model_error": {"diagnosis": declared}})
    )
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-m", "crank", "diagnose", "--record", str(record),
         "--calibration", str(calibration), "--battery", str(battery), "--sensors", "speed",
         "--forecast-temperatures=-20", "--samples", "0", "--workers", "1", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    lines = [x for x in p.stdout.splitlines() if "model error widened" in x]
    assert len(lines) == 1
    d = json.loads((out / "diagnosis.json").read_text())
    term = d["uncertainty"]["model error"]
    assert term["std"]["SOC_0"] == pytest.approx(0.02, rel=1e-9)
    assert term["std"]["R_00_ratio"] == pytest.approx(0.05, rel=1e-9)
    assert term["records"] == 12
    soc = d["estimates"]["SOC_0"]
    without = soc["without_model_error"]
    assert soc["std"] == pytest.approx(math.hypot(without["std"], 0.02), rel=1e-9)
    lo, hi = soc["interval_2sigma"]
    assert lo < without["interval_2sigma"][0] and without["interval_2sigma"][1] < hi
    assert hi - lo > 2 * 2 * 0.02  # at least ±2 σ_me
    assert f"{without['std']:.3g} → {soc['std']:.3g}" in lines[0]
    assert f"[{without['interval_2sigma'][0]:.3f}, {without['interval_2sigma'][1]:.3f}]" in lines[0]
