"""Virtual test cell (``crank campaign``): series shape, determinism, resume, window truth, data/.

One run of the default settings (seven temperatures, 5 kHz, ~40 s on two cores) is shared by the
tests that check the default campaign; everything else runs reduced campaigns at 1 kHz.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from golden import record_differences

from crank.cli import main
from cranking.systems import system
from estimation import find_cranking_window, load_record
from estimation.record import RPM_PER_RAD_S, T_ZERO_CELSIUS
from fmus.parameters import load
from testcell.campaign import (
    MANIFEST_FIELDS,
    SOC_FLOOR,
    CampaignError,
    CampaignOptions,
    record_name,
    run_campaign,
    truth_parameters,
)
from testcell.cell import (
    _MASTERS,
    CHECK_INTERVAL,
    THESIS_TEMPERATURES_C,
    CellSettings,
    attempt_start,
    start_speed,
)

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "data" / "default_campaign"


def assert_window_at_sample_resolution(rec, e: dict, model: int = 2) -> None:
    """The detected window against the campaign's truth, to the sample (issue #13).

    The cell's truth ``t_start_s`` is the first sample with the starter engaged and
    ``t_end_s`` the first sample of ignition or release; the detector opens the window on the
    last sample *before* the rise (so exactly one sample earlier) and ends it within one
    sample of the ending event's first sample (the first sample whose slope exceeds half the
    steepest; measured -1, 0 or +1 on the campaign records).  Model 1's current rises with
    L_em/R ≈ 3.5 ms, so its first engaged sample may still be below the onset level: there
    the onset is one sample earlier or on the switch-on sample.
    """
    window = find_cranking_window(rec)
    dt = 1.0 / rec.sample_rate
    onset = (window.t_onset - e["t_start_s"]) / dt
    end = (window.t_end - e["t_end_s"]) / dt
    lowest, highest = (-1.0, -1.0) if model == 2 else (-1.0, 0.0)
    assert lowest - 1e-6 <= onset <= highest + 1e-6, (e["file"], f"onset {onset:+.3f} samples")
    assert abs(end) <= 1.0 + 1e-6, (e["file"], f"end {end:+.3f} samples")
    assert (window.reason == "ignition") == e["ignition"], (e["file"], window.reason)


SMALL = CampaignOptions(
    cell=CellSettings(sample_rate=1000.0),
    temperatures_C=(35.0, -25.0),
    drain_Ah=60.0,
    seed=7,
)
"""Reduced campaign: two temperatures, complete series (5 and 3 starts) at 1 kHz."""


def expected_next_soc(truth: dict, drain_Ah: float, T_C: float, soc_end: float) -> float:
    """The campaign's rule computed here: SOC_end less the drain over the full capacity
    K_c·C_0·K_t(T) (MODEL.md (B2) at I = 0, K_t interpolated in the truth's table), not below
    the floor; independent of ``testcell.campaign.next_soc``, which made the manifest."""
    b = truth["Battery"]
    temps = [b[f"T_Kt_{i}"] for i in range(1, 7)]
    K_t = np.interp(T_C + T_ZERO_CELSIUS, temps, [b[f"K_t_{i}"] for i in range(1, 7)])
    return max(soc_end - drain_Ah * 3600.0 / (b["K_c"] * b["C_0"] * K_t), SOC_FLOOR)


def files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def by_series(entries: list[dict]) -> dict[float, list[dict]]:
    out: dict[float, list[dict]] = {}
    for e in entries:
        out.setdefault(e["temperature_C"], []).append(e)
    return out


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``crank campaign --out DIR --seed 1`` with every other option at its default."""
    out = tmp_path_factory.mktemp("campaign") / "default"
    assert main(["campaign", "--out", str(out), "--seed", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("campaign") / "small"
    run_campaign(out, SMALL)
    return out


# --------------------------------------------------------------------------------------------
# The default campaign


def test_default_campaign_has_sixty_records_over_seven_temperatures(default_run: Path) -> None:
    m = manifest(default_run)
    entries = m["records"]
    assert len(entries) >= 60
    assert sorted({e["temperature_C"] for e in entries}) == sorted(THESIS_TEMPERATURES_C)
    assert m["generation"]["sample_rate"] == 5000.0
    for e in entries:
        assert set(e) == set(MANIFEST_FIELDS)
        path = default_run / e["file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == e["sha256"]
    csv_rows = (default_run / "manifest.csv").read_text().splitlines()
    assert csv_rows[0].split(",") == list(MANIFEST_FIELDS)
    assert len(csv_rows) == len(entries) + 1
    assert load(default_run / "truth.json")["Battery"]["C_0"] > 0


def test_default_series_run_down_and_cold_series_end_earlier(default_run: Path) -> None:
    entries = manifest(default_run)["records"]
    truth = load(default_run / "truth.json")
    options = CampaignOptions()
    series = by_series(entries)
    for T, s in series.items():
        assert [e["lapse"] for e in s] == list(range(1, len(s) + 1))
        assert s[0]["SOC_start"] == 1.0
        assert len(s) >= 3, f"{T} °C: only {len(s)} starts"
        # every start but the last ignites; the last is the failed start that ends the series
        assert [e["ignition"] for e in s] == [True] * (len(s) - 1) + [False]
        assert s[-1]["outcome"] in ("battery exhausted", "too slow")
        soc = [e["SOC_start"] for e in s]
        rpm = [e["mean_cranking_rpm"] for e in s[:-1]]
        assert all(np.diff(soc) < 0), f"{T} °C: SOC does not fall: {soc}"
        assert all(np.diff(rpm) < 0), f"{T} °C: cranking speed does not drop: {rpm}"
        for prev, e in itertools.pairwise(s):
            expected = expected_next_soc(truth, options.drain_Ah, T, prev["SOC_end"])
            assert e["SOC_start"] == pytest.approx(expected, rel=1e-12, abs=1e-12)
            assert prev["SOC_end"] < prev["SOC_start"]  # the crank itself took charge
        for e in s:
            assert e["start_speed_rpm"] == pytest.approx(start_speed(T) * RPM_PER_RAD_S)
    starts = [len(series[T]) for T in THESIS_TEMPERATURES_C]  # warm to cold
    assert all(np.diff(starts) <= 0), starts
    assert starts[0] > starts[-1]
    # colder: slower cranking at full charge
    first_rpm = [series[T][0]["mean_cranking_rpm"] for T in THESIS_TEMPERATURES_C]
    assert all(np.diff(first_rpm) < 0)


def test_window_isolation_finds_the_true_window(default_run: Path, small_run: Path) -> None:
    for folder in (default_run, small_run):
        for e in manifest(folder)["records"]:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # no plausibility warning on campaign data
                rec = load_record(folder / e["file"])
            assert_window_at_sample_resolution(rec, e)


def test_records_carry_metadata_and_measurement_effects(default_run: Path) -> None:
    e = manifest(default_run)["records"][0]
    rec = load_record(default_run / e["file"])
    assert rec.meta.T_amb == e["temperature_C"] + T_ZERO_CELSIUS
    assert e["SOC_start"] == rec.meta.SOC_0
    assert rec.meta.series == e["series"] and rec.meta.lapse == e["lapse"]
    assert rec.sample_rate == pytest.approx(5000.0)
    assert json.loads(rec.meta.extra["campaign"])["t_end_s"] == e["t_end_s"]
    rest = rec.t < e["t_start_s"]
    after = rec.t > e["t_end_s"] + 0.25
    # idle before: current ≈ 0 (offset + noise), engine at rest, battery at open-circuit voltage
    assert abs(np.mean(rec.I[rest])) < 10.0 and 0.5 < np.std(rec.I[rest]) < 10.0
    assert np.max(np.abs(rec.rpm[rest])) < 10.0
    assert 24.0 < np.mean(rec.U_b[rest]) < 26.0
    # quantised: current in 1 A steps, voltage in 1/128 V steps
    assert np.all(np.round(rec.I) == rec.I)
    assert np.all(rec.U_b * 128 == np.round(rec.U_b * 128))
    # ignition: the engine runs at 600–800 rpm, the starter current has collapsed
    assert 550.0 < np.median(rec.rpm[after]) < 850.0
    assert abs(np.median(rec.I[after])) < 10.0


# --------------------------------------------------------------------------------------------
# Determinism, partial runs, resume


def test_same_seed_gives_identical_files(small_run: Path, tmp_path: Path) -> None:
    """Same seed, other temperature order, in parallel processes: byte-identical files."""
    again = tmp_path / "again"
    options = dataclasses.replace(SMALL, temperatures_C=(-25.0, 35.0), jobs=2)
    run_campaign(again, options)
    assert files(again) == files(small_run)


def test_partial_run_reproduces_the_full_runs_records(default_run: Path, tmp_path: Path) -> None:
    """Records depend on (seed, temperature, lapse) and their series only."""
    part = tmp_path / "part"
    argv = ["campaign", "--out", str(part), "--seed", "1", "--temperatures=-25"]
    assert main([*argv, "--max-per-temperature", "2", "--jobs", "1"]) == 0
    for lapse in (1, 2):
        name = record_name(-25.0, lapse)
        assert (part / name).read_bytes() == (default_run / name).read_bytes()


def test_other_seed_gives_other_noise(small_run: Path, tmp_path: Path) -> None:
    options = dataclasses.replace(SMALL, seed=8, temperatures_C=(35.0,), max_per_temperature=1)
    run_campaign(tmp_path, options)
    a = load_record(small_run / record_name(35.0, 1))
    b = load_record(tmp_path / record_name(35.0, 1))
    assert a.meta.SOC_0 == b.meta.SOC_0
    assert not np.array_equal(a.I[:100], b.I[:100])


def test_interrupted_run_resumes_to_identical_files(small_run: Path, tmp_path: Path) -> None:
    work = tmp_path / "work"
    shutil.copytree(small_run, work)
    entries = manifest(work)["records"]
    last = [s[-1]["file"] for s in by_series(entries).values()]
    for name in last:  # the records being made when the run was stopped
        (work / name).unlink()
    (work / "manifest.csv").unlink()
    text = (work / "manifest.json").read_text()
    (work / "manifest.json").write_text(text[: len(text) // 3])  # half-written manifest
    (work / ".partial").mkdir()
    (work / ".partial" / last[0]).write_text("# cranking record, estimation.formats CSV\n0,")
    result = run_campaign(work, SMALL)
    assert (result.made, result.reused) == (len(last), len(entries) - len(last))
    assert files(work) == files(small_run)
    assert not (work / ".partial").exists()
    # a record that no longer matches its manifest entry is made again
    victim = work / entries[1]["file"]
    victim.write_bytes(victim.read_bytes().replace(b"\n0.001,", b"\n0.001,9", 1))
    result = run_campaign(work, SMALL)
    assert result.made >= 1
    assert files(work) == files(small_run)
    # a complete campaign is not touched
    result = run_campaign(work, SMALL)
    assert (result.made, result.reused) == (0, len(entries))


def test_other_settings_in_the_same_folder_are_refused(small_run: Path, tmp_path: Path) -> None:
    work = tmp_path / "work"
    shutil.copytree(small_run, work)
    with pytest.raises(CampaignError, match=r"seed 7 -> 8"):
        run_campaign(work, dataclasses.replace(SMALL, seed=8))
    (work / "manifest.json").unlink()
    with pytest.raises(CampaignError, match=r"crank_\+35C_01\.csv belongs to a campaign"):
        run_campaign(work, dataclasses.replace(SMALL, drain_Ah=50.0))
    assert files(work)["truth.json"] == (small_run / "truth.json").read_bytes()


# --------------------------------------------------------------------------------------------
# Other physics: Model 1, co-simulation, a truth file


def test_soc_bookkeeping_and_floor(small_run: Path) -> None:
    entries = manifest(small_run)["records"]
    truth, _ = truth_parameters(2, None)
    for T, s in by_series(entries).items():
        assert s[-1]["SOC_start"] == SOC_FLOOR or s[-1]["SOC_start"] > SOC_FLOOR
        for prev, e in itertools.pairwise(s):
            expected = expected_next_soc(truth, SMALL.drain_Ah, T, prev["SOC_end"])
            assert e["SOC_start"] == pytest.approx(expected, rel=1e-12, abs=1e-12)
        charge = [e["charge_Ah"] for e in s if e["ignition"]]
        assert all(0.05 < q < 0.5 for q in charge)  # a 1.2 s crank takes ~0.1–0.2 A·h


@pytest.mark.parametrize(
    ("argv", "what"),
    [
        (["--model", "1"], "Model 1, reference"),
        (["--simulator", "cosim"], "Model 2, co-simulation"),
    ],
)
def test_model1_and_cosim_campaigns(argv: list[str], what: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    common = ["--temperatures=-20", "--max-per-temperature", "2", "--sample-rate", "1000"]
    assert main(["campaign", "--out", str(out), *common, *argv]) == 0
    entries = manifest(out)["records"]
    assert [e["ignition"] for e in entries] == [True, True], what
    for e in entries:
        model = 1 if "--model" in argv else 2
        assert_window_at_sample_resolution(load_record(out / e["file"]), e, model)
        assert 140.0 < e["mean_cranking_rpm"] < 200.0


def test_cosim_crank_in_chunks_samples_the_whole_recording() -> None:
    """The co-simulated crank reads each chunk's rows once (``Master.result(since=…)``); its
    samples are still the whole recording's, interpolated (to rounding: np.interp may take
    the other interval at a sample on a point).  At 1.5 kHz the samples fall between the
    1 ms communication points, so a chunk that lost its first bracketing point would clamp."""
    cell = CellSettings(sample_rate=1500.0, simulator="cosim")
    a = attempt_start(cell, {}, -10.0, 0.8)
    assert a.t[-1] > 5 * CHECK_INTERVAL  # many chunks
    whole = _MASTERS[(cell.model, cell.cosim_step)].result()
    s = system(cell.model)
    for column, signal in (
        (f"{s.engine}.omega", a.omega),
        (f"{s.engine}.theta", a.theta),
        (f"{s.starter}.I", a.I),
        (f"{s.battery}.U_b", a.U_b),
    ):
        expected = np.interp(a.t, whole.time, whole[column])
        np.testing.assert_allclose(signal, expected, rtol=1e-13, atol=1e-12, err_msg=column)


def test_cosim_matches_reference(small_run: Path, tmp_path: Path) -> None:
    """The co-simulated crank (1 ms steps) ends within two samples of the reference's and
    draws the same charge within 1 % (the coupling error of the first step at the inrush)."""
    cell = CellSettings(sample_rate=1000.0, simulator="cosim")
    options = dataclasses.replace(SMALL, cell=cell, max_per_temperature=1)
    cosim = run_campaign(tmp_path, options).entries
    reference = {e["file"]: e for e in manifest(small_run)["records"]}
    for e in cosim:
        ref = reference[e["file"]]
        assert abs(e["t_end_s"] - ref["t_end_s"]) <= 0.002
        assert e["charge_Ah"] == pytest.approx(ref["charge_Ah"], rel=1e-2)
        assert e["mean_cranking_rpm"] == pytest.approx(ref["mean_cranking_rpm"], rel=1e-2)


def test_truth_file_changes_the_physics(tmp_path: Path) -> None:
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"Battery": {"R_00": 0.009}, "Engine1": {"J_e": 4.0}}))
    out = tmp_path / "run"
    argv = ["campaign", "--out", str(out), "--truth", str(truth), "--temperatures=0"]
    assert main([*argv, "--max-per-temperature", "1", "--sample-rate", "1000"]) == 0
    used = load(out / "truth.json")
    assert used["Battery"]["R_00"] == 0.009 and "Engine1" not in used
    stiffer = manifest(out)["records"][0]
    # more internal resistance: less inrush than the physical default's 1829 A
    assert stiffer["peak_current_A"] < 1700.0


# --------------------------------------------------------------------------------------------
# Command line


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--temperatures=-20,abc"], "--temperatures must be comma-separated °C values"),
        (["--temperatures=-50"], "'-50' °C is outside the model's range"),
        (["--temperatures=0,0"], "'0' °C is repeated"),
        (["--max-per-temperature", "0"], "--max-per-temperature must be >= 1, got '0'"),
        (["--sample-rate", "fast"], "--sample-rate must be a number, got 'fast'"),
        (["--drain", "-5"], "--drain must be >= 0, got '-5'"),
        (["--seed", "-1"], "--seed must be >= 0, got '-1'"),
        (["--simulator", "spice"], "invalid choice: 'spice'"),
        (["--jobs", "0"], "--jobs must be >= 1, got '0'"),
    ],
)
def test_bad_options_name_option_and_value(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["campaign", "--out", str(tmp_path), *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--dwell", "4"], "--dwell 4 s must be shorter than --max-crank 3 s"),
        (["--sample-rate", "5"], "--sample-rate 5 Hz: use 10 … 100000"),
        (["--adc-bits", "30"], "--adc-bits 30: use 0 … 24"),
        # The test cell's own limits name the option typed, not the settings' field (#22)
        (["--sensors", "on-board", "--bus-period", "0.2"], "--bus-period 0.2 s: use 0.001 … 0.1"),
        (
            ["--sensors", "on-board", "--bus-period", "0.001", "--sample-rate", "100"],
            "--bus-period 0.001 s is shorter than the sample interval 0.01 s (--sample-rate 100",
        ),
        (["--max-per-temperature", "1001"], "--max-per-temperature 1001: at most 1000 starts"),
    ],
)
def test_inconsistent_options_are_refused(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One line with the "error:" prefix and exit status 2, as every refusal (issue #22)."""
    assert main(["campaign", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"crank campaign: error: {message}") and err.count("\n") == 1, err


def test_missing_truth_file_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["campaign", "--out", str(tmp_path / "o"), "--truth", str(tmp_path / "nope.json")]
    assert main(argv) == 2
    assert "nope.json: parameter file not found" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Bundled data (data/default_campaign, data/README.md)


def test_bundled_campaign_loads_and_validates() -> None:
    m = manifest(BUNDLED)
    entries = m["records"]
    series = by_series(entries)
    assert sorted(series) == sorted(THESIS_TEMPERATURES_C)
    assert all(1 <= len(s) <= 2 for s in series.values())
    assert sum(p.stat().st_size for p in BUNDLED.iterdir()) < 3_000_000
    listed = {e["file"] for e in entries}
    assert listed == {p.name for p in BUNDLED.glob("crank_*.csv")}
    load(BUNDLED / "truth.json")
    for e in entries:
        path = BUNDLED / e["file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == e["sha256"]
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            rec = load_record(path)  # validates
        assert len(rec) == e["samples"]
        assert e["SOC_start"] == rec.meta.SOC_0
        assert_window_at_sample_resolution(rec, e)


def test_bundled_campaign_is_what_the_readme_command_makes(tmp_path: Path) -> None:
    """Re-make the bundled coldest series with the command of data/README.md.

    Compared by meaning (``golden.py``: signals within one ADC step, truth within one sample
    and 1e-4), not byte for byte, so that the message says which signal changed, where and by
    how much.
    """
    readme = (ROOT / "data" / "README.md").read_text()
    command = next(s for s in map(str.strip, readme.splitlines()) if s.startswith("crank campaign"))
    argv = command.split()[1:]  # drop "crank"
    i = argv.index("--out")
    argv[i + 1] = str(tmp_path)
    assert main([*argv, "--temperatures=-25"]) == 0
    problems = []
    for name in (record_name(-25.0, 1), record_name(-25.0, 2)):
        problems += record_differences(tmp_path / name, BUNDLED / name)
    assert not problems, "re-made bundled records differ:\n" + "\n".join(problems)


# --------------------------------------------------------------------------------------------
# scripts/pybamm_battery_data.py (optional: PyBaMM is not a dependency)


def _pybamm_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "pybamm_battery_data", ROOT / "scripts" / "pybamm_battery_data.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pybamm_script_checks_its_options(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    script = _pybamm_script()
    with pytest.raises(SystemExit):
        script.main(["--out", str(tmp_path), "--files", "nope.csv"])
    assert "--files: not in" in capsys.readouterr().err


def test_pybamm_script_writes_loadable_records(tmp_path: Path) -> None:
    pytest.importorskip("pybamm")
    script = _pybamm_script()
    name = record_name(-25.0, 2)
    assert script.main(["--out", str(tmp_path), "--files", name]) == 0
    rec = load_record(tmp_path / f"pybamm_{name}")
    source = load_record(BUNDLED / name)
    assert len(rec) == len(source) and rec.meta.SOC_0 == source.meta.SOC_0
    assert 20.0 < np.min(rec.U_b) < np.median(rec.U_b[rec.t < 0.1]) < 27.0
