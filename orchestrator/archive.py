"""Look inside an FMU file before anything loads it: a broken archive is a one-line error.

Extracting a truncated zip, parsing a missing ``modelDescription.xml`` or dlopen()ing a
missing shared library fails deep inside zipfile, lxml or ctypes with a traceback, and a
pythonfmu FMU whose ``resources/`` is missing used to crash the process when its embedded
interpreter could not find the slave module.  `inspect_fmu` reads the archive's directory
and model description only (no extraction, no library loaded) and raises a
`ConfigurationError` that names the file and what is wrong with it.

Use it wherever an FMU file enters from outside (the master does, for every component)::

    from orchestrator.archive import inspect_fmu
    md = inspect_fmu(path, "component 'Engine2'")   # fmpy ModelDescription, or ConfigurationError
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Any

from fmpy import platform, platform_tuple, read_model_description, sharedLibraryExtension
from fmpy.model_description import ValidationError

from .errors import ConfigurationError, not_a_file

PYTHONFMU_MODULE_FILE = "resources/slavemodule.txt"


def inspect_fmu(path: str | Path, what: str = "", validate: bool = True) -> Any:
    """The model description of the FMI 2.0 or 3.0 Co-Simulation FMU at ``path``, after
    checking that the archive is readable, complete (every member's CRC), has a
    ``modelDescription.xml``, a binary for this platform (FMI 2: ``binaries/linux64``, FMI 3:
    ``binaries/x86_64-linux``) and, for pythonfmu FMUs, the slave module under resources/.

    With `validate` the model description must also pass fmpy's validation (the schema and
    rules of its FMI version: unique names, a ModelStructure, no continuous Integer, ...); the
    first rule broken is named in the error. ``validate=False`` accepts such an FMU, as
    ``fmpy.simulate_fmu(validate=False)`` does (``--no-validate``): pythonfmu 0.7 declares
    Integer/Boolean/String ports without a variability as "continuous", which FMI forbids.

    ``what`` (e.g. ``"Model2.ssp: component 'Engine2' (resources/Engine2.fmu)"``) names the
    file in the message where its path alone would not tell the user where it came from.
    """
    path = Path(path)
    prefix = f"{what}: " if what else ""

    def fail(problem: str) -> ConfigurationError:
        return ConfigurationError(f"{prefix or f'FMU {path}: '}{problem}")

    if not path.is_file():
        raise fail(not_a_file(path))
    stat = path.stat()
    try:
        return _inspect(path.resolve(), stat.st_size, stat.st_mtime_ns, validate)
    except _ArchiveError as e:
        raise fail(str(e)) from None


class _ArchiveError(Exception):
    """What is wrong with the archive, without the caller's prefix (so results can be cached)."""


@functools.lru_cache(maxsize=64)
def _inspect(path: Path, size: int, mtime_ns: int, validate: bool) -> Any:
    """The checks of `inspect_fmu`, once per file version (a master is often built again and
    again on the same FMUs; reading every member's CRC costs ~10 ms per FMU)."""
    fail = _ArchiveError
    if size == 0:
        raise fail("the file is empty")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            damaged = zf.testzip()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError) as e:
        raise fail(f"not a readable zip archive ({size} bytes; {e})") from None
    except Exception as e:  # zlib.error and friends on corrupted members
        raise fail(f"corrupted zip archive ({type(e).__name__}: {e})") from None
    if damaged is not None:
        raise fail(f"corrupted zip archive: member {damaged!r} fails its CRC check")
    if "modelDescription.xml" not in names:
        raise fail("no modelDescription.xml in the archive (not an FMU)")
    _check_version(path, fail)
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # lxml / fmpy raise many types for a bad XML file
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise fail(f"modelDescription.xml cannot be read: {first}") from None
    if md.coSimulation is None:  # FMI 3.0 is refused earlier (`_check_version`)
        raise fail(
            f"{md.modelName!r} is FMI 2.0 Model Exchange only; a Co-Simulation FMU (FMI 2.0 or "
            "3.0) is needed"
        )
    if validate:
        _validate(path, md.fmiVersion, fail)
    identifier = md.coSimulation.modelIdentifier
    folder = platform_tuple if md.fmiVersion.startswith("3") else platform
    binary = f"binaries/{folder}/{identifier}{sharedLibraryExtension}"
    if binary not in names:
        parts = [n.split("/") for n in names]
        present = sorted({p[1] for p in parts if len(p) > 2 and p[0] == "binaries"})
        raise fail(
            f"no binary for this platform ({binary} missing; "
            f"platforms in the archive: {', '.join(present) or 'none'})"
        )
    if (md.generationTool or "").startswith("PythonFMU"):
        _check_pythonfmu_resources(path, names, fail)
    return md


def _check_version(path: Path, fail: type[_ArchiveError]) -> None:
    """FMI 2.0 or 3.0 with Co-Simulation, said before fmpy parses the file (its FMI 1.0 reader
    fails on missing attributes with a TypeError)."""
    try:
        with zipfile.ZipFile(path) as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
    except ET.ParseError as e:
        raise fail(f"modelDescription.xml cannot be read: not well-formed XML ({e})") from None
    version = root.get("fmiVersion")
    if version == "2.0":
        return
    name = root.get("modelName")
    if version is not None and version.startswith("3."):
        if root.find("CoSimulation") is not None:
            return
        kinds = [k for k in ("ModelExchange", "ScheduledExecution") if root.find(k) is not None]
        raise fail(
            f"{name!r} is an FMI {version} FMU without Co-Simulation "
            f"({' and '.join(kinds) or 'no interface'} only); this master runs Co-Simulation "
            "FMUs (FMI 2.0 or 3.0)"
        )
    if version == "1.0":
        raise fail(
            f"{name!r} is an FMI 1.0 FMU; FMI 1.0 is not supported (FMI 2.0 and 3.0 "
            "Co-Simulation are)"
        )
    raise fail(f"modelDescription.xml declares fmiVersion={version!r}; FMI 2.0 or 3.0 is needed")


def _validate(path: Path, version: str, fail: type[_ArchiveError]) -> None:
    """fmpy's validation of the model description; the first problem in one line."""
    try:
        read_model_description(str(path), validate=True)
    except ValidationError as e:
        problems = [" ".join(str(p).split()).rstrip(".") for p in e.problems] or ["(no details)"]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise fail(
            f"modelDescription.xml breaks an FMI {version} rule: "
            f"{problems[0].removeprefix('ERROR ')}{more}; --no-validate "
            "(MasterOptions.validate=False) runs it anyway"
        ) from None


def _check_pythonfmu_resources(path: Path, names: set[str], fail: type[_ArchiveError]) -> None:
    """pythonfmu imports the module named in resources/slavemodule.txt from resources/."""
    if PYTHONFMU_MODULE_FILE not in names:
        missing = (
            "resources/ folder"
            if not any(n.startswith("resources/") for n in names)
            else (PYTHONFMU_MODULE_FILE)
        )
        raise fail(f"pythonfmu FMU without its {missing}: the slave cannot be imported")
    with zipfile.ZipFile(path) as zf:
        module = zf.read(PYTHONFMU_MODULE_FILE).decode("utf-8", "replace").strip()
    if not module:
        raise fail(f"{PYTHONFMU_MODULE_FILE} is empty: the slave cannot be imported")
    if f"resources/{module}.py" not in names and f"resources/{module}/__init__.py" not in names:
        raise fail(
            f"pythonfmu slave module {module!r} (named in {PYTHONFMU_MODULE_FILE}) is not in "
            "resources/: the slave cannot be imported"
        )
