"""Build, complete and validate the five cranking FMUs (and the SSP systems of Models 1 and 2).

    python build_fmus.py [--out build] [--only Battery,Engine2] [--pure] [--fmi 2|3|both]

Writes ``build/fmus/<Name>.fmu`` for Battery, StarterMotor1, StarterMotor2, Engine1 and
Engine2 and the coupled systems ``build/Model1.ssp`` and ``build/Model2.ssp``, validates each
FMU with fmpy's validation (exit status 1 naming every problem) and writes the FMI cross-check
files (``build/crosscheck/<Name>/<Name>_{ref.csv,ref.opt,in.csv}``).

``--fmi 3`` builds the same five FMUs as FMI 3.0 Co-Simulation FMUs with pythonfmu3 (extra
``fmi3``) into ``build/fmi3/fmus/`` and their systems into ``build/fmi3/Model{1,2}.ssp``;
``--fmi both`` builds both. The default is FMI 2 only, plus FMI 3 where pythonfmu3 is
installed (CI installs it: the FMI 3 tests build their own FMUs either way).

Where Cython and a C compiler are available, the typed physics modules are also compiled:
into each FMU (next to the Python modules, which remain the fallback) and into this source
tree's ``fmus/_compiled/``, which the monolithic reference and the test cell then use, and
the master's fixed step (``orchestrator/_step.pyx``, see ``orchestrator/compiled_step.py``).
``--pure`` builds FMUs without the compiled part (and leaves the source tree alone).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from cranking.artifacts import build, write_systems
from fmus.packaging import cythonize
from fmus.packaging.build import FMI3_FOLDER, PACKAGE_ROOT, PURE_ENV, build_all, validate
from fmus.packaging.crosscheck import write_crosscheck
from fmus.spec import SPECS
from orchestrator import compiled_step
from orchestrator.console import OneLineParser, disk_full, run_command

PROG = "build_fmus.py"


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build"), help="output folder")
    parser.add_argument("--only", default="", help="comma-separated FMU names (default: all)")
    parser.add_argument(
        "--pure", action="store_true", help="FMUs without compiled physics (Python only)"
    )
    parser.add_argument(
        "--fmi",
        choices=("2", "3", "both"),
        default=None,
        help="FMI version(s) to build (default: 2, and 3 too where pythonfmu3 is installed)",
    )
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(",") if n] or list(SPECS)
    unknown = sorted(set(names) - set(SPECS))
    if unknown:
        parser.error(f"--only: unknown FMU(s) {unknown}; known: {', '.join(SPECS)}")
    fmi_versions = _versions(args.fmi)
    if fmi_versions is None:
        parser.error("--fmi 3: pythonfmu3 is not installed (pip install 'crank-cosim[fmi3]')")
    args.names, args.fmi_versions = names, fmi_versions
    return run_command(PROG, _build_into_new_or_own_folder, args, "CRANK_DEBUG")


def _build_into_new_or_own_folder(args: Any) -> int:
    """``_build``; a folder this run made is removed again when the disk fills up (an empty
    or half-built output folder would pass for a build)."""
    made = not args.out.exists()
    try:
        return _build(args)
    except OSError as e:
        if made and disk_full(e):
            shutil.rmtree(args.out, ignore_errors=True)
        raise


def _build(args: Any) -> int:
    names, fmi_versions = args.names, args.fmi_versions
    t0 = time.perf_counter()
    if not args.pure and os.environ.get(PURE_ENV) != "1" and cythonize.unavailable() is None:
        twins = cythonize.compile_package(PACKAGE_ROOT, target=cythonize.OWN)
        print(f"{twins}: {len(cythonize.COMPILED)} compiled module(s), {cythonize.OWN.abi}")
        print(f"FMUs: compiled physics for {cythonize.STABLE.abi}")
        step = cythonize.compile_extension(compiled_step.SOURCE, "orchestrator._step")
        compiled_step.MANIFEST.write_text(json.dumps(compiled_step.digests(), indent=1) + "\n")
        print(f"{step}: compiled master step")
    fmus: list[Path] = []
    if 2 in fmi_versions:
        if names == list(SPECS):
            built, systems = build(args.out, pure=args.pure or None)
            for path in systems:
                print(f"{path}: written")
        else:
            built = build_all(args.out / "fmus", names, pure=args.pure or None)
        fmus += built
    if 3 in fmi_versions:
        out3 = args.out / FMI3_FOLDER
        built = build_all(out3 / "fmus", names, pure=args.pure or None, fmi=3)
        if names == list(SPECS):
            for path in write_systems(out3, out3 / "fmus"):
                print(f"{path}: written")
        fmus += built
    failed = False
    for fmu in fmus:
        problems = validate(fmu)
        status = "ok" if not problems else f"{len(problems)} problem(s)"
        print(f"{fmu}: fmpy validation {status}")
        for problem in problems:
            print(f"  - {problem}")
        failed |= bool(problems)
    for fmu in fmus:
        if fmu.parent.parent.name == FMI3_FOLDER:
            continue  # the cross-check files are those of the FMI 2 builds
        files = write_crosscheck(fmu, args.out / "crosscheck")
        print(f"{fmu.stem}: cross-check files {', '.join(str(f) for f in files)}")
    print(f"built {len(fmus)} FMU(s) in {time.perf_counter() - t0:.1f} s")
    return 1 if failed else 0


def _versions(fmi: str | None) -> tuple[int, ...] | None:
    """The FMI versions to build (None: FMI 3 asked for, pythonfmu3 missing)."""
    try:
        has_fmi3 = importlib.util.find_spec("pythonfmu3") is not None
    except ValueError:  # set to None in sys.modules: deliberately hidden
        has_fmi3 = False
    if fmi is None:
        return (2, 3) if has_fmi3 else (2,)
    wanted = (2, 3) if fmi == "both" else (int(fmi),)
    return None if 3 in wanted and not has_fmi3 else wanted


if __name__ == "__main__":
    sys.exit(main())
