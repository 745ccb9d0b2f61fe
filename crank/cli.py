"""The ``crank`` command: one console script with subcommands.

    crank simulate --model 2 --temperature -20 --soc 0.9 --duration 3 --out out/run

Bad options and bad files end with a one-line message naming the option or file, field and
value (exit status 2), never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from fmus.parameters import ParameterError, load
from orchestrator import MasterError

from .progress import Progress


def _number(option: str, ok, requirement: str):
    """An argparse type for a float option that must satisfy ``ok``; messages name the option."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} must be a number, got {text!r}") from None
        if not (math.isfinite(value) and ok(value)):
            raise argparse.ArgumentTypeError(f"{option} must be {requirement}, got {text!r}")
        return value

    return parse


def _positive(option: str):
    return _number(option, lambda v: v > 0, "> 0")


_soc = _number("--soc", lambda v: 0.0 < v <= 1.0, "in (0, 1]")
_temperature = _number(
    "--temperature", lambda v: -40.0 < v < 80.0, "in °C within the model's range (-40, 80)"
)


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate one crank (co-simulation or reference)")
    p.add_argument("--model", type=int, choices=(1, 2), default=2, help="thesis model")
    p.add_argument("--temperature", type=_temperature, help="ambient temperature [°C]")
    p.add_argument("--soc", type=_soc, help="state of charge at the start (0, 1]")
    p.add_argument("--duration", type=_positive("--duration"), default=3.0, help="[s]")
    p.add_argument("--step", type=_positive("--step"), default=1e-3, help="communication step [s]")
    p.add_argument(
        "--master", choices=("gauss-seidel", "jacobi", "reference"), default="gauss-seidel"
    )
    p.add_argument(
        "--loop-solver",
        choices=("newton", "fixed-point", "none"),
        default="newton",
        help="algebraic-loop solver at communication points (Model 2)",
    )
    p.add_argument("--params", type=Path, help="parameter file (JSON keyed by FMU)")
    p.add_argument("--ssp", type=Path, help="system file (default: build/ModelN.ssp)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(func=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> int:
    from .simulate import select_parameters, simulate, write_run

    if args.step > args.duration:
        raise SystemExit(
            f"crank simulate: --step {args.step} s exceeds --duration {args.duration} s"
        )
    file_parameters = load(args.params) if args.params else None
    parameters, ignored = select_parameters(args.model, file_parameters, args.temperature, args.soc)
    if ignored:
        print(f"note: {args.params}: ignored FMUs not in Model {args.model}: {', '.join(ignored)}")
    s_name = f"Model{args.model}"
    T = parameters["Battery"]["T_amb"] - 273.15
    soc = parameters["Battery"]["SOC_0"]
    title = f"{s_name}, {T:+.0f} °C, SOC {soc:.2f}, {args.master}, h = {args.step:g} s"
    run = simulate(
        args.model,
        parameters,
        args.duration,
        args.step,
        args.master,
        args.loop_solver,
        args.ssp,
        Progress(f"simulate {s_name}"),
    )
    files = write_run(run, args.out, title)
    s = run.summary
    print(f"{title}")
    print(f"  peak current        {s['peak_current_A']:8.0f} A")
    print(f"  mean current        {s['mean_current_A']:8.0f} A   (second half)")
    print(f"  mean cranking speed {s['mean_cranking_rpm']:8.1f} rpm (second half)")
    print(f"  minimum U_b         {s['min_U_b_V']:8.2f} V")
    print(f"  real-time factor    {s['real_time_factor']:8.2f}   (> 1: faster than real time)")
    if "loop_iterations" in s:
        print(f"  loop iterations     {s['loop_iterations']:8d}   in {s['loop_solves']} solves")
    for path in files:
        print(f"  wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crank", description="Heavy-duty truck engine cranking as an FMI 2.0 co-simulation."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ParameterError, FileNotFoundError, MasterError, ValueError) as e:
        print(f"crank {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
