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

**Every CPython >= 3.10, one file.** The twins of an FMU are compiled for CPython's stable
ABI (the limited API of 3.10, ``Py_LIMITED_API``; Cython's C file selects it with ``#if``): one
``twins.abi3.so`` (`STABLE`) that every CPython from 3.10 on loads, so the FMU needs no twin per
version. Measured side by side (benchmarks/README.md, ``fmu_pythons.py``), Engine2 steps
1.16-1.26x slower with it than with a twin compiled for each version (the limited API has no
vectorcall before 3.12, no inline list/float access), and 3.10/3.12/3.13 stay within
1.08-1.28x of 3.11; the FMI 3.0 engines are 0.41 MB instead of 0.62 MB with four per-version
twins. The source tree's own twins (``fmus/_compiled``, for the monolithic reference and the
test cell in the building interpreter) are compiled for the building interpreter's ABI (`OWN`),
at full speed.

`unavailable` says why nothing can be compiled here (no Cython, no C compiler); the build is
then pure Python, and says so.
"""

from __future__ import annotations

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

from ..native import FOLDER, MANIFEST, STABLE_SUFFIX, SUFFIX, TWINS, source_digest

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
battery's consistency checks, which they never call). Leaving the others out keeps an FMU
small."""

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
)
"""-ffp-contract=off: no fused multiply-add, so the twins compute what Python computes. -s
(`LDFLAGS`) and no unwind tables (C code, nothing unwinds through it): 17 % smaller (measured
when each FMU carried a twin per CPython version, as are the figures below); -fno-plt (calls
into libpython through the GOT, no PLT stubs) another 2 %, no alignment padding 3 %. The
CYTHON_* switches drop Cython's fast paths for Python ints, str internals and cached global
lookups, which the per-step code does not take (its arithmetic is on C doubles, the names it
uses are C-level): 4 %. With the docstrings left out (`_to_c`: the .py next to each twin has
them) and readonly attributes, the twins of an engine FMU are 11 kB per CPython version smaller,
at the same speed (benchmarks/README.md, `fmu_pythons.py`). -O2, not -O3: -O3 made Engine2.fmu
0.623 MB and sped up 3.11 (5 %) more than 3.12/3.13 (2 %, -1 %); -Os was 13 % slower on every
version. -ffunction-sections -fdata-sections -Wl,--gc-sections, and gold's identical-code
folding on top, took 0.0-0.7 kB off 63-69 kB per version: not used."""

LDFLAGS = ("-shared", "-s")
"""Linking a package's object files into its one twins file per ABI (``fmus.native.TWINS``):
stripped (-s). One file for the modules of an FMU instead of one each: 12 kB deflated less
per file for an engine FMU (three modules), the same machine code."""


@dataclass(frozen=True)
class Target:
    """An ABI to compile for: its extension suffix, the C defines that select it, its name."""

    suffix: str
    defines: tuple[str, ...]
    abi: str


OWN = Target(SUFFIX, (), "CPython {}.{}".format(*sys.version_info[:2]))
"""The building interpreter's own ABI (the source tree's twins)."""

STABLE = Target(STABLE_SUFFIX, ("-DPy_LIMITED_API=0x030A0000",), "CPython >= 3.10 (stable ABI)")
"""CPython's stable ABI of 3.10: one file for every CPython >= 3.10 (the FMUs' twins)."""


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


def _key(package: str, modules: tuple[str, ...], root: Path, target: Target) -> str:
    """Cache key of the twins file of `modules` of `package` for `target`."""
    import Cython

    head = f"{package}|{','.join(modules)}|{Cython.__version__}|{target.suffix}|{target.defines}"
    digest = hashlib.sha256(f"{head}|{sys.version_info[:2]}".encode())
    digest.update(repr(sorted(DIRECTIVES.items())).encode() + b"|docstrings=False")
    for path in sorted({p for module in modules for p in _sources(root, module)}):
        digest.update(path.read_bytes())
    digest.update(" ".join((*CFLAGS, *LDFLAGS)).encode())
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


def _include() -> str:
    """The building interpreter's Python headers (the stable ABI's are the same headers)."""
    return sysconfig.get_paths()["include"]


def _to_binary(sources: list[Path], target: Path) -> None:
    """C compiler step, `sources` (C or object files) into the extension file `target` (a
    subprocess: runs in parallel).  The compiler writes a file of this call's own next to
    `target`: the cache is shared by every checkout of the user, and two builds at once
    (two worktrees) writing one ``.tmp`` name made the second's rename fail (FileNotFoundError:
    the first had moved it)."""
    with tempfile.NamedTemporaryFile(dir=target.parent, suffix=".tmp", delete=False) as f:
        tmp = Path(f.name)
    try:
        subprocess.run(
            [*_compiler(), *CFLAGS, *LDFLAGS, f"-I{_include()}", *map(str, sources), "-o",
             str(tmp)],
            check=True,
            capture_output=True,
        )  # fmt: skip
        tmp.replace(target)
    finally:
        tmp.unlink(missing_ok=True)


def _to_object(c_file: Path, target: Path, defines: tuple[str, ...]) -> None:
    """C compiler step without linking (a subprocess: runs in parallel)."""
    subprocess.run(
        [*_compiler(), *CFLAGS, *defines, "-c", f"-I{_include()}", str(c_file), "-o", str(target)],
        check=True,
        capture_output=True,
    )


def compile_package(
    root: Path, modules: tuple[str, ...] = COMPILED, target: Target = STABLE
) -> Path:
    """Compile `modules` of the package folder `root` into one twins file for `target`,
    ``root/_compiled/twins<suffix>`` (``fmus.native.TWINS``), with the manifest; return it.

    The package name is the folder's name. A cached file is copied; otherwise each module is
    translated by Cython, C-compiled (two at a time) and the objects linked into one file.
    Raises CalledProcessError/RuntimeError if a module does not compile.
    """
    package = root.name
    cached = (
        _cache_dir() / f"{package}.{TWINS}.{_key(package, modules, root, target)}{target.suffix}"
    )
    if not cached.is_file():
        _cache_dir().mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="crank_cython_") as tmp:
            c_files = [Path(tmp) / f"{package}.{m}.c" for m in modules]
            for m, c_file in zip(modules, c_files, strict=True):
                _to_c(package, m, root, c_file)
            objects = [c.with_suffix(".o") for c in c_files]
            with ThreadPoolExecutor(max_workers=2) as pool:
                list(pool.map(lambda c, o: _to_object(c, o, target.defines), c_files, objects))
            _to_binary(objects, cached)
    folder = root / FOLDER
    # A new folder: no stale twins of another layout, and a process that has the old file
    # mapped keeps it (it is unlinked, not overwritten).
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    twins = folder / f"{TWINS}{target.suffix}"
    shutil.copy2(cached, twins)
    manifest = {m: source_digest(root / f"{m.replace('.', '/')}.py") for m in modules}
    (folder / MANIFEST).write_text(
        json.dumps({"abi": target.abi, "modules": manifest}, indent=1) + "\n", encoding="utf-8"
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
    digest.update(" ".join((*CFLAGS, *LDFLAGS)).encode())
    cached = _cache_dir() / f"{full_name}.{digest.hexdigest()[:24]}{SUFFIX}"
    if not cached.is_file():
        _cache_dir().mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="crank_cython_") as tmp:
            c_file = Path(tmp) / f"{full_name}.c"
            options = CompilationOptions(output_file=str(c_file), language_level=3)
            if cython_compile(str(source), options, full_module_name=full_name).num_errors:
                raise RuntimeError(f"Cython failed on {full_name}")
            _to_binary([c_file], cached)
    target = source.with_name(f"{source.stem}{SUFFIX}")
    tmp = target.with_suffix(".tmp")
    shutil.copy2(cached, tmp)
    tmp.replace(target)
    return target


def remove(root: Path) -> None:
    """Delete the compiled twins of the package folder `root` (a pure build)."""
    shutil.rmtree(root / FOLDER, ignore_errors=True)
