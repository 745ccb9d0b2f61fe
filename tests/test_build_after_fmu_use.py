"""A build in a process that has already run FMUs writes complete FMUs (binaries included).

Each FMU carries pythonfmu's runtime under ``resources/`` without pythonfmu's binaries; once
such an FMU is instantiated, ``import pythonfmu`` may find that copy.  An on-demand build in
the same process (``cranking.artifacts``: an installed ``crank`` run outside the repository, or
the estimation and then the test fixtures) then wrote FMUs without ``binaries/linux64``
(``cranking.artifacts.build_in_fresh_interpreter`` now builds in a child process).
The scenario runs in a fresh interpreter, so that pythonfmu is not imported beforehand.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import sys
from pathlib import Path
from orchestrator import Master, MasterOptions, read_ssp
from cranking import artifacts
with Master(read_ssp(sys.argv[1]), MasterOptions(step=1e-3)) as m:
    m.run(0.005)
    ssp = artifacts.ssp_path(2, build_dir=Path(sys.argv[2]) / "no-build")
print(ssp)
"""


def test_on_demand_build_after_running_fmus_has_binaries(tmp_path: Path) -> None:
    ssp = ROOT / "build" / "Model2.ssp"
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(ssp), str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    built = Path(done.stdout.strip().splitlines()[-1]).parent / "fmus"
    for name in ("Battery", "StarterMotor2", "Engine2"):
        members = zipfile.ZipFile(built / f"{name}.fmu").namelist()
        assert f"binaries/linux64/{name}.so" in members, (name, sorted(members)[:8])
