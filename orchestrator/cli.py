"""``python -m orchestrator run``: any FMU or SSP system, simulated by this master.

    python -m orchestrator run build/Model2.ssp --stop 3 --out r.csv --plot r.png
    python -m orchestrator run Controller.fmu --input u.csv --param Kp=2.5 --out r.csv

What fmpy's ``simulate`` does for one FMU, for whole systems too: algebraic loops are solved,
steps can be adaptive, every FMI type is recorded. Without ``--stop``/``--step`` the default
experiment of the SSP or the FMUs is used. Progress goes to stderr, a summary to stdout, the
result to a CSV file (``time`` plus one column per recorded signal; Booleans as 0/1) and,
with ``--plot``, a PNG. Bad options and files end with one line naming them (exit status 2),
Ctrl-C with "interrupted at t = … s" (exit status 130; with ``--out`` the result up to there
is written), and no existing file is replaced unless ``--overwrite`` says so.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .console import (
    Interrupted,
    InterruptGuard,
    OneLineParser,
    Progress,
    atomic_path,
    number,
    positive,
    refuse_replacing_inputs,
    removed_when_disk_full,
    run_command,
    writable,
)
from .errors import ConfigurationError, not_a_file
from .master import Master
from .options import MasterOptions
from .results import BYTES_PER_VALUE, Result, memory_refusal
from .ssp import read_ssp
from .system import Component, System

PROG = "python -m orchestrator"


def _assignment(text: str) -> tuple[str, str]:
    """'comp.var=value' (or 'var=value' for a single FMU) -> (name, value text)."""
    name, equals, value = text.partition("=")
    if not equals or not name.strip():
        raise argparse.ArgumentTypeError(f"--param expects component.variable=value, got {text!r}")
    return name.strip(), value.strip()


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG, description="Co-simulate FMI 2.0 and 3.0 FMUs and SSP systems with this master."
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    p = sub.add_parser("run", help="simulate an SSP system or a single FMU")
    p.add_argument("model", type=Path, metavar="SYSTEM.ssp|MODEL.fmu")
    p.add_argument(
        "--start",
        type=number("--start", lambda v: True, "finite"),
        help="start time [s] (default experiment)",
    )
    p.add_argument("--stop", type=positive("--stop"), help="stop time [s] (default experiment)")
    p.add_argument(
        "--step", type=positive("--step"), help="communication step [s] (default experiment)"
    )
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    p.add_argument(
        "--extrapolation",
        type=int,
        choices=(0, 1),
        default=1,
        help="inputs held at the step's start value (0) or the extrapolated midpoint (1)",
    )
    p.add_argument(
        "--input-timing",
        choices=("point", "step"),
        default="point",
        help="--input values of time t set at the point t before recording (point) or at the "
        "start of the step from t, after recording (step: fmpy.simulate_fmu's convention)",
    )
    p.add_argument("--loop-solver", choices=("newton", "fixed-point", "none"), default="newton")
    p.add_argument("--adaptive", action="store_true", help="step-doubling step control")
    p.add_argument(
        "--tolerance",
        type=positive("--tolerance"),
        help="relative tolerance for the FMUs' solvers",
    )
    p.add_argument(
        "--retry-discards",
        action="store_true",
        help="redo a step an FMU discards as two half steps (saves FMU states every step)",
    )
    p.add_argument(
        "--no-validate",
        dest="validate",
        action="store_false",
        help="run FMUs whose modelDescription.xml breaks an FMI rule (fmpy's validation)",
    )
    p.add_argument("--input", type=Path, metavar="CSV", help="input signals (time, comp.var …)")
    p.add_argument(
        "--param",
        type=_assignment,
        action="append",
        default=[],
        metavar="comp.var=value",
        help="parameter or start value (repeatable)",
    )
    p.add_argument("--record", nargs="+", metavar="comp.var", help="signals (default: outputs)")
    p.add_argument("--out", type=Path, metavar="result.csv", help="write the result as CSV")
    p.add_argument("--plot", type=Path, metavar="PNG", help="plot the recorded signals")
    p.add_argument("--overwrite", action="store_true", help="replace existing --out/--plot")
    p.set_defaults(func=_run)
    return parser


def load_system(path: Path) -> System:
    """An SSP archive, or a single FMU as a one-component system named after the file."""
    if not path.is_file():
        raise ConfigurationError(f"{path}: {not_a_file(path)}")
    suffix = path.suffix.lower()
    if suffix == ".ssp":
        return read_ssp(path)
    if suffix == ".fmu":
        name = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in path.stem) or "FMU"
        return System(path.stem, [Component(name, path)])
    raise ConfigurationError(f"{path}: expected an .ssp or .fmu file")


def _parameters(master: Master, assignments: list[tuple[str, str]]) -> dict[str, dict]:
    """--param values converted to each variable's type; errors name the option."""
    parameters: dict[str, dict[str, Any]] = {}
    given: dict[tuple[str, str], str] = {}
    for name, text in assignments:
        where = f"--param {name}={text}"
        component, variable = master.locate(name, where)
        if (component, variable) in given:  # the last would win silently
            raise ConfigurationError(
                f"--param {component}.{variable}: given twice ({given[component, variable]} and "
                f"{text}); give each parameter once"
            )
        given[component, variable] = text
        kind = master.slaves[component].kind(variable)
        try:
            if kind == "Real":
                value: Any = float(text)
            elif kind == "Integer":
                value = int(text)
            elif kind == "Boolean":
                value = {"true": True, "1": True, "false": False, "0": False}[text.lower()]
            else:
                value = text
        except (ValueError, KeyError):
            raise ConfigurationError(f"{where}: not a valid {kind} value") from None
        try:  # settable, in range (an Integer is 32 bits)
            value = master.slaves[component].start_value(variable, value)
        except ConfigurationError as e:
            raise ConfigurationError(f"{where}: {e}") from None
        parameters.setdefault(component, {})[variable] = value
    return parameters


def _check_target(path: Path | None, option: str, overwrite: bool, suffix: str) -> None:
    if path is None:
        return
    if path.suffix.lower() != suffix:
        raise ConfigurationError(f"{option} {path}: the file name must end in {suffix}")
    if path.is_dir():
        raise ConfigurationError(f"{option} {path}: is a folder")
    if not path.parent.is_dir():
        raise ConfigurationError(f"{option} {path}: folder {path.parent} does not exist")
    if not writable(path.parent):
        raise ConfigurationError(f"{option} {path}: cannot write to the folder {path.parent}")
    if path.exists() and not overwrite:
        raise ConfigurationError(f"{option} {path}: exists; pass --overwrite to replace it")


def write_csv(path: Path, result: Result) -> None:
    """time plus every signal; Integer/Boolean as integers, Strings as text."""
    columns = [result["time"], *(result[n] for n in result.names)]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["time", *result.names])
        kinds = ["Real", *(result.type_of(n) for n in result.names)]
        for row in zip(*columns, strict=True):
            writer.writerow(
                repr(float(v)) if k == "Real" else int(v) if k != "String" else v
                for k, v in zip(kinds, row, strict=True)
            )


def units(master: Master, result: Result) -> dict[str, str]:
    """Unit of every recorded signal that declares one (its own or its declared type's)."""
    found = {}
    for name in result.names:
        component, _, variable = name.partition(".")
        v = master.slaves[component].variables[variable]
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
        if unit:
            found[name] = unit
    return found


def write_plot(path: Path, result: Result, title: str, unit: dict[str, str]) -> None:
    """One panel per numeric signal (at most 12), discrete ones as steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in result.names if result.type_of(n) != "String"][:12]
    if not names:
        raise ConfigurationError(f"--plot {path}: no numeric signal recorded")
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(8, 1.8 * len(names) + 0.8))
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, names, strict=True):
        values = result[name].astype(float)
        if result.type_of(name) == "Real":
            ax.plot(result.time, values, lw=1.2)
        else:
            ax.step(result.time, values, where="post", lw=1.2)
        label = f"{name}\n[{unit[name]}]" if name in unit else name
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _summary_lines(result: Result) -> list[str]:
    s = result.summary
    lines = [
        f"{s['system']}: {s['start_time']:g} -> {s['time']:.9g} s, {s['steps']} steps "
        f"(h = {s['step']:g} s, {s['algorithm']}), {len(result.names)} signals, "
        f"wall {s['wall_time']:.3g} s (real-time factor {s['real_time_factor']:.3g})"
    ]
    if s["loops"]:
        lines.append(
            f"  loops: {len(s['loops'])} solved {s['loop_solves']} times, "
            f"{s['loop_iterations']} iterations (max {s['max_loop_iterations']})"
        )
    if s["rejected_steps"] or s["discarded_steps"]:
        lines.append(
            f"  rejected steps: {s['rejected_steps']}, discarded by an FMU: {s['discarded_steps']}"
        )
    end = s["termination"]
    if end is not None:
        lines.append(f"  ended at t = {end['time']:.9g} s by {end['component']}: {end['reason']}")
    lines.extend(f"  note: {note}" for note in s["notes"])
    return lines


def _check_budget(master: Master, start: float, stop: float) -> None:
    """Refuse, before the first step, a run whose result cannot fit in memory (``--stop
    1e12`` or ``--step 1e-15`` would otherwise run until memory or patience ends)."""
    points = (stop - start) / master.step_size + 1
    signals = len(master.result().names) + 1  # with the time column
    refusal = memory_refusal(points, BYTES_PER_VALUE * signals)
    if refusal:
        raise ConfigurationError(
            f"--stop {stop:g} s at the step {master.step_size:g} s from {start:g} s is {refusal}"
            ": shorten the run (--stop), enlarge --step or record fewer signals (--record)"
        )


def _run(args: argparse.Namespace) -> int:
    _check_target(args.out, "--out", args.overwrite, ".csv")
    _check_target(args.plot, "--plot", args.overwrite, ".png")
    refuse_replacing_inputs(
        [("--out", args.out), ("--plot", args.plot)],
        {"--input": args.input, "model": args.model},
        ConfigurationError,
    )
    if args.out is not None and args.plot is not None and args.out == args.plot:
        raise ConfigurationError(f"--out and --plot name the same file {args.out}")
    if args.input is not None and not args.input.is_file():
        raise ConfigurationError(f"--input {args.input}: {not_a_file(args.input)}")
    twice = sorted({name for name in args.record or () if args.record.count(name) > 1})
    if twice:  # the result's CSV would hold two columns of one name
        raise ConfigurationError(f"--record {', '.join(twice)}: given twice")
    system = load_system(args.model)
    options = MasterOptions(
        algorithm=args.algorithm,
        step=args.step,
        tolerance=args.tolerance,
        extrapolation=args.extrapolation,
        input_timing=args.input_timing,
        loop_solver=args.loop_solver,
        adaptive=args.adaptive,
        retry_discards=args.retry_discards,
        validate=args.validate,
        record=tuple(args.record) if args.record else None,
    )
    # The guard is in force from the FMUs' instantiation on: a stop signal inside a
    # pythonfmu call becomes its 'Fatal py exception … KeyboardInterrupt()' (console.py).
    with InterruptGuard() as guard, Master(system, options) as master:
        guard.check()  # a signal during the instantiation: stop before the run
        parameters = _parameters(master, args.param)
        stop = args.stop if args.stop is not None else master.experiment.stop
        start = args.start if args.start is not None else master.experiment.start or 0.0
        if stop is None:
            raise ConfigurationError(
                f"{args.model}: no --stop given and no DefaultExperiment stopTime declared"
            )
        if stop <= start:
            raise ConfigurationError(f"--stop {stop:g} s must lie after the start {start:g} s")
        if args.step is not None and args.step > stop - start:
            raise ConfigurationError(
                f"--step {args.step:g} s is longer than the run ({start:g} … {stop:g} s): "
                "its result would be the first and the last point only; give --step of at "
                f"most {stop - start:g} s"
            )
        _check_budget(master, start, stop)
        progress = Progress(f"run {system.name}", guard=guard)
        try:
            result = master.run(stop, parameters, start, progress, inputs=args.input)
        except Interrupted as e:  # keep what was simulated, up to the last full step
            if args.out is not None:
                write_csv(args.out, master.result())
                e.kept = f"the result up to there is in {args.out}"
            raise
        unit = units(master, result)
    print("\n".join(_summary_lines(result)))
    if args.out is not None:
        write_csv(args.out, result)
        print(f"  wrote {args.out}")
    if args.plot is not None:
        write_plot(args.plot, result, f"{system.name} ({args.model.name})", unit)
        print(f"  wrote {args.plot}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    func = removed_when_disk_full(args.func, lambda a: [a.out, a.plot])
    return run_command(f"{PROG} {args.command}", func, args, "ORCHESTRATOR_DEBUG")


if __name__ == "__main__":
    sys.exit(main())
