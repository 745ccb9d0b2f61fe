"""On-board logs (issue #19 items 4, 5): J1939 decoding against frames built by hand, the
speed sensor model, cranks in a log, and one campaign record as CSV, candump and MDF 4.

Without python-can, cantools and asammdf (the ``onboard`` extra) these tests skip; with
CRANK_REQUIRE_ONBOARD=1 (set by CI) they fail instead.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CRANK_REQUIRE_ONBOARD") != "1":
    for _module in ("can", "cantools", "asammdf"):
        pytest.importorskip(_module)

from j1939_frames import (
    AMB,
    EEC1,
    EPOCH,
    ET1,
    VEP1,
    amb,
    crank_frames,
    eec1,
    et1,
    ident,
    vep1,
    write_candump,
)

from estimation import DataError, load_record
from estimation.j1939 import load_dbc, pgn, source_address
from estimation.onboard import MIN_REST, OnboardOptions, find_cranks, log_record
from estimation.record import RPM_PER_RAD_S, T_ZERO_CELSIUS
from estimation.speed_sensor import (
    angle_window_mean,
    cell_sensor,
    hold,
    j1939_eec1,
    parse_sensor,
    sensor_of,
)

ROOT = Path(__file__).resolve().parent.parent


# -- identifiers and bytes ----------------------------------------------------------------------


def test_identifier_fields() -> None:
    assert EEC1 == 0x0CF00400
    assert pgn(EEC1) == 61444 and source_address(EEC1) == 0
    assert pgn(0x18FEF521) == 65269 and source_address(0x18FEF521) == 0x21
    # PDU1 (PF < 240): the low byte of the PGN is a destination address, not part of it
    assert pgn(0x18EAFF00) == 0xEA00


def test_shipped_dbc_decodes_hand_built_bytes() -> None:
    """Each parameter of the shipped DBC decodes the bytes assembled by hand from J1939-71."""
    db = load_dbc()
    cases = [
        (EEC1, eec1(187.375, 2), {"EngSpeed": 187.375, "EngStarterMode": 2}),
        (EEC1, eec1(8031.875, 0), {"EngSpeed": 8031.875, "EngStarterMode": 0}),
        (ET1, et1(-25.0, 61.5), {"EngCoolantTemp": -25.0, "EngOilTemp1": 61.5}),
        (AMB, amb(-12.34375), {"AmbientAirTemp": -12.34375}),
        (VEP1, vep1(24.65), {"BatteryPotential_PowerInput1": 24.65}),
    ]
    for can_id, data, expected in cases:
        found = [f for f in db.found.values() if f.pgn == pgn(can_id)]
        message = found[0].message
        decoded = message.decode(data, decode_choices=False)
        for name, value in expected.items():
            assert decoded[name] == pytest.approx(value, abs=1e-12), name
    assert db[190].valid(0xFAFF) and not db[190].valid(0xFF00)  # "not available"
    assert db[110].valid(0xFA) and not db[110].valid(0xFE)  # "error"


def test_candump_log_decodes_to_si_with_its_metadata(tmp_path: Path) -> None:
    frames = crank_frames(3.0, 4.5, t_end=6.0, ambient_C=-12.5, oil_C=61.25, coolant_C=55.0)
    # a frame saying "not available" and one of a second engine controller are left out
    frames += [(3.51, EEC1, eec1(None, 2)), (3.505, ident(3, 0xF004, 0x01), eec1(999.0, 0))]
    rec = load_record(write_candump(tmp_path / "truck.log", frames))
    assert rec.I is None and rec.U_b is None
    crank = (rec.t > 3.03) & (rec.t < 4.5)  # log time: from the log's first frame
    assert np.all(rec.omega[crank] == 180.0 * (1.0 / RPM_PER_RAD_S))
    assert not np.any(np.isclose(rec.rpm, 999.0))
    assert rec.channels["T_amb"][0] == pytest.approx(-12.5 + T_ZERO_CELSIUS, abs=1e-12)
    assert rec.channels["T_oil"][0] == pytest.approx(61.25 + T_ZERO_CELSIUS, abs=1e-12)
    assert rec.channels["T_cool"][0] == pytest.approx(55.0 + T_ZERO_CELSIUS, abs=1e-12)
    assert rec.channels["U_bus"][0] == pytest.approx(25.3, abs=1e-12)
    assert rec.meta.T_amb == pytest.approx(-12.5 + T_ZERO_CELSIUS)
    extra = rec.meta.extra
    assert extra["j1939_source_address"] == "0" and extra["can_bus"] == "can0"
    assert "2026-01-01T00:00:00" in extra["time_base"]
    assert parse_sensor(extra["speed_sensor"]) == j1939_eec1(0.02)
    assert extra["T_oil_at_switch_on_K"] == repr(61.25 + T_ZERO_CELSIUS)
    # 2 s of rest kept before the last frame (2.98 s) before the starter mode engaged
    assert rec.t[0] == pytest.approx(0.98)


def test_the_four_log_formats_give_one_record(tmp_path: Path) -> None:
    """candump text by hand; ASC, BLF and MDF 4 written by python-can from the same frames,
    with a second engine controller (source address 1) on the bus that every reader leaves
    out."""
    import can

    from estimation.canlog import write_log

    frames = crank_frames(3.0, 4.5, t_end=6.0)
    frames += [(0.5 + 0.1 * k, ident(3, 0xF004, 0x01), eec1(999.0, 0)) for k in range(10)]
    reference = load_record(write_candump(tmp_path / "a.log", frames))
    messages = [
        can.Message(timestamp=EPOCH + t, arbitration_id=i, is_extended_id=True, data=d, channel=0)
        for t, i, d in frames
    ]
    for suffix in (".asc", ".blf", ".mf4"):
        write_log(tmp_path / f"b{suffix}", messages)
        rec = load_record(tmp_path / f"b{suffix}")
        np.testing.assert_array_equal(rec.t, reference.t, err_msg=suffix)
        np.testing.assert_array_equal(rec.omega, reference.omega, err_msg=suffix)
        assert rec.meta.extra["j1939_source_address"] == "0"
        assert rec.channels.keys() == reference.channels.keys()
        for name, values in reference.channels.items():
            np.testing.assert_array_equal(rec.channels[name], values, err_msg=name)


def test_mdf_with_decoded_channels(tmp_path: Path) -> None:
    """A logger that decoded the bus itself: channels named like the DBC's signals."""
    from asammdf import MDF, Signal

    t = np.arange(0.0, 6.0, 0.02)
    rpm = np.where((t > 3.02) & (t < 4.5), 180.0, 0.0)
    mode = np.where((t >= 3.0) & (t < 4.5), 2, 0)
    mdf = MDF(version="4.10")
    mdf.append(
        [
            Signal(rpm, t, name="EngSpeed", unit="rpm"),
            Signal(mode, t, name="EngStarterMode", unit=""),
            Signal(np.full(t.size, -10.0), t, name="AmbientAirTemp", unit="degC"),
        ]
    )
    mdf.save(tmp_path / "decoded.mf4", overwrite=True)
    rec = load_record(tmp_path / "decoded.mf4")
    assert rec.meta.T_amb == pytest.approx(263.15)
    assert np.max(rec.rpm) == pytest.approx(180.0)
    assert rec.meta.extra["speed_signal"] == "EEC1.EngSpeed"


# -- the speed sensor model ---------------------------------------------------------------------


def test_angle_window_mean_removes_the_firing_ripple() -> None:
    """θ(t) = ω0 t + (a/ν)(1 − cos νt) with ν = ω0·n_cyl/2 (one ripple per firing): the mean
    over one firing interval is ω0 up to the ripple's second order (a/ω0)²."""
    n_cyl, w0, a = 5, 20.0, 2.0
    nu = w0 * n_cyl / 2.0
    t = np.linspace(0.0, 2.0, 200_001)
    theta = w0 * t + (a / nu) * (1.0 - np.cos(nu * t))
    omega = w0 + a * np.sin(nu * t)
    sensor = j1939_eec1()
    at = sensor.instants(0.5, 2.0, phase=0.007)
    mean = sensor.mean_speed(t, theta, omega, at, n_cyl)
    assert np.max(np.abs(mean - w0)) < 2.0 * (a / w0) ** 2 * w0
    assert np.max(np.abs(np.interp(at, t, omega) - w0)) > 0.5 * a  # the raw speed ripples
    # before one window has turned, nothing is reported
    assert angle_window_mean(t, theta, sensor.window(n_cyl), np.array([0.01]))[0] == 0.0


def test_instants_quantisation_and_hold() -> None:
    sensor = j1939_eec1(0.02)
    at = sensor.instants(1.0, 1.1, phase=0.005)
    np.testing.assert_allclose(at, [1.005, 1.025, 1.045, 1.065, 1.085])
    q = sensor.quantise(np.array([100.06, 100.07]) / RPM_PER_RAD_S) * RPM_PER_RAD_S
    np.testing.assert_allclose(q, [100.0, 100.125])
    held = hold(at, np.arange(5.0), np.array([1.0, 1.005, 1.03, 1.2]))
    np.testing.assert_array_equal(held[1:], [0.0, 1.0, 4.0])
    assert math.isnan(held[0])
    for s in (sensor, cell_sensor()):
        assert parse_sensor(s.describe()) == s
    with pytest.raises(ValueError, match="speed_sensor 'x'"):
        parse_sensor("x")


def test_a_record_names_its_sensor(tmp_path: Path) -> None:
    log = load_record(write_candump(tmp_path / "truck.log", crank_frames(3.0, 4.5, t_end=6.0)))
    assert sensor_of(log) == j1939_eec1(0.02)
    bench = load_record(ROOT / "data" / "default_campaign" / "crank_-10C_02.csv")
    assert sensor_of(bench) == cell_sensor(1000.0)
    bench.meta.extra["speed_sensor"] = "J1939 EEC1; period fast"
    with pytest.raises(DataError, match=r"crank_-10C_02.csv: metadata speed_sensor 'J1939"):
        sensor_of(bench)


# -- cranks in a log ----------------------------------------------------------------------------


def three_cranks() -> list:
    gap = MIN_REST + 5.0
    frames = []
    for k in range(3):
        start = 2.0 + k * gap
        frames += crank_frames(
            start, start + 1.2, t_begin=start - 2.0, t_end=start + gap - 2.02, run_rpm=None
        )
    return frames


def test_every_crank_of_a_log_is_found_and_selectable(tmp_path: Path) -> None:
    log = write_candump(tmp_path / "day.log", three_cranks())
    dbc = load_dbc()
    from estimation.canlog import read_log

    cranks = find_cranks(log_record(read_log(log, dbc), dbc))
    assert [c.problem for c in cranks] == [None, None, None]
    onsets = [c.window.t_onset for c in cranks]
    np.testing.assert_allclose(np.diff(onsets), MIN_REST + 5.0, atol=1e-6)
    second = load_record(log, onboard=OnboardOptions(crank=2))
    assert second.meta.extra["crank"] == "2 of 3"
    assert second.t[0] == pytest.approx(onsets[1] - 2.0, abs=1e-6)
    with pytest.raises(DataError, match=r"holds 3 cranks .*choose one with --crank N"):
        load_record(log)
    with pytest.raises(DataError, match=r"--crank 4: the log holds 3 crank"):
        load_record(log, onboard=OnboardOptions(crank=4))


# -- one campaign record, three files ------------------------------------------------------------


def crank(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crank", *argv],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One on-board campaign record at −10 °C, 1 kHz physics, 20 ms EEC1."""
    out = tmp_path_factory.mktemp("onboard") / "camp"
    crank(
        "campaign",
        "--temperatures=-10",
        "--max-per-temperature",
        "1",
        "--sample-rate",
        "1000",
        "--sensors",
        "on-board",
        "--jobs",
        "1",
        "--seed",
        "3",
        "--out",
        str(out),
    )
    return out


def test_campaign_record_as_csv_candump_and_mdf_is_one_record(campaign: Path) -> None:
    out = campaign
    files = {s: out / f"crank_-10C_01{s}" for s in (".csv", ".log", ".mf4")}
    records = {s: load_record(f) for s, f in files.items()}
    csv = records[".csv"]
    assert csv.I is None and csv.U_b is None
    for suffix in (".log", ".mf4"):
        rec = records[suffix]
        np.testing.assert_array_equal(rec.t, csv.t, err_msg=suffix)
        # the same 0.125 rpm counts, whichever file they came from
        np.testing.assert_array_equal(rec.omega, csv.omega, err_msg=suffix)
        for name in ("starter_mode", "T_amb", "T_oil", "T_cool"):
            np.testing.assert_array_equal(rec.channels[name], csv.channels[name], err_msg=name)
        assert rec.meta.T_amb == csv.meta.T_amb == pytest.approx(263.15)
    counts = csv.rpm / 0.125  # whole counts of 0.125 rpm (up to the rpm ↔ rad/s rounding)
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.diff(csv.t), 0.02, atol=1e-9)
    entry = json.loads((out / "manifest.json").read_text())["records"][0]
    # the switch-on lies in the broadcast period after the window's onset (the last frame
    # before the starter mode engaged): a random phase, uniformly within one period
    from estimation import find_cranking_window

    window = find_cranking_window(csv)
    assert window.method == "starter mode"
    assert 0.0 < entry["t_start_s"] - window.t_onset <= 0.02 + 1e-9
    log_text = files[".log"].read_text().splitlines()
    assert log_text[0].startswith(f"({EPOCH:.6f}) can0 0CF00400#")


def test_the_three_files_give_one_diagnosis(campaign: Path, tmp_path: Path) -> None:
    """Issue #19: the same diagnosis (within 1e-6) through `crank diagnose --record FILE`
    from the CSV, the candump log and the MDF 4 file (engine and starter at their physical
    defaults; no forecast draws)."""
    cal = json.loads((ROOT / "fmus" / "parameters" / "physical_defaults.json").read_text())
    calibration = tmp_path / "cal.json"
    calibration.write_text(json.dumps({k: cal[k] for k in ("Engine2", "StarterMotor2")}))
    results = {}
    for suffix in (".csv", ".log", ".mf4"):
        out = tmp_path / suffix[1:]
        record = campaign / f"crank_-10C_01{suffix}"
        crank("diagnose", "--record", str(record), "--calibration", str(calibration),
              "--samples", "0", "--workers", "1", "--out", str(out))  # fmt: skip
        results[suffix] = json.loads((out / "diagnosis.json").read_text())

    def numbers(doc: object, path: str = "") -> dict[str, float]:
        """Every number of a JSON document by its path."""
        if isinstance(doc, (dict, list)):
            items = doc.items() if isinstance(doc, dict) else enumerate(doc)
            found: dict[str, float] = {}
            for key, item in items:
                found.update(numbers(item, f"{path}/{key}"))
            return found
        if isinstance(doc, (int, float)) and not isinstance(doc, bool):
            return {path: float(doc)}
        return {}

    reference = {k: v for k, v in numbers(results[".csv"]).items() if "wall_time" not in k}
    assert len(reference) > 50
    for suffix in (".log", ".mf4"):
        other = numbers(results[suffix])
        for key, value in reference.items():
            assert other[key] == pytest.approx(value, rel=1e-6, abs=1e-12), (suffix, key)


def test_a_cold_crank_that_ignites_is_read_through_the_cli(tmp_path: Path) -> None:
    """A −25 °C on-board log cranks at about 150 rpm, then runs up to 740 rpm.  Its speed unit
    was judged on the samples above a quarter of the top speed (185 rpm: the run-up's alone)
    and `crank diagnose` refused every such log as "rpm labelled rad/s".  It is read now:
    `--sensors speed+voltage` gets past the record's checks to the signals check, which
    names the missing voltage (one line, exit 2), not the speed's unit."""
    out = tmp_path / "camp"
    crank("campaign", "--temperatures=-25", "--max-per-temperature", "1", "--sample-rate",
          "1000", "--sensors", "on-board", "--jobs", "1", "--seed", "3",
          "--out", str(out))  # fmt: skip
    log = out / "crank_-25C_01.log"
    record = load_record(log)
    turning = np.flatnonzero(record.rpm > 30.0)
    cranking = record.rpm[turning[0] : turning[0] + 25]  # its first 0.5 s of 20 ms readings
    assert 100.0 < float(np.median(cranking)) < 0.25 * float(np.quantile(record.rpm, 0.99))
    assert float(np.max(record.rpm)) > 600.0  # the run-up the old rule judged alone
    cal = json.loads((ROOT / "fmus" / "parameters" / "physical_defaults.json").read_text())
    calibration = tmp_path / "cal.json"
    calibration.write_text(json.dumps({k: cal[k] for k in ("Engine2", "StarterMotor2")}))
    done = subprocess.run(
        [sys.executable, "-m", "crank", "diagnose", "--record", str(log), "--calibration",
         str(calibration), "--sensors", "speed+voltage", "--out", str(tmp_path / "d")],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "no battery voltage (U_b) in the record" in lines[0], lines
    assert "look like" not in done.stderr
    assert not (tmp_path / "d").exists()


def test_another_dbc_by_signal_names(tmp_path: Path) -> None:
    """--dbc: a DBC without SPN attributes, its EEC1 defined for source address 0xFE, still
    decodes the engine's frames (matched by PGN, signals by their usual names)."""
    dbc = tmp_path / "fleet.dbc"
    dbc.write_text(
        'VERSION ""\nBS_:\nBU_: ECU\n'
        "BO_ 2364540158 EEC1: 8 ECU\n"
        ' SG_ EngSpeed : 24|16@1+ (0.125,0) [0|8031.875] "rpm" Vector__XXX\n'
        ' SG_ EngStarterMode : 48|4@1+ (1,0) [0|15] "" Vector__XXX\n'
    )
    log = write_candump(tmp_path / "truck.log", crank_frames(3.0, 4.5, t_end=6.0))
    rec = load_record(log, onboard=OnboardOptions(dbc=dbc))
    reference = load_record(log)
    np.testing.assert_array_equal(rec.omega, reference.omega)
    assert rec.meta.extra["dbc"] == "fleet.dbc"
    assert set(rec.channels) == {"starter_mode"}  # the fleet DBC has no temperatures
    assert rec.meta.T_amb is None
