"""The ``crank`` command: one console script with subcommands.

    crank simulate --model 2 --temperature -20 --soc 0.9 --duration 3 --out out/run
    crank campaign --out out/campaign --seed 1 --temperatures=-20,0,20

Bad options and bad files end with a one-line message naming the option or file, field and
value (exit status 2), never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from cranking.outputs import check_output_dir, owned_by
from cranking.simulate import (
    OWNER,
    RESULT_FILES,
    compare_with_record,
    select_parameters,
    simulate,
    ssp_bindings,
    switch_on_time,
    write_run,
)
from cranking.step_check import StepError, check_budget, check_step, refuse_step_before
from cranking.systems import model_sections
from estimation import find_cranking_window, load_record
from fmus.parameters import load
from fmus.physics.units import T_ZERO_CELSIUS
from orchestrator.console import OneLineParser, refuse_nesting
from testcell.campaign import CampaignOptions, run_campaign
from testcell.cell import THESIS_TEMPERATURES_C, CellSettings

from . import capacity_cli, diagnose_cli, estimate_cli, pipeline_cli
from .cli_errors import Interrupted, InterruptGuard, run_command
from .options import (
    add_workers,
    compression_spread,
    count,
    non_negative,
    positive,
    state_of_charge,
    temperature,
    temperatures,
)
from .progress import Progress


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate one crank (co-simulation or reference)")
    p.add_argument("--model", type=int, choices=(1, 2), default=2, help="thesis model")
    p.add_argument("--temperature", type=temperature(), help="ambient temperature [°C]")
    p.add_argument("--soc", type=state_of_charge, help="state of charge at the start (0, 1]")
    p.add_argument(
        "--duration", type=positive("--duration"), help="[s] (default 3, or the record's window)"
    )
    p.add_argument("--step", type=positive("--step"), default=1e-3, help="communication step [s]")
    p.add_argument(
        "--master", choices=("gauss-seidel", "jacobi", "reference"), default="gauss-seidel"
    )
    p.add_argument(
        "--extrapolation",
        type=int,
        choices=(0, 1),
        default=1,
        help="input extrapolation of the master: 0 holds the step's start value, 1 the "
        "extrapolated mid-step value (second order; default)",
    )
    p.add_argument(
        "--loop-solver",
        choices=("newton", "fixed-point", "none"),
        default="newton",
        help="algebraic-loop solver at communication points (Model 2)",
    )
    p.add_argument("--params", type=Path, help="parameter file (JSON keyed by FMU)")
    p.add_argument("--ssp", type=Path, help="system file (default: build/ModelN.ssp)")
    p.add_argument(
        "--compare",
        type=Path,
        metavar="RECORD",
        help="a measured cranking record (CSV/.mat): simulate its cranking window, with its "
        "temperature and SOC unless given, and report the fit",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(func=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> int:
    given = {"--params": args.params, "--compare": args.compare, "--ssp": args.ssp}
    check_output_dir(args.out, RESULT_FILES, "--out", owned_by("summary.json", *OWNER), given)
    duration_given = args.duration is not None
    if not duration_given:
        args.duration = 3.0
    record = window = None
    if args.compare is not None:
        record = load_record(args.compare)
        window = find_cranking_window(record)
        t_switch = switch_on_time(record, window)
        if args.temperature is None and record.meta.T_amb is not None:
            args.temperature = record.meta.T_amb - T_ZERO_CELSIUS
        if args.soc is None and record.meta.SOC_0 is not None:
            args.soc = record.meta.SOC_0
        # A fit against a measurement at a guessed operating point would mislead: no defaults.
        for value, option, what in (
            (args.temperature, "--temperature", "ambient temperature (T_amb)"),
            (args.soc, "--soc", "state of charge (SOC_0)"),
        ):
            if value is None:
                raise ValueError(
                    f"--compare {args.compare}: the record does not give its {what}; give {option}"
                )
        if not duration_given:
            args.duration = window.t_end - t_switch
    if args.step > args.duration:
        raise ValueError(f"--step {args.step} s exceeds --duration {args.duration} s")
    note = check_budget(args.duration, args.step, args.master)
    if note:
        print(f"crank simulate: {note}", file=sys.stderr)
    file_parameters = load(args.params) if args.params else None
    bindings = ssp_bindings(args.model, args.ssp) if args.ssp is not None else None
    parameters, ignored = select_parameters(
        args.model, file_parameters, args.temperature, args.soc, bindings, str(args.params)
    )
    if ignored:
        print(f"note: {args.params}: ignored FMUs not in Model {args.model}: {', '.join(ignored)}")
    if args.master != "reference":
        refuse_step_before(args.model, parameters, args.step)
    s_name = f"Model{args.model}"
    T = parameters["Battery"]["T_amb"] - T_ZERO_CELSIUS
    soc = parameters["Battery"]["SOC_0"]
    defaults = [
        f"{name} {value}"
        for name, value, given in (
            ("temperature", f"{T:+g} °C", args.temperature),
            ("SOC", f"{soc:g}", args.soc),
        )
        if given is None
    ]
    if defaults:
        source = "parameter file / SSP / built-in defaults"
        print(
            f"crank simulate: note: using {' and '.join(defaults)} from the {source} "
            "(give --temperature / --soc to choose)",
            file=sys.stderr,
        )
    title = f"{s_name}, {T:+.0f} °C, SOC {soc:.2f}, {args.master}, h = {args.step:g} s"
    if args.master != "reference":
        title += f", extrapolation {args.extrapolation}"
    # Ctrl-C must not reach the FMUs (cli_errors); the reference has none and stops at once.
    guard = InterruptGuard() if args.master != "reference" else contextlib.nullcontext()
    with guard:
        run = simulate(
            args.model,
            parameters,
            args.duration,
            args.step,
            args.master,
            args.loop_solver,
            args.ssp,
            Progress(f"simulate {s_name}", guard=guard if args.master != "reference" else None),
            args.extrapolation,
        )
    interrupted = run.summary.get("interrupted_at_s")
    run.summary["operating_point_defaults"] = defaults
    if args.master != "reference" and len(run.columns["time"]) > 2:
        check = check_step(args.model, parameters, run.columns, args.step)
        run.summary["step_check"] = check.summary()
        if check.verdict == "refused":
            raise StepError(check.reasons[0])
        for reason in check.reasons:
            print(f"crank simulate: warning: {reason}", file=sys.stderr)
    if interrupted is not None:
        title += f", interrupted at t = {interrupted:.4g} s"
    if record is not None:
        run.summary["comparison"] = {
            "record": str(args.compare),
            "window_s": [window.t_start, window.t_end],
            "window_end": window.reason,
            "switch_on_s": t_switch,
            "compared_s": [t_switch, min(t_switch + args.duration, window.t_end)],
            **compare_with_record(run, record, t_switch, window.t_end),
        }
        shown = (record.t >= t_switch) & (record.t <= t_switch + args.duration)
        run.measured = {
            "time": record.t[shown] - t_switch,
            "U_b": None if record.U_b is None else record.U_b[shown],
            "I": None if record.I is None else record.I[shown],
            "rpm": record.rpm[shown],
        }
        title += f" vs {args.compare.name}"
    files = write_run(run, args.out, title)
    if interrupted is not None:
        raise Interrupted(interrupted, f"partial result (0 … {interrupted:.4g} s) in {args.out}")
    s = run.summary
    print(f"{title}")
    print(f"  peak current        {s['peak_current_A']:8.0f} A")
    print(f"  mean current        {s['mean_current_A']:8.0f} A   (second half)")
    print(f"  mean cranking speed {s['mean_cranking_rpm']:8.1f} rpm (second half)")
    print(f"  minimum U_b         {s['min_U_b_V']:8.2f} V")
    print(f"  real-time factor    {s['real_time_factor']:8.2f}   (> 1: faster than real time)")
    if "loop_iterations" in s:
        print(f"  loop iterations     {s['loop_iterations']:8d}   in {s['loop_solves']} solves")
    if "comparison" in s:
        c = s["comparison"]
        t0, t1 = c["compared_s"]
        print(f"  against {c['record']} (compared {t0:.3f}-{t1:.3f} s, the cranking window):")
        for key in ("U_b", "I", "rpm"):
            if key not in c:
                print(f"    {key:4s} not in the record")
                continue
            m = c[key]
            fit = "   n/a" if m["fit_percent"] is None else f"{m['fit_percent']:6.1f}"
            print(
                f"    {key:4s} fit {fit} %   RMS error "
                f"{m['rms_error']:8.3g} {m['unit']}   bias {m['mean_error']:+8.3g} {m['unit']}"
                + (f"   ({m['note']})" if "note" in m else "")
            )
    for path in files:
        print(f"  wrote {path}")
    return 0


def _add_campaign(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="virtual test cell: series of cold starts at several temperatures",
        description="Simulate the thesis's measurement campaign: at each temperature a series of "
        "cold starts from a full battery, drained between starts, until a start fails. A rerun "
        "with the same options resumes.",
    )
    thesis = ",".join(f"{t:+g}" for t in THESIS_TEMPERATURES_C)
    p.add_argument("--model", type=int, choices=(1, 2), default=2, help="thesis model")
    p.add_argument(
        "--simulator",
        choices=("reference", "cosim"),
        default="reference",
        help="cranking physics: monolithic reference ODE (truth) or FMU co-simulation",
    )
    p.add_argument(
        "--battery",
        choices=("model", "pybamm"),
        default="model",
        help="the package's battery model, or PyBaMM's lead-acid string in the loop with the "
        "starter and engine at --cosim-step (needs the 'pybamm' extra)",
    )
    p.add_argument("--truth", type=Path, help="true parameters (default: physical defaults)")
    p.add_argument(
        "--compression-spread",
        type=compression_spread,
        default=(),
        help="true engine with cylinder-to-cylinder spread: relative deviation of each "
        "cylinder's compression ratio, in firing-phase order, e.g. =0.03,-0.02,0,0.01,-0.02 "
        "(the FMUs have none; needs --simulator reference)",
    )
    p.add_argument(
        "--temperatures",
        type=temperatures(),
        default=THESIS_TEMPERATURES_C,
        help=f"comma-separated [°C], write with '=' for negative values (default: {thesis})",
    )
    p.add_argument(
        "--max-per-temperature",
        type=count("--max-per-temperature"),
        default=40,
        help="most starts per series (a series normally ends with its failed start)",
    )
    p.add_argument("--sample-rate", type=positive("--sample-rate"), default=5000.0, help="[Hz]")
    p.add_argument("--seed", type=count("--seed", 0), default=0, help="random seed (>= 0)")
    p.add_argument(
        "--drain",
        type=non_negative("--drain"),
        default=20.0,
        help="charge drained between starts [A·h] (default 20)",
    )
    p.add_argument(
        "--noise",
        type=non_negative("--noise"),
        default=1.0,
        help="scale of sensor noise and offsets (0: ideal sensors; default 1)",
    )
    p.add_argument(
        "--adc-bits", type=count("--adc-bits", 0), default=12, help="quantiser bits (0: none)"
    )
    p.add_argument(
        "--sensors",
        choices=("test-cell", "on-board"),
        default="test-cell",
        help="test-cell: current, voltage and speed at --sample-rate; on-board: what a truck's "
        "CAN bus reports (J1939 EEC1 speed and starter mode, temperatures at 1 Hz; no current "
        "or voltage), written as CSV, candump .log and MDF 4 .mf4",
    )
    p.add_argument(
        "--bus-period",
        type=positive("--bus-period"),
        default=0.02,
        help="on-board: EEC1 broadcast period [s] (default 0.02)",
    )
    p.add_argument(
        "--dwell",
        type=positive("--dwell"),
        default=1.0,
        help="time the start speed must be held for ignition [s]",
    )
    p.add_argument(
        "--max-crank", type=positive("--max-crank"), default=3.0, help="give up after [s]"
    )
    p.add_argument(
        "--cosim-step",
        type=positive("--cosim-step"),
        default=1e-3,
        help="communication step of --simulator cosim and of --battery pybamm [s]",
    )
    add_workers(p, "--jobs")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumed if it exists)")
    p.set_defaults(func=_run_campaign)


def _run_campaign(args: argparse.Namespace) -> int:
    if args.sample_rate < 10 or args.sample_rate > 100_000:
        raise ValueError(f"--sample-rate {args.sample_rate:g} Hz: use 10 … 100000")
    if args.adc_bits > 24:
        raise ValueError(f"--adc-bits {args.adc_bits}: use 0 … 24")
    if args.dwell >= args.max_crank:
        raise ValueError(
            f"--dwell {args.dwell:g} s must be shorter than --max-crank {args.max_crank:g} s"
        )
    if args.seed >= 2**63:
        raise ValueError(f"--seed {args.seed}: use 0 … 2**63 - 1")
    cell = CellSettings(
        model=args.model,
        sample_rate=args.sample_rate,
        simulator=args.simulator,
        cosim_step=args.cosim_step,
        battery=args.battery,
        compression_spread=args.compression_spread,
        dwell=args.dwell,
        max_crank=args.max_crank,
        noise=args.noise,
        adc_bits=args.adc_bits,
        sensors="on-board" if args.sensors == "on-board" else "test cell",
        bus_period=args.bus_period,
    )
    options = CampaignOptions(
        cell=cell,
        temperatures_C=args.temperatures,
        max_per_temperature=args.max_per_temperature,
        drain_Ah=args.drain,
        seed=args.seed,
        jobs=args.jobs,
    )
    refuse_nesting(args.out, "--out", {"--truth": args.truth}, ValueError)
    truth = load(args.truth) if args.truth else None
    model_sections(args.model, truth, f"--truth {args.truth}")  # refused if none applies
    # Ctrl-C must not reach FMUs (cli_errors): it is honoured between records instead.
    with InterruptGuard() as guard:
        result = run_campaign(args.out, options, truth, interrupt=guard.check)
    print(f"campaign: {len(result.entries)} records in {args.out}")
    print("  T [°C]  starts  ignitions  SOC first … last   mean cranking rpm, ignitions")
    for s in result.series:
        rpm = s["mean_cranking_rpm"][: s["ignitions"]] or s["mean_cranking_rpm"]
        if not rpm:
            continue
        print(
            f"  {s['temperature_C']:+6g}  {s['starts']:6d}  {s['ignitions']:9d}  "
            f"{s['SOC_first']:8.3f} … {s['SOC_last']:5.3f}   {rpm[0]:8.1f} … {rpm[-1]:6.1f}"
            f"   ({s['ended_by']})"
        )
    print(f"  wrote {args.out / 'manifest.json'}, manifest.csv, truth.json")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="crank", description="Heavy-duty truck engine cranking as an FMI 2.0 co-simulation."
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    _add_simulate(sub)
    _add_campaign(sub)
    estimate_stages = estimate_cli.add_parser(sub)
    pipeline_cli.add_parser(estimate_stages)
    capacity_cli.add_parser(estimate_stages)
    diagnose_cli.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_command(args.command, args.func, args)


if __name__ == "__main__":
    sys.exit(main())
