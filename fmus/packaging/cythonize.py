"""Compile the typed physics and integrator modules with Cython (build time only).

Each module with a ``.pxd`` next to it (`COMPILED`) is compiled from its unchanged ``.py`` file
in Cython's pure-Python mode: the ``.pxd`` declares the C types of classes, functions and
``math`` (C's libm), the ``.py`` stays the readable implementation that runs everywhere.
The twins go to ``<package>/_compiled/`` with a manifest of source hashes, which
``fmus.native`` checks before it loads one.

A compiled module carries its fully qualified name (Cython resolves ``cimport``s by it), so
each FMU's staged package ``crankfmu_<name>_<hash>`` is compiled on its own. Results are cached
per (name, sources, Cython, interpreter) in ``$XDG_CACHE_HOME/crank-cosim/compiled``, so only
the first build of a source version pays for the C compiler.

`unavailable` says why nothing can be compiled here (no Cython, no C compiler); the build is
then pure Python, and says so.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sysconfig
import tempfile
from concurrent.futures import ThreadPoolExecutor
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

DIRECTIVES = {"language_level": 3, "infer_types": True, "binding": False, "cpow": True}
"""infer_types: locals assigned from C doubles are C doubles (the physics has no integer
arithmetic that could overflow). cpow: ``x ** y`` is C's pow(), as in CPython for the positive
bases of the physics (Cython's default would detour through complex pow and round
differently). Division by zero still raises, % keeps Python's sign rule. With these the
twins compute bit for bit what the Python modules compute."""

CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-strict-aliasing")
"""-ffp-contract=off: no fused multiply-add, so the twins compute what Python computes."""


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


def _key(package: str, module: str, root: Path) -> str:
    import Cython

    digest = hashlib.sha256(f"{package}.{module}|{Cython.__version__}|{SUFFIX}".encode())
    digest.update(repr(sorted(DIRECTIVES.items())).encode())
    for path in _sources(root, module):
        digest.update(path.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    return digest.hexdigest()[:24]


def _to_c(package: str, module: str, root: Path, c_file: Path) -> None:
    """Cython step (not thread-safe: one at a time)."""
    from Cython.Compiler.Main import CompilationOptions
    from Cython.Compiler.Main import compile_single as cython_compile

    options = CompilationOptions(
        output_file=str(c_file), compiler_directives=DIRECTIVES, language_level=3
    )
    source = root / f"{module.replace('.', '/')}.py"
    if cython_compile(str(source), options, full_module_name=None).num_errors:
        raise RuntimeError(f"Cython failed on {package}.{module}")


def _to_binary(c_file: Path, target: Path) -> None:
    """C compiler step (a subprocess: runs in parallel)."""
    include = sysconfig.get_paths()["include"]
    tmp = target.with_suffix(".tmp")
    subprocess.run(
        [*_compiler(), *CFLAGS, f"-I{include}", str(c_file), "-o", str(tmp)],
        check=True,
        capture_output=True,
    )
    tmp.replace(target)


def compile_package(root: Path, modules: tuple[str, ...] = COMPILED) -> list[Path]:
    """Compile `modules` of the package folder `root` into ``root/_compiled`` (+ manifest).

    The package name is the folder's name. Cached twins are copied; the others are
    translated by Cython one by one and C-compiled two at a time. Raises
    CalledProcessError/RuntimeError if a module does not compile.
    """
    package = root.name
    cached = {m: _cache_dir() / f"{package}.{m}.{_key(package, m, root)}{SUFFIX}" for m in modules}
    missing = [m for m in modules if not cached[m].is_file()]
    if missing:
        _cache_dir().mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="crank_cython_") as tmp:
            c_files = {m: Path(tmp) / f"{package}.{m}.c" for m in missing}
            for m in missing:
                _to_c(package, m, root, c_files[m])
            with ThreadPoolExecutor(max_workers=2) as pool:
                list(pool.map(lambda m: _to_binary(c_files[m], cached[m]), missing))
    twins = []
    for m in modules:
        target = root / FOLDER / f"{m.replace('.', '/')}{SUFFIX}"
        target.parent.mkdir(parents=True, exist_ok=True)
        # A new file, renamed over the old: this process may have the old one mapped.
        tmp = target.with_suffix(".tmp")
        shutil.copy2(cached[m], tmp)
        tmp.replace(target)
        twins.append(target)
    manifest = {m: source_digest(root / f"{m.replace('.', '/')}.py") for m in modules}
    (root / FOLDER / MANIFEST).write_text(
        json.dumps({"python": SUFFIX, "modules": manifest}, indent=1) + "\n", encoding="utf-8"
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
