"""The master's cost per step on FMI 3.0 builds against the FMI 2.0 builds (issue 23, item 2).

    .venv/bin/python benchmarks/fmi3_master.py [--fmus ../shared/fmi-test-fmus] [--reps 5]
        [--stop 5] [--out out/benchmarks]

The same systems of Modelica Reference-FMUs (third-party, tests/third_party.py) once with
their FMI 2 builds and once with their FMI 3 builds, h = 1 ms, the Python step for both (the
compiled step drives FMI 2 only, so it is switched off for the FMI 2 runs too, to compare the
adapters): VanDerPol alone (two Float64 outputs) and Dahlquist -> Feedthrough (every output
recorded: 4 kinds in FMI 2, 14 FMI types in FMI 3, one fmi3Get call per type). Runs are
interleaved (`benchlib.interleaved`); the result is the median wall time per step and the
FMI 3 / FMI 2 ratio. The numbers of both builds are also compared (they must be equal).
Writes ``fmi3_master.json`` into --out and prints a table.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from benchlib import (
    DEFAULT_OUT,
    REPO,
    interleaved,
    load_note,
    log,
    machine_info,
    median,
    ratio,
    table,
    write_json,
)

from orchestrator import Component, Connection, Master, MasterOptions, System

SYSTEMS = {
    "VanDerPol": ([("V", "VanDerPol")], []),
    "Dahlquist -> Feedthrough": (
        [("D", "Dahlquist"), ("F", "Feedthrough")],
        [("D", "x", "F", "Float64_continuous_input")],
    ),
}


def system(fmus: Path, name: str, version: int) -> System:
    components, connections = SYSTEMS[name]
    return System(
        name,
        [Component(c, fmus / f"fmi{version}" / f"{m}.fmu") for c, m in components],
        [Connection(*c) for c in connections],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = os.environ.get("CRANK_FMI_TEST_FMUS") or REPO.parent / "shared" / "fmi-test-fmus"
    parser.add_argument("--fmus", type=Path, default=Path(default))
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--stop", type=float, default=5.0)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    options = MasterOptions(step=1e-3, compiled_step=False)
    steps = round(args.stop / options.step)
    rows, report = [], {"machine": machine_info(), "steps": steps, "systems": {}}
    for name in SYSTEMS:
        results = {}

        def run(version: int, name: str = name, results: dict = results) -> float:
            with Master(system(args.fmus, name, version), options) as master:
                start = time.perf_counter()
                results[version] = master.run(args.stop)
                return (time.perf_counter() - start) / steps

        times = interleaved({"fmi2": lambda: run(2), "fmi3": lambda: run(3)}, args.reps, name)
        two, three = median(times["fmi2"]), median(times["fmi3"])
        equal = all(
            np.array_equal(results[2][n], results[3][n]) for n in results[2].names
        ) and np.array_equal(results[2].time, results[3].time)
        report["systems"][name] = {"fmi2_s": times["fmi2"], "fmi3_s": times["fmi3"],
                                   "equal": equal}  # fmt: skip
        rows.append((name, two * 1e6, three * 1e6, ratio(three, two), equal))
        log(f"{name}: FMI 2 {two * 1e6:.1f} us, FMI 3 {three * 1e6:.1f} us per step")
    write_json(args.out / "fmi3_master.json", report)
    headers = ("system", "FMI 2 [us/step]", "FMI 3 [us/step]", "FMI 3 / FMI 2", "equal")
    print(table(headers, rows, ".3g"))
    print(load_note(report["machine"]))


if __name__ == "__main__":
    main()
