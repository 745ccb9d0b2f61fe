"""CSV tables of a stage's result, laid out like thesis Tables 4.2 (battery) and 4.4 (cranking).

* ``table_weighted.csv`` — one row per free parameter: start value, weighted value (4.1) and
  its standard deviation (4.2), relative std, the number of records that entered the weighting,
  and whether the data determine the parameter (Table 4.2/4.4 plus the start and the verdict).
* ``table_records.csv`` — one row per record (sorted by temperature, warm first, as the thesis
  lists its campaign): role, temperature, SOC_0, status, each parameter's value, std and flag,
  the fit at the start values and at the estimate, FPE, cost (the data of Figs. 4.3, 4.11–4.17).
* ``table_verification.csv`` — the held-out records' fit with the final parameters
  (parameters.json), at the start values and with each compared set ((4.1), GLS).

Numbers are written with ``repr`` precision so that a table reads back to the exact values of
estimates.json.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from fmus.spec import SPECS

from .outputs import number


def unit_of(name: str) -> str:
    """SI unit of a free parameter named ``FMU.name`` (from the FMU spec), '' if unknown."""
    fmu, _, par = name.partition(".")
    spec = SPECS.get(fmu)
    var = spec.by_name.get(par) if spec else None
    return var.unit if var else ""


def undetermined(estimates: dict[str, Any]) -> dict[str, str]:
    """Free parameters that no estimation record determines, each with the records' reasons.

    The stage lists them in ``identifiability.undetermined``; a parameter without a weighted
    value is undetermined too, since no record entered (4.1) for it.
    """
    ident = estimates.get("identifiability") or {}
    listed = set(ident.get("undetermined") or [])
    if _joint_verdict(estimates) is not None:
        return {n: joint_reasons(estimates, n) for n in estimates["free"] if n in listed}
    weighted = estimates.get("weighted") or {}
    for name in estimates["free"]:
        entry = weighted.get(name)
        if not isinstance(entry, dict) or not math.isfinite(number(entry.get("value"))):
            listed.add(name)
    return {n: reasons(estimates, n) for n in estimates["free"] if n in listed}


def _joint_verdict(estimates: dict[str, Any]) -> dict[str, Any] | None:
    """The joint fit's identifiability (its first pass when it fixed parameters) when the
    stage's verdict is the joint fit's, else None."""
    if (estimates.get("identifiability") or {}).get("source") != "joint fit":
        return None
    joint = estimates.get("joint") or {}
    first = joint.get("first_pass") or joint
    return first.get("identifiability") or {}


def joint_reasons(estimates: dict[str, Any], name: str) -> str:
    """Why the joint fit leaves ``name`` undetermined (and that it was then fixed)."""
    verdict = _joint_verdict(estimates) or {}
    given = (verdict.get("reasons") or {}).get(name) or []
    text = "; ".join(dict.fromkeys(given)) or "undetermined"
    methods = (verdict.get("methods") or {}).get(name)
    if methods:
        text += f" [found by: {', '.join(methods)}]"
    fixed = (estimates.get("joint") or {}).get("fixed_undetermined") or []
    return f"joint fit: {text}" + ("; then fixed at its start value" if name in fixed else "")


def _reason_class(why: str) -> str:
    """A record's reason without its numbers, so that records can be counted per reason."""
    if why.startswith("relative std"):
        return "relative std > 100 %"
    if why.startswith("effect of a 100 % change"):
        return "effect of a 100 % change below the noise"
    m = re.match(r"\|corr\| [0-9.]+ with (\S+)", why)
    return f"|corr| > 0.95 with {m[1]}" if m else why


def reasons(estimates: dict[str, Any], name: str) -> str:
    """Why the estimation records leave ``name`` undetermined, counted over the records."""
    fitted = [r for r in estimation_records(estimates) if r.get("status", "ok") == "ok"]
    counts: dict[str, int] = {}
    for r in fitted:
        given = ((r.get("identifiability") or {}).get("reasons") or {}).get(name) or []
        for why in dict.fromkeys(_reason_class(w) for w in given):
            counts[why] = counts.get(why, 0) + 1
    return "; ".join(f"{why} in {k} of {len(fitted)} records" for why, k in counts.items())


def estimation_records(estimates: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in estimates["records"] if r.get("role", "estimation") == "estimation"]


def record_flag(parameter: dict[str, Any] | None) -> str:
    """``ok``, ``at bound`` or ``undetermined`` for one record's parameter entry."""
    if not parameter:
        return "missing"
    if parameter.get("at_bound"):
        return "at bound"
    if parameter.get("identifiable") is False:
        return "undetermined"
    return "ok"


def sorted_records(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Records warm to cold, then by file name (the thesis's order of its campaign)."""

    def key(r: dict[str, Any]) -> tuple[float, str]:
        t = number(r.get("temperature_C"))
        return (-t if math.isfinite(t) else math.inf, str(r.get("file")))

    return sorted(records, key=key)


def fit_percent(fit: dict[str, Any] | None, output: str) -> float:
    """``fit[output]["fit_percent"]`` or NaN when absent."""
    entry = (fit or {}).get(output)
    return number(entry.get("fit_percent")) if isinstance(entry, dict) else math.nan


def final_fit(estimates: dict[str, Any], record: dict[str, Any]) -> dict[str, Any]:
    """A record's fit at the estimate: its own fit, or for a held-out record the fit at the
    weighted estimate from the verification list."""
    if record.get("role") == "verification":
        for v in estimates.get("verification") or []:
            if v.get("file") == record["file"] and v.get("fit"):
                return v["fit"]
    return record.get("fit") or {}


def weighted_rows(estimates: dict[str, Any]) -> list[dict[str, Any]]:
    """Rows of Table 4.2/4.4: one per free parameter."""
    weighted = estimates.get("weighted") or {}
    start = estimates.get("start") or {}
    verdicts = undetermined(estimates)
    rows = []
    for name in estimates["free"]:
        entry = weighted.get(name) or {}
        value, std = number(entry.get("value")), number(entry.get("std"))
        rel = 100.0 * std / abs(value) if value and math.isfinite(value) else math.nan
        rows.append(
            {
                "parameter": name,
                "unit": unit_of(name),
                "start": number(start.get(name)),
                "value": value,
                "std": std,
                "rel_std_percent": rel,
                "records_used": entry.get("records_used", ""),
                "records_excluded": entry.get("records_excluded", ""),
                "determined": "no" if name in verdicts else "yes",
                "reason": verdicts.get(name, ""),
            }
        )
    return rows


def record_rows(estimates: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per record, with every free parameter's value, std and flag and the fits."""
    outputs = estimates.get("outputs") or []
    rows = []
    for r in sorted_records(estimates["records"]):
        row: dict[str, Any] = {
            "file": r["file"],
            "role": r.get("role", ""),
            "temperature_C": number(r.get("temperature_C")),
            "SOC_0": number(r.get("SOC_0")),
            "status": r.get("status", ""),
            "error": r.get("error") or "",
            "samples": r.get("samples", ""),
            "duration_s": number(r.get("duration_s")),
            "wall_time_s": number(r.get("wall_time_s")),
            "nfev": r.get("nfev", ""),
        }
        parameters = r.get("parameters") or {}
        for name in estimates["free"]:
            p = parameters.get(name)
            row[f"{name} value"] = number((p or {}).get("value"))
            row[f"{name} std"] = number((p or {}).get("std"))
            row[f"{name} flag"] = record_flag(p)
        for out in outputs:
            row[f"{out} fit start [%]"] = fit_percent(r.get("start_fit"), out)
            row[f"{out} fit [%]"] = fit_percent(final_fit(estimates, r), out)
        row["fpe"] = number(r.get("fpe"))
        row["ssr"] = number(r.get("ssr"))
        rows.append(row)
    return rows


def verification_rows(estimates: dict[str, Any]) -> list[dict[str, Any]]:
    """The held-out records' fit at the weighted estimate, with their conditions."""
    by_file = {r["file"]: r for r in estimates["records"]}
    outputs = estimates.get("outputs") or []
    rows = []
    for v in estimates.get("verification") or []:
        r = by_file.get(v.get("file"), {})
        row: dict[str, Any] = {
            "file": v.get("file", ""),
            "temperature_C": number(v.get("temperature_C", r.get("temperature_C"))),
            "SOC_0": number(v.get("SOC_0", r.get("SOC_0"))),
            "status": v.get("status", "ok"),
            "error": v.get("error") or "",
        }
        for out in outputs:
            row[f"{out} fit [%]"] = fit_percent(v.get("fit"), out)
            row[f"{out} fit start [%]"] = fit_percent(v.get("start_fit"), out)
            for label in compared_sets(estimates):
                compared = (v.get("compared_fit") or {}).get(label)
                row[f"{out} fit {label} [%]"] = fit_percent(compared, out)
        rows.append(row)
    return rows


def compared_sets(estimates: dict[str, Any]) -> list[str]:
    """Labels of the parameter sets verified next to the final one ((4.1), GLS)."""
    return list(estimates.get("comparison") or {})


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def write_csv(path: Path, rows: Sequence[dict[str, Any]], header: Sequence[str] = ()) -> Path:
    """Write ``rows`` (dicts with the same keys) as CSV; an empty table keeps its ``header``."""
    columns = list(rows[0]) if rows else list(header)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for row in rows:
            w.writerow([_cell(row[c]) for c in columns])
    return path


def write_tables(estimates: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write the three tables into ``out_dir`` and return their paths."""
    out_dir = Path(out_dir)
    return [
        write_csv(out_dir / "table_weighted.csv", weighted_rows(estimates)),
        write_csv(out_dir / "table_records.csv", record_rows(estimates)),
        write_csv(
            out_dir / "table_verification.csv",
            verification_rows(estimates),
            ("file", "temperature_C", "SOC_0", "status", "error"),
        ),
    ]
