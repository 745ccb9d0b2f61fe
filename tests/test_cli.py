"""The ``crank simulate`` command end to end: files, summary, comparison, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from crank.cli import main
from cranking import artifacts

DATA = Path(__file__).resolve().parent.parent / "data" / "default_campaign"


@pytest.fixture(scope="module")
def ssp_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli_systems")
    artifacts.build(out)
    return out


def test_simulate_writes_result_files(ssp_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["simulate", "--model", "2", "--temperature", "-20", "--soc", "0.9"]
    argv += ["--duration", "0.5", "--ssp", str(ssp_dir / "Model2.ssp"), "--out", str(out)]
    assert main(argv) == 0
    table = np.genfromtxt(out / "result.csv", delimiter=",", names=True)
    assert table.dtype.names[:7] == (
        "time_s",
        "U_b_V",
        "I_A",
        "T_em_Nm",
        "omega_rads",
        "rpm_rpm",
        "SOC_1",
    )
    assert len(table) == 501
    np.testing.assert_allclose(table["rpm_rpm"], table["omega_rads"] * 60 / (2 * np.pi), rtol=1e-8)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["peak_current_A"] > 1000 and summary["min_U_b_V"] < 20
    assert summary["loop_solves"] == 502
    params = json.loads((out / "parameters.json").read_text())
    assert params["Battery"]["T_amb"] == pytest.approx(253.15)
    assert params["Battery"]["SOC_0"] == 0.9
    assert (out / "result.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "peak current" in printed and "real-time factor" in printed


def test_compare_with_bundled_record(ssp_dir: Path, tmp_path: Path) -> None:
    """Model 2 against a record made from Model 2 itself: the fit is limited by sensor noise."""
    record = DATA / "crank_-20C_01.csv"
    out = tmp_path / "cmp"
    argv = ["simulate", "--model", "2", "--compare", str(record)]
    argv += ["--ssp", str(ssp_dir / "Model2.ssp"), "--out", str(out)]
    assert main(argv) == 0
    c = json.loads((out / "summary.json").read_text())["comparison"]
    manifest = {m["file"]: m for m in json.loads((DATA / "manifest.json").read_text())["records"]}
    truth = manifest[record.name]
    assert abs(c["switch_on_s"] - truth["t_start_s"]) <= 1.5e-3  # one sample at 1 kHz
    for key in ("U_b", "I", "rpm"):
        assert c[key]["fit_percent"] > 90, (key, c[key])
    params = json.loads((out / "parameters.json").read_text())
    assert params["Battery"]["T_amb"] == pytest.approx(253.15)  # taken from the record
    assert params["Battery"]["SOC_0"] == pytest.approx(truth["SOC_start"])


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--soc", "1.5"], "--soc must be in (0, 1], got '1.5'"),
        (["--soc", "x"], "--soc must be a number, got 'x'"),
        (["--temperature", "-60"], "--temperature must be in °C within the model's range"),
        (["--duration", "0"], "--duration must be > 0, got '0'"),
        (["--step", "nan"], "--step must be a finite number, got 'nan'"),
    ],
)
def test_bad_options_name_option_and_value(argv, needle, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["simulate", *argv, "--out", str(tmp_path)])
    assert info.value.code == 2
    assert needle in capsys.readouterr().err


def test_bad_parameter_file_names_file_field_and_value(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"Battery": {"R_00": -0.001}}')
    assert main(["simulate", "--params", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "Battery.R_00 = -0.001" in err and "must be > 0" in err
    missing = tmp_path / "none.json"
    assert main(["simulate", "--params", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert f"{missing}: parameter file not found" in capsys.readouterr().err


def test_thesis_preset_for_the_other_model_is_reported_not_rejected(
    ssp_dir: Path, tmp_path: Path, capsys
) -> None:
    preset = Path(__file__).resolve().parent.parent / "fmus" / "parameters" / "thesis_preset.json"
    argv = ["simulate", "--model", "2", "--params", str(preset), "--duration", "0.2"]
    argv += ["--ssp", str(ssp_dir / "Model2.ssp"), "--out", str(tmp_path / "preset")]
    assert main(argv) == 0
    assert "ignored FMUs not in Model 2: Engine1, StarterMotor1" in capsys.readouterr().out
