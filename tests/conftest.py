"""Session fixtures: the five FMUs built once, the physical default parameters, log capture."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import pythonfmu  # noqa: F401  (see below)
from fmi_support import LOG, LogCapture, install_log_proxy

from fmus.packaging.build import build_all
from fmus.parameters import ParameterSet, physical_defaults

# The installed pythonfmu is imported above, before any test runs an FMU in this process: a
# pythonfmu FMU puts its own copy of pythonfmu's runtime (without pythonfmu's binaries) on
# sys.path when it is instantiated, and a build in the same process that imported pythonfmu
# only then (`fmus.packaging.build` imports it lazily) wrote FMUs without binaries/linux64
# and failed ("has no binaries/linux64/StarterMotor2.so").  Every in-process build of the
# tests (the session fixtures, test_documentation, test_crosscheck, test_c_host) depended on
# an earlier test having imported it: `pytest tests/test_estimation_cranking.py
# tests/test_documentation.py` failed, the default (alphabetical) order passed.  The
# package's own on-demand build runs in a fresh interpreter (cranking.artifacts).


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


class CrankRuns:
    """3 s cranks at h = 1 ms (MODEL.md §A's reference conditions, SOC_0 = 0.9), made once.

    Shared by every module that needs them (co-simulation, the monolithic reference, the
    independent model of ``independent_model.py``), so each crank is computed once per session.
    """

    DURATION = 3.0
    STEP = 1e-3

    def __init__(self, systems_dir: Path) -> None:
        self.systems_dir = systems_dir
        self._cache: dict[tuple, object] = {}

    def _get(self, key: tuple, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def parameters(self, model: int, T: float) -> ParameterSet:
        from cranking.systems import full_parameters, operating_point

        return full_parameters(model, operating_point(model, T, 0.9))

    def cosim(self, model: int, T: float, master: str = "gauss-seidel", loop: str = "newton"):
        """``cranking.simulate`` (extrapolation 1) through the SSP of the built FMUs."""
        from cranking.simulate import simulate

        ssp = self.systems_dir / f"Model{model}.ssp"
        p = self.parameters(model, T)
        return self._get(
            ("cosim", model, T, master, loop),
            lambda: simulate(model, p, self.DURATION, self.STEP, master, loop, ssp),
        )

    def reference(self, model: int, T: float):
        """``cranking.reference`` at rtol 1e-10."""
        from cranking.reference import simulate_reference

        p = self.parameters(model, T)
        return self._get(
            ("reference", model, T),
            lambda: simulate_reference(model, p, self.DURATION, self.STEP),
        )


@pytest.fixture(scope="session")
def systems_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """FMUs and Model1.ssp / Model2.ssp built once per session."""
    from cranking import artifacts

    out = tmp_path_factory.mktemp("systems")
    artifacts.build(out)
    return out


@pytest.fixture(scope="session")
def crank_runs(systems_dir: Path) -> CrankRuns:
    return CrankRuns(systems_dir)
