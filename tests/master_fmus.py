"""Small pythonfmu test FMUs for the orchestrator tests, built once per test session.

Import the fixture into a test module with `from master_fmus import master_fmus_fixture`; tests
then take the argument `master_fmus` ({"lag": path, ...}). The FMUs are
built into a session temporary directory on first use and cached in this module, so every test
module shares one build even though each imports the fixture separately.

Facts about pythonfmu 0.7.0 these FMUs are written around:
* it declares no output `dependencies`, which FMI reads as "every output depends on every
  input"; `declare_dependencies` writes the real ones into modelDescription.xml after the build;
* scripts loaded into one process need distinct module names (hence the `mfmu_` prefixes);
* only registered variables are saved in an FMU state, so every state is registered;
* states are integrated exactly for inputs held over the step, so the only error left is the
  master's coupling error.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from pythonfmu import FmuBuilder

_HEADER = """\
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

P = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
"""

# x' = -a x + b u, exact for u held over the step. Two instances form a linear 2x2 system.
LAG = (
    _HEADER
    + """

class MLag(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.a = 1.0
        self.b = 1.0
        self.x0 = 0.0
        self.u = 0.0
        self.x = 0.0
        for name in ("a", "b", "x0"):
            self.register_variable(Real(name, **P))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.x = self.x0

    def do_step(self, t, h):
        e = math.exp(-self.a * h)
        self.x = self.x * e + self.b * self.u / self.a * (1.0 - e)
        return True
"""
)

# Voltage source with internal resistance: U = E - R*I (feedthrough), E' = -I/C.
SOURCE = (
    _HEADER
    + """

class MSource(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.E0 = 24.0
        self.R = 3.0
        self.C = 1.0
        self.I = 0.0
        self.E = 0.0
        for name in ("E0", "R", "C"):
            self.register_variable(Real(name, **P))
        self.register_variable(Real("I", causality=Fmi2Causality.input))
        self.register_variable(Real("E", causality=Fmi2Causality.output))
        self.register_variable(
            Real("U", causality=Fmi2Causality.output, getter=lambda: self.E - self.R * self.I)
        )

    def exit_initialization_mode(self):
        self.E = self.E0

    def do_step(self, t, h):
        self.E -= self.I * h / self.C
        return True
"""
)

# Resistive load: I = U / R_L (feedthrough, no state).
LOAD = (
    _HEADER
    + """

class MLoad(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.R_L = 4.0
        self.U = 0.0
        self.register_variable(Real("R_L", **P))
        self.register_variable(Real("U", causality=Fmi2Causality.input))
        self.register_variable(
            Real("I", causality=Fmi2Causality.output, getter=lambda: self.U / self.R_L)
        )

    def do_step(self, t, h):
        return True
"""
)

# A lag that fails once a step would pass fail_at: mode 0 returns False (fmi2Discard),
# mode 1 raises (fmi2Fatal). It logs an error message first.
FAULTY = (
    _HEADER
    + """

class MFaulty(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fail_at = -1.0
        self.mode = 0
        self.u = 0.0
        self.x = 0.0
        self.register_variable(Real("fail_at", **P))
        self.register_variable(Integer("mode", **P))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        if 0.0 <= self.fail_at < t + h - 1e-12:
            self.log(f"giving up at t = {t:.6g}", Fmi2Status.error)
            if self.mode == 1:
                raise RuntimeError("deliberate failure")
            return False
        e = math.exp(-h)
        self.x = self.x * e + self.u * (1.0 - e)
        return True
"""
)

SCRIPTS = {
    "lag": ("mfmu_lag", LAG, {"x": []}),
    "source": ("mfmu_source", SOURCE, {"E": [], "U": ["I"]}),
    "load": ("mfmu_load", LOAD, {"I": ["U"]}),
    "faulty": ("mfmu_faulty", FAULTY, {"x": []}),
}


def declare_dependencies(fmu: Path, dependencies: dict[str, list[str]]) -> None:
    """Write ModelStructure/Outputs `dependencies` (output -> inputs) into an FMU in place."""
    with zipfile.ZipFile(fmu) as zf:
        entries = {name: zf.read(name) for name in zf.namelist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    index = {v.get("name"): k for k, v in enumerate(root.iter("ScalarVariable"), start=1)}
    for unknown in root.find("ModelStructure/Outputs"):
        name = next(n for n, k in index.items() if k == int(unknown.get("index")))
        unknown.set("dependencies", " ".join(str(index[i]) for i in dependencies[name]))
    entries["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)


def build_script_fmu(
    directory: Path, module: str, code: str, dependencies: dict[str, list[str]], **options
) -> Path:
    """Write ``code`` as ``module.py`` in `directory`, build it (state save/restore on) and
    declare its output `dependencies`; ``options`` go to pythonfmu's builder."""
    script = directory / f"{module}.py"
    script.write_text(code)
    fmu = FmuBuilder.build_FMU(
        script,
        dest=directory,
        project_files=[],
        canGetAndSetFMUstate=True,
        canSerializeFMUstate=True,
        **options,
    )
    declare_dependencies(fmu, dependencies)
    return fmu


def build_test_fmus(directory: Path) -> dict[str, Path]:
    """Build every test FMU into `directory`; returns {"lag": path, ...}."""
    return {
        key: build_script_fmu(directory, module, code, dependencies)
        for key, (module, code, dependencies) in SCRIPTS.items()
    }


_BUILT: dict[str, Path] = {}


@pytest.fixture(scope="session", name="master_fmus")
def master_fmus_fixture(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if not _BUILT:
        _BUILT.update(build_test_fmus(tmp_path_factory.mktemp("master_fmus")))
    return _BUILT
