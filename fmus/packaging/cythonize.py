"""Compile the typed physics and integrator modules with Cython (build time only).

Each module with a ``.pxd`` next to it (`COMPILED`) is compiled from its unchanged ``.py`` file
in Cython's pure-Python mode: the ``.pxd`` declares the C types of classes, functions and
``math`` (C's libm), the ``.py`` stays the readable implementation that runs everywhere.
The twins go to ``<package>/_compiled/`` with a manifest of source hashes, which
``fmus.native`` checks before it loads one.

A compiled module carries its fully qualified name (Cython resolves ``cimport``s by it), so
each FMU's staged package ``crankfmu_<name>_<hash>`` is compiled on its own, and only the
modules its slave computes with (`MODULES_OF`). Results are cached per (name, sources,
Cython, interpreter) in ``$XDG_CACHE_HOME/crank-cosim/compiled``, so only the first build of
a source version pays for the C compiler.

**Every CPython of the build machine.** Cython's C file is one for all CPython versions (it
selects the API of each with ``#if PY_VERSION_HEX``); only the C compiler needs the headers of
the version it compiles for. So each module is translated once, by the building interpreter,
and compiled once per interpreter that `targets` finds (the building one, ``python3.1N`` on
``PATH``, pyenv's ``~/.pyenv/versions/3.1N*``, or the list in ``$CRANK_FMU_PYTHONS``; 3.10 or
newer, with their ``Python.h``): no Cython and no build environment in the others. A
stable-ABI (limited API) twin would be one file for all, but measured it runs Engine2 1.24x
slower on 3.11 and 1.5x slower on 3.12/3.13 than these per-version twins
(benchmarks/README.md, ``fmu_pythons.py``).

`unavailable` says why nothing can be compiled here (no Cython, no C compiler); the build is
then pure Python, and says so.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ..native import FOLDER, MANIFEST, SUFFIX, source_digest

COMPILED = (
    "physics.geometry",
    "physics.engine",
    "physics.battery",
    "physics.starter",
    "integrator",
)
"""Modules (below the package) that have a ``.pxd`` and are compiled, in cimport order."""

MODULES_OF = {
    "Battery": ("physics.battery", "integrator"),
    "StarterMotor1": ("physics.starter", "integrator"),
    "StarterMotor2": ("physics.starter", "integrator"),
    "Engine1": ("physics.geometry", "physics.engine", "integrator"),
    "Engine2": ("physics.geometry", "physics.engine", "integrator"),
}
"""The compiled modules each FMU ships: those its slave computes with (a module not listed runs
as Python, without a fallback note: the Engine FMUs import ``physics.battery`` only for the
battery's consistency checks, which they never call). Leaving the others out keeps an FMU with
twins for four CPython versions small."""

PYTHONS_ENV = "CRANK_FMU_PYTHONS"
"""Environment variable: interpreters (os.pathsep-separated) to compile the twins for, besides
the building one, instead of those found on PATH and under pyenv."""

DIRECTIVES = {
    "language_level": 3,
    "infer_types": True,
    "binding": False,
    "cpow": True,
    "auto_pickle": False,
    "optimize.unpack_method_calls": False,
}
"""infer_types: locals assigned from C doubles are C doubles (the physics has no integer
arithmetic that could overflow). cpow: ``x ** y`` is C's pow(), as in CPython for the positive
bases of the physics (Cython's default would detour through complex pow and round
differently). Division by zero still raises, % keeps Python's sign rule. With these the
twins compute bit for bit what the Python modules compute. auto_pickle off: nothing pickles
the physics' classes (FMU states are the slaves' registered variables), and the generated
pickling code was 18 % of the engine and geometry twins. unpack_method_calls off: no inline
fast path at each Python method call (the physics makes none per step), 1 kB per twin."""

CFLAGS = (
    "-O2",
    "-fPIC",
    "-shared",
    "-ffp-contract=off",
    "-fno-strict-aliasing",
    "-fno-asynchronous-unwind-tables",
    "-fno-plt",
    "-fno-align-functions",
    "-fno-align-jumps",
    "-fno-align-loops",
    "-fno-align-labels",
    "-DCYTHON_USE_PYLONG_INTERNALS=0",
    "-DCYTHON_USE_UNICODE_INTERNALS=0",
    "-DCYTHON_USE_DICT_VERSIONS=0",
    "-s",
)
"""-ffp-contract=off: no fused multiply-add, so the twins compute what Python computes.
-s and no unwind tables (C code, nothing unwinds through it): 17 % smaller, which matters as
each FMU carries a twin per CPython version; -fno-plt (calls into libpython through the GOT,
no PLT stubs) another 2 %, no alignment padding 3 %. The CYTHON_* switches drop Cython's
fast paths for Python ints, str internals and cached global lookups, which the per-step code
does not take (its arithmetic is on C doubles, the names it uses are C-level): 4 %. With the
docstrings left out (`_to_c`: the .py next to each twin has them) and readonly attributes,
the twins of an engine FMU are 11 kB per CPython version smaller, at the same speed
(benchmarks/README.md, `fmu_pythons.py`). -O2, not -O3: -O3 made Engine2.fmu 0.623 MB and
sped up 3.11 (5 %) more than 3.12/3.13 (2 %, -1 %); -Os was 13 % slower on every version."""


@dataclass(frozen=True)
class Target:
    """A CPython to compile for: its extension suffix (ABI tag) and header folder."""

    suffix: str
    include: str
    version: str


def _describe(python: str) -> Target | None:
    """The Target of interpreter `python`, or None if it is no CPython >= 3.10 with headers."""
    code = (
        "import sys, sysconfig; print(sys.implementation.name, '%d.%d' % sys.version_info[:2], "
        "sysconfig.get_config_var('EXT_SUFFIX'), sysconfig.get_paths()['include'], sep='|')"
    )
    try:
        done = subprocess.run(
            [python, "-c", code], capture_output=True, text=True, timeout=30, check=True
        )
        name, version, suffix, include = done.stdout.strip().split("|")
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    major, minor = map(int, version.split("."))
    if name != "cpython" or (major, minor) < (3, 10) or not Path(include, "Python.h").is_file():
        return None
    return Target(suffix, include, version)


def _candidates() -> list[str]:
    given = os.environ.get(PYTHONS_ENV)
    if given is not None:
        return [p for p in given.split(os.pathsep) if p]
    found = [shutil.which(f"python3.{minor}") for minor in range(10, 20)]
    pyenv = Path(os.environ.get("PYENV_ROOT") or Path.home() / ".pyenv") / "versions"
    found += [str(p / "bin" / "python") for p in sorted(pyenv.glob("3.[1-9][0-9]*"))]
    return [p for p in found if p]


@functools.cache
def targets() -> tuple[Target, ...]:
    """The building interpreter first, then one per other CPython version found."""
    own = Target(SUFFIX, sysconfig.get_paths()["include"], "{}.{}".format(*sys.version_info[:2]))
    chosen = {own.suffix: own}
    for python in _candidates():
        target = _describe(python)
        if target is not None and target.suffix not in chosen:
            chosen[target.suffix] = target
    return tuple(chosen.values())


def unavailable() -> str | None:
    """Why this machine cannot compile the twins, or None if it can."""
    try:
        import Cython  # noqa: F401  (build-time dependency, extra "build")
    except ImportError:
        return "Cython is not installed (pip install 'crank-cosim[build]')"
    if shutil.which(_compiler()[0]) is None:
        return f"no C compiler ({_compiler()[0]})"
    return None


def _compiler() -> list[str]:
    return (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "crank-cosim" / "compiled"


def _sources(root: Path, module: str) -> list[Path]:
    """The files a module's compiled twin depends on: its .py and every .pxd of the package."""
    relative = module.replace(".", "/")
    return [root / f"{relative}.py", *sorted(root.rglob("*.pxd"))]


def _key(package: str, module: str, root: Path, suffix: str = SUFFIX) -> str:
    import Cython

    digest = hashlib.sha256(f"{package}.{module}|{Cython.__version__}|{suffix}".encode())
    digest.update(repr(sorted(DIRECTIVES.items())).encode() + b"|docstrings=False")
    for path in _sources(root, module):
        digest.update(path.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    return digest.hexdigest()[:24]


def _to_c(package: str, module: str, root: Path, c_file: Path) -> None:
    """Cython step (not thread-safe: one at a time)."""
    from Cython.Compiler import Options
    from Cython.Compiler.Main import CompilationOptions
    from Cython.Compiler.Main import compile_single as cython_compile

    options = CompilationOptions(
        output_file=str(c_file), compiler_directives=DIRECTIVES, language_level=3
    )
    source = root / f"{module.replace('.', '/')}.py"
    keep, Options.docstrings = Options.docstrings, False  # the .py beside the twin has them
    try:
        failed = cython_compile(str(source), options, full_module_name=None).num_errors
    finally:
        Options.docstrings = keep
    if failed:
        raise RuntimeError(f"Cython failed on {package}.{module}")


def _to_binary(c_file: Path, target: Path, include: str | None = None) -> None:
    """C compiler step (a subprocess: runs in parallel); `include`: the Python headers (by
    default the building interpreter's)."""
    include = include or sysconfig.get_paths()["include"]
    tmp = target.with_suffix(".tmp")
    subprocess.run(
        [*_compiler(), *CFLAGS, f"-I{include}", str(c_file), "-o", str(tmp)],
        check=True,
        capture_output=True,
    )
    tmp.replace(target)


def compile_package(
    root: Path, modules: tuple[str, ...] = COMPILED, every_python: bool = True
) -> list[Path]:
    """Compile `modules` of the package folder `root` into ``root/_compiled`` (+ manifest),
    for every interpreter of `targets` (only the building one unless `every_python`).

    The package name is the folder's name. Cached twins are copied; the others are
    translated by Cython one by one (once for all interpreters) and C-compiled two at a
    time. Raises CalledProcessError/RuntimeError if a module does not compile.
    """
    package = root.name
    pythons = targets() if every_python else targets()[:1]
    wanted = [(m, t) for m in modules for t in pythons]
    cached = {
        (m, t): _cache_dir() / f"{package}.{m}.{_key(package, m, root, t.suffix)}{t.suffix}"
        for m, t in wanted
    }
    missing = [(m, t) for m, t in wanted if not cached[m, t].is_file()]
    if missing:
        _cache_dir().mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="crank_cython_") as tmp:
            c_files = {m: Path(tmp) / f"{package}.{m}.c" for m, _ in missing}
            for m, c_file in c_files.items():
                _to_c(package, m, root, c_file)
            with ThreadPoolExecutor(max_workers=2) as pool:
                list(
                    pool.map(
                        lambda mt: _to_binary(c_files[mt[0]], cached[mt], mt[1].include), missing
                    )
                )
    twins = []
    for m, t in wanted:
        target = root / FOLDER / f"{m.replace('.', '/')}{t.suffix}"
        target.parent.mkdir(parents=True, exist_ok=True)
        # A new file, renamed over the old: this process may have the old one mapped.
        tmp = target.with_suffix(".tmp")
        shutil.copy2(cached[m, t], tmp)
        tmp.replace(target)
        twins.append(target)
    manifest = {m: source_digest(root / f"{m.replace('.', '/')}.py") for m in modules}
    versions = {t.version: t.suffix for t in pythons}
    (root / FOLDER / MANIFEST).write_text(
        json.dumps({"pythons": versions, "modules": manifest}, indent=1) + "\n", encoding="utf-8"
    )
    return twins


def compile_extension(source: Path, full_name: str) -> Path:
    """Compile one Cython module (a ``.pyx`` such as the master's step) next to its source.

    `full_name` is its dotted import name; the result, ``<stem><SUFFIX>`` beside `source`, is
    cached like the twins. Raises CalledProcessError/RuntimeError if it does not compile.
    """
    import Cython
    from Cython.Compiler.Main import CompilationOptions
    from Cython.Compiler.Main import compile_single as cython_compile

    digest = hashlib.sha256(f"{full_name}|{Cython.__version__}|{SUFFIX}".encode())
    digest.update(source.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    cached = _cache_dir() / f"{full_name}.{digest.hexdigest()[:24]}{SUFFIX}"
    if not cached.is_file():
        _cache_dir().mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="crank_cython_") as tmp:
            c_file = Path(tmp) / f"{full_name}.c"
            options = CompilationOptions(output_file=str(c_file), language_level=3)
            if cython_compile(str(source), options, full_module_name=full_name).num_errors:
                raise RuntimeError(f"Cython failed on {full_name}")
            _to_binary(c_file, cached)
    target = source.with_name(f"{source.stem}{SUFFIX}")
    tmp = target.with_suffix(".tmp")
    shutil.copy2(cached, tmp)
    tmp.replace(target)
    return target


def remove(root: Path) -> None:
    """Delete the compiled twins of the package folder `root` (a pure build)."""
    shutil.rmtree(root / FOLDER, ignore_errors=True)
