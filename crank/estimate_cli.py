"""``crank estimate battery|cranking``: fit the FMUs to cranking records (thesis ch. 4).

    crank estimate battery --data data/default_campaign --out out/battery
    crank estimate cranking --model 2 --data data/default_campaign \\
        --battery out/battery/parameters.json --out out/cranking

Every input is checked before any simulation (one-line errors, exit status 2); a rerun with
the same ``--out`` and the same inputs resumes from the checkpoints there; another run's
folder, or a folder of other files, is refused rather than overwritten.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from cranking import artifacts
from estimation import execution, progress, stage_inputs, stages, structure
from estimation.checks import DataError
from estimation.identifiability import JACOBIAN
from estimation.model_error import diagnosis_summary
from estimation.report import write_report
from estimation.sensors import DEFAULT_ACCURACY, format_accuracy, parse_accuracy
from estimation.space import ParameterSpace
from fmus.parameters import ParameterError, load

from .cli_errors import InterruptGuard
from .options import add_multistart, add_workers, count, number

RUN_FILE = "run.json"


def _share(text: str) -> float:
    return number("--verify-share", lambda v: 0.0 <= v < 1.0, "in [0, 1)")(text)


def _names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated FMU.name values, got {text!r}")
    return names


def _outputs(text: str) -> tuple[str, ...]:
    names = _names(text)
    bad = [n for n in names if n not in ("rpm", "I", "U_b")]
    if bad or "rpm" not in names:
        raise argparse.ArgumentTypeError(
            f"--outputs must be rpm optionally with I and U_b (e.g. rpm,I), got {text!r}"
        )
    return names


def add_parser(sub):
    """Add ``estimate battery|cranking`` to ``sub``; returns the stages' sub-parsers (where
    ``crank estimate pipeline`` goes, `pipeline_cli.add_parser`)."""
    p = sub.add_parser(
        "estimate",
        help="fit FMU parameters to cranking records (battery, then cranking stage)",
        description="Prediction-error fits per record with standard deviations, thesis "
        "(4.1)/(4.2) weighting, identifiability report and verification on held-out records.",
    )
    stage_parsers = p.add_subparsers(dest="stage", required=True)
    for stage in ("battery", "cranking"):
        s = stage_parsers.add_parser(
            stage, help=f"the {stage} stage (thesis §4.{2 if stage == 'battery' else 3})"
        )
        if stage == "cranking":
            s.add_argument("--model", type=int, choices=(1, 2), default=2, help="thesis model")
            s.add_argument(
                "--battery",
                type=Path,
                required=True,
                help="battery parameters (the battery stage's parameters.json)",
            )
            s.add_argument(
                "--outputs",
                type=_outputs,
                default=("rpm",),
                help="fitted outputs: rpm, optionally with I and U_b (default rpm)",
            )
        else:
            s.add_argument(
                "--structure",
                choices=("select", "thesis", "kinetic", "kinetic+E_m0"),
                default="select",
                help="battery structure (docs/battery.md): thesis (MODEL.md §1), kinetic "
                "(+ charge-transfer overpotential B12), kinetic+E_m0 (and E_m0, the EMF's "
                "temperature weight w_E, B1', and the exchange current's SOC power gamma_k, "
                "B12', fitted), or "
                "select: fit all three, compare AIC and held-out Fit, keep one (default)",
            )
        s.add_argument(
            "--data", type=Path, nargs="+", required=True, help="record files and/or folders"
        )
        s.add_argument("--out", type=Path, required=True, help="output folder (resumed)")
        s.add_argument("--free", type=_names, help="comma-separated FMU.name (default: thesis set)")
        s.add_argument(
            "--start", help="start values: a parameter file, or 'thesis' (Tables 4.2/4.4)"
        )
        s.add_argument(
            "--verify-share",
            type=_share,
            default=1.0 / 3.0,
            help="share of records per temperature held out for verification (default 1/3)",
        )
        s.add_argument(
            "--max-nfev",
            type=count("--max-nfev"),
            default=30 if stage == "battery" else 25,
            help="most least-squares iterations (function evaluations) per fit",
        )
        add_multistart(s)
        s.add_argument(
            "--joint",
            action=argparse.BooleanOptionalAction,
            default=stage == "cranking",
            help="also fit all estimation records jointly with shared parameters; its result "
            "is then parameters.json (default: on for the cranking stage, whose per-parameter "
            "(4.1) mixture of records' friction constants fits no record)",
        )
        s.add_argument(
            "--profile-check",
            action=argparse.BooleanOptionalAction,
            default=True,
            help="hold each parameter the final fit calls determined at ±max(10 %%, 2σ), "
            "refit the others, and call it undetermined where that costs less than "
            "χ²₁,0.95 (default on; --no-profile-check saves its 2 refits per parameter)",
        )
        s.add_argument(
            "--fix-undetermined",
            action="store_true",
            help="refit each record with its undetermined parameters fixed at the start values",
        )
        s.add_argument("--seed", type=count("--seed", 0), default=0, help="multi-start seed")
        add_workers(s, "--workers")
        s.add_argument(
            "--scheduler",
            help="Dask scheduler address, or 'local' for a LocalCluster of --workers processes",
        )
        s.add_argument(
            "--sensor-accuracy",
            metavar="CH=SIGMA,…",
            help="1σ constant offsets of the sensors in SI (U_b [V], I [A], omega [rad/s]), "
            "e.g. U_b=0.01,I=2; overrides the records' 'sensor_accuracy' metadata "
            f"(default where neither says: {format_accuracy(DEFAULT_ACCURACY)})",
        )
        s.add_argument(
            "--no-report", action="store_true", help="do not write report.html at the end"
        )
        s.set_defaults(func=run)
    return stage_parsers


class EstimateError(ValueError):
    """A bad option or input file; ``crank``'s main prints it as one line, exit status 2."""


def _fail(text: str) -> EstimateError:
    return EstimateError(text)


def _check_out(out: Path, key: str, inputs: dict[str, list[Path]], made_of: dict[str, Any]) -> None:
    """--out must be new, empty, or a folder of the same run (then it is resumed), and hold
    none of the run's ``inputs`` ({option: files}): the stage writes parameters.json, tables
    and signals/*.csv there, over a start file or record of the same name.

    Changes nothing: `_make_out` creates the folder once the records have passed."""
    for option, paths in inputs.items():
        for path in paths:
            if out.is_dir() and path.resolve().is_relative_to(out.resolve()):
                raise _fail(
                    f"--out {out}: holds the {option} file {path} this run reads (the run "
                    "writes into that folder); choose another --out or move the file"
                )
    run_file = out / "checkpoints" / RUN_FILE
    if out.exists() and not out.is_dir():
        raise _fail(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not run_file.is_file():
            raise _fail(f"--out {out}: folder is not empty and holds no estimation run")
        try:
            old = json.loads(run_file.read_text())
            old_key = old["key"]
        except (OSError, ValueError, KeyError, TypeError):
            raise _fail(f"--out {out}: unreadable {run_file}") from None
        if old_key != key:
            raise _fail(
                f"--out {out}: holds a run with other data or options "
                f"({_differences(old.get('made_of'), made_of)}); choose another folder or the "
                "same options (nothing was changed)"
            )
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise _fail(f"--out {out}: not writable: {existing} is read-only for this user")


def _make_out(out: Path) -> None:
    try:
        (out / "checkpoints").mkdir(parents=True, exist_ok=True)
        probe = out / "checkpoints" / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise _fail(f"--out {out}: not writable: {e.strerror or e}") from None


def _run_key(files: list[Path], settings: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The key of a run (what a resume must match) and what it is made of: the settings and
    each record's name and content hash (kept in run.json, so that a refused resume can say
    what differs)."""
    h = hashlib.sha256()
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    records = {}
    for f in files:
        h.update(f.name.encode())
        digest = hashlib.sha256(f.read_bytes()).digest()
        h.update(digest)
        records[f.name] = digest.hex()[:16]
    made_of = {"settings": json.loads(json.dumps(settings, default=str)), "records": records}
    return h.hexdigest()[:16], made_of


def _differences(old: Any, new: dict[str, Any]) -> str:
    """What differs between an earlier run's ``made_of`` and this one's, for a person."""
    if not isinstance(old, dict):
        return "other data or options"
    said = []
    before, now = old.get("settings") or {}, new["settings"]
    for name in sorted(set(before) | set(now)):
        if before.get(name) != now.get(name):
            said.append(f"{name} {before.get(name)!r} -> {now.get(name)!r}")
    records_before, records_now = old.get("records") or {}, new["records"]
    for name in sorted(set(records_before) | set(records_now)):
        if name not in records_now:
            said.append(f"record {name} no longer given")
        elif name not in records_before:
            said.append(f"record {name} new")
        elif records_before[name] != records_now[name]:
            said.append(f"record {name} changed")
    return "; ".join(said[:5]) + ("; …" if len(said) > 5 else "") or "other data or options"


def _battery_file(path: Path):
    params = load(path)
    others = sorted(k for k in params if k != "Battery")
    if others or "Battery" not in params:
        held = ", ".join(others) or "no Battery section"
        raise _fail(
            f"--battery {path}: expected the battery stage's parameters (Battery only), "
            f"found {held}"
        )
    return params


def _accuracy_option(text: str | None) -> dict[str, float] | None:
    if text is None:
        return None
    try:
        return parse_accuracy(text, "--sensor-accuracy")
    except DataError as e:
        raise _fail(str(e)) from None


def _checked_inputs(files: list[Path], options, verify_share: float) -> list:
    """The records loaded, checked, windowed and split (``stage_inputs.prepare``), and the free
    parameters checked against the first one's parameter set; one-line errors."""
    try:
        inputs = stage_inputs.prepare(
            files, options.stage, verify_share, options.sensor_accuracy, options.outputs
        )
        ParameterSpace.from_keys(options.free, stage_inputs.base_parameters(options, inputs[0]))
    except (stage_inputs.StageError, ParameterError) as e:
        raise _fail(str(e)) from None
    return inputs


def run(args: argparse.Namespace) -> int:
    try:
        start, start_label = stage_inputs.start_set(args.start)
    except ParameterError as e:
        raise _fail(f"--start: {e}") from None
    model = getattr(args, "model", None)
    stage = args.stage
    battery = _battery_file(args.battery) if stage == "cranking" else None
    free = args.free or (
        stage_inputs.BATTERY_FREE if stage == "battery" else stage_inputs.CRANKING_FREE[model]
    )
    options = stage_inputs.StageOptions(
        stage=stage,
        model=model if stage == "cranking" else None,
        free=tuple(free),
        start=start,
        start_label=start_label,
        battery=battery,
        outputs=tuple(args.outputs) if stage == "cranking" else ("U_b",),
        verify_share=args.verify_share,
        max_nfev=args.max_nfev,
        starts=args.starts,
        budget_s=args.budget_s,
        seed=args.seed,
        fd_step=1e-4 if stage == "battery" else 1e-2,
        joint=args.joint,
        fix_undetermined=args.fix_undetermined,
        profile_check=args.profile_check,
        sensor_accuracy=_accuracy_option(args.sensor_accuracy),
    )
    components = stage_inputs.components(options) if stage == "cranking" else ("Battery",)
    for key in options.free:
        fmu = key.partition(".")[0]
        if fmu not in components:
            raise _fail(
                f"--free {key}: not a parameter of the {stage} stage "
                f"(its FMUs: {', '.join(components)})"
            )
    try:
        files = stage_inputs.collect_files(args.data)
    except stage_inputs.StageError as e:
        raise _fail(str(e)) from None
    if stage == "battery":
        paths = {"fmu": artifacts.fmu_path("Battery").resolve()}
    else:
        paths = {"ssp": artifacts.ssp_path(model).resolve()}
    settings = {
        **options.settings(),
        "stage": stage,
        "model": options.model,
        "free": list(options.free),
        "start": start,
        "battery": battery,
        "outputs": list(options.outputs),
        "structure": getattr(args, "structure", None),
    }
    key, made_of = _run_key(files, settings)
    start_file = args.start not in (None, "thesis")
    given = {"--data": files, "--start": [Path(args.start)] if start_file else []}
    if stage == "cranking":
        given["--battery"] = [args.battery]
    _check_out(args.out, key, given, made_of)  # before any worker starts: fails at once
    try:
        # Ctrl-C only sets a flag, honoured between simulations (check_interrupt): finished
        # evaluations stay in the checkpoints and the same command resumes.  The workers
        # start (and make their FMU instances) while this process loads the records.
        with (
            InterruptGuard(),
            execution.executor(
                args.workers, args.scheduler, stage_inputs.warm_up(options, paths)
            ) as ex,
        ):
            inputs = _checked_inputs(files, options, args.verify_share)
            n_est = sum(i.role == "estimation" for i in inputs)
            reporter = progress.Reporter(
                f"estimate {stage}" + (f" (Model {model})" if model else ""),
                n_est + int(args.joint and n_est >= 2),
            )
            _make_out(args.out)
            run_file = args.out / "checkpoints" / RUN_FILE
            run_file.write_text(json.dumps({"key": key, "made_of": made_of}, indent=1) + "\n")
            reporter.note(
                f"{len(inputs)} records ({n_est} estimation, {len(inputs) - n_est} "
                f"verification), {len(options.free)} free parameters"
                + (" and each battery structure's own" if stage == "battery" else "")
                + f", {args.workers} worker(s)"
                + (f", scheduler {args.scheduler}" if args.scheduler else "")
            )
            if stage == "battery":
                names = structure.structure_names(args.structure)
                result = structure.run_structure(
                    inputs, options, args.out, paths, names, ex, args.workers, reporter
                )
            else:
                result = stages.run_stage(
                    inputs, options, args.out, paths, ex, args.workers, reporter
                )
    except execution.SchedulerError as e:
        raise _fail(str(e)) from None
    _print_result(result, args.out)
    if not args.no_report:
        _write_report(args.out)
    return 0


def _write_report(out: Path) -> None:
    """The report: tables, figures and report.html (estimation.report)."""
    path = write_report(out)
    print(f"  wrote {path}")


def _print_result(result, out: Path) -> None:
    d = result.to_dict()
    print(f"{d['stage']} stage" + (f", Model {d['model']}" if d["model"] else ""))
    print("  parameter                 estimate        std     records  source")
    for name, w in d["weighted"].items():
        std = "-" if w["std"] is None else f"{w['std']:.3g}"
        print(
            f"  {name:24s} {w['final']:11.5g} {std:>10s} {w['records_used']:5d}/"
            f"{w['records_used'] + w['records_excluded']:<3d} {w['source']}"
        )
    ident = d["identifiability"]
    if ident["undetermined"]:
        print(f"  undetermined by the data: {', '.join(ident['undetermined'])}")
    beyond = {n: m for n, m in (ident.get("methods") or {}).items() if m != [JACOBIAN]}
    for name, methods in beyond.items():
        print(f"    {name}: found by {', '.join(methods)}")
    for expression, why in (ident.get("rejected_combinations") or {}).items():
        print(f"  not determined after all: {expression} ({why})")
    for c in ident["combinations"]:
        rel = "?" if c["rel_std"] is None else f"{100 * c['rel_std']:.1f} %"
        print(f"  determined combination: {c['expression']} = {c['value']:.5g} (± {rel})")
    failed = [r for r in d["records"] if r["status"] != "ok"]
    for r in failed:
        print(f"  FAILED {r['file']}: {r['error']}")
    if ident.get("source") == "joint fit":
        print(
            "  parameters.json: the joint fit; per-record fits leave undetermined: "
            + (", ".join(ident["undetermined_by_records"]) or "none")
        )
    for v in d["verification"]:
        if v["fit"]:
            fits = ", ".join(f"{k} {m['fit_percent']:.1f} %" for k, m in v["fit"].items())
            others = [
                f"{label} set {fit[k]['fit_percent']:.1f} %"
                for label, fit in (v.get("compared_fit") or {}).items()
                for k in list(v["fit"])[:1]
                if k in fit
            ]
            more = f" (for comparison: {', '.join(others)})" if others else ""
            print(f"  verification {Path(v['file']).name}: {fits}{more}")
    _print_structure(d)
    print(f"  wrote {out / 'estimates.json'}, {out / 'parameters.json'}, {out / 'signals'}/")


def _print_structure(d: dict[str, Any]) -> None:
    """The battery structure's selection table and the model-error verdicts (the stage's σ,
    and what a diagnosis with its final set inherits: ``model_error.diagnosis``), if any."""
    sel = d.get("structure_selection") or {}
    rows = sel.get("candidates") or {}
    if rows:
        print(f"  structure: {sel['structure']} ({sel['reason']})")
        for name, row in rows.items():
            aic = "-" if row["aic"] is None else f"{row['aic']:.6g}"
            fit = "-" if row["fit_mean"] is None else f"{row['fit_mean']:.2f} %"
            held = row["held_out_fit_mean"]
            held_text = (
                "-" if held is None else f"{held:.2f} % (min {row['held_out_fit_min']:.2f} %)"
            )
            if row.get("stopped"):
                held_text += f" (stopped: {row['stopped']})"
            print(f"    {name:14s} AIC {aic:>12s}  Fit {fit:>8s}  held-out {held_text}")
    me = d.get("model_error") or {}
    if me.get("misfit"):
        print(f"  model error: {me['note']} (x{me['inflation']:.3g})")
    if me.get("diagnosis"):
        print(f"  model error for a diagnosis: {diagnosis_summary(me['diagnosis'])}")
