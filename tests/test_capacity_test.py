"""The cold-capacity law from a capacity test (issue 20): K_t table, CLI, provenance.

``estimation.capacity_test`` by hand (K_t(T) = K_t(25 °C)·Q(T)/Q(25 °C), six breakpoints that
keep the law), ``crank estimate capacity`` through the real command with bad input (one line,
exit 2, nothing overwritten), the battery stage carrying the table and its source on from
``--start``, the diagnosis saying which table its forecast's cooling rests on, and PyBaMM's
capacity test (skipped without PyBaMM).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from estimation_synth import make_records

from diagnosis.calibration import load_calibration
from diagnosis.report import summary_text
from estimation.capacity_test import kt_parameters, read_capacity_test, source_text
from estimation.checks import DataError
from estimation.stage_result import StageResult
from fmus.parameters import (
    DEFAULT_KT_SOURCE,
    KT_SOURCE,
    ParameterError,
    load,
    physical_defaults,
    save,
    stated_kt_source,
)
from fmus.physics import battery
from fmus.physics.units import T_ZERO_CELSIUS

REPO = Path(__file__).resolve().parents[1]


def crank(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crank", *args], capture_output=True, text=True, cwd=REPO,
        timeout=600,
    )  # fmt: skip


def write(path: Path, rows: list[tuple[float, float]], header: str = "temperature_C,charge_Ah"):
    path.write_text(
        "# a data sheet's table\n" + header + "\n" + "".join(f"{t:g},{q:g}\n" for t, q in rows)
    )
    return path


def kt(T_C: float, table: dict[str, float]) -> float:
    return battery.interpolate_kt(T_C + T_ZERO_CELSIUS, battery.kt_table(SimpleNamespace(**table)))


def test_kt_table_by_hand(tmp_path: Path) -> None:
    """Q = 150/200/225 A·h at −20/0/+40 °C (no 25 °C point): Q(25) = 200 + 25·25/40 =
    215.625 A·h by interpolation; with the defaults' K_t(25 °C) = 1.18, K_t(−20 °C) =
    1.18·150/215.625.  The three points are filled to six by midpoints of the widest gaps
    (+20, −10, +10 °C), and the law is the same piecewise-linear one everywhere, extrapolated
    too."""
    test = read_capacity_test(write(tmp_path / "c.csv", [(0, 200), (40, 225), (-20, 150)]))
    assert test.charge_at_reference() == pytest.approx(215.625 * 3600.0)
    table = kt_parameters(test, {})
    temps = [table[f"T_Kt_{i}"] - T_ZERO_CELSIUS for i in range(1, 7)]
    assert temps == pytest.approx([-20.0, -10.0, 0.0, 10.0, 20.0, 40.0])
    ref = 1.18 / 215.625
    assert table["K_t_1"] == pytest.approx(ref * 150.0, rel=1e-12)
    assert kt(25.0, table) == pytest.approx(1.18, rel=1e-12)
    three = ([-20.0, 0.0, 40.0], [ref * 150.0, ref * 200.0, ref * 225.0])
    for T_C in (-35.0, -20.0, -7.0, 0.0, 13.0, 25.0, 40.0, 55.0):
        x, y = three
        j = 0 if T_C <= 0.0 else 1  # linear per segment, beyond the ends along the end ones
        expect = y[j] + (y[j + 1] - y[j]) * (T_C - x[j]) / (x[j + 1] - x[j])
        assert kt(T_C, table) == pytest.approx(expect, rel=1e-12)


def test_anchored_at_the_base_sets_25_C(tmp_path: Path) -> None:
    """Into a battery whose K_t(25 °C) is 0.9, and repeated tests averaged."""
    base = {"Battery": {"K_t_5": 0.9}}
    rows = [(25, 100), (25, 110), (-10, 84)]
    table = kt_parameters(read_capacity_test(write(tmp_path / "c.csv", rows)), base)
    assert kt(25.0, table) == pytest.approx(0.9, rel=1e-12)
    assert kt(-10.0, table) == pytest.approx(0.9 * 84.0 / 105.0, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("temperature,charge\n25,100\n0,90\n", "header 'temperature,charge'"),
        ("temperature_C,charge_Ah\n25,100\n", "1 test temperature(s)"),
        ("temperature_C,charge_Ah\n0,100\n-20,90\n", "which the test must include or enclose"),
        ("temperature_C,charge_Ah\n25,100\n0,-5\n", "line 3: charge -5 A·h must be a number > 0"),
        ("temperature_C,charge_Ah\n25,100\n0,abc\n", "line 3: '0,abc' is not two numbers"),
        ("temperature_C,charge_Ah\n25,100\n-300,90\n", "line 3: temperature -300 °C outside"),
        (
            "temperature_C,charge_Ah\n" + "".join(f"{t},{100 + t}\n" for t in range(-30, 41, 10)),
            "8 test temperatures; the K_t table has 6 breakpoints",
        ),
    ],
)
def test_bad_capacity_tests_are_refused(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=None) as e:
        read_capacity_test(path)
    assert message in str(e.value) and str(path) in str(e.value)


def test_crank_estimate_capacity_writes_a_parameter_file_and_refuses_bad_input(
    tmp_path: Path,
) -> None:
    """The real command: the table, its source and the battery file's other values in one
    parameter file that loads; bad input: one line on stderr, exit 2, no traceback, an
    existing --out byte for byte as it was."""
    data = write(tmp_path / "capacity.csv", [(-30, 180), (0, 230), (25, 250), (40, 255)])
    battery_file = tmp_path / "battery.json"
    save({"Battery": {"R_00": 0.004, "K_t_5": 1.1}}, battery_file)
    out = tmp_path / "kt.json"
    run = crank("estimate", "capacity", "--data", str(data), "--battery", str(battery_file),
                "--out", str(out))  # fmt: skip
    assert run.returncode == 0, run.stderr
    params = load(out)
    assert params["Battery"]["R_00"] == 0.004
    table = {k: v for k, v in params["Battery"].items() if k != "R_00"}
    assert kt(25.0, table) == pytest.approx(1.1, rel=1e-12)
    assert kt(-30.0, table) == pytest.approx(1.1 * 180 / 250, rel=1e-12)
    assert stated_kt_source(out) == source_text(read_capacity_test(data), table)
    assert str(data) in stated_kt_source(out)
    before = out.read_bytes()
    bad = write(tmp_path / "bad.csv", [(0, 230)])
    cases = [
        (["--data", str(data), "--out", str(out)], "exists; nothing was overwritten"),
        (["--data", str(bad), "--out", str(tmp_path / "new.json")], "1 test temperature(s)"),
        (["--data", str(tmp_path / "none.csv"), "--out", str(tmp_path / "n.json")], "not found"),
        (["--data", str(data), "--out", str(tmp_path / "no" / "kt.json")], "does not exist"),
        (["--data", str(data), "--battery", str(bad), "--out", str(tmp_path / "b.json")],
         "not valid JSON"),
    ]  # fmt: skip
    for args, message in cases:
        run = crank("estimate", "capacity", *args)
        assert run.returncode == 2, (args, run.stderr)
        assert run.stderr.count("\n") == 1 and message in run.stderr, run.stderr
        assert "Traceback" not in run.stderr
    assert out.read_bytes() == before
    assert not (tmp_path / "new.json").exists() and not (tmp_path / "b.json").exists()


def test_kt_source_annotation_is_text_and_defaults_are_named(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    path.write_text(json.dumps({KT_SOURCE: 3, "Battery": {"R_00": 0.004}}))
    with pytest.raises(ParameterError, match="_K_t_source = 3 must be text"):
        load(path)


def test_the_battery_stage_carries_the_table_and_its_source(tmp_path: Path) -> None:
    """`crank estimate battery --start kt.json`: parameters.json holds the capacity test's
    table and says it came from that test; without --start it names the defaults."""
    data = tmp_path / "data"
    make_records(data, [(-20.0, 0.8)], sample_rate=200.0, dwell=0.3)
    capacity = write(tmp_path / "capacity.csv", [(-30, 180), (25, 250)])
    kt_file = tmp_path / "kt.json"
    assert (
        crank("estimate", "capacity", "--data", str(capacity), "--out", str(kt_file)).returncode
        == 0
    )
    quick = ["--structure", "thesis", "--max-nfev", "1", "--starts", "1", "--no-profile-check",
             "--no-joint", "--verify-share", "0", "--workers", "1", "--no-report"]  # fmt: skip
    out = tmp_path / "battery"
    run = crank("estimate", "battery", "--data", str(data), "--start", str(kt_file),
                "--out", str(out), *quick)  # fmt: skip
    assert run.returncode == 0, run.stderr
    written = load(out / "parameters.json")["Battery"]
    for key, value in load(kt_file)["Battery"].items():
        assert written[key] == value
    assert stated_kt_source(out / "parameters.json") == stated_kt_source(kt_file)
    plain = tmp_path / "plain"
    run = crank("estimate", "battery", "--data", str(data), "--out", str(plain), *quick)
    assert run.returncode == 0, run.stderr
    assert stated_kt_source(plain / "parameters.json") == DEFAULT_KT_SOURCE


def test_a_fitted_table_is_said_to_be_fitted() -> None:
    options = SimpleNamespace(start={}, start_label="physical defaults", stage="battery")
    fake = SimpleNamespace(options=options, space=SimpleNamespace(names=("Battery.K_t_2",)))
    source = StageResult._kt_source(fake, {"Battery": {}})
    assert source == f"fitted by the battery stage (Battery.K_t_2) from {DEFAULT_KT_SOURCE}"
    assert StageResult._kt_source(fake, {"Engine2": {}}) is None


def test_the_diagnosis_says_which_table_its_cooling_rests_on(tmp_path: Path) -> None:
    """The calibration names the battery file's stated source (or the defaults'), and the
    summary of a forecast colder than the battery says the cooling rests on that table."""
    engine = tmp_path / "engine.json"
    defaults = physical_defaults()
    save({k: defaults[k] for k in ("Engine2", "StarterMotor2")}, engine)
    measured = tmp_path / "measured.json"
    save({"Battery": {"K_t_1": 0.5}}, measured, kt_source="capacity test x.csv")
    assert load_calibration(engine, measured).sources["K_t_table"] == "capacity test x.csv"
    plain = tmp_path / "plain.json"
    save({"Battery": {k: defaults["Battery"][k] for k in ("R_00", "K_t_1")}}, plain)
    assert load_calibration(engine, plain).sources["K_t_table"] == DEFAULT_KT_SOURCE
    assert load_calibration(engine).sources["K_t_table"] == DEFAULT_KT_SOURCE
    hand = tmp_path / "hand.json"
    save({"Battery": {"K_t_2": 0.7}}, hand)
    assert (
        "does not say where its K_t table comes from"
        in (load_calibration(engine, hand).sources["K_t_table"])
    )
    d = {
        "temperature_C": 0.0, "sensors_words": "engine speed only",
        "estimates": {
            "SOC_0": {"value": 0.8, "std": 0.01},
            "R_00_ratio": {"value": 1.0, "std": 0.02},
            "C_0_ratio": {"identifiable": False},
        },
        "forecast": [],
        "capacity_law": {"source": "capacity test x.csv", "temperature_C": [0.0, -25.0, 0.0],
                         "K_t": [1.0, 0.555, 1.0]},
    }  # fmt: skip
    text = summary_text(d)
    assert "(relative 1 at +0 °C, 0.555 at -25 °C) is that of its K_t table, from capacity " in text
    d["capacity_law"].update(temperature_C=[0.0, 0.0], K_t=[1.0, 1.0])
    assert "K_t table" not in summary_text(d)  # no colder forecast: the law does not enter


def test_pybamm_capacity_test_gives_its_flat_law(tmp_path: Path) -> None:
    """PyBaMM's string delivers ≈ 288 A·h at C_20/20 h to 1.75 V/cell at +25 °C and no less at
    −30 °C (its set's temperature enters RT/F alone): the table it gives is flat within 1 %,
    and the CSV it writes is what ``crank estimate capacity`` reads."""
    pytest.importorskip("pybamm")
    from testcell.pybamm_capacity import capacity_test, write_csv

    rows = capacity_test((-30.0, 25.0))
    assert all("Minimum voltage" in r["termination"] for r in rows)
    q = {r["temperature_C"]: r["charge_As"] / 3600.0 for r in rows}
    assert 270.0 < q[25.0] < 300.0
    path = write_csv(rows, tmp_path / "pybamm.csv")
    table = kt_parameters(read_capacity_test(path), {})
    assert kt(-30.0, table) / kt(25.0, table) == pytest.approx(q[-30.0] / q[25.0], rel=1e-6)
    assert 1.0 <= q[-30.0] / q[25.0] < 1.01
    assert np.all(np.diff([table[f"T_Kt_{i}"] for i in range(1, 7)]) > 0)
