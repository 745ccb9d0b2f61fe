"""``crank estimate pipeline``: the whole estimation on a campaign, in one command.

    crank estimate pipeline --data data/default_campaign --out out/estimate

Battery stage on every record, then the Model 2 cranking stage with the battery fixed at the
battery stage's estimate (per-record fits, then the joint fit of its records, which its
parameters.json holds), each verified on its held-out records, then one report for both
(OUT/report.html).  By default the cranking stage runs on the records of two temperatures
(−20 and +10 °C: a cold and a mild start, a full and a drained battery each) so that the
bundled campaign finishes in about five minutes on two cores; --full fits the cranking
stage on every record.  The stages are the crank estimate battery|cranking commands
themselves (same checks, checkpoints and progress): a pipeline that is stopped resumes where
it stopped when started again with the same options.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from estimation import DataError, load_record
from estimation.report import write_report
from estimation.stage_inputs import StageError, collect_files
from fmus.physics.units import T_ZERO_CELSIUS
from orchestrator.console import OneLineParser, refuse_nesting

from . import estimate_cli
from .options import add_multistart, add_workers, temperatures

MARKER = "pipeline.json"
QUICK_TEMPERATURES = (-20.0, 10.0)


def add_parser(stages) -> None:
    """Add ``pipeline`` next to ``battery`` and ``cranking`` under ``crank estimate``."""
    p = stages.add_parser(
        "pipeline",
        help="battery stage, Model 2 cranking stage and one report, on one campaign",
        description=__doc__.split("\n\n")[2].replace("\n", " "),
    )
    p.add_argument("--data", type=Path, required=True, help="campaign folder (records *.csv/*.mat)")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumed)")
    p.add_argument(
        "--cranking-temperatures",
        type=temperatures("--cranking-temperatures"),
        default=QUICK_TEMPERATURES,
        help="records of these temperatures [°C] enter the cranking stage "
        "(default -20,10; write with '=' for negative values)",
    )
    p.add_argument(
        "--full", action="store_true", help="cranking stage on every record (slow: minutes each)"
    )
    add_multistart(p, stage_default=False)
    p.add_argument(
        "--start",
        help="start values of both stages: a parameter file, or 'thesis' (Tables 4.2/4.4); "
        "default: the physical defaults",
    )
    p.add_argument(
        "--joint",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the cranking stage's joint fit of its records, which parameters.json then "
        "holds (default on; --no-joint keeps the thesis's (4.1) weighting and saves its cost)",
    )
    p.add_argument(
        "--profile-check",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="both stages' profile check of the parameters the final fit calls determined "
        "(default on; see crank estimate cranking --help)",
    )
    add_workers(p, "--workers")
    p.set_defaults(func=run)


class PipelineError(ValueError):
    """Bad pipeline input, found before any work (``crank`` prints it and exits with 2)."""


def _fail(text: str) -> PipelineError:
    return PipelineError(f"pipeline: {text}")


def cranking_records(data: Path, temperatures: tuple[float, ...] | None) -> list[Path]:
    """The records of ``data`` whose T_amb is one of ``temperatures`` (all if None)."""
    files = collect_files([data])
    if temperatures is None:
        return files
    chosen = []
    for f in files:
        try:
            T_amb = load_record(f).meta.T_amb
        except DataError as e:
            raise _fail(str(e)) from None
        if T_amb is not None and any(abs(T_amb - T_ZERO_CELSIUS - t) < 0.05 for t in temperatures):
            chosen.append(f)
    if not chosen:
        shown = ", ".join(f"{t:+g}" for t in temperatures)
        raise _fail(f"--data {data}: no record at --cranking-temperatures {shown} °C")
    return chosen


def _check_out(out: Path, settings: dict) -> None:
    """OUT must be new, empty, or this pipeline's own folder (then it resumes)."""
    marker = out / MARKER
    if out.exists() and not out.is_dir():
        raise _fail(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        try:
            old = json.loads(marker.read_text())
        except FileNotFoundError:
            raise _fail(f"--out {out}: folder is not empty and holds no pipeline run") from None
        except (OSError, ValueError):
            raise _fail(f"--out {out}: unreadable {marker}") from None
        if old != settings:
            raise _fail(
                f"--out {out}: holds a pipeline run with other data or options; "
                "choose another folder (nothing was changed)"
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps(settings, indent=1) + "\n")
    except OSError as e:
        raise _fail(f"--out {out}: not writable: {e.strerror or e}") from None


def _stage(argv: list[str]) -> None:
    """Run one ``crank estimate`` stage through that command's own parser (its checks and
    defaults, exactly as ``crank estimate battery|cranking`` on the command line)."""
    parser = OneLineParser(prog="crank")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    estimate_cli.add_parser(sub)
    args = parser.parse_args(["estimate", *argv])
    args.func(args)


def run(args: argparse.Namespace) -> int:
    if not args.data.is_dir():
        raise _fail(f"--data {args.data}: not a folder")
    start = Path(args.start) if args.start not in (None, "thesis") else None
    try:
        refuse_nesting(args.out, "--out", {"--data": args.data, "--start": start}, ValueError)
    except ValueError as e:
        raise _fail(str(e)) from None
    temperatures = None if args.full else args.cranking_temperatures
    try:
        crank_files = cranking_records(args.data, temperatures)
    except StageError as e:
        raise _fail(str(e)) from None
    settings = {
        "data": str(args.data.resolve()),
        "cranking_records": [f.name for f in crank_files],
        "starts": args.starts,
        "budget_s": args.budget_s,
        "start": args.start,
        "workers": args.workers,
        "joint": args.joint,
        "profile_check": args.profile_check,
    }
    _check_out(args.out, settings)
    battery, cranking = args.out / "battery", args.out / "cranking"
    common = ["--workers", str(args.workers), "--no-report"]
    if not args.profile_check:
        common.append("--no-profile-check")
    if args.start is not None:
        common += ["--start", args.start]
    if args.starts is not None:
        common += ["--starts", str(args.starts)]
    if args.budget_s is not None:
        common += ["--budget-s", repr(args.budget_s)]
    say = sys.stderr.write
    say(f"pipeline 1/3: battery stage on {args.data} -> {battery}\n")
    _stage(["battery", "--data", str(args.data), "--out", str(battery), *common])
    say(f"pipeline 2/3: Model 2 cranking stage on {len(crank_files)} records -> {cranking}\n")
    extra = ["--joint" if args.joint else "--no-joint"]
    _stage(
        [
            "cranking",
            "--model",
            "2",
            "--data",
            *map(str, crank_files),
            "--battery",
            str(battery / "parameters.json"),
            "--out",
            str(cranking),
            *common,
            *extra,
        ]
    )
    say("pipeline 3/3: report\n")
    page = write_report(args.out)
    print(f"pipeline: wrote {page}")
    return 0
