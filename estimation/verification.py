"""The simulations after a stage's fits: the held-out records' Fit and ``signals/*.csv``.

Every record is simulated at its estimate and at the start values, a held-out record also
at each compared set (the (4.1) and GLS combinations); each point once, for its Fit and its
signals alike, all side by side on the stage's executor.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.console import check_interrupt

from .final_estimate import full_u
from .fit_tasks import failure_line
from .stage_inputs import RecordInput
from .stage_result import record_entry


def tail_points(shown, outcomes, final_u, compared, space) -> list[tuple[RecordInput, str, Any]]:
    """The simulations after the fits, one task each, as (record, tag, scaled point): every
    record at its estimate ("simulated": a held-out record's is the final one, an estimation
    record's its own fit) and at the start values; a held-out record also at each
    ``compared`` set.  Each point is simulated once, for its Fit and its signals alike."""
    tail = []
    for i in shown:
        own = final_u if i.role == "verification" else full_u(outcomes[i.stem]["result"], space)
        tail += [(i, "simulated", own), (i, "start", space.x0())]
        if i.role == "verification":
            tail += [(i, label, u) for label, u in compared.items()]
    return tail


def simulate_at(residuals, u: np.ndarray) -> tuple[dict[str, np.ndarray] | str, float]:
    """Worker entry point: (the simulation at ``u``, or its failure in one line; seconds)."""
    t0 = time.perf_counter()
    try:
        sim: dict[str, np.ndarray] | str = residuals.simulate(u)
    except Exception as e:
        check_interrupt()
        sim = failure_line(e)
    return sim, time.perf_counter() - t0


def verification_entry(rec: RecordInput, residuals, sims, compared: list[str]) -> dict[str, Any]:
    """A held-out record's Fit at the final estimate, at the start values and at each
    ``compared`` set (the thesis's (4.1) set, the GLS combination) for comparison, from the
    tail's simulations (``tail_points``); failed if the final estimate's simulation fails."""
    entry = record_entry(rec, None, None, 0.0)
    final, _ = sims["simulated"]
    if isinstance(final, str):
        entry.update(status="failed", error=final)
        return entry

    def figures(tag: str) -> dict[str, Any]:
        sim, _ = sims[tag]
        return {} if isinstance(sim, str) else residuals.figures(sim)

    entry["fit"] = figures("simulated")
    entry["start_fit"] = figures("start")
    entry["compared_fit"] = {label: figures(label) for label in compared}
    entry["samples"] = residuals.n
    entry["wall_time_s"] = sum(sims[t][1] for t in ("simulated", "start", *compared))
    return entry


def write_signals(path: Path, residuals, sims: dict[str, Any]) -> None:
    """time, measured, simulated at the estimate and at the start value, per output (a
    failed simulation's columns left out)."""
    measured = residuals.measured()
    cols = {"time [s]": measured["time"]}
    units = {"U_b": "V", "I": "A", "rpm": "rpm"}
    shown = list(
        dict.fromkeys([*residuals.outputs, *(k for k in ("U_b", "I", "rpm") if k in measured)])
    )
    for k in shown:
        cols[f"measured {k} [{units[k]}]"] = measured[k]
        for tag in ("simulated", "start"):
            s, _ = sims[tag]
            if not isinstance(s, str) and k in s:
                cols[f"{tag} {k} [{units[k]}]"] = s[k]
    header = ",".join(cols)
    np.savetxt(
        path,
        np.column_stack(list(cols.values())),
        delimiter=",",
        header=header,
        comments="",
        fmt="%.8g",
    )
