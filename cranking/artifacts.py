"""Where the built FMUs and SSP systems live, and how to (re)build them.

``python build_fmus.py`` writes ``build/fmus/*.fmu`` and ``build/Model{1,2}.ssp``.  Commands
that need them take ``--ssp`` or look in ``build/`` and, failing that, build once into a
per-user cache keyed by the hash of the FMU sources, so an installed ``crank`` works from any
folder and never runs FMUs built from other sources than its own.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from fmus.packaging.build import build_all, source_hash
from fmus.parameters import physical_defaults
from orchestrator import Component, Connection, System, write_ssp

from .systems import SYSTEMS


def write_systems(out_dir: Path, fmu_dir: Path) -> list[Path]:
    """Write ``Model1.ssp`` and ``Model2.ssp`` (SSP 1.0) from FMUs in ``fmu_dir``.

    Each component carries the complete physical default parameter set as parameter values, so
    another tool that reads the SSP gets the same system as the ``crank`` commands.
    """
    defaults = physical_defaults()
    paths = []
    for n, s in SYSTEMS.items():
        system = System(
            name=f"Model{n}",
            components=[
                Component(name, fmu_dir / f"{name}.fmu", dict(defaults[name]))
                for name in s.components
            ],
            connections=[Connection(*c) for c in s.connections],
        )
        paths.append(write_ssp(out_dir / f"Model{n}.ssp", system))
    return paths


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "crank-cosim"


def ssp_path(model: int, ssp: Path | None = None, build_dir: Path = Path("build")) -> Path:
    """The SSP file of ``model``: the given one, ``build/``'s if current, else a cached build."""
    if ssp is not None:
        if not ssp.is_file():
            raise FileNotFoundError(f"--ssp {ssp}: no such file")
        return ssp
    local = build_dir / f"Model{model}.ssp"
    stamp = build_dir / "fmus" / "SOURCES"
    if local.is_file() and stamp.is_file() and stamp.read_text().strip() == source_hash():
        return local
    cached = cache_root() / source_hash()
    target = cached / f"Model{model}.ssp"
    if not target.is_file():
        _build_once(cached)
    return target


def fmu_path(name: str, build_dir: Path = Path("build")) -> Path:
    """The built FMU ``name`` (e.g. "Battery") next to the SSP files ``ssp_path`` finds."""
    return ssp_path(2, build_dir=build_dir).parent / "fmus" / f"{name}.fmu"


def _build_once(cached: Path) -> None:
    """Build into ``cached`` exactly once, also when several processes (campaign workers) ask
    at the same time: under a file lock, into a scratch folder renamed into place, so no
    process ever reads a half-written FMU."""
    import fcntl

    cached.parent.mkdir(parents=True, exist_ok=True)
    with open(cached.parent / f".{cached.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (cached / "Model2.ssp").is_file() and (cached / "Model1.ssp").is_file():
            return  # another process built it while this one waited
        scratch = Path(tempfile.mkdtemp(prefix=f".{cached.name}.", dir=cached.parent))
        try:
            build_in_fresh_interpreter(scratch)
            shutil.rmtree(cached, ignore_errors=True)  # an incomplete earlier attempt
            scratch.rename(cached)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def build_in_fresh_interpreter(out_dir: Path) -> None:
    """`build` in a child Python.  A process that has run FMUs is no place to build them:
    each FMU puts its copy of pythonfmu's runtime (without pythonfmu's binaries) on
    ``sys.path`` and its package (named by the source hash, so the same name a new build
    stages) in ``sys.modules``; a build there wrote FMUs without ``binaries/linux64`` or
    found no slave class.  A fresh interpreter imports the installed pythonfmu."""
    import subprocess
    import sys

    code = "import sys, pathlib, cranking.artifacts as a; a.build(pathlib.Path(sys.argv[1]))"
    done = subprocess.run(
        [sys.executable, "-c", code, str(out_dir)], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        lines = (done.stderr or done.stdout).strip().splitlines() or ["(no output)"]
        raise RuntimeError(f"building the FMUs into {out_dir} failed: {lines[-1]}")


def build(out_dir: Path, pure: bool | None = None) -> tuple[list[Path], list[Path]]:
    """Build the five FMUs into ``out_dir/fmus`` and both SSP files into ``out_dir``.

    `pure`: FMUs without compiled physics (see ``fmus.packaging.build.build_all``).
    """
    fmus = build_all(out_dir / "fmus", pure=pure)
    (out_dir / "fmus" / "SOURCES").write_text(source_hash() + "\n")
    return fmus, write_systems(out_dir, out_dir / "fmus")
