"""SSP 1.0 archives: round trip, readability by fmpy, and running a system read from one."""

from __future__ import annotations

import dataclasses
import zipfile

import numpy as np
import pytest
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssd
from master_fmus import master_fmus_fixture  # noqa: F401  (pytest fixture)

from orchestrator import (
    Component,
    ConfigurationError,
    Connection,
    Master,
    MasterOptions,
    System,
    read_ssp,
    write_ssp,
)


def example_system(fmus: dict) -> System:
    return System(
        "example",
        [
            Component("A", fmus["lag"], {"a": 0.5, "b": 2.0, "x0": 1.0}),
            Component("B", fmus["lag"], {"a": 1.0, "b": -2.0}),
            Component("F", fmus["faulty"], {"mode": 1, "fail_at": 30.0}),
        ],
        [
            Connection("B", "x", "A", "u"),
            Connection("A", "x", "B", "u"),
            Connection("A", "x", "F", "u"),
        ],
    )


def test_write_then_read_gives_the_same_system(master_fmus, tmp_path):
    system = example_system(master_fmus)
    path = write_ssp(tmp_path / "example.ssp", system)
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == [
            "SystemStructure.ssd", "resources/MFaulty.fmu", "resources/MLag.fmu",
        ]  # fmt: skip
    again = read_ssp(path, cache_dir=tmp_path / "cache")
    originals = {c.name: c.fmu for c in system.components}
    for component in again.components:
        assert component.fmu.read_bytes() == originals[component.name].read_bytes()
        assert tmp_path / "cache" in component.fmu.parents
    same_paths = [dataclasses.replace(c, fmu=originals[c.name]) for c in again.components]
    assert dataclasses.replace(again, components=same_paths) == system
    assert type(again.component("F").parameters["mode"]) is int  # typed from the FMU
    assert read_ssp(path, cache_dir=tmp_path / "cache") == again  # extracted once, reused


def test_fmpy_reads_and_simulates_the_archive(master_fmus, tmp_path):
    path = write_ssp(tmp_path / "example.ssp", example_system(master_fmus))
    ssd = read_ssd(str(path))  # validates against the SSP 1.0 schema
    assert [e.name for e in ssd.system.elements] == ["A", "B", "F"]
    assert [(c.startElement, c.startConnector, c.endElement, c.endConnector)
            for c in ssd.system.connections] == [
        ("B", "x", "A", "u"), ("A", "x", "B", "u"), ("A", "x", "F", "u"),
    ]  # fmt: skip
    (binding,) = ssd.system.elements[0].parameterBindings
    values = {p.name: float(p.value) for p in binding.parameterValues[0].parameters}
    assert values == {"a": 0.5, "b": 2.0, "x0": 1.0}
    rows = simulate_ssp(str(path), stop_time=0.1, step_size=0.01)  # fmpy's own fixed-step Jacobi
    assert len(rows) >= 10 and "A.x" in rows.dtype.names


def test_master_runs_a_system_read_from_ssp(master_fmus, tmp_path):
    system = example_system(master_fmus)
    options = MasterOptions(step=0.01)
    with Master(system, options) as m:
        direct = m.run(1.0)
    with Master(read_ssp(write_ssp(tmp_path / "x.ssp", system), tmp_path / "c"), options) as m:
        from_file = m.run(1.0)
    np.testing.assert_array_equal(direct.values, from_file.values)


def test_unsupported_features_are_rejected(master_fmus, tmp_path):
    path = write_ssp(tmp_path / "example.ssp", example_system(master_fmus))
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    ssd = entries["SystemStructure.ssd"].decode()
    entries["SystemStructure.ssd"] = ssd.replace(
        'endConnector="u" />',
        'endConnector="u"><ssc:LinearTransformation factor="2.0" /></ssd:Connection>',
        1,
    ).encode()
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(bad, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    with pytest.raises(ConfigurationError, match="transformation"):
        read_ssp(bad, cache_dir=tmp_path / "cache")


def test_write_rejects_unknown_parameters(master_fmus, tmp_path):
    system = System("bad", [Component("A", master_fmus["lag"], {"nope": 1.0})])
    with pytest.raises(ConfigurationError, match="'nope'"):
        write_ssp(tmp_path / "bad.ssp", system)
