"""The option parsers every ``crank`` sub-command shares (argparse ``type=`` callables).

Each parser names its option in the message it raises, so that argparse (`OneLineParser`)
ends a bad value with one line, exit status 2: ``--seed must be >= 0, got '-1'``.  The
sub-command modules (``cli``, ``estimate_cli``, ``pipeline_cli``, ``diagnose_cli``,
``diagnose_fleet_cli``) import them from here, not from each other.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable

from estimation.multistart import HITS, MAX_STARTS, MultiStart
from orchestrator.console import number, positive

TEMPERATURE_RANGE_C = (-40.0, 80.0)
"""Ambient temperatures the models are parameterised for [°C] (open interval)."""

MAX_WORKERS = 4 * (os.cpu_count() or 1)
"""Most worker processes: 4 per CPU.  More only compete for the CPUs while each takes its
interpreter and FMU instances (about 100 MB); ``--workers 1000`` would spawn 1000 of them."""


def non_negative(option: str) -> Callable[[str], float]:
    return number(option, lambda v: v >= 0, ">= 0")


def _in_temperature_range(value: float) -> bool:
    low, high = TEMPERATURE_RANGE_C
    return low < value < high


def temperature(option: str = "--temperature") -> Callable[[str], float]:
    """One ambient temperature [°C] within `TEMPERATURE_RANGE_C`."""
    low, high = TEMPERATURE_RANGE_C
    return number(
        option, _in_temperature_range, f"in °C within the model's range ({low:g}, {high:g})"
    )


state_of_charge = number("--soc", lambda v: 0.0 < v <= 1.0, "in (0, 1]")
"""``--soc``: the state of charge at the start, in (0, 1]."""


def count(
    name: str, minimum: int = 1, maximum: tuple[int, str] | None = None
) -> Callable[[str], int]:
    """An integer option of at least ``minimum``; ``maximum`` = (limit, why) bounds it."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be >= {minimum}, got {text!r}")
        if maximum is not None and value > maximum[0]:
            raise argparse.ArgumentTypeError(f"{name} {text}: at most {maximum[0]} ({maximum[1]})")
        return value

    return parse


def workers(name: str) -> Callable[[str], int]:
    """``--workers`` / ``--jobs``: worker processes, 1 … `MAX_WORKERS`."""
    cpus = os.cpu_count() or 1
    why = f"4 per CPU of this machine, which has {cpus}: more processes only compete for them"
    return count(name, 1, (MAX_WORKERS, why))


def add_workers(parser: argparse.ArgumentParser, name: str = "--workers") -> None:
    """The worker-processes option of a sub-command (``--workers``, ``crank campaign``'s
    ``--jobs``): one per CPU by default, at most `MAX_WORKERS`."""
    parser.add_argument(
        name,
        type=workers(name),
        default=os.cpu_count() or 1,
        help="worker processes (default: number of CPUs)",
    )


def add_multistart(parser: argparse.ArgumentParser, stage_default: bool = True) -> None:
    """The multi-start phase's limits (``estimation.multistart``): ``--starts`` and
    ``--budget-s``.  ``stage_default`` False leaves ``--starts`` unset (None) for a command
    that hands it on to stages with their own default (``crank estimate pipeline``)."""
    parser.add_argument(
        "--starts",
        type=count("--starts", 1, (MAX_STARTS, "each start is a local fit")),
        default=MultiStart.starts if stage_default else None,
        help="most starts of each fit's multi-start phase: the start values and "
        "scrambled-Sobol points within the bounds; it stops earlier once the best cost is "
        f"reached by {HITS} starts (1: a local fit only; default "
        + (f"{MultiStart.starts})" if stage_default else "each stage's own)"),
    )
    parser.add_argument(
        "--budget-s",
        type=positive("--budget-s"),
        help="wall-time budget [s] of each fit's multi-start phase (default: none)",
    )


def number_list(
    option: str,
    what: str,
    example: str,
    ok: Callable[[float], bool],
    allowed: str,
    unit: str = "",
    unique: bool = False,
    note: str = "",
) -> Callable[[str], tuple[float, ...]]:
    """Comma-separated finite numbers, each satisfying ``ok`` (``allowed`` names the range);
    ``what``, ``note`` and ``example`` go into the message of a value that is not a number,
    ``unit`` after each value quoted, ``unique`` refuses repeats."""

    def parse(text: str) -> tuple[float, ...]:
        values: list[float] = []
        for item in text.split(","):
            shown = item.strip()
            try:
                value = float(item)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{option} must be comma-separated {what} ({note}e.g. {option}={example}), "
                    f"got {shown!r} in {text!r}"
                ) from None
            if not (math.isfinite(value) and ok(value)):
                raise argparse.ArgumentTypeError(f"{option}: {shown!r}{unit} is outside {allowed}")
            if unique and value in values:
                raise argparse.ArgumentTypeError(f"{option}: {shown!r}{unit} is repeated")
            values.append(value)
        return tuple(values)

    return parse


def temperatures(option: str = "--temperatures") -> Callable[[str], tuple[float, ...]]:
    """Distinct ambient temperatures [°C], e.g. ``--temperatures=-20,0,20``."""
    low, high = TEMPERATURE_RANGE_C
    return number_list(
        option,
        "°C values",
        "-20,0,20",
        _in_temperature_range,
        f"the model's range ({low:g}, {high:g}) °C",
        unit=" °C",
        unique=True,
    )


compression_spread = number_list(
    "--compression-spread",
    "numbers",
    "0.03,-0.02,0,0.01,-0.02",
    lambda v: -0.2 <= v <= 0.2,
    "[-0.2, 0.2]",
    note="one per cylinder, ",
)
"""``--compression-spread``: per-cylinder relative deviations of r_c, e.g. 0.03,-0.02,0,0,0."""
