"""Parameter files (fmus.parameters): completeness of the defaults, the thesis preset, errors."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from fmus.parameters import (
    ParameterError,
    ParameterSet,
    load,
    merge,
    physical_defaults,
    save,
    thesis_preset,
)
from fmus.spec import SPECS


def test_physical_defaults_complete_and_in_range(defaults: ParameterSet) -> None:
    assert set(defaults) == set(SPECS)
    for fmu, spec in SPECS.items():
        params = {v.name: v for v in spec.of_kind("parameter")}
        assert set(defaults[fmu]) == set(params), fmu
        for name, var in params.items():
            value = defaults[fmu][name]
            assert var.check(value) is None, (fmu, name, value)
            if var.type == "Boolean":
                assert isinstance(value, bool), (fmu, name)
            elif var.type == "Integer":
                assert isinstance(value, int) and not isinstance(value, bool), (fmu, name)
            else:
                assert isinstance(value, float) and math.isfinite(value), (fmu, name)
            if var.lo is not None:
                assert value > var.lo if var.lo_open else value >= var.lo, (fmu, name)
            if var.hi is not None:
                assert value <= var.hi, (fmu, name)


def test_physical_defaults_is_a_fresh_copy() -> None:
    a = physical_defaults()
    a["Battery"]["C_0"] = -1.0
    assert physical_defaults()["Battery"]["C_0"] == 603000.0


def test_thesis_preset_loads_and_merges(defaults: ParameterSet) -> None:
    preset = thesis_preset()
    # Table 4.2 and 4.4 as printed.
    assert preset["Battery"] == {
        "K_E": 0.0024,
        "A_0": 0.0041,
        "tau_1": 24.9918,
        "R_10": 0.2152,
        "R_00": 0.0005,
    }
    assert preset["StarterMotor1"] == {"kappa_em": 0.4726, "R_em": 0.05}
    assert "L_em" not in preset["StarterMotor1"]  # Table 4.4's 0 is singular: keeps 50 µH
    assert preset["Engine1"]["J_e"] == 14.1112 and preset["Engine2"]["J"] == 17.1965
    merged = merge(defaults, preset)
    assert set(merged) == set(defaults)
    for fmu in defaults:
        assert set(merged[fmu]) == set(defaults[fmu])
        for name, value in merged[fmu].items():
            assert value == preset.get(fmu, {}).get(name, defaults[fmu][name]), (fmu, name)
    assert merged["StarterMotor1"]["L_em"] == 5e-5
    assert merged["Battery"]["E_m0"] == 25.6  # not in Table 4.2
    assert defaults["Battery"]["R_00"] == 0.006  # inputs of merge are not modified
    # Later sets win.
    assert merge(defaults, preset, {"Battery": {"R_00": 0.007}})["Battery"]["R_00"] == 0.007


def write(tmp_path: Path, content: object, name: str = "params.json") -> Path:
    path = tmp_path / name
    text = content if isinstance(content, str) else json.dumps(content)
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("content", "needles"),
    [
        ({"Batery": {"R_00": 0.01}}, ["'Batery'", "unknown FMU", "Battery"]),
        ({"Battery": {"R00": 0.01}}, ["Battery.R00", "is unknown", "R_00"]),
        ({"Battery": {"U_b": 24.0}}, ["Battery.U_b", "is not a parameter"]),
        ({"Engine2": {"J": "heavy"}}, ["Engine2.J", "'heavy'", "is not a number"]),
        ({"Engine2": {"J": True}}, ["Engine2.J", "True", "is not a number"]),
        ({"Engine2": {"thesis_literal": 1}}, ["Engine2.thesis_literal", "= 1", "true/false"]),
        ({"Battery": {"SOC_0": 1.5}}, ["Battery.SOC_0", "= 1.5", "must be <= 1"]),
        ({"Battery": {"R_00": 0}}, ["Battery.R_00", "= 0", "must be > 0"]),
        ({"StarterMotor1": {"L_em": -1e-6}}, ["StarterMotor1.L_em", "= -1e-06", "> 0"]),
        ({"Engine1": {"n_cyl": 5.5}}, ["Engine1.n_cyl", "= 5.5", "integer"]),
        ({"Battery": 3}, ["Battery must map parameter names to values"]),
        ([1, 2], ["top level must be a JSON object"]),
    ],
)
def test_file_errors_name_file_fmu_parameter_value(
    tmp_path: Path, content: object, needles: list[str]
) -> None:
    path = write(tmp_path, content)
    with pytest.raises(ParameterError) as exc:
        load(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: "), message
    for needle in needles:
        assert needle in message, (needle, message)


def test_invalid_json_names_the_file_and_position(tmp_path: Path) -> None:
    path = write(tmp_path, '{"Battery": {"R_00": 0.01,}}', "broken.json")
    with pytest.raises(ParameterError, match=re.escape(str(path)) + ".*not valid JSON.*line 1"):
        load(path)


def test_missing_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.json"
    with pytest.raises(ParameterError, match=re.escape(f"{path}: parameter file not found")):
        load(path)


def test_comment_key_is_ignored_and_partial_files_allowed(tmp_path: Path) -> None:
    path = write(tmp_path, {"_comment": "x", "Battery": {"R_00": 0.01}})
    assert load(path) == {"Battery": {"R_00": 0.01}}


def test_save_load_round_trip(tmp_path: Path, defaults: ParameterSet) -> None:
    path = tmp_path / "defaults.json"
    save(defaults, path, comment="round trip")
    assert json.loads(path.read_text(encoding="utf-8"))["_comment"] == "round trip"
    loaded = load(path)
    assert loaded == defaults
    for fmu in defaults:  # types survive: bool stays bool, int stays int
        for name, value in defaults[fmu].items():
            assert type(loaded[fmu][name]) is type(value), (fmu, name)
    preset = merge(defaults, thesis_preset())
    save(preset, path)
    assert load(path) == preset


def test_save_validates_before_writing(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    with pytest.raises(ParameterError, match=r"Battery\.SOC_0 = 2\.0"):
        save({"Battery": {"SOC_0": 2.0}}, path)
    assert not path.exists()
