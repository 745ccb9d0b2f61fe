"""What a stage found, as written to ``estimates.json`` and ``parameters.json``.

``record_entry`` is one record's entry (its fit, or its verification), ``stage_identifiability``
the stage's verdict over its records (or its joint fit), ``StageResult`` the whole and its
``write``.  docs/estimation.md ("estimates.json") describes the fields; ``estimation.outputs``
reads them back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmus.parameters import KT_NAMES, ParameterSet, kt_source, save, stated_kt_source
from orchestrator.console import json_ready

from .optimiser import FitResult
from .space import ParameterSpace
from .stage_inputs import OPERATING_POINT, RecordInput, StageOptions
from .weighting import inverse_variance

RECORD_FIT_FIELDS = (
    "parameters",
    "correlation",
    "fit",
    "start_fit",
    "fpe",
    "ssr",
    "success",
    "message",
    "failed_simulations",
    "too_stiff_simulations",
    "identifiability",
    "global_phase",
    "uncertainty_sources",
)
"""The fields of ``FitResult.to_dict`` a record's entry in estimates.json keeps."""


def first_pass_entry(outcome: dict[str, Any]) -> dict[str, Any]:
    """{"first_pass": its parameters, verdict, Fit} of a fit refitted with its undetermined
    parameters fixed (``--fix-undetermined``), or {} for a fit without a second pass."""
    if outcome["first_pass"] is None:
        return {}
    fp = outcome["first_pass"].to_dict()
    return {"first_pass": {k: fp[k] for k in ("parameters", "identifiability", "fit")}}


def record_entry(rec: RecordInput, outcome: dict[str, Any] | None, error: str | None, wall: float):
    """A record's entry in estimates.json: what it is, and its fit (``outcome``) or failure."""
    r = rec.record
    entry: dict[str, Any] = {
        "file": str(rec.file),
        "temperature_C": rec.temperature_C,
        "SOC_0": rec.SOC_0,
        "role": rec.role,
        "status": "ok" if error is None else "failed",
        "error": error,
        "samples": None,
        "duration_s": rec.t_end - rec.t_switch,
        "sample_rate_Hz": r.sample_rate,
        "wall_time_s": wall,
        "sensor_accuracy": rec.accuracy.to_dict() if rec.accuracy else None,
        "zero_offsets": rec.zero_offsets,
    }
    if outcome is not None:
        res: FitResult = outcome["result"]
        d = res.to_dict()
        entry.update(
            samples=res.N,
            nfev=res.nfev + (outcome["first_pass"].nfev if outcome["first_pass"] else 0),
            **{k: d[k] for k in RECORD_FIT_FIELDS},
            fixed_undetermined=outcome["fixed"],
        )
        entry.update(first_pass_entry(outcome))
    return entry


def stage_identifiability(space, entries, estimation, joint, refit=None) -> dict[str, Any]:
    """Undetermined = determined by no estimation record (nor the final joint refit of the
    parameters no record determines alone); combinations pooled over records by (4.1) on the
    combination's value.  With a joint fit, which is then the final estimate, its own verdict
    counts (``source`` says so): the parameters it leaves undetermined (or fixed), the
    combinations it determines; the records' verdicts stay listed per record
    (``undetermined_by_records``).  The profile check (``profile_check``) of the fit whose
    verdict is the stage's, the joint fit's or the one record's, is shown with it."""
    ok = [entries[i.stem] for i in estimation if entries.get(i.stem, {}).get("status") == "ok"]
    determined = {n for e in ok for n, p in e["parameters"].items() if p["identifiable"]}
    by_records = [n for n in space.names if n not in determined]
    if refit and refit["status"] == "ok":
        determined |= {n for n, p in refit["parameters"].items() if p["identifiable"]}
    joint_ok = bool(joint and joint.get("status") == "ok")
    if joint_ok:
        determined = {n for n, p in joint["parameters"].items() if p["identifiable"]}
    pooled: dict[str, list[tuple[float, float]]] = {}
    for e in ok:
        for c in e["identifiability"]["combinations"]:
            if c["rel_std"] >= 1.0:
                continue
            pooled.setdefault(c["expression"], []).append(
                (c["value"], c["rel_std"] * abs(c["value"]))
            )
    combos = []
    for expr, vals in pooled.items():
        w = inverse_variance(vals)
        if w is not None:
            combos.append(
                {
                    "expression": expr,
                    "value": w[0],
                    "rel_std": w[1] / abs(w[0]) if w[0] else None,
                    "records": len(vals),
                }
            )
    if joint_ok:
        combos = [
            {**c, "records": len(joint["files"])}
            for c in joint["identifiability"]["combinations"]
            if c["rel_std"] < 1.0
        ]
    ident = {
        "source": "joint fit" if joint_ok else "per-record fits",
        "undetermined": [n for n in space.names if n not in determined],
        "undetermined_by_records": by_records,
        "combinations": combos,
        "per_record_undetermined": {
            Path(e["file"]).stem: e["identifiability"]["undetermined"] for e in ok
        },
        "singular_values": {
            Path(e["file"]).stem: e["identifiability"]["singular_values"] for e in ok
        },
        "high_correlations": sorted(
            {tuple(c[:2]) for e in ok for c in e["identifiability"]["high_correlations"]}
        ),
        "rel_std": {Path(e["file"]).stem: e["identifiability"]["rel_std"] for e in ok},
    }
    if joint_ok:
        ident["joint"] = joint["identifiability"]
        verdict = (joint.get("first_pass") or joint)["identifiability"]
        ident["methods"] = {
            n: m for n, m in (verdict.get("methods") or {}).items() if n in ident["undetermined"]
        }
        ident["rejected_combinations"] = verdict.get("rejected_combinations") or {}
        ident["equal_cost_minima"] = joint.get("equal_cost_minima")
        ident["profile_check"] = joint.get("profile_check")
    elif len(ok) == 1 and ok[0].get("profile_check"):
        ident["methods"] = ok[0]["identifiability"].get("methods") or {}
        ident["profile_check"] = ok[0]["profile_check"]
    return ident


@dataclass
class StageResult:
    options: StageOptions
    space: ParameterSpace
    records: list[dict[str, Any]]
    weighted: dict[str, dict[str, Any]]
    final: dict[str, dict[str, Any]]
    joint: dict[str, Any] | None
    verification: list[dict[str, Any]]
    identifiability: dict[str, Any]
    wall_time: float
    cpu_time: float
    """CPU seconds of this process (not its workers): the part that does not run in parallel."""
    workers: int = 1
    final_refit: dict[str, Any] | None = None
    comparison: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    """Other parameter sets verified for comparison: the thesis's (4.1) set, the GLS one."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Sections added after the stage (``estimation.structure``: the battery structure's
    selection and model error), written into estimates.json as they are."""

    def parameters(self) -> ParameterSet:
        """The final estimate over the stage's fitted FMUs, in the parameter-file format
        (operating-point values T_amb and SOC_0 left out: they belong to each record)."""
        u = self.space.scale([self.final[n]["value"] for n in self.space.names])
        full = self.space.to_parameters(u)
        fmus = {p.fmu for p in self.space.free}
        out = {}
        for fmu in sorted(fmus):
            out[fmu] = {k: v for k, v in full[fmu].items() if f"{fmu}.{k}" not in OPERATING_POINT}
            if fmu.startswith("Engine"):
                out[fmu].pop("T_amb", None)
        return out

    def to_dict(self) -> dict[str, Any]:
        o = self.options
        weighted = {
            n: {
                **w,
                "final": self.final[n]["value"],
                "final_std": self.final[n].get("std"),
                "source": self.final[n]["source"],
            }
            for n, w in self.weighted.items()
        }
        return {
            "stage": o.stage,
            "model": o.model,
            "free": self.space.names,
            "bounds": self.space.describe(),
            "start": dict(zip(self.space.names, self.space.start.tolist(), strict=True)),
            "outputs": list(o.outputs),
            "records": self.records,
            "weighted": weighted,
            "joint": self.joint,
            "final_refit": self.final_refit,
            "identifiability": self.identifiability,
            "verification": [
                {
                    "file": v["file"],
                    "status": v["status"],
                    "error": v["error"],
                    "fit": v.get("fit"),
                    "start_fit": v.get("start_fit"),
                    "compared_fit": v.get("compared_fit") or {},
                }
                for v in self.verification
            ],
            "final": self.final,
            "comparison": {
                label: {n: e["value"] for n, e in values.items()}
                for label, values in self.comparison.items()
            },
            "settings": {
                **o.settings(),
                "workers": self.workers,
                "wall_time_s": self.wall_time,
                "main_process_cpu_s": self.cpu_time,
            },
            **self.extra,
        }

    def _sources(self) -> str:
        """Where the values of parameters.json come from, most used first (e.g. "joint fit")."""
        counts: dict[str, int] = {}
        for entry in self.final.values():
            counts[entry["source"]] = counts.get(entry["source"], 0) + 1
        return ", ".join(sorted(counts, key=lambda k: -counts[k]))

    def _kt_source(self, params: ParameterSet) -> str | None:
        """Where parameters.json's K_t table comes from (None without a Battery section): the
        start set's (a capacity test's, through ``--start``; ``fmus.parameters.kt_source``), or
        this stage's fit where it freed part of the table."""
        if "Battery" not in params:
            return None
        label = self.options.start_label
        stated = stated_kt_source(label) if Path(label).is_file() else None
        source = kt_source(self.options.start, stated, label)
        fitted = [n for n in self.space.names if n.partition(".")[2] in KT_NAMES]
        if fitted:
            return f"fitted by the {self.options.stage} stage ({', '.join(fitted)}) from {source}"
        return source

    def write(self, out_dir: Path) -> list[Path]:
        est = out_dir / "estimates.json"
        est.write_text(json.dumps(json_ready(self.to_dict()), indent=2, allow_nan=False) + "\n")
        params = out_dir / "parameters.json"
        values = self.parameters()
        save(
            values,
            params,
            comment=f"{self.options.stage} stage estimate ({self._sources()}; "
            "estimates.json says which values the data determine)",
            kt_source=self._kt_source(values),
        )
        return [est, params]
