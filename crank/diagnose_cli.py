"""``crank diagnose``: battery condition from one cranking record, and a colder-start forecast.

    crank diagnose --record crank.csv --calibration cranking/parameters.json \\
        [--battery battery/parameters.json] [--sensors speed|speed+voltage] \\
        [--dbc J1939.dbc] [--crank N] [--speed-sensor 'J1939 EEC1'] \\
        [--temperature °C] [--forecast-temperatures=-20,-25] --out DIR

Every input is checked before any simulation; a bad one ends with one line naming the file,
field and value (exit status 2) and nothing in ``--out`` is touched.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cranking.outputs import atomic_path, check_output_dir, owned_by, write_text_atomic
from cranking.systems import system
from diagnosis import DEFAULT_FORECAST_TEMPERATURES_C, DEFAULT_SAMPLES, SENSORS
from diagnosis.calibration import load_calibration
from diagnosis.condition import prepare_record
from diagnosis.pipeline import diagnose
from diagnosis.report import diagnosis_json, figure, summary_text
from estimation import load_record
from estimation.checks import require_signals
from estimation.execution import executor
from estimation.j1939 import load_dbc
from estimation.onboard import OnboardOptions
from estimation.speed_sensor import sensor_from_text

from .cli_errors import InterruptGuard
from .diagnose_fleet_cli import add_fleet_options, run_fleet
from .options import add_workers, count, temperature, temperatures

OUTPUTS = ("diagnosis.json", "diagnosis.png", "summary.txt")
TOOL = "crank diagnose"
"""Value of diagnosis.json's "tool" key: marks a folder whose files this command may replace."""
_owned = owned_by("diagnosis.json", "tool", TOOL)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "diagnose",
        help="battery state of charge and health from one cranking record, with a forecast",
        description="Fit the battery's condition (SOC_0, R_00/R_00,new and, where the data tell, "
        "C_0/C_0,new) to one cranking record through the co-simulation, with the engine and "
        "starter at their calibration, and forecast whether the engine starts when colder.",
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--record",
        type=Path,
        help="cranking record (CSV/.mat) or on-board log (candump .log, Vector .asc/.blf, "
        "MDF 4 .mf4: J1939 decoded with the DBC)",
    )
    which.add_argument(
        "--records",
        help="a fleet's records: a folder, a glob pattern or a manifest .csv (columns file, "
        "vehicle, vehicle_type, time, temperature_C); every crank of every file, one table",
    )
    p.add_argument(
        "--dbc",
        type=Path,
        help="DBC of an on-board log's J1939 signals (default: the shipped J1939 DBC)",
    )
    p.add_argument(
        "--crank",
        type=count("--crank"),
        help="which crank of an on-board log (1 = the first; needed when it holds several)",
    )
    p.add_argument(
        "--calibration",
        type=_calibration,
        action="append",
        required=True,
        help="parameters.json of `crank estimate cranking` (engine and starter; may hold the "
        "new battery's Battery section too); with --records repeatable as TYPE=PATH, one per "
        "vehicle type",
    )
    p.add_argument(
        "--battery",
        type=Path,
        help="parameters.json of `crank estimate battery`: the new-battery reference "
        "(default: the calibration's Battery section, else the physical defaults)",
    )
    p.add_argument("--model", type=int, choices=(1, 2), help="default: from the calibration")
    p.add_argument("--sensors", choices=tuple(SENSORS), default="speed", help="signals fitted")
    p.add_argument(
        "--temperature", type=temperature(), help="ambient temperature [°C] (default: record's)"
    )
    p.add_argument(
        "--speed-sensor",
        type=_speed_sensor,
        help="what the record's speed is: 'J1939 EEC1' (mean over the last firing interval, "
        "20 ms, 0.125 rpm), '1 kHz test-cell sensor' (the instantaneous speed) or a line "
        "'NAME; period T s; window N firings|instantaneous; resolution Q rpm' (default: the "
        "record's metadata 'speed_sensor', else the test-cell sensor)",
    )
    default = ",".join(f"{t:+g}" for t in DEFAULT_FORECAST_TEMPERATURES_C)
    p.add_argument(
        "--forecast-temperatures",
        type=temperatures("--forecast-temperatures"),
        default=DEFAULT_FORECAST_TEMPERATURES_C,
        help=f"comma-separated [°C], with '=' for negative values (default: {default})",
    )
    p.add_argument(
        "--samples",
        type=count("--samples", 0, (MAX_SAMPLES, "each draw is a co-simulation per temperature")),
        default=DEFAULT_SAMPLES,
        help="scrambled-Sobol draws from the estimate's covariance per forecast temperature "
        f"(0: none; default {DEFAULT_SAMPLES})",
    )
    add_workers(p, "--workers")
    p.add_argument("--seed", type=count("--seed", 0), default=0, help="seed of the draws")
    add_fleet_options(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(func=run)


MAX_SAMPLES = 1000
"""Most forecast draws per temperature: the probability of a start is then known to about
±1.5 points, and each draw is a co-simulation of about a second (16 by default)."""


def _speed_sensor(text: str):
    """``--speed-sensor``: a preset or a description (argparse's one-line error otherwise)."""
    try:
        return sensor_from_text(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _calibration(text: str) -> tuple[str, Path]:
    """``PATH`` or ``TYPE=PATH`` (the calibration of one vehicle type, --records)."""
    vtype, sep, path = text.rpartition("=")
    if sep and not vtype:
        raise argparse.ArgumentTypeError(f"--calibration {text}: TYPE=PATH with an empty TYPE")
    return vtype, Path(path)


def run(args: argparse.Namespace) -> int:
    if args.dbc is not None:  # given, so checked: also where no record is an on-board log
        load_dbc(args.dbc)
    if args.records is not None:
        return run_fleet(args)
    if len(args.calibration) > 1 or args.calibration[0][0]:
        raise ValueError(
            "--calibration: one untyped parameters.json with --record (TYPE=PATH and repeated "
            "calibrations are for --records)"
        )
    args.calibration = args.calibration[0][1]
    for option, value in (
        ("--scheduler", args.scheduler),
        ("--design-temperature", args.design_temperature),
    ):
        if value is not None:
            raise ValueError(f"{option} is for --records (a fleet's batch)")

    given = {"--record": args.record, "--calibration": args.calibration, "--battery": args.battery}
    check_output_dir(args.out, OUTPUTS, "--out", _owned, given)
    cal = load_calibration(args.calibration, args.battery, args.model)
    record = load_record(args.record, onboard=OnboardOptions(args.dbc, args.crank))
    needed = tuple("omega" if k == "rpm" else k for k in SENSORS[args.sensors])
    require_signals(record, needed, f"{TOOL} --sensors {args.sensors}", file=str(args.record))
    prep = prepare_record(
        record,
        args.record,
        args.temperature,
        args.sensors,
        args.speed_sensor,
        cal.parameters[system(cal.model).engine]["n_cyl"],
    )
    t0 = time.perf_counter()

    def progress(message: str) -> None:
        print(f"diagnose [{time.perf_counter() - t0:5.1f} s]: {message}", file=sys.stderr)

    # Ctrl-C only sets a flag; the residuals and the forecast honour it between simulations
    # (orchestrator.console.check_interrupt), so it never lands inside an FMU call.
    with InterruptGuard(), executor(args.workers) as ex:
        result = diagnose(
            prep,
            cal,
            args.sensors,
            args.forecast_temperatures,
            args.samples,
            ex,
            args.seed,
            progress=progress,
        )
    result = {"tool": TOOL, **result}
    args.out.mkdir(parents=True, exist_ok=True)
    text = summary_text(result)
    with atomic_path(args.out / "diagnosis.png") as tmp:
        figure(result, tmp)
    write_text_atomic(args.out / "summary.txt", text + "\n")
    write_text_atomic(args.out / "diagnosis.json", diagnosis_json(result))
    print(text)
    for name in OUTPUTS:
        print(f"  wrote {args.out / name}")
    return 0
