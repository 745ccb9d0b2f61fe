"""``crank estimate capacity``: the cold-capacity law K_t(T) from a battery's capacity test.

    crank estimate capacity --data capacity.csv --out kt.json
    crank estimate battery --data records/ --start kt.json --out out/battery

The K_t table (``estimation.capacity_test``) is written as a parameter file of the package's
one format, with ``_K_t_source`` saying where it came from.  Given to the battery stage as
``--start`` it is the table of every fit and of the stage's parameters.json (which carries the
source on), and a diagnosis's forecast cools the battery by it.  ``--battery`` puts the table
into an existing battery file instead (the rest of it copied).  An existing ``--out`` is never
overwritten.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from estimation.capacity_test import kt_parameters, read_capacity_test, source_text
from fmus.parameters import load, merge, save
from fmus.physics.units import T_ZERO_CELSIUS


class CapacityError(ValueError):
    """A bad option or input; ``crank``'s main prints it as one line, exit status 2."""


def add_parser(stages) -> None:
    """Add ``capacity`` next to ``battery`` and ``cranking`` under ``crank estimate``."""
    p = stages.add_parser(
        "capacity",
        help="the K_t(T) table of the battery's cold capacity from its capacity test",
        description="Relative capacity K_t(T) = K_t(25 °C)·Q(T)/Q(25 °C) from the charge Q "
        "delivered to a cut-off at one current at several temperatures (docs/battery.md).",
    )
    p.add_argument(
        "--data",
        type=Path,
        required=True,
        help="capacity-test CSV: header temperature_C,charge_Ah, one row per test",
    )
    p.add_argument("--out", type=Path, required=True, help="parameter file to write (new)")
    p.add_argument(
        "--battery",
        type=Path,
        help="battery parameter file to put the table into (default: the table alone, "
        "anchored at the defaults' K_t(25 °C))",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.out.exists():
        raise CapacityError(
            f"--out {args.out}: exists; nothing was overwritten (choose a new file)"
        )
    if not args.out.parent.is_dir():
        raise CapacityError(f"--out {args.out}: folder {args.out.parent} does not exist")
    test = read_capacity_test(args.data)
    base = load(args.battery) if args.battery is not None else {}
    table = kt_parameters(test, base)
    params = merge(base, {"Battery": table}) if base else {"Battery": table}
    source = source_text(test, table)
    comment = f"K_t table from {test.source}" + (
        f", put into {args.battery}" if args.battery is not None else ""
    )
    save(params, args.out, comment=comment, kt_source=source)
    print(f"K_t(T) from {test.source}:")
    for i in range(1, 7):
        T = table[f"T_Kt_{i}"] - T_ZERO_CELSIUS
        print(f"  {T:+7.2f} °C  K_t {table[f'K_t_{i}']:.4f}")
    print(f"  wrote {args.out}")
    return 0
