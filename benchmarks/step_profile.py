"""Where one communication step goes (issue 10): master, FMI bridge, FMU Python + physics.

    .venv/bin/python benchmarks/step_profile.py [--quick] [--out out/benchmarks] [--reps N]

Models 1 and 2 at -20 degC, SOC 0.9, 3 s at h = 1 ms, the master's defaults (Gauss-Seidel,
Newton loop solver), on the compiled FMUs of ``build/`` and on a ``--pure`` build of the same
sources, each with the compiled master step (``orchestrator/_step.pyx``) and with the Python
step (``MasterOptions(compiled_step=False)``), interleaved in one process. For each run:

* **CPU µs/step**: ``time.process_time`` of ``Master.run`` per communication step (CPU time, so
  that other work on a shared machine inflates it far less than the wall time);
* **FMI calls/step** and the wall time inside them per FMU (``summary["fmus"]``); the rest of the
  wall time is the master's own work (*master share*). Both master steps time every FMI call
  on the same clock (CLOCK_MONOTONIC: ``perf_counter`` in Python, ``clock_gettime`` in the
  compiled step) around the call through the FMU's function pointer, so the share means the
  same for both: wall time outside FMI calls;
* **bridge**: the cost of one FMI call that does no work, measured after the run on each FMU
  as an ``fmi2GetReal`` of its outputs through the raw ctypes pointer while the outputs are
  clean (ctypes, pythonfmu's C++ wrapper, its Python ``get_real``, the status shim), times
  the FMU's calls per step. The FMUs' own Python and physics is the FMI time minus that.

The split is scaled to CPU µs/step by the wall shares, which is exact on an idle machine and
an approximation under load (then compare the shares, not the µs). Writes
``step_profile.json``; ``--quick`` (0.3 s, one repetition) is a smoke run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from benchlib import (
    DEFAULT_OUT,
    interleaved,
    load_note,
    log,
    machine_info,
    markdown_table,
    median,
    table,
    write_json,
    write_readme_table,
)
from cosim import flavour, parameters, pure_ssp, ssp

from cranking.simulate import signal_names
from orchestrator import Master, MasterOptions, compiled_step, read_ssp

TEMPERATURE_C = -20.0
STEP = 1e-3
BRIDGE_CALLS = 2000


def bridge_us(master: Master) -> dict[str, float]:
    """µs of one work-free fmi2GetReal (clean outputs) per FMU, through the raw ctypes pointer."""
    out = {}
    for name, slave in master.slaves.items():
        vrs = tuple(slave.real_vr(o) for o in slave.outputs if slave.kind(o) == "Real")
        buffer = slave._buffer(vrs)
        slave.get_real(vrs)  # outputs clean from here on
        call, component = slave._c_get_real, slave._component
        t0 = time.process_time()
        for _ in range(BRIDGE_CALLS):
            call(component, buffer.c_vrs, buffer.size, buffer.c_values)
        out[name] = 1e6 * (time.process_time() - t0) / BRIDGE_CALLS
    return out


def profile(master: Master, model: int, duration: float) -> dict[str, Any]:
    c0 = time.process_time()
    result = master.run(duration, parameters=parameters(model, TEMPERATURE_C))
    cpu = time.process_time() - c0
    s = result.summary
    steps = s["steps"]
    return {
        "cpu_s": cpu,
        "wall_s": s["wall_time"],
        "steps": steps,
        "master_share": s["master_share"],
        "fmus": {
            name: {
                "calls_per_step": sum(f["calls"].values()) / steps,
                "wall_us_per_step": 1e6 * f["total_time"] / steps,
            }
            for name, f in s["fmus"].items()
        },
    }


def split(runs: list[dict[str, Any]], bridge: dict[str, float]) -> dict[str, Any]:
    """Median CPU µs/step and its split by the median wall shares."""
    cpu_us = median(1e6 * r["cpu_s"] / r["steps"] for r in runs)
    wall_us = median(1e6 * r["wall_s"] / r["steps"] for r in runs)
    scale = cpu_us / wall_us
    names = list(runs[0]["fmus"])
    fmu_wall = {n: median(r["fmus"][n]["wall_us_per_step"] for r in runs) for n in names}
    calls = {n: runs[-1]["fmus"][n]["calls_per_step"] for n in names}
    bridge_step = {n: min(calls[n] * bridge[n], fmu_wall[n]) for n in names}
    return {
        "cpu_us_per_step": cpu_us,
        "real_time_factor_cpu": 1e6 * STEP / cpu_us,
        "wall_us_per_step": wall_us,
        "master_share": median(r["master_share"] for r in runs),
        "master_us": scale * (wall_us - sum(fmu_wall.values())),
        "bridge_us_per_call": bridge,
        "calls_per_step": calls,
        "bridge_us": {n: scale * v for n, v in bridge_step.items()},
        "fmu_python_us": {n: scale * (fmu_wall[n] - bridge_step[n]) for n in names},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="smoke run (0.3 s, 1 repetition)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--reps", type=int, default=None)
    ap.add_argument(
        "--write-readme",
        action="store_true",
        help="put the table into benchmarks/README.md's current figures",
    )
    args = ap.parse_args(argv)
    if args.quick and args.write_readme:
        ap.error("--write-readme with --quick: a smoke run's numbers are not measurements")
    duration = 0.3 if args.quick else 3.0
    reps = args.reps or (1 if args.quick else 7)
    machine = machine_info()

    steps = [False] if compiled_step.unavailable() else [True, False]
    masters: dict[str, Master] = {}
    models: dict[str, int] = {}
    try:
        for model in (1, 2):
            record = tuple(signal_names(model).values())
            for path in (ssp(model), pure_ssp(model, args.out)):
                for compiled in steps:
                    key = f"Model {model} {flavour(path)} FMUs, {('Python', 'C')[compiled]} step"
                    options = MasterOptions(step=STEP, record=record, compiled_step=compiled)
                    masters[key] = Master(read_ssp(path), options)
                    models[key] = model
        tasks = {
            key: (lambda m=m, model=models[key]: profile(m, model, duration))
            for key, m in masters.items()
        }
        runs = interleaved(tasks, reps, "step profile: ")
        results = {key: split(runs[key], bridge_us(m)) for key, m in masters.items()}
    finally:
        for m in masters.values():
            m.close()

    rows = []
    for key, r in results.items():
        fmu = " + ".join(f"{n} {v:.0f}" for n, v in r["fmu_python_us"].items())
        rows.append(
            (
                key,
                r["cpu_us_per_step"],
                r["real_time_factor_cpu"],
                f"{100 * r['master_share']:.0f} %",
                r["master_us"],
                sum(r["calls_per_step"].values()),
                sum(r["bridge_us"].values()),
                fmu,
            )
        )
    headers = (
        "system",
        "CPU µs/step",
        "RTF (CPU)",
        "master share",
        "master µs",
        "FMI calls",
        "bridge µs",
        "FMU Python + physics µs",
    )
    print(f"One step at h = {STEP * 1e3:g} ms, {duration:g} s at {TEMPERATURE_C:+.0f} °C")
    if compiled_step.unavailable():
        print(f"compiled master step unavailable ({compiled_step.unavailable()}): Python only")
    print(table(headers, rows, floatfmt=".3g"))
    print(load_note(machine))
    path = write_json(
        args.out / "step_profile.json",
        {"machine": machine, "duration_s": duration, "repetitions": reps, "results": results},
    )
    log(f"wrote {path}")
    if args.write_readme:
        md = markdown_table(
            ("system", "CPU µs/step", "RTF (CPU)", "master share", "FMI calls"),
            [row[:4] + row[5:6] for row in rows],
        )
        what = (
            f"CPU µs per communication step, h = {STEP * 1e3:g} ms, {duration:g} s at "
            f"{TEMPERATURE_C:+.0f} °C, median of {reps}"
        )
        log(f"wrote {write_readme_table('step_profile', what, md, machine)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
