"""Session fixtures: the five FMUs built once, the physical default parameters, log capture."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fmi_support import LOG, LogCapture, install_log_proxy

from fmus.packaging.build import build_all
from fmus.parameters import ParameterSet, physical_defaults


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder holding Battery, StarterMotor1, StarterMotor2, Engine1 and Engine2 .fmu."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture
def defaults() -> ParameterSet:
    """A fresh copy of the physical default parameter set (MODEL.md §1.5, §2.3, §3)."""
    return physical_defaults()


@pytest.fixture
def log() -> Iterator[LogCapture]:
    """The shared fmpy log capture, emptied before and after the test."""
    LOG.records.clear()
    install_log_proxy()
    yield LOG
    LOG.records.clear()
