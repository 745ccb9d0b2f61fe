"""The main job's work by phase, counted from two runs' checkpoints and shown side by side.

Wall and CPU time on a shared machine move with the load (on 24 Dec 2026 the same simulation
cost 32 µs in the morning and 55 µs in the evening); the number of simulations does not.  This
script reads the evaluation checkpoints (``*.evals``: one record per distinct point a fit
simulated) of two finished ``crank estimate pipeline`` outputs, e.g. two
``benchmarks/main_job.py --keep`` folders of the code before and after a change, and prints
the simulations per phase of each with their ratio.  A joint point (``joint*.evals``, and the
battery stage's refit of the undetermined, ``final.evals``) simulates every estimation record
of its stage once and counts once per record.  Only fresh runs count right: a run resumed from
another run's checkpoints holds that run's points too.

    .venv/bin/python benchmarks/work_counts.py BEFORE_OUT AFTER_OUT
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib

sys.path.insert(0, str(benchlib.REPO))
from estimation.pickle_log import read_records


def _estimation_records(folder: Path) -> int:
    """Estimation records of the stage whose outputs are in ``folder`` (its estimates.json)."""
    est = json.loads((folder / "estimates.json").read_text(encoding="utf-8"))
    return sum(r.get("role") == "estimation" for r in est["records"])


def _phase(evals: Path) -> str:
    """The phase a checkpoint file belongs to: records' fits, joint fit or joint refit."""
    if evals.name.startswith("joint"):
        return "joint fit (all starts)"
    if evals.name.startswith("final"):
        return "refit of the undetermined"
    return "records' fits"


def counts(out: Path) -> dict[str, int]:
    """Simulations per phase of one pipeline output (``battery`` with its ``structures``,
    ``cranking``), as {"stage [structure]: phase": simulations}."""
    found: dict[str, int] = {}
    for checkpoints in sorted(out.rglob("checkpoints")):
        folder = checkpoints.parent
        rel = folder.relative_to(out).parts
        # structures/<name> or structures/screen/<name> (estimation.stage_inputs.SCREEN_RATE)
        below = rel[rel.index("structures") + 1 :] if "structures" in rel else ()
        label = rel[0] + (f" [{'/'.join(below)}]" if below else "")
        for evals in sorted(checkpoints.glob("*.evals")):
            records, _ = read_records(evals, 3)
            points = len({key for key, *_ in records})
            phase = _phase(evals)
            if phase != "records' fits":
                points *= _estimation_records(folder)
            key = f"{label}: {phase}"
            found[key] = found.get(key, 0) + points
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path, help="a finished pipeline --out folder")
    parser.add_argument("after", type=Path, help="another, e.g. of the changed code")
    args = parser.parse_args(argv)
    for folder in (args.before, args.after):
        # a folder that is no finished pipeline output would count as zero work, silently
        if not (folder / "pipeline.json").is_file():
            parser.error(f"{folder}: no pipeline.json (not a `crank estimate pipeline` output)")
    a, b = counts(args.before), counts(args.after)
    rows = [
        (k, a.get(k, 0), b.get(k, 0), benchlib.ratio(b.get(k, 0), a.get(k, 0))) for k in {**a, **b}
    ]
    rows.append(
        (
            "total",
            sum(a.values()),
            sum(b.values()),
            benchlib.ratio(sum(b.values()), sum(a.values())),
        )
    )
    print(benchlib.markdown_table(("phase", "before", "after", "after / before"), rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
