"""Compiled twins of the physics and integrator modules: used where they fit, else the Python.

The Python modules are the one implementation. Where a C compiler and Cython were present at
build time, ``fmus.packaging.cythonize`` also compiled some of them (typed by the ``.pxd``
file next to each) into ``<package>/_compiled/``, with a manifest holding the SHA-256 of
every source it compiled. `install` puts a finder in front of Python's import system that
loads ``<package>.physics.engine`` from its compiled twin only if

* a twins file exists that *this* interpreter loads: ``twins<ABI tag>.so``, one file holding
  every compiled module of the package, for this interpreter's own ABI
  (``twins.cpython-311-x86_64-linux-gnu.so``: the source tree's) or CPython's stable ABI
  (``twins.abi3.so``: an FMU's, for every CPython >= 3.10); a Python that loads neither (3.9,
  or a file removed or renamed) finds none;
* the source is still the one compiled (an edited or mutated ``.py`` is never shadowed);
* it loads (an ImportError from the twin is caught).

Otherwise the import goes on to the ``.py`` file, and `fallbacks` says why, so that an FMU can
say so once in its log. Standard library only: this module is copied into every FMU.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

FOLDER = "_compiled"
MANIFEST = "manifest.json"
SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]
"""The extension-module suffix of this interpreter (ABI tag included)."""
STABLE_SUFFIX = ".abi3.so"
"""The suffix of an extension module for CPython's stable ABI (every CPython >= its version)."""
TWINS = "twins"
"""All compiled modules of a package are in one extension file, ``twins<suffix>`` (each module
has its own ``PyInit_<name>`` in it): one file instead of one per module saves each module's
copy of the linking overhead."""

_FINDERS: dict[str, _Finder] = {}


def source_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class _Loaded(importlib.abc.Loader):
    """Hands the import system a module that `_Finder` has already loaded successfully."""

    def __init__(self, module: ModuleType) -> None:
        self.module = module

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return self.module

    def exec_module(self, module: ModuleType) -> None:
        """Already executed by the extension loader."""


class _Finder(importlib.abc.MetaPathFinder):
    def __init__(self, package: str, root: Path, manifest: dict[str, str]) -> None:
        self.package = package
        self.root = root
        self.manifest = manifest  # dotted module name below the package -> source SHA-256
        self.loaded: dict[str, Path] = {}
        self.fallbacks: dict[str, str] = {}

    def _twins(self) -> list[Path]:
        """The files that may hold this interpreter's twins: its own ABI's, the stable ABI's."""
        return [self.root / FOLDER / f"{TWINS}{suffix}" for suffix in (SUFFIX, STABLE_SUFFIX)]

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        package, _, name = fullname.partition(".")
        if package != self.package or name not in self.manifest:
            return None
        relative = name.replace(".", "/")
        twin = next((t for t in self._twins() if t.is_file()), None)
        source = self.root / f"{relative}.py"
        if twin is None:
            self.fallbacks[name] = f"no {' or '.join(t.name for t in self._twins())}"
            return None
        if not source.is_file() or source_digest(source) != self.manifest[name]:
            self.fallbacks[name] = f"{source.name} changed since it was compiled"
            return None
        spec = importlib.util.spec_from_file_location(fullname, twin)
        try:
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except ImportError as e:
            self.fallbacks[name] = f"{twin.name} does not load ({e})"
            return None
        self.loaded[name] = twin
        return importlib.util.spec_from_loader(fullname, _Loaded(module), origin=str(twin))


def install(package: str, root: Path) -> None:
    """Use the compiled twins of `package` (folder `root`) if it has any; idempotent."""
    if package in _FINDERS:
        return
    manifest_path = root / FOLDER / MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))["modules"]
    except (OSError, ValueError, KeyError):
        return  # a pure build (or a broken manifest): the Python modules, nothing to say
    finder = _FINDERS[package] = _Finder(package, root, manifest)
    sys.meta_path.insert(0, finder)


def compiled(package: str) -> dict[str, Path]:
    """Modules of `package` loaded from compiled twins so far -> their files."""
    finder = _FINDERS.get(package)
    return dict(finder.loaded) if finder else {}


def fallbacks(package: str) -> dict[str, str]:
    """Modules of `package` that have a compiled twin but run as Python -> the reason."""
    finder = _FINDERS.get(package)
    return dict(finder.fallbacks) if finder else {}


_PYTHON: dict[str, ModuleType] = {}


def python_module(module: ModuleType) -> ModuleType:
    """`module` if it runs as Python, else its Python source loaded beside the compiled twin.

    For what needs the source (``inspect``: the FMU documentation); the copy is not put in
    ``sys.modules``, so everything else keeps using the twin.
    """
    package, _, name = module.__name__.partition(".")
    finder = _FINDERS.get(package)
    if finder is None or name not in finder.loaded:
        return module
    if module.__name__ not in _PYTHON:
        source = finder.root / f"{name.replace('.', '/')}.py"
        spec = importlib.util.spec_from_file_location(module.__name__, source)
        copy = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(copy)
        _PYTHON[module.__name__] = copy
    return _PYTHON[module.__name__]
