"""The Modelica Reference-FMUs (v0.0.41) through ``python -m orchestrator run``.

FMUs this project did not write, from the FMI community (tests/third_party.py says where they
come from; CI requires them). Every FMI 2.0 and FMI 3.0 Co-Simulation build is run by the real
command line with its reference result's step and its default experiment, and compared

* with ``results/<Model>_out.csv`` (made with the FMI 3 builds; same variable names) at every
  reference time, to 1e-9;
* with ``fmpy.simulate_fmu`` at the same output interval, row for row.

Stair ends the simulation itself at t = 9 s and must keep its final point (9 s, 10), in both
versions. Feedthrough is also driven by an input table on every input kind a table can drive
(the Int32 column of the repository's ``Feedthrough_in.csv`` among them; for FMI 3 its 8- to
32-bit columns and Float32) and must then equal fmpy with ``--input-timing step`` (fmpy
records before it sets the inputs of t). A system mixing FMI 2 and FMI 3 builds must equal
the same system of FMI 2 builds; FMI 3 states must serve step doubling and checkpoints as
FMI 2 ones do; Clocks (no Co-Simulation) and StateSpace (array ports) are refused in one line.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
from third_party import FMI_TEST_FMUS, ROOT, third_party

from orchestrator import (
    Component,
    ConfigurationError,
    Connection,
    Master,
    MasterOptions,
    System,
    compiled_step,
    live_instances,
    write_ssp,
)

FMI2 = ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol")
FMI3 = (
    "BouncingBall", "Clocks", "Dahlquist", "Feedthrough", "Resource", "Roberts", "Stair",
    "StateSpace", "VanDerPol",
)  # fmt: skip
TOLERANCE = 1e-9


@pytest.fixture(scope="module")
def reference_fmus() -> Path:
    return third_party(FMI_TEST_FMUS)


def orchestrator(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orchestrator", *map(str, args)],
        cwd=cwd,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=300,
    )


def read_table(path: Path) -> dict[str, list[str]]:
    """A CSV file as columns of text (the reference files mix numbers, true/false, strings)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: [row[j] for row in rows[1:]] for j, name in enumerate(rows[0])}


def number(text: str) -> float:
    words = {"true": 1.0, "false": 0.0}
    return words[text] if text in words else float(text)


def assert_close(actual: list[str], expected: list[str], what: str) -> None:
    try:
        a, b = np.array([number(v) for v in actual]), np.array([number(v) for v in expected])
    except ValueError:  # a String signal
        assert actual == expected, what
        return
    np.testing.assert_allclose(a, b, rtol=TOLERANCE, atol=TOLERANCE, err_msg=what)


def run(fmu: Path, tmp_path: Path, *options: str) -> dict[str, list[str]]:
    done = orchestrator("run", fmu, *options, "--out", "r.csv", "--overwrite", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    table = read_table(tmp_path / "r.csv")
    prefix = f"{fmu.stem}."
    return {k.removeprefix(prefix): v for k, v in table.items()}


def reference_step(reference: dict[str, list[str]]) -> float:
    time = [float(t) for t in reference["time"]]
    return time[1] - time[0]


@pytest.mark.parametrize("model", FMI2)
def test_fmi2_equals_reference_result_and_fmpy(reference_fmus, model, tmp_path) -> None:
    fmu = reference_fmus / "fmi2" / f"{model}.fmu"
    reference = read_table(reference_fmus / "results" / f"{model}_out.csv")
    step = reference_step(reference)
    ours = run(fmu, tmp_path, "--step", repr(step))
    # the reference at each of its times (Resource's file repeats its two rows)
    index = {round(float(t), 9): i for i, t in enumerate(ours["time"])}
    rows = [index[round(float(t), 9)] for t in reference["time"]]
    common = [n for n in reference if n != "time" and n in ours]
    assert common, f"{model}: no common variable"
    for name in common:
        assert_close([ours[name][i] for i in rows], reference[name], f"{model}.{name}")
    # fmpy at the same output interval: the same rows
    fmpy_result = fmpy.simulate_fmu(str(fmu), output_interval=step)
    assert len(ours["time"]) == len(fmpy_result), model
    assert_close(ours["time"], [repr(float(t)) for t in fmpy_result["time"]], f"{model}.time")
    for name in fmpy_result.dtype.names[1:]:
        column = fmpy_result[name]
        expected = [v.decode() if isinstance(v, bytes) else repr(float(v)) for v in column]
        assert_close(ours[name], expected, f"{model}.{name} vs fmpy")


def test_stair_keeps_its_final_point(reference_fmus, tmp_path) -> None:
    ours = run(reference_fmus / "fmi2" / "Stair.fmu", tmp_path)
    assert (float(ours["time"][-1]), int(ours["counter"][-1])) == (9.0, 10)
    assert (float(ours["time"][-2]), int(ours["counter"][-2])) == (8.8, 9)


FEEDTHROUGH_INPUTS = ("Float64_continuous_input", "Float64_discrete_input", "Int32_input",
                      "Boolean_input", "Enumeration_input")  # fmt: skip


def feedthrough_table(reference_fmus: Path) -> np.ndarray:
    """The repository's Int32 column (its other columns are FMI 3 types) with a ramp, steps
    and toggles on the other inputs a table can drive."""
    given = read_table(reference_fmus / "results" / "Feedthrough_in.csv")
    time = [0.0, 0.5, 1.0, 1.5, 2.0]
    int32 = [int(v) for v in given["Int32_input"]] + [7, -7, 0]
    rows = [(t, 3.0 * t, float(k), int32[k], k % 2, 1 + k % 2) for k, t in enumerate(time)]
    fields = [("time", float), (FEEDTHROUGH_INPUTS[0], float), (FEEDTHROUGH_INPUTS[1], float),
              (FEEDTHROUGH_INPUTS[2], np.int64), (FEEDTHROUGH_INPUTS[3], bool),
              (FEEDTHROUGH_INPUTS[4], np.int64)]  # fmt: skip
    return np.array(rows, dtype=fields)


def test_feedthrough_with_inputs_equals_fmpy(reference_fmus, tmp_path) -> None:
    fmu = reference_fmus / "fmi2" / "Feedthrough.fmu"
    table = feedthrough_table(reference_fmus)
    with open(tmp_path / "in.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(table.dtype.names)
        writer.writerows([int(v) if isinstance(v, np.bool_) else v for v in row] for row in table)
    options = ("--step", "0.1", "--extrapolation", "0", "--input", "in.csv")
    ours = run(fmu, tmp_path, *options, "--input-timing", "step")
    reference = fmpy.simulate_fmu(str(fmu), output_interval=0.1, input=table)
    for name in reference.dtype.names[1:]:
        expected = [repr(float(v)) for v in reference[name]]
        assert_close(ours[name], expected, f"Feedthrough.{name} vs fmpy")
    assert int(ours["Int32_output"][10]) == 2147483647  # the file's maximum, from t = 1 s on
    # the default timing records the outputs of the inputs of t: one step earlier than fmpy
    at_point = run(fmu, tmp_path, *options)
    ramp = [float(v) for v in at_point["Float64_continuous_output"]]
    np.testing.assert_allclose(ramp, 3.0 * np.arange(21) * 0.1, rtol=1e-15, atol=1e-15)


def equal_to_fmpy(ours: dict[str, list[str]], fmu: Path, model: str, **simulate) -> None:
    """Row for row equal to ``fmpy.simulate_fmu(fmu, **simulate)`` (a Binary as hex text)."""
    fmpy_result = fmpy.simulate_fmu(str(fmu), **simulate)
    assert len(ours["time"]) == len(fmpy_result), model
    assert_close(ours["time"], [repr(float(t)) for t in fmpy_result["time"]], f"{model}.time")
    binary = {v.name for v in fmpy.read_model_description(str(fmu)).modelVariables
              if v.type == "Binary"}  # fmt: skip
    for name in fmpy_result.dtype.names[1:]:
        column = fmpy_result[name]
        if column.ndim > 1:  # an FMI 3 array: its elements name[1], name[2], ...
            for k in range(column.shape[1]):
                expected = [repr(float(v)) for v in column[:, k]]
                assert_close(ours[f"{name}[{k + 1}]"], expected, f"{model}.{name}[{k + 1}]")
            continue
        expected = [
            (v.hex() if name in binary else v.decode()) if isinstance(v, bytes) else repr(float(v))
            for v in column
        ]
        assert_close(ours[name], expected, f"{model}.{name} vs fmpy")


FMI3_CS = ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Roberts", "Stair",
           "StateSpace", "VanDerPol")  # fmt: skip
"""The FMI 3.0 builds with Co-Simulation (Clocks has Scheduled Execution only: refused)."""


@pytest.mark.parametrize("model", FMI3_CS)
def test_fmi3_equals_reference_result_and_fmpy(reference_fmus, model, tmp_path) -> None:
    """As the FMI 2.0 builds: the reference result at each of its times, fmpy row for row.

    Roberts' ``results/Roberts_out.csv`` in v0.0.41 is a copy of BouncingBall's (time, h, v;
    Roberts has y1, y2, y3) and its default experiment runs to 1e8 s: it is compared with fmpy
    over its first second only.
    """
    fmu = reference_fmus / "fmi3" / f"{model}.fmu"
    if model == "Roberts":
        ours = run(fmu, tmp_path, "--step", "0.01", "--stop", "1")
        assert not {"h", "v"} & set(ours)
        equal_to_fmpy(ours, fmu, model, stop_time=1.0, output_interval=0.01)
        return
    reference = read_table(reference_fmus / "results" / f"{model}_out.csv")
    step = reference_step(reference)
    ours = run(fmu, tmp_path, "--step", repr(step))
    index = {round(float(t), 9): i for i, t in enumerate(ours["time"])}
    rows = [index[round(float(t), 9)] for t in reference["time"]]
    common = [n for n in reference if n != "time" and (n in ours or f"{n}[1]" in ours)]
    assert len(common) == len(reference) - 1, f"{model}: not every reference variable recorded"
    for name in common:
        if name in ours:
            assert_close([ours[name][i] for i in rows], reference[name], f"{model}.{name}")
            continue
        elements = [row.split() for row in reference[name]]  # an array: "1 2 3"
        for k in range(len(elements[0])):
            assert_close([ours[f"{name}[{k + 1}]"][i] for i in rows],
                         [e[k] for e in elements], f"{model}.{name}[{k + 1}]")  # fmt: skip
    equal_to_fmpy(ours, fmu, model, output_interval=step)


def test_fmi3_stair_keeps_its_final_point(reference_fmus, tmp_path) -> None:
    """Stair asks to terminate at 9 s (with Event Mode, as it has: from
    fmi3UpdateDiscreteStates after the step that flags the event); the run ends there with its
    values, on the Python step (the compiled one drives FMI 2.0 only)."""
    fmu = reference_fmus / "fmi3" / "Stair.fmu"
    done = orchestrator("run", fmu, "--out", "r.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "ended at t = 9 s by Stair" in done.stdout
    ours = read_table(tmp_path / "r.csv")
    assert (float(ours["time"][-1]), int(ours["Stair.counter"][-1])) == (9.0, 10)
    assert (float(ours["time"][-2]), int(ours["Stair.counter"][-2])) == (8.8, 9)
    with Master(System("Stair", [Component("Stair", fmu)])) as master:
        summary = master.run().summary
    if compiled_step.unavailable() is None:  # else the missing module is the reason given
        assert summary["hot_path"] == "python: FMI 3.0 components"
    assert summary["termination"]["component"] == "Stair"
    assert summary["termination"]["time"] == 9.0
    assert summary["hot_path"].startswith("python: ")
    assert summary["fmus"]["Stair"]["calls"]["fmi3UpdateDiscreteStates"] >= 9  # counts 2..10


FEEDTHROUGH3_INPUTS = ("Float32_continuous_input", "Float64_continuous_input",
                       "Float64_discrete_input", "Int8_input", "UInt8_input", "Int16_input",
                       "UInt16_input", "Int32_input", "UInt32_input", "Boolean_input",
                       "Enumeration_input")  # fmt: skip


def test_fmi3_feedthrough_with_inputs_equals_fmpy(reference_fmus, tmp_path) -> None:
    """Every FMI 3 type an input table can drive, with the repository's Feedthrough_in.csv
    columns (the 8- to 32-bit extremes; its Int64/UInt64 extremes are beyond a float64 table,
    see docs/using-fmus.md), equal to fmpy with ``--input-timing step``."""
    fmu = reference_fmus / "fmi3" / "Feedthrough.fmu"
    given = read_table(reference_fmus / "results" / "Feedthrough_in.csv")
    time = [0.0, 0.5, 1.0, 1.5, 2.0]
    rows = []
    for k, t in enumerate(time):
        extremes = [int(given[n][min(k, 1)]) for n in FEEDTHROUGH3_INPUTS[3:9]]
        rows.append((t, 3.0 * t, 3.0 * t, float(k), *extremes, k % 2, 1 + k % 2))
    integer = [(n, np.int64) for n in FEEDTHROUGH3_INPUTS[3:9]]
    fields = [("time", float), *((n, float) for n in FEEDTHROUGH3_INPUTS[:3]), *integer,
              ("Boolean_input", bool), ("Enumeration_input", np.int64)]  # fmt: skip
    table = np.array(rows, dtype=fields)
    with open(tmp_path / "in.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(table.dtype.names)
        writer.writerows([int(v) if isinstance(v, np.bool_) else v for v in row] for row in table)
    options = ("--step", "0.1", "--extrapolation", "0", "--input", "in.csv")
    ours = run(fmu, tmp_path, *options, "--input-timing", "step")
    equal_to_fmpy(ours, fmu, "Feedthrough", output_interval=0.1, input=table)
    assert int(ours["UInt32_output"][10]) == 4294967295  # the file's maximum, from t = 1 s on
    assert [int(ours["Int8_output"][k]) for k in (4, 10)] == [-128, 127]
    # the Float32 port gets the Float64 port's ramp and holds it in single precision
    single = [float(v) for v in ours["Float32_continuous_output"]]
    double = [float(v) for v in ours["Float64_continuous_output"]]
    assert single == [float(np.float32(v)) for v in double]
    assert single != double


def test_fmi3_without_co_simulation_is_refused_in_one_line(reference_fmus, tmp_path) -> None:
    """Clocks has Scheduled Execution and Model Exchange, no Co-Simulation."""
    done = orchestrator("run", reference_fmus / "fmi3" / "Clocks.fmu", cwd=tmp_path)
    assert done.returncode == 2
    line = done.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert "'Clocks' is an FMI 3.0 FMU without Co-Simulation (ScheduledExecution only)" in line


def test_fmi3_array_elements_couple_like_scalars(reference_fmus, tmp_path) -> None:
    """StateSpace (y = C x + D u, x' = A x + B u, all identity matrices, x(0) = 0, u start
    1 2 3): Dahlquist.x drives its element u[2], its element y[3] an FMI 2 Feedthrough;
    A[1,2] is set as a parameter. At t = 0, y = x + u = (1, x_Dahlquist(0) = 1, 3); the
    Feedthrough passes y[3] on at every point; the whole array named alone is refused."""
    space = reference_fmus / "fmi3" / "StateSpace.fmu"
    system = System("arrays", [
        Component("D", reference_fmus / "fmi3" / "Dahlquist.fmu"),
        Component("SS", space, {"A[1,2]": 0.5}),
        Component("FT", reference_fmus / "fmi2" / "Feedthrough.fmu"),
    ], [
        Connection("D", "x", "SS", "u[2]"),
        Connection("SS", "y[3]", "FT", "Float64_continuous_input"),
    ])  # fmt: skip
    with Master(system, MasterOptions(step=0.1)) as master:
        result = master.run(1.0)
    assert [float(result[f"SS.y[{k}]"][0]) for k in (1, 2, 3)] == [1.0, 1.0, 3.0]
    np.testing.assert_array_equal(result["FT.Float64_continuous_output"], result["SS.y[3]"])
    assert result["SS.y[1]"][-1] > result["SS.y[3]"][-1] / 3  # A[1,2] couples x2 into x1
    done = orchestrator("run", space, "--param", "u=5", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().endswith(
        "StateSpace.u is an array variable (FMI 3.0 Dimension): the master couples, records "
        "and sets its elements (u[1], ...)"
    )


MIXED_CONNECTIONS = (
    ("Dahlquist", "x", "FT2", "Float64_continuous_input"),
    ("Dahlquist", "x", "FT2", "Float64_discrete_input"),
    ("Stair", "counter", "FT2", "Int32_input"),
    ("FT2", "Float64_continuous_output", "FT3", "Float64_continuous_input"),
    ("FT2", "Int32_output", "FT3", "Int32_input"),
    ("FT2", "Boolean_output", "FT3", "Boolean_input"),
    ("FT2", "String_output", "FT3", "String_input"),
    ("FT2", "Enumeration_output", "FT3", "Enumeration_input"),
)


def test_mixed_fmi2_fmi3_system_equals_the_fmi2_system(reference_fmus, tmp_path) -> None:
    """Dahlquist and Stair (FMI 3) drive a Feedthrough (FMI 2), which drives a Feedthrough
    (FMI 3) on every type both versions share (Real/Float64, Integer/Int32, Boolean, String,
    Enumeration), as an SSP through the command line: every signal equals that of the same
    system of FMI 2 builds, digit for digit."""
    versions = {"Dahlquist": 3, "Stair": 3, "FT2": 2, "FT3": 3}
    models = {"Dahlquist": "Dahlquist", "Stair": "Stair", "FT2": "Feedthrough",
              "FT3": "Feedthrough"}  # fmt: skip
    parameters = {
        "Dahlquist": {"k": 2.0},
        "FT2": {"Boolean_input": True, "String_input": "mixed", "Enumeration_input": 2},
    }
    results = {}
    for label, mixed in (("mixed", True), ("fmi2", False)):
        components = [
            Component(
                name,
                reference_fmus / f"fmi{versions[name] if mixed else 2}" / f"{models[name]}.fmu",
                parameters.get(name, {}),
            )
            for name in models
        ]
        system = System(label, components, [Connection(*c) for c in MIXED_CONNECTIONS])
        write_ssp(tmp_path / f"{label}.ssp", system)
        done = orchestrator("run", f"{label}.ssp", "--stop", "3", "--step", "0.1",
                            "--out", f"{label}.csv", cwd=tmp_path)  # fmt: skip
        assert done.returncode == 0, done.stderr
        results[label] = read_table(tmp_path / f"{label}.csv")
    mixed, fmi2 = results["mixed"], results["fmi2"]
    assert set(fmi2) <= set(mixed) and len(fmi2["time"]) == 31
    for name in fmi2:
        assert mixed[name] == fmi2[name], name
    # the values went through: x = (1 - 0.2)^k, the counter, the string, the enumeration
    assert float(fmi2["FT3.Float64_continuous_output"][10]) == pytest.approx(0.8**10, rel=1e-12)
    assert [int(v) for v in mixed["FT3.Int32_output"][::5]] == [1, 1, 2, 2, 3, 3, 4]  # 1 + floor(t)
    assert set(mixed["FT3.String_output"]) == {"mixed"}
    assert set(mixed["FT3.Enumeration_output"]) == {"2"}
    assert set(mixed["FT3.Boolean_output"]) == {"1"}


def test_fmi3_states_serve_adaptive_steps_and_checkpoints(reference_fmus) -> None:
    """fmi3Get/SetFMUState (step doubling) and fmi3(De)SerializeFMUState (a checkpoint,
    restored in another master): VanDerPol's FMI 3 build gives its FMI 2 build's numbers."""
    adaptive, resumed = {}, {}
    for version in (2, 3):
        system = System("V", [Component("V", reference_fmus / f"fmi{version}" / "VanDerPol.fmu")])
        with Master(system, MasterOptions(adaptive=True, step=0.01)) as master:
            adaptive[version] = master.run(5.0)
        with Master(system, MasterOptions(step=0.01)) as master:
            master.start()
            master.advance_to(2.0)
            checkpoint = master.checkpoint()
            master.advance_to(5.0)
            straight = master.result()
        with Master(system, MasterOptions(step=0.01)) as other:
            other.restore(checkpoint)
            other.advance_to(5.0)
            resumed[version] = other.result()
        np.testing.assert_array_equal(resumed[version]["V.x0"], straight["V.x0"])
    np.testing.assert_array_equal(adaptive[3].time, adaptive[2].time)
    np.testing.assert_array_equal(adaptive[3]["V.x0"], adaptive[2]["V.x0"])
    np.testing.assert_array_equal(resumed[3]["V.x1"], resumed[2]["V.x1"])
    calls = adaptive[3].summary["fmus"]["V"]["calls"]
    assert calls["fmi3GetFMUState"] > 0 and calls["fmi3SetFMUState"] > 0


def test_fmi3_connections_follow_the_type_rules(reference_fmus) -> None:
    """Float32 -> FMI 2 Real, Int8 -> Int32 / Int64 and Binary -> Binary couple (values
    through); an Int8's -7 on a UInt64 input stops the run at t = 0; Binary -> String and a
    whole array are refused before any FMU is instantiated, each naming the connection."""
    ft3 = Component("FT3", reference_fmus / "fmi3" / "Feedthrough.fmu")
    ft2 = Component("FT2", reference_fmus / "fmi2" / "Feedthrough.fmu")
    space = Component("SS", reference_fmus / "fmi3" / "StateSpace.fmu")
    source = Component("FT3", ft3.fmu, {"Binary_input": "0a0b", "Int8_input": -7,
                                        "Float32_continuous_input": 0.1})  # fmt: skip
    second = Component("FT3b", ft3.fmu)
    fine = System("fine", [source, ft2, second], [
        Connection("FT3", "Float32_continuous_output", "FT2", "Float64_continuous_input"),
        Connection("FT3", "Int8_output", "FT2", "Int32_input"),
        Connection("FT3", "Binary_output", "FT3b", "Binary_input"),
        Connection("FT3", "Int8_output", "FT3b", "Int64_input"),
    ])  # fmt: skip
    with Master(fine, MasterOptions(step=0.1)) as master:
        result = master.run(0.3)
    assert set(result["FT3b.Binary_output"]) == {"0a0b"}
    assert set(result["FT2.Int32_output"]) == set(result["FT3b.Int64_output"]) == {-7}
    assert set(result["FT2.Float64_continuous_output"]) == {float(np.float32(0.1))}
    negative = System("negative", [source, second],
                      [Connection("FT3", "Int8_output", "FT3b", "UInt64_input")])  # fmt: skip
    with Master(negative) as master, pytest.raises(ConfigurationError) as refused:
        master.run(0.3)
    assert "FT3b.UInt64_input is UInt64 at t = 0 s: -7 does not fit an fmi3UInt64" in str(
        refused.value
    )
    bad = System("bad", [ft3, ft2, space], [
        Connection("FT3", "Binary_output", "FT2", "String_input"),
        Connection("SS", "y", "FT2", "Float64_discrete_input"),
    ])  # fmt: skip
    before = live_instances()  # earlier tests of the session may keep their own alive
    with pytest.raises(ConfigurationError) as refused:
        Master(bad)
    message = str(refused.value)
    assert "FT3.Binary_output is Binary but FT2.String_input is String" in message
    assert "SS.y is an array variable (FMI 3.0 Dimension): the master couples" in message
    assert live_instances() == before  # refused before any FMU was instantiated
