"""A diagnosis outside its calibration's SOC range (issue 20): the extrapolation term.

The error trend toward an edge by hand (``diagnosis.uncertainty.error_trend``), the range and
the edge halves read from a battery stage's estimates.json, and the real ``crank diagnose``: a
record below the range warns and widens σ by d²·(b bᵀ + Cov(b)); inside the range the
diagnosis is bit for bit the one without any range.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diagnosis.uncertainty import calibration_range_of, error_trend
from estimation.checks import DataError
from estimation.formats import save_record
from fmus.parameters import physical_defaults, save
from testcell.cell import CellSettings, make_cranking

REPO = Path(__file__).resolve().parents[1]


def _records(socs, slope=(-0.03, -0.2), wiggle=0.002, bound=()) -> dict:
    """Rows as ``estimation.model_error.diagnosis_error`` writes them: error = a + b·s plus a
    deterministic wiggle; SOC values in ``bound`` ended at a bound."""
    rows = {}
    for k, s in enumerate(socs):
        w = wiggle * (-1) ** k
        rows[f"r{k}.csv"] = {
            "SOC_0": s,
            "error": [0.01 + slope[0] * s + w, 0.1 + slope[1] * s - 3 * w],
            "covariance": [[1e-6, 0.0], [0.0, 1e-4]],
            "at_bound": [s in bound, False],
        }
    return rows


def _battery(folder: Path, rows: dict | None) -> Path:
    folder.mkdir()
    path = folder / "parameters.json"
    save({"Battery": physical_defaults()["Battery"]}, path)
    if rows is not None:
        entry = {"names": ["SOC_0", "R_00_ratio"], "records_used": len(rows), "misfit": False,
                 "records": rows}  # fmt: skip
        (folder / "estimates.json").write_text(json.dumps({"model_error": {"diagnosis": entry}}))
    return path


def test_error_trend_by_hand() -> None:
    """Slope and Cov(b) against ordinary least squares with the design [1, s]: Cov(b) =
    Σ_res·[(XᵀX)⁻¹]₁₁, Σ_res = RᵀR/(k − 2)."""
    s = np.array([0.4, 0.45, 0.5, 0.6, 0.62, 0.7])
    e = np.column_stack([0.01 - 0.03 * s, 0.1 - 0.2 * s]) + np.array(
        [[1, -2], [-2, 1], [3, 0], [0, 2], [-1, -1], [1, 3]]
    ) * [1e-3, 1e-2]
    trend = error_trend(s, e)
    X = np.column_stack([np.ones_like(s), s])
    beta, *_ = np.linalg.lstsq(X, e, rcond=None)
    resid = e - X @ beta
    cov = resid.T @ resid / (s.size - 2) * np.linalg.inv(X.T @ X)[1, 1]
    np.testing.assert_allclose(trend.slope, beta[1], rtol=1e-12)
    np.testing.assert_allclose(trend.covariance, cov, rtol=1e-10)
    assert trend.records == 6 and trend.dof == 4.0
    assert error_trend(s[:3], e[:3]) is None  # fewer than 4 records
    assert error_trend(np.full(4, 0.5), e[:4]) is None  # one SOC: no slope


def test_the_range_and_its_edge_halves(tmp_path: Path) -> None:
    """Records at SOC 0.4–1.0: the range spans all, the lower trend takes SOC ≤ 0.7, the upper
    one SOC ≥ 0.7 without the one at a bound (3 left: no trend); the term is d² (b bᵀ + C)
    below the range, None inside."""
    socs = [0.4, 0.4, 0.5, 0.6, 0.6, 0.8, 0.8, 1.0, 1.0]
    battery = _battery(tmp_path / "b", _records(socs, bound=(1.0,)))
    rng = calibration_range_of(battery)
    assert rng.soc_range == (0.4, 1.0)
    low = np.array(socs[:5])
    expect = error_trend(low, np.array([r["error"] for r in _records(socs).values()])[:5])
    np.testing.assert_array_equal(rng.below.slope, expect.slope)
    assert rng.above is None
    d = 0.4 - 0.3
    term = rng.covariance(0.3)
    np.testing.assert_allclose(
        term, d * d * (np.outer(expect.slope, expect.slope) + expect.covariance), rtol=1e-12
    )
    assert rng.covariance(0.55) is None and rng.covariance(1.0) is None
    assert calibration_range_of(_battery(tmp_path / "none", None)) is None
    bad = tmp_path / "bad"
    _battery(bad, {"r.csv": {"SOC_0": 0.5, "error": [0.1]}})
    with pytest.raises(DataError, match=r"model_error\.diagnosis\.records"):
        calibration_range_of(bad / "parameters.json")


def _diagnose(record: Path, calibration: Path, battery: Path, out: Path) -> dict:
    p = subprocess.run(
        [sys.executable, "-m", "crank", "diagnose", "--record", str(record),
         "--calibration", str(calibration), "--battery", str(battery), "--sensors", "speed",
         "--forecast-temperatures=-20", "--samples", "0", "--workers", "1", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    return json.loads((out / "diagnosis.json").read_text())


def test_crank_diagnose_below_the_range_warns_and_widens(tmp_path: Path) -> None:
    """A record at SOC 0.3 with a battery calibrated on records at 0.5–1.0: the warning, and
    the extrapolation term at exactly d·√(b² + σ_b²) for SOC_0 (d = 0.5 − the estimate), the
    interval holding the one without it.  With records reaching 0.2 the record is inside and
    its diagnosis equals, bit for bit, the one with no estimates.json at all."""
    made = make_cranking(CellSettings(sample_rate=1000.0), {}, -10.0, 0.3, np.random.default_rng(5))
    record = tmp_path / "crank.csv"
    save_record(made.record, record, units={"omega": "rpm"})
    defaults = physical_defaults()
    calibration = tmp_path / "calibration.json"
    save({k: defaults[k] for k in ("Engine2", "StarterMotor2")}, calibration)

    rows = _records([0.5, 0.5, 0.6, 0.65, 0.7, 0.75, 0.8, 0.9, 1.0, 1.0])
    d = _diagnose(record, calibration, _battery(tmp_path / "narrow", rows), tmp_path / "o1")
    soc = d["estimates"]["SOC_0"]
    trend = calibration_range_of(tmp_path / "narrow" / "parameters.json").below
    dist = 0.5 - soc["value"]
    term = d["uncertainty"]["extrapolation"]
    assert term["distance"] == pytest.approx(dist, rel=1e-12)
    sigma = dist * math.sqrt(trend.slope[0] ** 2 + trend.covariance[0, 0])
    assert term["std"]["SOC_0"] == pytest.approx(sigma, rel=1e-9)
    without = soc["without_model_error"]
    assert soc["std"] == pytest.approx(math.hypot(without["std"], sigma), rel=1e-9)
    lo, hi = soc["interval_2sigma"]
    assert lo < without["interval_2sigma"][0] and without["interval_2sigma"][1] < hi
    assert any("lies below the SOC range" in w and "0.50–1.00" in w for w in d["warnings"])
    assert any(
        "extrapolation beyond the calibration's SOC range widened" in w for w in d["warnings"]
    )

    wide = _records([0.2, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0])
    inside = _diagnose(record, calibration, _battery(tmp_path / "wide", wide), tmp_path / "o2")
    plain = _diagnose(record, calibration, _battery(tmp_path / "plain", None), tmp_path / "o3")
    assert "extrapolation" not in inside["uncertainty"]
    assert inside["estimates"] == plain["estimates"]
    assert inside["forecast"] == plain["forecast"]
    assert inside["warnings"] == plain["warnings"]
