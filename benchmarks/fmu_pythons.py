"""Engine2.fmu on every CPython the machine has, with nothing but fmpy installed (issue 23).

    .venv/bin/python benchmarks/fmu_pythons.py [--fmu build/fmus/Engine2.fmu [OTHER.fmu ...]]
        [--python PATH ...] [--reps 5] [--inner 3] [--seconds 1] [--out out/benchmarks]

Acceptance of issue 23, item 3: on CPython 3.10, 3.12 and 3.13 the FMU logs no fallback
warning (its compiled physics load there) and is within 1.3x of 3.11's time.

Each interpreter gets a virtual environment of its own with fmpy only (``<out>/venvs/``, made
once with pip from the configured index) and runs the same driver (`DRIVER`) in a
subprocess: fmpy's ``FMU2Slave`` (an FMI 2.0 build, ``binaries/linux64``) or ``FMU3Slave``
(an FMI 3.0 build, ``binaries/x86_64-linux``, by the model description's ``fmiVersion``) on one
extraction of the FMU, per repetition a reset, initialization with T_em = 1500 N·m from rest,
then ``--seconds`` of 1 ms steps, each one setReal/setFloat64 of T_em, doStep and
getReal/getFloat64 of the outputs, as a master would (only the stepping is timed; CPU time
of the process, so that other load on the shared machine counts less). The driver reports
its median, whether the compiled twins were used (every module of the FMU's ``_compiled/``
folder that its Python imported from a ``.so``) and every message the FMU logged.
Interpreters run side by side: in every round each interpreter runs once, in rotated order
(`benchlib.interleaved`); the result is the median over rounds, its ratio to 3.11 with the
same FMU (the acceptance figure) and to 3.11 with the first FMU. Several ``--fmu`` files
(builds of the same FMU: FMI 2 and FMI 3, or one with twins of another kind) run side by side
the same way, every file on every interpreter.

Interpreters: ``--python`` paths, else every ``~/.pyenv/versions/3.1[0-9]*`` CPython >= 3.10.
Writes ``fmu_pythons.json`` into --out and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from benchlib import DEFAULT_OUT, REPO, interleaved, load_note, log, machine_info, median, ratio

DRIVER = r"""
import ctypes, json, statistics, sys, time
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi3 import FMU3Slave
from fmpy.logging import addLoggerProxy

fmu, seconds, reps = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
outputs = [vr[v.name] for v in md.modelVariables if v.causality == "output"]
messages = []
fmi3 = md.fmiVersion.startswith("3.")
slave = (FMU3Slave if fmi3 else FMU2Slave)(
    guid=md.guid, unzipDirectory=extract(fmu),
    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="e")
if fmi3:  # fmi3InstantiateCoSimulation, binaries/x86_64-linux
    def log_message(env, status, category, message):
        messages.append((int(status), message.decode("utf-8", "replace")))
    slave.instantiate(loggingOn=True, logMessage=log_message)
    set_input, get_outputs = slave.setFloat64, slave.getFloat64
    def initialize():
        slave.enterInitializationMode(startTime=0.0)
        slave.exitInitializationMode()
else:  # fmi2Instantiate, binaries/linux64
    def logger(component, instance, status, category, message):
        messages.append((int(status), message.decode("utf-8", "replace")))
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(callbacks))
    slave.instantiate(callbacks=callbacks, loggingOn=True)
    set_input, get_outputs = slave.setReal, slave.getReal
    def initialize():
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
h, n = 1e-3, round(seconds / 1e-3)
times, final = [], None
for r in range(reps):
    if r:
        slave.reset()
    initialize()
    t, t0 = 0.0, time.process_time()
    for k in range(n):
        set_input([vr["T_em"]], [1500.0])
        slave.doStep(t, h)
        values = get_outputs(outputs)
        t = (k + 1) * h
    times.append(time.process_time() - t0)
    final = values
files = {m: getattr(module, "__file__", None) or "" for m, module in sys.modules.items()}
compiled = sorted(m for m, f in files.items() if "_compiled" in f)
slave.terminate()
slave.freeInstance()
print(json.dumps({"python": sys.version.split()[0], "fmi": md.fmiVersion,
                  "cpu": statistics.median(times), "times": times, "compiled": compiled,
                  "messages": messages, "final": final}))
"""


def interpreters(given: list[str] | None) -> list[Path]:
    if given:
        return [Path(p) for p in given]
    found = []
    for version in sorted((Path.home() / ".pyenv" / "versions").glob("3.1[0-9]*")):
        exe = version / "bin" / "python"
        if exe.is_file():
            found.append(exe)
    return found


def fmpy_env(python: Path, venvs: Path) -> Path:
    """A virtual environment of `python` with fmpy only (made once)."""
    tag = subprocess.run(
        [str(python), "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    env = venvs / f"fmpy-{tag}"
    exe = env / "bin" / "python"
    if not exe.is_file():
        log(f"making {env} (fmpy only)")
        subprocess.run([str(python), "-m", "venv", str(env)], check=True)
        subprocess.run([str(exe), "-m", "pip", "install", "-q", "fmpy==0.3.32"], check=True)
    return exe


def run_driver(exe: Path, fmu: Path, seconds: float, reps: int) -> dict:
    done = subprocess.run(
        [str(exe), "-c", DRIVER, str(fmu), repr(seconds), str(reps)],
        capture_output=True,
        text=True,
        check=False,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
        cwd=str(fmu.parent),
    )
    if done.returncode != 0:
        raise SystemExit(f"{exe}: the driver failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--fmu", type=Path, nargs="+", default=[REPO / "build" / "fmus" / "Engine2.fmu"]
    )
    parser.add_argument("--python", nargs="+", help="interpreters (default: pyenv's 3.10+)")
    parser.add_argument("--reps", type=int, default=5, help="rounds over all interpreters")
    parser.add_argument("--inner", type=int, default=3, help="repetitions inside each driver")
    parser.add_argument("--seconds", type=float, default=1.0, help="simulated time per run")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    fmus = [f.resolve() for f in args.fmu]
    machine = machine_info()
    args.out.mkdir(parents=True, exist_ok=True)
    envs = {}
    for python in interpreters(args.python):
        exe = fmpy_env(python, (args.out / "venvs").resolve())
        envs[exe.parent.parent.name.removeprefix("fmpy-")] = exe
    tasks = {
        (fmu, version): (lambda e=exe, f=fmu: run_driver(e, f, args.seconds, args.inner))
        for fmu in fmus
        for version, exe in envs.items()
    }
    named = {f"{fmu} on {version}": task for (fmu, version), task in tasks.items()}
    measured = interleaved(named, args.reps, "fmu_pythons: ")
    results = {key: measured[f"{key[0]} on {key[1]}"] for key in tasks}
    on_311 = {
        f: median(r["cpu"] for r in results[f, "3.11"]) for f in fmus if (f, "3.11") in results
    }
    base = on_311.get(fmus[0])
    table = []
    for (fmu, _), runs in results.items():
        cpu = median(r["cpu"] for r in runs)
        own = on_311.get(fmu)
        table.append(
            {
                "fmu": str(fmu),
                "fmu_bytes": fmu.stat().st_size,
                "fmi": runs[0]["fmi"],
                "python": runs[0]["python"],
                "cpu_median_s": cpu,
                "ratio_to_3.11": ratio(cpu, own) if own else None,
                "ratio_to_first_fmu_on_3.11": ratio(cpu, base) if base else None,
                "compiled_modules": runs[0]["compiled"],
                "warnings": sorted({m for r in runs for s, m in r["messages"] if s >= 1}),
                "final_outputs": runs[0]["final"],
                "cpu_runs_s": [r["cpu"] for r in runs],
            }
        )
    report = {
        "simulated_s": args.seconds,
        "step_s": 1e-3,
        "rounds": args.reps,
        "inner_repetitions": args.inner,
        "machine": machine,
        "load": load_note(machine),
        "results": table,
    }
    (args.out / "fmu_pythons.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"{args.seconds:g} s of Engine2 at 1 ms, CPU time, median of {args.reps} rounds x "
          f"{args.inner}; {load_note(machine)}")  # fmt: skip
    for r in table:
        own, rel = r["ratio_to_3.11"], r["ratio_to_first_fmu_on_3.11"]
        print(
            f"  {Path(r['fmu']).name} FMI {r['fmi']} ({r['fmu_bytes']} bytes)"
            f" CPython {r['python']:8s} {r['cpu_median_s'] * 1e3:8.1f} ms "
            f"{f'{own:.2f}x' if own else '-':>6s} {f'({rel:.2f}x)' if rel else '':>8s}"
            f"  compiled modules {len(r['compiled_modules'])}  warnings {len(r['warnings'])}"
        )
        for w in r["warnings"]:
            print(f"      warning: {w}")
    finals = {tuple(r["final_outputs"]) for r in table}
    print(f"  final outputs identical in every run: {len(finals) == 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
