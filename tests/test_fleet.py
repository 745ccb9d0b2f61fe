"""``crank diagnose --records``: the batch, its resumption after SIGKILL, trends, fleet.html.

The trend mathematics (docs/fleet.md F1–F5) is checked against hand-computed weighted least
squares and a series with a known slope; the batch runs through the real CLI in a subprocess
on one good record (the virtual test cell's, a battery of known condition) and three that
cannot be diagnosed, is killed with SIGKILL while the good one runs, and is resumed: no
finished row repeats, the failed ones are rows with their reasons, and the table holds the
good record's estimate near the truth.  Bad input ends with one line (exit 2) before any work.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from cli_checks import numpy_loaded, processes_tagged
from j1939_frames import EPOCH, crank_frames, write_candump

from diagnosis import batch, trend
from diagnosis.forecast import soc_when_cooled
from estimation.formats import load_record, save_record
from estimation.onboard import OnboardOptions
from estimation.record import RecordMeta
from fmus.parameters import physical_defaults, save
from testcell.cell import CellSettings, make_cranking

REPO = Path(__file__).resolve().parent.parent
TRUE_SOC, TRUE_R_RATIO, TEMPERATURE = 0.6, 1.5, -10.0


def crank(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crank", "diagnose", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# -- trend mathematics ---------------------------------------------------------------------------


def test_weighted_line_by_hand() -> None:
    """(F1)–(F2) against the closed-form sums of a weighted straight line, worked by hand:
    t = 0, 10, 20, 30 d, y = 1.00, 1.10, 1.25, 1.30, σ = 0.05, 0.05, 0.10, 0.10 →
    w = 400, 400, 100, 100; S = 1000, St = 9000 (t_ref = 9 d), Sy = 1095,
    Stt' = Σw(t−9)² = 400·81 + 400·1 + 100·121 + 100·441 = 89000,
    Sty' = Σw(t−9)y = −3600 + 440 + 1375 + 2730 = 945 → b = 945/89000 = 0.0106180 /d,
    a = Sy/S = 1.095 at t_ref; χ² < n − 2, so the covariance is unscaled:
    var a = 1/1000, var b = 1/89000."""
    line = trend.weighted_line([0, 10, 20, 30], [1.0, 1.1, 1.25, 1.3], [0.05, 0.05, 0.1, 0.1])
    assert line.t_ref == pytest.approx(9.0)
    assert line.a == pytest.approx(1.095, rel=1e-12)
    assert line.b == pytest.approx(945.0 / 89000.0, rel=1e-12)
    residuals = np.array([1.0, 1.1, 1.25, 1.3]) - (1.095 + 945 / 89000 * np.array([-9, 1, 11, 21]))
    chi2 = float(np.sum(np.array([400, 400, 100, 100]) * residuals**2))
    assert line.chi2 == pytest.approx(chi2, rel=1e-10)
    assert chi2 < 2  # so no Birge scaling
    np.testing.assert_allclose(line.cov, [[1e-3, 0.0], [0.0, 1.0 / 89000.0]], atol=1e-15)
    mean, std = line.at(30.0)  # σ_pred² = var a + 21² var b
    assert mean == pytest.approx(1.095 + 21 * 945 / 89000)
    assert std == pytest.approx(math.sqrt(1e-3 + 441 / 89000))


def test_slope_significance_uses_the_t_quantile() -> None:
    """With 2 degrees of freedom the two-sided 5 % quantile is 4.303: the hand example's
    b/σ_b = 3.168 is not significant; the same points twice (6 dof, t = 2.447, b/σ_b = 4.48)
    are."""
    t, y, s = [0, 10, 20, 30], [1.0, 1.1, 1.25, 1.3], [0.05, 0.05, 0.1, 0.1]
    line = trend.weighted_line(t, y, s)
    assert line.b / line.b_std == pytest.approx(0.0106180 * math.sqrt(89000), rel=1e-5)
    assert not line.significant
    twice = trend.weighted_line(t * 2, y * 2, s * 2)
    assert twice.b == pytest.approx(line.b, rel=1e-12)
    assert twice.significant


def test_birge_ratio_scales_an_overdispersed_series() -> None:
    """Scatter beyond the stated σ (χ²/(n − 2) > 1) widens the covariance by that ratio (F2)."""
    t = np.arange(6.0) * 30.0
    y = 1.0 + 0.002 * t + np.array([0.1, -0.1, 0.1, -0.1, 0.1, -0.1])
    s = np.full(6, 0.01)
    line = trend.weighted_line(t, y, s)
    birge = line.chi2 / 4
    assert birge > 50
    X = np.column_stack([np.ones(6), t - t.mean()])
    np.testing.assert_allclose(line.cov, np.linalg.inv(X.T @ X / 0.01**2) * birge, rtol=1e-10)


START = trend.days_of(["2026-01-01T00:00:00+00:00"])[0]


def series(slope_per_day: float, noise: float, n: int = 12, seed: int = 1) -> list[dict]:
    """A vehicle's diagnoses every 15 days from 1 Jan 2026: R_00 ratio 1.2 + slope·t with
    Gaussian scatter of σ = ``noise`` (stated), SOC_0 0.75 ± 0.03."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        day = 15.0 * k
        rows.append({
            "status": "ok",
            "time": trend.date_of(START + day) + "T00:00:00+00:00",
            "R_00_ratio": 1.2 + slope_per_day * day + noise * rng.standard_normal(),
            "R_00_ratio_std": noise,
            "SOC_0": 0.75 + 0.03 * rng.standard_normal(),
            "SOC_0_std": 0.03,
            "temperature_C": 0.0,
        })  # fmt: skip
    return rows


def test_a_known_ageing_is_found_and_dated() -> None:
    """R_00 ratio rising 0.002/day (0.73 per year) with σ 0.02: the trend is significant, its
    slope within 3σ of the truth, and the day p_start falls below 0.9 lies before the day the
    line crosses R_crit (where p = 0.5), by about z_0.9 · σ_pred / b (F4, F5)."""
    rows = series(0.002, 0.02)
    R_crit = 2.0
    v = trend.vehicle_trend(rows, R_crit, 0.9, -20.0)
    assert v["significant"]
    assert abs(v["R_00_ratio_per_year"] - 0.73) < 3 * v["R_00_ratio_per_year_std"]
    # the true line crosses 2.0 at day 400 from 1 Jan 2026; the data end at day 165
    t_cross = trend.days_of([v["crossing_date"] + "T00:00:00+00:00"])[0]
    t0 = START
    assert abs(t_cross - t0 - 400.0) < 3 * v["crossing_std_days"] + 1
    days = v["replace_within_days"]
    assert 0 < days < t_cross - (t0 + 165.0)
    # at the predicted day p_start is 0.9 (F3 inverted), a day before it above
    line = trend.weighted_line(
        trend.days_of([r["time"] for r in rows]),
        [r["R_00_ratio"] for r in rows],
        [r["R_00_ratio_std"] for r in rows],
    )
    t_p = trend.days_of([v["p_below_date"] + "T00:00:00+00:00"])[0]
    assert float(trend.p_start(line, t_p - 1.0, R_crit)) > 0.9
    assert float(trend.p_start(line, t_p + 1.0, R_crit)) < 0.9
    assert v["verdict"] == f"replace within {days} days"


def test_a_flat_series_gives_no_date() -> None:
    """No ageing, σ 0.05: no significant trend, so no replacement day, whatever R_crit."""
    v = trend.vehicle_trend(series(0.0, 0.05, seed=4), 1.5, 0.9, -20.0)
    assert not v["significant"]
    assert "replace_within_days" not in v
    assert v["verdict"].startswith("no significant ageing trend")


def test_too_few_records_give_no_trend() -> None:
    v = trend.vehicle_trend(series(0.002, 0.02, n=2), 2.0, 0.9, -20.0)
    assert v["verdict"] == "2 usable record(s): a trend needs at least 3"


def test_design_soc_does_not_depend_on_the_order_of_the_rows() -> None:
    """A batch hands a vehicle's rows over in the order its workers finished them.  These three
    (T002 of a 4-truck benchmark fleet) gave design SOCs 1 ulp apart in two of their orders,
    so a serial run's trends.json differed from a process pool's; taken in record order, every
    order gives the same bits, equal to the σ-weighted mean of the cooled SOCs."""
    rows = [
        {"key": "a", "time": "2026-10-23T16:36:16+00:00", "SOC_0": 0.7542027816407861,
         "SOC_0_std": 0.00617545527225357, "temperature_C": 7.234883917920058},
        {"key": "b", "time": "2026-11-11T01:35:44+00:00", "SOC_0": 0.7096920213252673,
         "SOC_0_std": 0.006829129879480229, "temperature_C": 1.778600186357096},
        {"key": "c", "time": "2026-11-15T01:53:01+00:00", "SOC_0": 0.8810270127777715,
         "SOC_0_std": 0.0061069760074031545, "temperature_C": 0.03679087534192149},
    ]  # fmt: skip
    new = physical_defaults()["Battery"]
    cal = SimpleNamespace(new_battery=new)  # all design_soc reads of a calibration
    socs = {trend.design_soc(list(p), cal, -20.0) for p in itertools.permutations(rows)}
    assert len(socs) == 1
    cooled = [soc_when_cooled(r["SOC_0"], r["temperature_C"], -20.0, new) for r in rows]
    w = [r["SOC_0_std"] ** -2 for r in rows]
    expected = sum(wi * si for wi, si in zip(w, cooled, strict=True)) / sum(w)
    assert socs.pop() == pytest.approx(expected, rel=1e-15)


# -- planning -------------------------------------------------------------------------------------


def _options() -> batch.BatchOptions:
    return batch.BatchOptions(calibrations=(("", "calibration.json"),))


def test_every_crank_of_a_log_is_a_task(tmp_path: Path) -> None:
    """A day's candump log with three cranks is three tasks (#1 … #3), a CSV one; the manifest
    form gives the same keys with its vehicle and time."""
    gap = 80.0
    frames = []
    for k in range(3):
        start = 2.0 + k * gap
        frames += crank_frames(
            start, start + 1.2, t_begin=start - 2.0, t_end=start + gap - 2.02, run_rpm=None
        )
    write_candump(tmp_path / "day.log", frames)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "one.csv").write_text("time,omega\n")
    tasks = batch.plan(str(tmp_path), _options())
    assert [(t.key, t.crank) for t in tasks] == [
        ("day.log#1", 1), ("day.log#2", 2), ("day.log#3", 3), ("sub/one.csv", None)
    ]  # fmt: skip
    pattern = batch.plan(str(tmp_path / "**" / "*.csv"), _options())  # a glob: the same files
    assert [t.path for t in pattern] == [tmp_path / "sub" / "one.csv"]
    manifest = tmp_path / "m.csv"
    manifest.write_text("file,vehicle,time\nday.log,T7,2026-02-01T06:00:00\n")
    tasks = batch.plan(str(manifest), _options())
    assert [t.key for t in tasks] == ["day.log#1", "day.log#2", "day.log#3"]
    assert {t.vehicle for t in tasks} == {"T7"}
    assert tasks[0].time == "2026-02-01T06:00:00+00:00"
    # no manifest time: the log's first frame (epoch, at t = 0) plus the crank's switch-on
    second = batch.Task("day.log#2", tmp_path / "day.log", 2)
    record = load_record(second.path, onboard=OnboardOptions(crank=2))
    switch_on = SimpleNamespace(t_switch=2.0 + gap)  # s from the log's first frame
    when = batch.record_time(second, record, switch_on)
    expected = dt.datetime.fromtimestamp(EPOCH + 2.0 + gap, dt.timezone.utc)
    assert when == expected.isoformat(timespec="seconds")


def test_a_manifest_saved_as_utf16_reads_as_its_utf8_copy(tmp_path: Path) -> None:
    """A spreadsheet's "Unicode text" (UTF-16 with its BOM) gives the manifest's rows, as a
    record in that encoding does; binary data is refused naming the manifest."""
    (tmp_path / "a.csv").write_text("time,omega\n")
    text = "file,vehicle,time\na.csv,T7,2026-02-01T06:00:00\n"
    tasks = {}
    for encoding in ("utf-8", "utf-16"):
        manifest = tmp_path / f"m_{encoding}.csv"
        manifest.write_text(text, encoding=encoding)
        assert manifest.read_bytes().startswith(b"\xff\xfe" if encoding == "utf-16" else b"file")
        tasks[encoding] = [
            (t.key, t.vehicle, t.time) for t in batch.plan(str(manifest), _options())
        ]
    assert tasks["utf-16"] == tasks["utf-8"] == [("a.csv", "T7", "2026-02-01T06:00:00+00:00")]
    binary = tmp_path / "m_binary.csv"
    binary.write_bytes(b"file\x00\x01\x02")
    with pytest.raises(batch.BatchError, match=r"m_binary\.csv: binary data .* \(the manifest\)"):
        batch.plan(str(binary), _options())


# -- the batch through the CLI --------------------------------------------------------------------


@pytest.fixture(scope="module")
def fleet_inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fleet")
    records = d / "records"
    records.mkdir()
    defaults = physical_defaults()
    truth = {"Battery": {"R_00": TRUE_R_RATIO * defaults["Battery"]["R_00"]}}
    meta = RecordMeta(extra={"vehicle": "T1", "time": "2026-03-01T07:30:00Z"})
    made = make_cranking(
        CellSettings(sample_rate=1000.0), truth, TEMPERATURE, TRUE_SOC, np.random.default_rng(3),
        meta,
    )  # fmt: skip
    save_record(made.record, records / "z_good.csv", units={"omega": "rpm"})
    lines = (records / "z_good.csv").read_text().splitlines(keepends=True)
    (records / "a_garbage.csv").write_text("this is not a record\n")
    # other cranks than z_good's (a sample or two fewer): the same samples are refused
    (records / "b_no_vehicle.csv").write_text("".join(x for x in lines[:-1] if "vehicle" not in x))
    (records / "c_no_temperature.csv").write_text(
        "".join(x for x in lines[:-2] if not x.startswith("# T_amb"))
    )
    calibration = d / "calibration.json"
    save({k: defaults[k] for k in ("Engine2", "StarterMotor2", "Battery")}, calibration)
    return {"dir": d, "records": records, "calibration": calibration}


FAST = ("--sensors", "speed+voltage", "--samples", "2", "--forecast-temperatures=-20")


def _journal_keys(out: Path) -> list[str]:
    path = out / "diagnoses.jsonl"
    if not path.exists():
        return []
    return [json.loads(x)["key"] for x in path.read_text().splitlines() if x.endswith("}")]


def test_batch_survives_sigkill_and_resumes(fleet_inputs: dict[str, Path]) -> None:
    """Killed (SIGKILL) while the good record is being diagnosed, the batch restarts with the
    three finished rows and repeats none; the refused records are rows with their reasons; the
    good record's estimate is near the truth; the tables and fleet.html are written."""
    out = fleet_inputs["dir"] / "out"
    argv = [sys.executable, "-m", "crank", "diagnose", "--records", str(fleet_inputs["records"]),
            "--calibration", str(fleet_inputs["calibration"]), *FAST, "--workers", "1",
            "--out", str(out)]  # fmt: skip
    log = (fleet_inputs["dir"] / "first.log").open("w")
    first = subprocess.Popen(argv, cwd=REPO, stdout=log, stderr=log)
    deadline = time.monotonic() + 300
    while len(_journal_keys(out)) < 3 and time.monotonic() < deadline and first.poll() is None:
        time.sleep(0.2)
    os.kill(first.pid, signal.SIGKILL)
    first.wait()
    log.close()
    before = _journal_keys(out)
    assert before == ["a_garbage.csv", "b_no_vehicle.csv", "c_no_temperature.csv"]
    p = crank(*argv[4:])
    assert p.returncode == 0, p.stderr
    assert "4 cranks, 3 done before" in p.stderr
    assert "ETA" in p.stderr
    keys = _journal_keys(out)
    assert keys == [*before, "z_good.csv"]  # the finished rows are not repeated
    rows = {r["key"]: r for r in batch.read_journal(out / "diagnoses.jsonl")}
    assert rows["a_garbage.csv"]["status"] == "failed"
    assert "vehicle" in rows["b_no_vehicle.csv"]["reason"]
    assert "T_amb" in rows["c_no_temperature.csv"]["reason"]
    good = rows["z_good.csv"]
    assert good["status"] == "ok", good["reason"]
    assert (good["vehicle"], good["time"]) == ("T1", "2026-03-01T07:30:00+00:00")
    assert good["temperature_C"] == pytest.approx(TEMPERATURE)
    assert abs(good["SOC_0"] - TRUE_SOC) < 0.05
    assert abs(good["R_00_ratio"] / TRUE_R_RATIO - 1.0) < 0.08
    assert good["SOC_0_lo"] < good["SOC_0"] < good["SOC_0_hi"]
    assert 0.0 <= good["p_start_-20C"] <= 1.0
    assert 0 < good["rss_mb"] <= good["peak_rss_mb"] < 2000
    import pyarrow.parquet as pq

    table = pq.read_table(out / "diagnoses.parquet").to_pylist()
    assert sorted(r["key"] for r in table) == sorted(keys)
    parquet_good = next(r for r in table if r["key"] == "z_good.csv")
    assert parquet_good["R_00_ratio"] == good["R_00_ratio"]
    csv_lines = (out / "diagnoses.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].startswith("vehicle,vehicle_type,time,key")
    page = (out / "fleet.html").read_text()
    assert "data:image/png;base64," in page and "a_garbage.csv" in page
    # the design-temperature p_start rests on the calibration's K_t table: the page says whose
    assert "cold-capacity law K_t(T) from" in page and "ASSUMED" in page
    trends = json.loads((out / "trends.json").read_text())
    assert trends["T1"]["verdict"] == "1 usable record(s): a trend needs at least 3"


def _one_line_refusal(p: subprocess.CompletedProcess, expected: str) -> None:
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def test_bad_batch_input_is_one_line_and_touches_nothing(
    fleet_inputs: dict[str, Path], tmp_path: Path
) -> None:
    cal = str(fleet_inputs["calibration"])
    out = tmp_path / "out"
    empty = tmp_path / "empty"
    empty.mkdir()
    _one_line_refusal(
        crank("--records", str(empty), "--calibration", cal, "--out", str(out)),
        "no record files",
    )
    no_file = tmp_path / "no_file.csv"
    no_file.write_text("vehicle,vehicle_type\nT1,B\n")
    _one_line_refusal(
        crank("--records", str(no_file), "--calibration", cal, "--out", str(out)),
        "no column 'file'",
    )
    typed = tmp_path / "typed.csv"
    good = fleet_inputs["records"] / "z_good.csv"
    typed.write_text(f"file,vehicle,vehicle_type\n{good},T1,bus\n")
    _one_line_refusal(
        crank("--records", str(typed), "--calibration", f"truck={cal}", "--out", str(out)),
        "vehicle_type 'bus' has no calibration",
    )
    _one_line_refusal(
        crank(
            "--records", str(typed), "--record", str(good), "--calibration", cal, "--out", str(out)
        ),
        "not allowed with argument",
    )
    _one_line_refusal(
        crank("--records", str(typed), "--calibration", cal, "--crank", "2", "--out", str(out)),
        "--crank is for --record",
    )
    _one_line_refusal(
        crank(
            "--record", str(good), "--calibration", cal, "--scheduler", "local", "--out", str(out)
        ),
        "--scheduler is for --records",
    )
    fifo = tmp_path / "m.csv"  # a named pipe called like a manifest: reading it would block
    os.mkfifo(fifo)
    _one_line_refusal(
        crank("--records", str(fifo), "--calibration", cal, "--out", str(out), timeout=120),
        f"--records {fifo}: is a named pipe (FIFO), not a manifest .csv",
    )
    assert not out.exists()
    # a user's own table in --out is never overwritten
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "diagnoses.csv").write_text("my numbers\n")
    _one_line_refusal(
        crank("--records", str(fleet_inputs["records"]), "--calibration", cal, "--out", str(mine)),
        "diagnoses.csv",
    )
    assert (mine / "diagnoses.csv").read_text() == "my numbers\n"
    assert sorted(p.name for p in mine.iterdir()) == ["diagnoses.csv"]


WORKER_COLUMNS = ("cpu_s", "wall_s", "worker_pid", "rss_mb", "peak_rss_mb")


def test_process_pool_and_dask_give_the_same_rows(
    fleet_inputs: dict[str, Path], tmp_path: Path
) -> None:
    """The refused records through a process pool of 2 and a Dask LocalCluster of 2: the same
    rows (but for the worker's own figures), each made in a worker process, not here."""
    pytest.importorskip("distributed")
    records = tmp_path / "records"
    records.mkdir()
    for name in ("a_garbage.csv", "b_no_vehicle.csv", "c_no_temperature.csv"):
        (records / name).write_bytes((fleet_inputs["records"] / name).read_bytes())
    tables = {}
    for how in (("--workers", "2"), ("--workers", "2", "--scheduler", "local")):
        out = tmp_path / how[-1]
        p = crank("--records", str(records), "--calibration", str(fleet_inputs["calibration"]),
                  *FAST, *how, "--out", str(out))  # fmt: skip
        assert p.returncode == 0, p.stderr
        rows = batch.read_journal(out / "diagnoses.jsonl")
        assert all(r["worker_pid"] != os.getpid() and r["peak_rss_mb"] > 0 for r in rows)
        tables[how[-1]] = sorted(
            ({k: v for k, v in r.items() if k not in WORKER_COLUMNS} for r in rows),
            key=lambda r: r["key"],
        )
    assert len(tables["2"]) == 3
    assert tables["2"] == tables["local"]


# -- stop signals at every moment of a batch --------------------------------------------------


def _signalled_batch(
    records: Path,
    calibration: Path,
    out: Path,
    sends: list[tuple[str, signal.Signals]],
    ignored: tuple[signal.Signals, ...] = (),
) -> tuple[int, str, str]:
    """``crank diagnose --records`` on 2 workers; each (sign, signal) of ``sends`` in turn is
    sent once its sign shows: ``"imports"`` (numpy loaded) or a regular expression a stderr
    line matches; ``ignored``: signals the command is started with ignored (a background job
    of a script: SIGINT; ``nohup``: SIGHUP), the others at their defaults.  Returns the exit
    status, stderr and stdout once no process of the run is left (asserted)."""
    tag = uuid.uuid4().hex

    def dispositions() -> None:
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(s, signal.SIG_IGN if s in ignored else signal.SIG_DFL)

    argv = [sys.executable, "-m", "crank", "diagnose", "--records", str(records)]
    argv += ["--calibration", str(calibration), *FAST, "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(
        argv, cwd=REPO, env=dict(os.environ, CRANK_TEST_TAG=tag), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, preexec_fn=dispositions,
    )  # fmt: skip
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")))
    reader.start()
    for sign, signum in sends:
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:
            if sign == "imports" and numpy_loaded(proc.pid):
                break
            if sign != "imports" and any(re.search(sign, x) for x in list(lines)):
                break
            time.sleep(0.005)
        assert proc.poll() is None, f"ended before {sign!r}: {''.join(lines)}"
        proc.send_signal(signum)
    stdout = proc.stdout.read()
    proc.wait(timeout=240)
    reader.join(timeout=10)
    deadline = time.monotonic() + 10
    while processes_tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not processes_tagged(tag), "processes of the batch survive"
    return proc.returncode, "".join(lines), stdout


def _reported_rows(stderr: str) -> list[str]:
    """The keys the progress lines counted done."""
    return re.findall(r"^diagnose --records: \d+/\d+ .*?ETA [^:]+: (\S+)", stderr, re.M)


def _failing_records(fleet_inputs: dict[str, Path], folder: Path) -> Path:
    """The fixture's three records that fail at once (no diagnosis): a batch of seconds."""
    folder.mkdir()
    for name in ("a_garbage.csv", "b_no_vehicle.csv", "c_no_temperature.csv"):
        (folder / name).write_bytes((fleet_inputs["records"] / name).read_bytes())
    return folder


@pytest.mark.parametrize("moment", ["imports", "planned", "mid-batch", "after-last-row"])
def test_sigint_at_any_moment_ends_the_batch_in_one_line(
    moment: str, fleet_inputs: dict[str, Path], tmp_path: Path
) -> None:
    """Ctrl-C (SIGINT to the command) while it imports, just before its pool starts, while
    the good record is diagnosed and after the last row: exit 130, one line, no process left,
    every row counted done in the journal.  Before, a Ctrl-C in the imports was Python's
    traceback (exit by the signal) and one after the last row's check was dropped: exit 0."""
    records = fleet_inputs["records"]
    if moment == "after-last-row":
        records = _failing_records(fleet_inputs, tmp_path / "failing")
    sign = {
        "imports": "imports",
        "planned": r"cranks, 0 done before",
        "mid-batch": r"^diagnose --records: 1/4 ",
        "after-last-row": r"^diagnose --records: 3/3 ",
    }[moment]
    out = tmp_path / "out"
    code, stderr, _ = _signalled_batch(
        records, fleet_inputs["calibration"], out, [(sign, signal.SIGINT)]
    )
    assert code == 130, stderr
    assert "Traceback" not in stderr
    said = [x for x in stderr.splitlines() if x.startswith("crank")]
    assert said == ["crank: interrupted" if moment == "imports" else "crank diagnose: interrupted"]
    assert _journal_keys(out) == _reported_rows(stderr)
    if moment == "imports":
        assert not out.exists()
    if moment == "mid-batch":
        assert "z_good.csv" not in _journal_keys(out) and _journal_keys(out)
    if moment == "after-last-row":
        assert len(_journal_keys(out)) == 3 and not (out / "trends.json").exists()


def test_stop_signals_started_ignored_stay_ignored(
    fleet_inputs: dict[str, Path], tmp_path: Path
) -> None:
    """Started with SIGINT and SIGHUP ignored (``nohup crank … &`` from a script), the batch
    ignores both before its pool starts and while it runs, finishes (exit 0, every row, the
    tables and trends) and still ends on SIGTERM elsewhere.  Before, SIGHUP ended it (129)
    and SIGINT was lost before the pool started but honoured inside it (130): the probe's
    sigint-fleet-workers2, run in the background, once finished with exit 0 after 48 s."""
    records = _failing_records(fleet_inputs, tmp_path / "failing")
    out = tmp_path / "out"
    both = [(r"cranks, 0 done before", signal.SIGINT), (r"cranks, 0 done before", signal.SIGHUP)]
    both += [(r"^diagnose --records: 1/3 ", signal.SIGINT), (r"1/3 ", signal.SIGHUP)]
    ignored = (signal.SIGINT, signal.SIGHUP)
    code, stderr, stdout = _signalled_batch(
        records, fleet_inputs["calibration"], out, both, ignored
    )
    assert code == 0, stderr
    assert "interrupted" not in stderr
    assert "3 cranks: 0 diagnosed, 3 refused" in stdout
    assert sorted(_journal_keys(out)) == sorted(p.name for p in records.iterdir())
    assert (out / "trends.json").is_file() and (out / "fleet.html").is_file()
