"""Compile the FMI 2.0 status shim and install it into pythonfmu-built FMUs.

Why the shim exists
-------------------
pythonfmu 0.7.0 ships one prebuilt wrapper library per platform
(``libpythonfmu-export.so`` / ``pythonfmu-export.dll``) that implements the FMI 2.0
C API on top of the Python slave.  That wrapper

* turns every Python exception into ``fmi2Fatal`` (the instance is dead: not even
  ``fmi2Reset`` or ``fmi2SetFMUstate`` may be called any more),
* turns ``do_step`` returning ``False`` into ``fmi2Discard``, and
* can never return ``fmi2Error``;
* moreover, when the importer instantiates with ``loggingOn=False`` it drops *every*
  log message, even those with status error, so the importer is not told why.

A bad parameter or a diverging state is a recoverable error in FMI 2.0: after
``fmi2Error`` the master may roll back with ``fmi2SetFMUstate`` or start over with
``fmi2Reset``.  Our slaves therefore never raise; they log with
``Fmi2Status.error`` and return normally.  The small C library
``fmus/shim/fmi2_status_shim.c`` sits between the importer and the pythonfmu wrapper,
notices such status-error messages, returns ``fmi2Error`` for that call, always
delivers warnings and errors to the importer's logger, and keeps the instance alive.

:func:`install_shim` rewrites a built ``.fmu`` so that the importer loads the shim as
``binaries/linux64/<modelIdentifier>.so``; the shim ``dlopen``s the original wrapper,
renamed to ``binaries/linux64/<modelIdentifier>_pythonfmu.so``, from its own directory.

Windows
-------
Only the Linux binary is shimmed; ``binaries/win64`` is left untouched.  On Windows the
unshimmed pythonfmu DLL is used, so a step that logs an error and returns ``False``
yields ``fmi2Discard`` instead of ``fmi2Error`` (and an error in
``exit_initialization_mode`` is not reported as a failure at all); masters must treat
``fmi2Discard`` from our FMUs as a failed step there.

Only the standard library is used: this runs at build time on a plain CI image.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

SHIM_SOURCE: Path = Path(__file__).resolve().parent.parent / "shim" / "fmi2_status_shim.c"
"""C source of the shim (kept next to, not inside, the Python package code)."""

CFLAGS: tuple[str, ...] = ("-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-std=c99", "-s")
"""Compiler flags: a plain position-independent C99 shared object, stripped (-s)."""

LDLIBS: tuple[str, ...] = ("-ldl",)
"""The shim needs dlopen/dlsym/dladdr (in libc since glibc 2.34, -ldl keeps older ones)."""

_LINUX_BINARIES = "binaries/linux64"
_SO_MODE = 0o100755  # regular file, rwxr-xr-x: what a shared library normally carries


def _find_compiler() -> str:
    """Return the system C compiler; the shim must match the importer's libc, not a venv's."""
    for name in ("cc", "gcc"):
        path = shutil.which(name)
        if path is not None:
            return path
    raise RuntimeError(
        "cannot compile the FMI status shim: no C compiler ('cc' or 'gcc') found on PATH"
    )


def compile_shim(out_path: Path) -> Path:
    """Compile ``fmus/shim/fmi2_status_shim.c`` into the shared library ``out_path``.

    The shim is compiled at build time rather than shipped prebuilt so that it is
    always built from the reviewed source and against the build machine's libc.

    Args:
        out_path: where to write the ``.so`` (parent directories are created).

    Returns:
        ``out_path``, for chaining into :func:`install_shim`.

    Raises:
        RuntimeError: no compiler was found or compilation failed; the message
            contains the full command and the compiler's output.
    """
    out_path = Path(out_path)
    if not SHIM_SOURCE.is_file():
        raise RuntimeError(f"FMI status shim source not found: {SHIM_SOURCE}")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    command = [
        _find_compiler(),
        *CFLAGS,
        "-o",
        str(out_path),
        str(SHIM_SOURCE),
        *LDLIBS,
    ]
    try:
        result = subprocess.run(command, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise RuntimeError(f"cannot run the C compiler {command[0]!r}: {exc}") from exc
    if result.returncode != 0:
        output = (result.stdout + result.stderr).strip()
        raise RuntimeError(
            f"compiling the FMI status shim failed (exit code {result.returncode}):\n"
            f"$ {' '.join(command)}\n{output}"
        )
    return out_path


def install_shim(fmu_path: Path, model_identifier: str, shim_so: Path) -> None:
    """Put the shim into an existing pythonfmu-built FMU, in place.

    Afterwards ``binaries/linux64/<model_identifier>.so`` is the shim and the original
    pythonfmu wrapper is ``binaries/linux64/<model_identifier>_pythonfmu.so`` -- the name
    under which the shim looks for it in its own directory.  All other members
    (``modelDescription.xml``, ``resources/``, ``binaries/win64`` ...) are copied
    unchanged.  Installing again into an already shimmed FMU only replaces the shim and
    keeps the wrapper, so the function is idempotent.

    The archive is rebuilt in a temporary file next to ``fmu_path`` and then moved over
    it, so an interrupted run never leaves a half-written FMU behind.

    Args:
        fmu_path: the ``.fmu`` produced by ``pythonfmu.FmuBuilder.build_FMU``.
        model_identifier: the CoSimulation ``modelIdentifier`` (the library's stem).
        shim_so: the library produced by :func:`compile_shim`.

    Raises:
        FileNotFoundError: ``fmu_path`` or ``shim_so`` does not exist.
        ValueError: the FMU has no ``binaries/linux64/<model_identifier>.so``.
    """
    fmu_path = Path(fmu_path)
    shim_so = Path(shim_so)
    if not fmu_path.is_file():
        raise FileNotFoundError(f"FMU not found: {fmu_path}")
    if not shim_so.is_file():
        raise FileNotFoundError(f"shim library not found: {shim_so}")

    front_name = f"{_LINUX_BINARIES}/{model_identifier}.so"
    core_name = f"{_LINUX_BINARIES}/{model_identifier}_pythonfmu.so"
    shim_bytes = shim_so.read_bytes()
    tmp_path = fmu_path.with_name(fmu_path.name + ".shim-tmp")

    try:
        with zipfile.ZipFile(fmu_path, "r") as src:
            names = src.namelist()
            if front_name not in names:
                linux = [n for n in names if n.startswith(_LINUX_BINARIES + "/")]
                raise ValueError(
                    f"{fmu_path} has no {front_name} (linux64 members: {linux or 'none'}); "
                    f"is {model_identifier!r} the modelIdentifier?"
                )
            already_shimmed = core_name in names
            with zipfile.ZipFile(tmp_path, "w", compression=zipfile.ZIP_DEFLATED) as dst:
                for info in src.infolist():
                    if info.filename in (front_name, core_name):
                        continue
                    dst.writestr(info, src.read(info), compress_type=zipfile.ZIP_DEFLATED)
                # The pythonfmu wrapper: the FMU's original front library, unless an
                # earlier install already moved it aside.
                core_bytes = stripped(src.read(core_name if already_shimmed else front_name))
                _write_library(dst, core_name, core_bytes)
                _write_library(dst, front_name, shim_bytes)
        tmp_path.replace(fmu_path)
    finally:
        tmp_path.unlink(missing_ok=True)


def stripped(library: bytes) -> bytes:
    """`library` without its symbol table and debug sections (``strip --strip-unneeded``:
    the dynamic symbols, the FMI functions, stay). pythonfmu ships its wrapper unstripped;
    stripped it is 13 kB smaller in the FMU. Unchanged where ``strip`` is missing or fails.
    """
    strip = shutil.which("strip")
    if strip is None:
        return library
    with tempfile.TemporaryDirectory(prefix="crank_strip_") as tmp:
        path = Path(tmp, "library.so")
        path.write_bytes(library)
        done = subprocess.run([strip, "--strip-unneeded", str(path)], capture_output=True)
        return path.read_bytes() if done.returncode == 0 else library


def _write_library(archive: zipfile.ZipFile, name: str, data: bytes) -> None:
    """Add a shared library with the usual rwxr-xr-x mode (honoured by unzip, not fmpy)."""
    info = zipfile.ZipInfo(name)
    info.external_attr = _SO_MODE << 16
    info.compress_type = zipfile.ZIP_DEFLATED
    archive.writestr(info, data)
