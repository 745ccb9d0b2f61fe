"""The estimation report against the estimates it comes from (hand-made stage folders).

The tables must read back to exactly the numbers of estimates.json, every record must appear,
the HTML must need no other file and must name the parameters the data cannot determine.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import re
from pathlib import Path

import pytest
from estimates_fixture import BATTERY_FREE, FAILED, battery_folder, cranking_folder

from estimation.model_error import diagnosis_summary
from estimation.outputs import OutputError, load_signals
from estimation.report import write_report


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory) -> tuple[Path, dict, str]:
    """A pipeline folder (battery/ and cranking/) reported once, with one known truth value."""
    root = tmp_path_factory.mktemp("pipeline")
    estimates = battery_folder(root / "battery")
    cranking_folder(root / "cranking")
    page = write_report(root, truth={"Battery.K_E": 0.0072})
    assert page == root / "report.html"
    return root, estimates, page.read_text()


@pytest.fixture(scope="module")
def battery_run(pipeline_run) -> tuple[Path, dict, str]:
    root, estimates, page = pipeline_run
    return root / "battery", estimates, page


def test_weighted_table_equals_estimates(battery_run):
    out, est, _ = battery_run
    rows = {r["parameter"]: r for r in _csv(out / "table_weighted.csv")}
    assert list(rows) == BATTERY_FREE
    for name, w in est["weighted"].items():
        if w["value"] is None:  # no record determines it: an empty cell, not a number
            assert rows[name]["value"] == rows[name]["std"] == ""
        else:
            assert float(rows[name]["value"]) == w["value"]
            assert float(rows[name]["std"]) == w["std"]
        assert int(rows[name]["records_used"]) == w["records_used"]
        assert int(rows[name]["records_excluded"]) == w["records_excluded"]
        assert float(rows[name]["start"]) == est["start"][name]
    # hand-checked: 100 * 1.6e-5 / 0.0071782
    assert float(rows["Battery.K_E"]["rel_std_percent"]) == pytest.approx(0.22289711, rel=1e-6)
    assert {n for n, r in rows.items() if r["determined"] == "no"} == {
        "Battery.tau_1",
        "Battery.R_10",
    }
    # the records' reasons, counted without their numbers
    assert rows["Battery.tau_1"]["reason"] == (
        "relative std > 100 % in 3 of 3 records; |corr| > 0.95 with Battery.R_10 in 3 of 3 "
        "records; at a bound in 1 of 3 records"
    )


def test_records_table_has_every_record_with_its_values(battery_run):
    out, est, _ = battery_run
    rows = {Path(r["file"]).name: r for r in _csv(out / "table_records.csv")}
    assert set(rows) == {Path(r["file"]).name for r in est["records"]}
    temps = [float(r["temperature_C"]) for r in _csv(out / "table_records.csv")]
    assert temps == sorted(temps, reverse=True)  # warm first, like the thesis's campaign
    for r in est["records"]:
        row = rows[Path(r["file"]).name]
        assert row["status"] == r["status"]
        for name, p in (r.get("parameters") or {}).items():
            assert float(row[f"{name} value"]) == p["value"]
            assert float(row[f"{name} std"]) == p["std"]
    assert rows["crank_-20C_01.csv"]["Battery.tau_1 flag"] == "at bound"
    assert rows["crank_+10C_01.csv"]["Battery.tau_1 flag"] == "undetermined"
    assert rows["crank_+10C_01.csv"]["Battery.K_E flag"] == "ok"
    assert "battery empty" in rows[FAILED]["error"]
    # a held-out record's fit at the estimate is the verification fit, not its own entry
    assert float(rows["crank_+0C_01.csv"]["U_b fit [%]"]) == 96.4
    ver = {Path(r["file"]).name: r for r in _csv(out / "table_verification.csv")}
    assert float(ver["crank_-25C_02.csv"]["U_b fit [%]"]) == 95.2
    assert float(ver["crank_-25C_02.csv"]["SOC_0"]) == 0.28


def test_html_is_self_contained(battery_run):
    out, _, page = battery_run
    assert not re.search(r"<(script|link|iframe)\b", page)
    sources = re.findall(r'src="([^"]*)"', page)
    assert len(sources) >= 3 + 5  # parameters, start vs final, time, one per record signals
    for src in sources:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r'(href|url)\s*[=(]\s*"?(https?:|file:|/)', page)
    # the figures exist as files as well
    assert (out / "figures" / "parameters.png").is_file()


def test_html_names_every_record_and_the_undetermined(battery_run):
    _, est, page = battery_run
    for r in est["records"]:
        assert Path(r["file"]).name in page
    cannot = page.split("What the data cannot tell", 1)[1].split("<h3>", 1)[0]
    assert "<code>Battery.tau_1</code>" in cannot
    assert "<code>Battery.R_10</code>" in cannot
    assert "<code>Battery.K_E</code>" not in cannot
    assert "Battery.R_10/Battery.tau_1</code> = 0.00039 ± 1.8 %" in cannot
    assert "2 cannot be determined" in cannot
    # A_0 is determined, but one record cannot tell it from R_00 and is left out of (4.1)
    assert (
        "<code>Battery.A_0</code>: from 2 of 3 records (|corr| &gt; 0.95 with Battery.R_00 in "
        "1 of 3 records)"
    ) in cannot
    assert "correlation -0.970 in 1 record<" in cannot
    # parameters.json holds the start values for the undetermined ones, and the page says so
    assert "keeps its start value 24.99" in cannot
    assert "parameters.json holds 0.0098 (joint refit (undetermined alone))" in cannot
    assert "battery empty at t = 0.8 s" in page


def test_pipeline_folder_gives_one_page_for_both_stages(pipeline_run):
    root, _, text = pipeline_run
    assert text.index("Battery stage") < text.index("Cranking stage, Model 2")
    assert "All 4 free parameters are determined" in text
    assert "held-out rpm Fit 90.4–91.5 % on 2 records" in text
    assert "held-out U_b Fit 95.2–96.4 % on 2 records" in text
    rows = _csv(root / "cranking" / "table_records.csv")
    assert {"rpm fit [%]", "I fit [%]", "rpm fit start [%]"} <= set(rows[0])
    assert (root / "cranking" / "figures" / "parameters.png").is_file()


def test_every_table_scrolls_by_itself(pipeline_run):
    """A table wider than the page (the cranking stage's equally-good minima: one column per
    free parameter, 1600 px for Model 2's 12) made the whole report scroll sideways on a
    1300 px window; each table sits in its own horizontal scroller now."""
    _, _, page = pipeline_run
    tables = page.count("<table")
    assert tables >= 5
    assert page.count('<div class="scroll"><table') == tables
    assert re.search(r"\.scroll\s*\{[^}]*overflow-x:\s*auto", page)


def test_truth_is_tabulated_against_the_estimate(pipeline_run):
    _, _, page = pipeline_run
    assert "<th>truth</th>" in page
    assert "<td>0.0072</td>" in page


def test_signals_round_trip(tmp_path):
    battery_folder(tmp_path)
    s = load_signals(tmp_path / "signals" / "crank_-20C_01.csv")
    assert set(s.measured) == {"I", "U_b"}
    assert set(s.simulated) == set(s.start) == {"U_b"}
    assert s.units["U_b"] == "V"
    assert s.time[1] - s.time[0] == pytest.approx(1e-3)


def test_bad_folders_are_named(tmp_path):
    with pytest.raises(OutputError, match=r"no estimates.json"):
        write_report(tmp_path)
    (tmp_path / "estimates.json").write_text("{not json")
    with pytest.raises(OutputError, match=r"estimates.json: not readable as JSON"):
        write_report(tmp_path)
    (tmp_path / "estimates.json").write_text(json.dumps({"stage": "battery", "records": []}))
    with pytest.raises(OutputError, match=r"field 'free' is missing"):
        write_report(tmp_path)
    (tmp_path / "estimates.json").write_text(
        json.dumps({"stage": "engine", "free": ["a"], "records": []})
    )
    with pytest.raises(OutputError, match=r"'stage' = 'engine'"):
        write_report(tmp_path)


def test_the_model_error_a_diagnosis_inherits_is_reported(battery_run):
    """estimates.json's ``model_error.diagnosis`` (issue 20): the verdict line and one row per
    record refitted, in the report; the same line as ``crank estimate`` prints."""
    _, est, page = battery_run
    section = page.split("Model error in a diagnosis", 1)[1].split("<h3>", 1)[0]
    line = (
        "declared: χ² 1311 on 4 dof (p 5e-262), 1 of 2 records misfit, 1 not refitted; "
        "σ(SOC_0) 0.0095, σ(R_00 ratio) 0.028, correlation -0.001"
    )
    assert diagnosis_summary(est["model_error"]["diagnosis"]) == line
    assert html.escape(line) in section
    rows = re.findall(r"<tr><td>(crank_[^<]*)</td>(.*?)</tr>", section)
    assert [r[0] for r in rows] == ["crank_+10C_01.csv", "crank_-10C_02.csv", "crank_-25C_02.csv"]
    cells = dict(rows)
    assert "<td>+0.0345</td><td>+0.0766</td>" in cells["crank_-25C_02.csv"]
    assert "<td>1.70 / 0.62</td>" in cells["crank_-25C_02.csv"]
    assert ">misfit<" in cells["crank_-25C_02.csv"]
    assert "<td>+0.0000 (bound)</td>" in cells["crank_+10C_01.csv"]
    assert "not refitted: FMUError: Battery: battery empty" in cells["crank_-10C_02.csv"]


def test_the_diagnosis_model_error_line_when_none_is_declared():
    entry = {
        "records_used": 4,
        "misfit_records": 0,
        "chi2": 2.35,
        "dof": 8,
        "p_value": 0.968,
        "misfit": False,
        "std": [0.0, 0.0],
        "correlation": None,
        "records": {},
    }
    assert diagnosis_summary(entry) == (
        "none declared: χ² 2.35 on 8 dof (p 0.97), 0 of 4 records misfit; "
        "σ(SOC_0) 0, σ(R_00 ratio) 0"
    )
    assert diagnosis_summary({"records_used": 0, "records": {"a": {"failed": "x"}}}) == (
        "not judged: no record of known state refitted, 1 not refitted"
    )
