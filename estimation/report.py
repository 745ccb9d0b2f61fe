"""The estimation report: tables, figures and ONE self-contained ``report.html`` per run.

``write_report(out_dir)`` reads what a stage wrote (``estimates.json``, ``parameters.json``,
``signals/*.csv``; see ``estimation.outputs``) and writes next to it the CSV tables
(``estimation.tables``), the PNG figures (``estimation.figures``, in ``figures/``) and
``report.html`` with every figure embedded as base64 PNG, so the page can be mailed or
archived alone.  ``out_dir`` is one stage's folder, or a pipeline folder holding one folder per
stage (``battery/``, ``cranking/``): then the one page covers every stage, battery first.

The page reads top to bottom the way a reviewer asks: what was fitted, on which records, how
well (Fit % at the start values and at the estimate, verification on held-out records), what
the data cannot tell (undetermined parameters, in words, and the combinations that are
determined), and where the optimiser went from its start values.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from . import figures, tables
from .identifiability import JACOBIAN, VALLEY_REL
from .model_error import diagnosis_summary
from .outputs import (
    PARAMETERS,
    OutputError,
    load_estimates,
    load_signals,
    number,
    signals_path,
    stage_folders,
)

REPORT = "report.html"


def write_report(out_dir: Path, truth: Mapping[str, float] | None = None) -> Path:
    """Write tables, figures and ``report.html`` for the run in ``out_dir``; return the page.

    ``truth`` (``{"Battery.K_E": value, ...}``), when the data were made from known parameters,
    is drawn into the parameter figures and tabulated against the estimates.
    """
    out_dir = Path(out_dir)
    folders = stage_folders(out_dir)
    if not folders:
        raise OutputError(
            f"{out_dir}: no estimates.json in it or in its sub-folders "
            "(not the --out folder of a crank estimate run?)"
        )
    stages = [(folder, load_estimates(folder)) for folder in folders]
    sections = [_overview(stages)]
    sections += [_stage_section(folder, est, out_dir, truth) for folder, est in stages]
    page = out_dir / REPORT
    title = "Parameter estimation report"
    page.write_text(_page(title, out_dir, sections), encoding="utf-8")
    return page


def _overview(stages: list[tuple[Path, dict[str, Any]]]) -> str:
    """The page's first lines: per stage, what is determined and how well it verifies."""
    items = []
    for folder, est in stages:
        n_free = len(est["free"])
        n_und = len(tables.undetermined(est))
        outputs = est.get("outputs") or []
        ver = [v[f"{outputs[0]} fit [%]"] for v in tables.verification_rows(est) if outputs]
        ver = [f for f in ver if math.isfinite(f)]
        held = (
            f"held-out {outputs[0]} Fit {min(ver):.1f}–{max(ver):.1f} % on {len(ver)} records"
            if ver
            else "no held-out records"
        )
        failed = sum(1 for r in est["records"] if r.get("status", "ok") != "ok")
        fail_txt = f', <span class="bad">{failed} record(s) failed</span>' if failed else ""
        combos = [
            str(c.get("expression"))
            for c in (est.get("identifiability") or {}).get("combinations") or []
        ]
        combo_txt = (
            "; determined combinations "
            + ", ".join(f"<code>{html.escape(c)}</code>" for c in combos)
            if combos
            else ""
        )
        items.append(
            f'<li><a href="#{html.escape(folder.name)}">{html.escape(_heading(est))}</a>: '
            f"{n_free - n_und} of {n_free} free parameters determined{combo_txt}; "
            f"{held}{fail_txt}.</li>"
        )
    return "<p><b>In short.</b></p><ul>" + "".join(items) + "</ul>"


# ---------------------------------------------------------------------------------- a stage


def _stage_section(
    folder: Path, est: dict[str, Any], root: Path, truth: Mapping[str, float] | None
) -> str:
    tables.write_tables(est, folder)
    figs = folder / "figures"
    parts = [
        f'<section><h2 id="{html.escape(folder.name)}">{html.escape(_heading(est))}</h2>',
        _what_was_fitted(est, folder, root),
        _structure(est),
        _result_table(est, folder, truth),
        _identifiability(est, folder),
        _how_well(est),
        _img(figures.parameter_values(est, figs / "parameters.png", truth), "parameters"),
        _img(figures.start_versus_final(est, figs / "start_vs_final.png"), "start vs final"),
        _img(figures.estimation_time(est, figs / "estimation_time.png"), "estimation time"),
        _multistart(est, figs),
        _signals(est, folder, figs),
        _settings(est),
        "</section>",
    ]
    return "\n".join(p for p in parts if p)


def _multistart(est: dict[str, Any], figs: Path) -> str:
    """Each record's multi-start phase (``estimation.multistart``): how many starts, why it
    stopped, which fits only one start reached (possibly not global); its two figures."""
    waterfall = figures.multistart_waterfall(est, figs / "multistart_waterfall.png")
    if waterfall is None:
        return ""
    rows, required = [], set()
    for r in figures.multistart_fits(est):
        phase = r["global_phase"]
        required.add(str(phase["hits_required"]))
        flag = "possibly not global" if phase.get("possibly_not_global") else ""
        rows.append(
            f"<tr><td>{html.escape(Path(r['file']).name)}</td><td>{phase['starts']}</td>"
            f"<td>{phase['hits']}</td><td>{html.escape(phase['stopped'])}</td>"
            f"<td>{_fmt(number(phase['best_cost']))}</td>"
            f"<td>{_fmt(number(phase['tolerance_cost']), 3)}</td>"
            f'<td>{phase["nfev"]}</td><td class="flag">{flag}</td></tr>'
        )
    text = (
        "<h3>Multi-start</h3><p>Each fit starts from the start values and from scrambled-Sobol "
        "points within the bounds (scaled space), runs a short local fit from each, refines "
        "the best, and adds starts until the best cost is reached by "
        f"{' or '.join(sorted(required))} starts within the equal-cost tolerance "
        "(ΔSSR/s² ≤ χ²<sub>p,0.95</sub>) or its budget is spent.  A best reached by one start "
        "only is <b>possibly not global</b>."
    )
    if any(r["file"] == figures.JOINT_FIT for r in figures.multistart_fits(est)):
        text += (
            "  The joint fit's multi-start runs over the joint cost of all estimation records, "
            "from its best candidate start, the next best and Sobol points."
        )
    text += "</p>"
    head = ["record", "starts", "reached best", "stopped by", "best cost", "tolerance",
            "simulations", "flag"]  # fmt: skip
    params = figures.multistart_parameters(est, figs / "multistart_parameters.png")
    return "\n".join(
        [
            text,
            _table(head, rows),
            _img(waterfall, "multi-start waterfall"),
            _img(params, "multi-start end points") if params else "",
        ]
    )


def _heading(est: dict[str, Any]) -> str:
    if est["stage"] == "battery":
        return "Battery stage (thesis §4.2, Table 4.2)"
    return f"Cranking stage, Model {est.get('model')} (thesis §4.3, Table 4.4)"


def _roles(est: dict[str, Any]) -> tuple[list[dict], list[dict], list[dict]]:
    """Estimation records that finished, verification records, and failed records."""
    records = tables.sorted_records(est["records"])
    ok = [r for r in records if r.get("status", "ok") == "ok"]
    fitted = [r for r in ok if r.get("role", "estimation") == "estimation"]
    held = [r for r in records if r.get("role") == "verification"]
    failed = [r for r in records if r.get("status", "ok") != "ok"]
    return fitted, held, failed


def _what_was_fitted(est: dict[str, Any], folder: Path, root: Path) -> str:
    fitted, held, failed = _roles(est)
    outputs = ", ".join(est.get("outputs") or []) or "?"
    free = ", ".join(f"<code>{html.escape(n)}</code>" for n in est["free"])
    temps = sorted({number(r.get("temperature_C")) for r in est["records"]}, reverse=True)
    temps_txt = ", ".join(_celsius(t) for t in temps if math.isfinite(t))
    n_est = sum(1 for r in est["records"] if r.get("role", "estimation") == "estimation")
    what = (
        "the battery model alone, driven by each record's measured current, so that its "
        "simulated terminal voltage U_b matches the measured one"
        if est["stage"] == "battery"
        else f"the coupled Model {est.get('model')} co-simulation (battery fixed at the battery "
        f"stage's result), so that its simulated {outputs} match the measured ones"
    )
    lines = [
        f"<p><b>What was fitted.</b> {len(est['free'])} free parameters ({free}) of {what}. "
        f"Each record is fitted on its own (prediction-error least squares, the thesis's "
        f"method), and the per-record estimates are combined by inverse-variance weighting "
        f"(4.1)/(4.2)"
        + (
            ", and all estimation records are fitted together with shared parameters (the "
            "joint fit): <b>parameters.json holds the joint fit</b>, the weighted set is kept "
            "for comparison with the thesis.</p>"
            if (est.get("joint") or {}).get("status") == "ok"
            else ".</p>"
        ),
        f"<p><b>On which records.</b> {n_est} estimation records ({len(fitted)} finished), "
        f"{len(held)} held out for verification; temperatures {temps_txt}. "
        f"Output folder: <code>{html.escape(str(folder))}</code>.</p>",
    ]
    if failed:
        items = "".join(
            f"<li><code>{html.escape(Path(r['file']).name)}</code>: "
            f"{html.escape(str(r.get('error')))}</li>"
            for r in failed
        )
        lines.append(
            f'<p class="warn"><b>{len(failed)} record(s) failed</b> and are not in the '
            f"result:</p><ul>{items}</ul>"
        )
    params = folder / PARAMETERS
    if params.is_file():
        rel = params.relative_to(root) if params.is_relative_to(root) else params
        lines.append(
            f"<p>The weighted estimate is in <code>{html.escape(str(rel))}</code> (parameter-file "
            "format: it feeds <code>crank simulate --params</code> and the next stage).</p>"
        )
    return "\n".join(lines)


def _celsius(t: float) -> str:
    return f"{t:+g} °C" if t else "0 °C"


def _fmt(value: float, digits: int = 4) -> str:
    if not math.isfinite(value):
        return "–"
    return f"{value:.{digits}g}"


def _written_values(folder: Path) -> dict[str, float]:
    """The values in the stage's parameters.json as ``{"FMU.name": value}``."""
    path = folder / PARAMETERS
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return {
        f"{fmu}.{name}": number(v)
        for fmu, group in data.items()
        if isinstance(group, dict)
        for name, v in group.items()
    }


def _result_table(est: dict[str, Any], folder: Path, truth: Mapping[str, float] | None) -> str:
    rows = tables.weighted_rows(est)
    written = _written_values(folder)
    gls = (est.get("comparison") or {}).get("GLS") or {}
    head = ["parameter", "unit", "start", "estimate (4.1)", "std (4.2)", "rel. std", "records"]
    head += ["GLS"] if gls else []
    head += ["in parameters.json", "verdict"]
    if truth:
        head.insert(3, "truth")
    body = []
    for row in rows:
        name = row["parameter"]
        cells = [
            f"<code>{html.escape(name)}</code>",
            html.escape(row["unit"]),
            _fmt(row["start"]),
            _fmt(row["value"]),
            _fmt(row["std"], 3),
            f"{row['rel_std_percent']:.3g} %" if math.isfinite(row["rel_std_percent"]) else "–",
            _used(row),
            *([_fmt(number(gls.get(name)))] if gls else []),
            _fmt(written.get(name, math.nan)),
            "determined" if row["determined"] == "yes" else "<b>undetermined</b> (see below)",
        ]
        if truth:
            cells.insert(3, _fmt(number(truth.get(name))))
        cls = "" if row["determined"] == "yes" else ' class="bad"'
        body.append(f"<tr{cls}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    table = _table(head, body, "result")
    return (
        "<h3>Result (like thesis Table "
        + ("4.2" if est["stage"] == "battery" else "4.4")
        + ")</h3>\n"
        + table
        + '<p class="note">Weighted estimate θ̂ = Σ(θ̂ᵢ/σᵢ²)/Σ(1/σᵢ²) over the records that '
        "determine the parameter (4.1), its variance 1/Σ(1/σᵢ²) (4.2); σᵢ from the covariance "
        f"of each record's fit: {_sigma_sources(est)}"
        + (
            " GLS: the records' estimates combined with their full covariances, "
            "(Σ Fᵢ)⁻¹ Σ Fᵢ θ̂ᵢ, Fᵢ = JᵢᵀJᵢ/sᵢ²."
            if gls
            else ""
        )
        + f" parameters.json holds {_final_words(est)}. Tables: "
        "<code>table_weighted.csv</code>, <code>table_records.csv</code>, "
        "<code>table_verification.csv</code>.</p>"
    )


SOURCE_WORDS = {
    "record": "declared by the records",
    "option": "from --sensor-accuracy",
    "default": "<b>assumed</b> (no record declares it: metadata <code>sensor_accuracy</code> "
    "or --sensor-accuracy)",
    "zero reading": "left after subtracting the standstill reading",
}


def _sigma_sources(est: dict[str, Any]) -> str:
    """One sentence: what σ holds — the white noise and each sensor offset (1σ, origin)."""
    seen: dict[str, list[dict[str, Any]]] = {}
    for r in est["records"]:
        for channel, d in ((r.get("uncertainty_sources") or {}).get("offsets") or {}).items():
            seen.setdefault(channel, []).append(d)
    if not seen:
        return "the white noise s²(JᵀJ)⁻¹ alone (no sensor offsets declared)."
    parts = []
    for channel, ds in seen.items():
        lo, hi = min(d["sigma"] for d in ds), max(d["sigma"] for d in ds)
        size = _fmt(lo, 2) if lo == hi else f"{_fmt(lo, 2)}–{_fmt(hi, 2)}"
        origin = ", ".join(sorted({SOURCE_WORDS.get(d["source"], d["source"]) for d in ds}))
        parts.append(f"{html.escape(channel)} ±{size} {html.escape(ds[0]['unit'])} ({origin})")
    return (
        "the white noise s²(JᵀJ)⁻¹ plus the sensors' constant offsets propagated into the "
        f"parameters (1σ: {'; '.join(parts)}; docs/estimation.md §4)."
    )


def _used(row: dict[str, Any]) -> str:
    used, excluded = row["records_used"], row["records_excluded"]
    if isinstance(used, int) and isinstance(excluded, int):
        return f"{used} of {used + excluded}"
    return html.escape(str(used))


def _structure(est: dict[str, Any]) -> str:
    """The battery structures compared (``estimation.structure``) and the model-error verdict
    (``estimation.model_error``); empty for a stage without them."""
    sel = est.get("structure_selection") or {}
    rows = sel.get("candidates") or {}
    parts = []
    if rows:
        body = []
        for name, r in rows.items():
            mark = " <b>(chosen)</b>" if name == sel["structure"] else ""
            cells = [
                f"<code>{html.escape(name)}</code>{mark}",
                str(len(r["free"])),
                "–" if r["aic"] is None else f"{r['aic']:.6g}",
                "–" if r["fpe_mean"] is None else f"{r['fpe_mean']:.4g}",
                "–" if r["fit_mean"] is None else f"{r['fit_mean']:.2f}",
                _held_out(r),
                "–" if r["held_out_fit_min"] is None else f"{r['held_out_fit_min']:.2f}",
                str(r["records_failed"]),
                html.escape(", ".join(r["battery_empty"])) or "–",
            ]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        head = [
            "structure",
            "free",
            "AIC (Σ records)",
            "mean FPE [V²]",
            "mean Fit [%]",
            "held-out Fit [%]",
            "lowest held-out [%]",
            "failed",
            "model battery empty",
        ]
        parts += [
            "<h3>Battery structure (docs/battery.md)</h3>",
            f"<p>Chosen: <code>{html.escape(sel['structure'])}</code> — "
            f"{html.escape(sel['reason'])}.</p>",
            _table(head, body),
        ]
    me = est.get("model_error") or {}
    if me:
        parts.append(f"<p>Model error: {html.escape(me.get('note', ''))}.</p>")
        if me.get("misfit"):
            body = [
                f"<tr><td><code>{html.escape(n)}</code></td><td>{_fmt(w['std'])}</td>"
                f"<td>{_fmt(w['std_widened'])}</td><td>{_fmt(w['between_records_std'])}</td></tr>"
                for n, w in me["parameters"].items()
            ]
            parts.append(
                f"<p>Residual correlation ρ̄ = {me['rho1_median']:.3f}: σ × "
                f"{me['inflation']:.3g}, plus the records' disagreement τ.</p>"
                + _table(["parameter", "σ (noise only)", "σ widened", "τ between records"], body)
            )
    if me.get("diagnosis"):
        parts.append(_diagnosis_error(me["diagnosis"]))
    return "\n".join(parts)


def _diagnosis_error(entry: dict[str, Any]) -> str:
    """The model error a diagnosis with the final set inherits (``model_error.diagnosis_error``,
    docs/estimation.md §7c): the verdict line and each record's SOC_0/R_00 refit against its
    known state."""
    body = []
    for name, r in sorted((entry.get("records") or {}).items()):
        if "failed" in r:
            cells = [html.escape(name), "–", "–", "–", "–", "–", "–", "–", "–", "–"]
            cells[-1] = f'<span class="bad">not refitted: {html.escape(r["failed"])}</span>'
        else:
            e, c = r["error"], r["covariance"]
            bound = " (bound)" if r["at_bound"][0] else ""
            cells = [
                html.escape(name),
                html.escape(str(r["role"])),
                _celsius(r["temperature_C"]),
                f"{r['SOC_0']:.3f}",
                f"{e[0]:+.4f}{bound}",
                f"{e[1]:+.4f}",
                f"{math.sqrt(c[0][0]):.4f} / {math.sqrt(c[1][1]):.4f}",
                f"{r['fit_percent']:.1f}",
                f"{r['residual_rms_V'] / r['white_sigma_V']:.2f} / {r['rho1']:.2f}",
                '<span class="bad">misfit</span>' if r["misfit"] else "noise",
            ]
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    head = [
        "record",
        "role",
        "T",
        "SOC_0",
        "e(SOC_0)",
        "e(R_00 ratio)",
        "σ noise: SOC_0 / R ratio",
        "refit U_b Fit [%]",
        "RMS/σ_w / ρ₁",
        "residual",
    ]
    return (
        "<h4>Model error in a diagnosis (docs/estimation.md §7c)</h4>"
        f"<p>{html.escape(diagnosis_summary(entry))}. Each record refitted in SOC_0 and R_00 "
        "alone over the crank at the final set, against its known SOC_0 and R_00 ratio 1; "
        "a diagnosis with this battery adds the declared σ to its budget.</p>"
        + (_table(head, body) if body else "")
    )


def _held_out(row: dict[str, Any]) -> str:
    """A candidate's mean held-out Fit, or why it has none (stopped before its final set)."""
    if row["held_out_fit_mean"] is not None:
        return f"{row['held_out_fit_mean']:.2f}"
    if row.get("stopped"):
        return f"– (not needed: {html.escape(row['stopped'])})"
    return "–"


def _table(head: list[str], body: list[str], cls: str = "") -> str:
    """A table in its own horizontal scroller: a table wider than the page (the cranking
    stage's equally-good minima, one column per free parameter: 1600 px for 12) scrolls by
    itself instead of making the whole page scroll sideways."""
    th = "".join(f"<th>{h}</th>" for h in head)
    attr = f' class="{cls}"' if cls else ""
    table = f"<table{attr}><thead><tr>{th}</tr></thead><tbody>{''.join(body)}</tbody></table>"
    return f'<div class="scroll">{table}</div>'


def _identifiability(est: dict[str, Any], folder: Path) -> str:
    ident = est.get("identifiability") or {}
    verdicts = tables.undetermined(est)
    written = _written_values(folder)
    start = est.get("start") or {}
    n_free = len(est["free"])
    out = ["<h3>What the data cannot tell</h3>"]
    if not verdicts:
        out.append(
            f"<p>All {n_free} free parameters are determined by these records: in at least "
            "one record each is away from its bounds, has a relative standard deviation below "
            "100 %, is not correlated beyond 0.95 with another, and the scaled Jacobian sees "
            "it.</p>"
        )
    else:
        out.append(
            f"<p>The records determine {n_free - len(verdicts)} of the {n_free} free "
            f"parameters. <b>{len(verdicts)} cannot be determined from these records</b> — "
            "no record pins them down, so their values mean nothing on their own:</p><ul>"
        )
        for name, reason in verdicts.items():
            bits = [reason] if reason else []
            kept = written.get(name, math.nan)
            source = str(((est.get("weighted") or {}).get(name) or {}).get("source") or "")
            if math.isfinite(kept):
                same = math.isclose(kept, number(start.get(name)), rel_tol=1e-9)
                if same or source.startswith("start"):
                    bits.append(f"parameters.json keeps its start value {_fmt(kept)}")
                elif source:
                    bits.append(f"parameters.json holds {_fmt(kept)} ({source})")
                else:
                    bits.append(f"parameters.json holds {_fmt(kept)}, which no record confirms")
            out.append(
                f"<li><code>{html.escape(name)}</code>: {html.escape('; '.join(bits))}.</li>"
            )
        out.append("</ul>")
    partly = []
    for name, w in (est.get("weighted") or {}).items():
        used, excluded = w.get("records_used") or 0, w.get("records_excluded") or 0
        if name not in verdicts and excluded:
            partly.append(
                f"<li><code>{html.escape(name)}</code>: from {used} of {used + excluded} "
                f"records ({html.escape(tables.reasons(est, name)) or 'undetermined'})</li>"
            )
    if partly:
        out.append(
            "<p>Determined, but only by some records — the weighting (4.1) uses those and "
            f"leaves out the records that cannot tell:</p><ul>{''.join(partly)}</ul>"
        )
    combos = ident.get("combinations") or []
    if combos:
        items = "".join(
            f"<li><code>{html.escape(str(c.get('expression')))}</code> = "
            f"{_fmt(number(c.get('value')))}"
            + (
                f" ± {100 * number(c.get('rel_std')):.2g} %"
                if math.isfinite(number(c.get("rel_std")))
                else ""
            )
            + (
                f" (from {c['records']} record{'s' if c['records'] != 1 else ''})"
                if c.get("records")
                else ""
            )
            + "</li>"
            for c in combos
        )
        out.append(
            "<p>What the data <b>do</b> determine — combinations of parameters that are "
            f"well fixed even where their members are not:</p><ul>{items}</ul>"
        )
    pairs = _correlated_pairs(est)
    if pairs:
        items = "".join(
            f"<li><code>{html.escape(a)}</code> and <code>{html.escape(b)}</code>: "
            f"correlation {lo:+.3f}" + (f" … {hi:+.3f}" if hi != lo else "") + f" in {n} "
            f"record{'s' if n > 1 else ''}</li>"
            for (a, b), (lo, hi, n) in pairs.items()
        )
        out.append(
            "<p>Strongly correlated pairs (|corr| > 0.95): the data move them together, "
            f"so a change in one is compensated by the other.</p><ul>{items}</ul>"
        )
    out.append(_verdict_matrix(est))
    out.append(_profile_check(ident.get("profile_check")))
    return "\n".join(out)


def _profile_check(check: dict[str, Any] | None) -> str:
    """The profile check's points (``estimation.profile_check``): each parameter the other
    checks call determined, held at ±max(10 %, 2σ), the cost of the others' refit."""
    if not check or not check.get("parameters"):
        return ""
    limit = number(check.get("tolerance_delta_ssr_over_s2"))
    rows = []
    for name, entry in check["parameters"].items():
        cells = [
            f"<code>{html.escape(name)}</code>",
            _fmt(number(entry.get("value"))),
            _fmt(number(entry.get("std")), 3),
        ]
        by_side = {p["side"]: p for p in entry.get("points") or []}
        for side in (-1, 1):
            p = by_side.get(side) or {}
            cells.append(_fmt(number(p.get("value"))))
            if "delta_ssr_over_s2" in p:
                d = _fmt(number(p["delta_ssr_over_s2"]), 3)
                cells.append(f'<span class="bad">{d}</span>' if p.get("flat") else d)
            else:
                cells.append(html.escape(str(p.get("skipped", "—"))))
        flat = name in (check.get("found") or {})
        cells.append('<span class="bad">undetermined</span>' if flat else "determined")
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    head = ["parameter", "estimate", "σ", "held at (−)", "ΔSSR/s²", "held at (+)", "ΔSSR/s²"]
    gap = number(check.get("floor_gap_over_s2"))
    gap_text = (
        f" (The Gauss–Newton model at the estimate puts the valley's floor {_fmt(gap, 3)} s² "
        "below it: where that is large the estimate stopped on a slope, and a refit may end "
        "below it.)"
        if math.isfinite(gap)
        else ""
    )
    found = check.get("found") or {}
    verdict = (
        "It finds undetermined what the other checks call determined: "
        + ", ".join(f"<code>{html.escape(n)}</code>" for n in found)
        + "."
        if found
        else "It changes no verdict."
    )
    return (
        "<h3>Profile check</h3><p>Each parameter the checks above call determined, held at "
        "its estimate·(1 ± max(10 %, 2σ/|estimate|)) with the other free parameters refitted "
        f"({number(check.get('simulations')):.0f} evaluations of the fit's residuals; one of the "
        "joint fit's simulates every record): where the refit costs "
        f"ΔSSR/s² &lt; χ²<sub>1,0.95</sub> = {_fmt(limit, 3)} the data do not exclude that "
        "value, a truth there fits as well, and the parameter's σ does not hold. A refit "
        "that stops short of its minimum over-estimates ΔSSR, so the check errs towards "
        f"\u201cdetermined\u201d.{gap_text} {verdict}</p>" + _table([*head, "verdict"], rows)
    )


def _correlated_pairs(est: dict[str, Any]) -> dict[tuple[str, str], tuple[float, float, int]]:
    """Each strongly correlated pair with the range of its correlation over the records."""
    seen: dict[tuple[str, str], list[float]] = {}
    for r in tables.estimation_records(est):
        for item in (r.get("identifiability") or {}).get("high_correlations") or []:
            if len(item) >= 3:
                seen.setdefault((str(item[0]), str(item[1])), []).append(number(item[2]))
    return {k: (min(v), max(v), len(v)) for k, v in seen.items()}


_MARK = {"ok": "✓", "at bound": "bound", "undetermined": "?", "missing": ""}


def _verdict_matrix(est: dict[str, Any]) -> str:
    """Per record: which parameter it determines, and its Jacobian's condition number."""
    records = [r for r in tables.sorted_records(tables.estimation_records(est))]
    records = [r for r in records if r.get("status", "ok") == "ok"]
    if not records:
        return ""
    names = list(est["free"])
    head = ["record", *[html.escape(n.partition(".")[2]) for n in names], "cond(J)"]
    body = []
    for r in records:
        cells = [f"<code>{html.escape(Path(r['file']).name)}</code>"]
        for n in names:
            flag = tables.record_flag((r.get("parameters") or {}).get(n))
            cls = "" if flag == "ok" else ' class="bad"'
            cells.append(f"<span{cls}>{_MARK.get(flag, flag)}</span>")
        sv = [number(v) for v in (r.get("identifiability") or {}).get("singular_values") or []]
        sv = [v for v in sv if math.isfinite(v)]
        cond = max(sv) / min(sv) if sv and min(sv) > 0 else math.inf
        cells.append(_fmt(cond, 3) if sv else "–")
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return (
        '<p>Per record (✓ determined, <span class="bad">bound</span> at a bound, '
        '<span class="bad">?</span> undetermined; cond(J): ratio of the largest to the '
        "smallest singular value of the scaled Jacobian — a large one is a direction in "
        "parameter space the record barely sees):</p>" + _table(head, body)
    )


def _how_well(est: dict[str, Any]) -> str:
    outputs = list(est.get("outputs") or [])
    head = ["record", "role", "T [°C]", "SOC₀", "status", "samples", "fit time [s]", "nfev"]
    head += [f"{o} Fit start → estimate" for o in outputs] + ["FPE"]
    body = []
    for r in tables.sorted_records(est["records"]):
        fits = []
        for o in outputs:
            f0 = tables.fit_percent(r.get("start_fit"), o)
            f1 = tables.fit_percent(tables.final_fit(est, r), o)
            fits.append(f"{_pct(f0)} → <b>{_pct(f1)}</b>")
        status = html.escape(str(r.get("status", "ok")))
        if r.get("status", "ok") != "ok":
            status = f'<span class="bad">{status} (see above)</span>'
        cells = [
            f"<code>{html.escape(Path(r['file']).name)}</code>",
            html.escape(str(r.get("role", ""))),
            _fmt(number(r.get("temperature_C")), 3),
            _fmt(number(r.get("SOC_0")), 3),
            status,
            _fmt(number(r.get("samples")), 6),
            _seconds(number(r.get("wall_time_s"))),
            _fmt(number(r.get("nfev")), 6),
            *fits,
            _fmt(number(r.get("fpe")), 3),
        ]
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    parts = [
        "<h3>How well</h3>",
        "<p>Fit = 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) on the record's cranking window, at the start "
        "values and at the record's own estimate; FPE = (SSR/N)·(1 + p/N)/(1 − p/N).</p>",
        _table(head, body),
    ]
    ver = tables.verification_rows(est)
    if ver:
        sets = tables.compared_sets(est)
        vhead = ["held-out record", "T [°C]", "SOC₀", "status"]
        for o in outputs:
            vhead += [f"{o} Fit at start", *(f"{o} Fit, {s} set" for s in sets)]
            vhead += [f"{o} Fit, parameters.json"]
        vbody = []
        for v in ver:
            cells = [
                f"<code>{html.escape(Path(v['file']).name)}</code>",
                _fmt(v["temperature_C"], 3),
                _fmt(v["SOC_0"], 3),
                html.escape(str(v["status"]) + (f": {v['error']}" if v["error"] else "")),
            ]
            for o in outputs:
                cells.append(_pct(v[f"{o} fit start [%]"]))
                cells += [_pct(v[f"{o} fit {s} [%]"]) for s in sets]
                cells.append(f"<b>{_pct(v[f'{o} fit [%]'])}</b>")
            vbody.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        fits = [v[f"{outputs[0]} fit [%]"] for v in ver if outputs] if outputs else []
        fits = [f for f in fits if math.isfinite(f)]
        summary = f" {outputs[0]} Fit from {min(fits):.1f} % to {max(fits):.1f} %." if fits else ""
        compared = (
            " For comparison the same records simulated at the start values and with "
            + " and ".join(_SET_WORDS.get(s, s) for s in sets)
            + "."
            if sets
            else ""
        )
        parts += [
            "<h3>Verification on held-out records</h3>",
            f"<p>Simulated with the final estimate (parameters.json: {_final_words(est)}), "
            f"on records that took no part in the fit (thesis §4.2.2, §4.3.2).{summary}"
            f"{compared}</p>",
            _table(vhead, vbody),
        ]
    joint = est.get("joint")
    if isinstance(joint, dict) and joint.get("parameters"):
        jbody = []
        for name in est["free"]:
            p = joint["parameters"].get(name) or {}
            jbody.append(
                f"<tr><td><code>{html.escape(name)}</code></td><td>{_fmt(number(p.get('value')))}"
                f"</td><td>{_fmt(number(p.get('std')), 3)}</td>"
                f"<td>{html.escape(tables.record_flag(p))}</td></tr>"
            )
        fit = ", ".join(f"{o} {_pct(tables.fit_percent(joint.get('fit'), o))}" for o in outputs)
        fit0 = ", ".join(
            f"{o} {_pct(tables.fit_percent(joint.get('start_fit'), o))}" for o in outputs
        )
        origin = html.escape(str(joint.get("started_from") or "the start values"))
        fixed = joint.get("fixed_undetermined") or []
        fixed_txt = (
            " Refitted with the parameters it left undetermined fixed at their start values: "
            + ", ".join(f"<code>{html.escape(n)}</code>" for n in fixed)
            + "."
            if fixed
            else ""
        )
        parts += [
            "<h3>Joint fit of all estimation records</h3>",
            f"<p>One fit of all {len(joint.get('files') or [])} estimation records together "
            "with shared parameters, each record at its own temperature and SOC₀: Fit "
            f"{fit} (at the start values {fit0}). It started from the best of the candidates "
            f"by joint cost: <b>{origin}</b>.{fixed_txt} With it, parameters.json is one "
            "coherent set instead of a per-parameter mixture of records' estimates.</p>",
            _table(["parameter", "value", "std", "flag"], jbody),
            _equal_cost_minima(joint, est["free"]),
        ]
    return "\n".join(parts)


def _equal_cost_minima(joint: dict[str, Any], free: list[str]) -> str:
    """The joint fits from other starts (``identifiability.valley_verdict``): their cost
    against the best fit's in units of s², and the parameters where equal-cost fits differ."""
    valley = joint.get("equal_cost_minima") or {}
    minima = valley.get("minima") or []
    if not minima:
        return ""
    best = joint.get("parameters") or {}
    head = [
        "fit from",
        "ΔSSR/s²",
        "equally good?",
        *(f"<code>{html.escape(n)}</code>" for n in free),
    ]
    rows = [
        f"<tr><td><b>{html.escape(str(valley.get('best')))}</b> (the joint fit)</td><td>0</td>"
        "<td>—</td>"
        + "".join(f"<td>{_fmt(number((best.get(n) or {}).get('value')))}</td>" for n in free)
        + "</tr>"
    ]
    for m in minima:
        rows.append(
            f"<tr><td>{html.escape(str(m['label']))}</td>"
            f"<td>{_fmt(number(m['delta_ssr_over_s2']), 3)}</td>"
            f"<td>{'yes' if m['equal_cost'] else 'no'}</td>"
            + "".join(f"<td>{_fmt(number(m['values'].get(n)))}</td>" for n in free)
            + "</tr>"
        )
    found = valley.get("found") or {}
    methods = ((joint.get("first_pass") or joint).get("identifiability") or {}).get("methods")
    new = [n for n in free if n in found and JACOBIAN not in (methods or {}).get(n, [])]
    new += [c for c in found if c not in free]  # combinations
    verdict = (
        "They show as undetermined what the Jacobian at the joint fit calls determined: "
        + ", ".join(f"<code>{html.escape(n)}</code>" for n in new)
        + "."
        if new
        else "They change no verdict."
    )
    tolerance = _fmt(number(valley.get("tolerance_delta_ssr_over_s2")), 3)
    chi2 = _fmt(number(valley.get("chi2_p_95")), 3)
    gap = _fmt(number(valley.get("floor_gap_over_s2")), 3)
    return (
        "<p>The same joint fit from the next-best starts, to find what one point's Jacobian "
        "cannot see (a curved, flat valley of the cost).  A fit whose cost lies within "
        f"χ²<sub>p,0.95</sub> = {chi2} s² of the valley's floor explains the data as well; "
        f"the floor is taken where the Gauss–Newton model at the best fit puts it, {gap} s² "
        f"below its cost, so the test is ΔSSR/s² ≤ {tolerance}.  A parameter whose values "
        f"there differ by more than 2σ and {100 * VALLEY_REL:.0f} % is undetermined. "
        f"{verdict}</p>" + _table(head, rows)
    )


_SET_WORDS = {
    "weighted (4.1)": "the thesis's per-parameter weighting (4.1) of the records' estimates",
    "GLS": "their full-covariance (GLS) combination (Σ Fᵢ)⁻¹ Σ Fᵢ θ̂ᵢ, Fᵢ = JᵢᵀJᵢ/sᵢ²",
}


def _final_words(est: dict[str, Any]) -> str:
    """Where parameters.json's values come from, in words."""
    joint = est.get("joint") or {}
    if joint.get("status") == "ok":
        return "the joint fit of all estimation records"
    sources = {str(f.get("source")) for f in (est.get("final") or {}).values()}
    if any(s.startswith("the record's fit") for s in sources):
        return "the one estimation record's own fit"
    return "the weighted (4.1) estimate, the undetermined parameters refitted jointly"


def _seconds(value: float) -> str:
    return f"{value:.1f}" if math.isfinite(value) else "–"


def _pct(value: float) -> str:
    return f"{value:.1f} %" if math.isfinite(value) else "–"


def _signals(est: dict[str, Any], folder: Path, figs: Path) -> str:
    """One figure per record with signals, estimation records first, then held-out ones."""
    fitted, held, _ = _roles(est)
    blocks = []
    for title, group in (("estimation records", fitted), ("held-out records", held)):
        imgs = []
        for r in group:
            path = signals_path(folder, r["file"])
            if not path.is_file():
                continue
            signals = load_signals(path)
            fit = tables.final_fit(est, r)
            fits = {o: tables.fit_percent(fit, o) for o in signals.measured}
            t = number(r.get("temperature_C"))
            soc = number(r.get("SOC_0"))
            caption = f"{Path(r['file']).name} ({_celsius(t)}, SOC₀ {soc:.2f}, {r.get('role', '')})"
            png = figures.signals_figure(
                signals, figs / f"signals_{Path(r['file']).stem}.png", caption, fits
            )
            imgs.append(_img(png, caption))
        if imgs:
            blocks.append(f"<h3>Measured and simulated signals: {title}</h3>" + "".join(imgs))
    return "\n".join(blocks)


def _settings(est: dict[str, Any]) -> str:
    settings = est.get("settings")
    if not settings:
        return ""
    text = html.escape(json.dumps(settings, indent=2, default=str))
    return f"<details><summary>Settings of this run</summary><pre>{text}</pre></details>"


# ---------------------------------------------------------------------------------- the page


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{html.escape(alt)}</figcaption></figure>"
    )


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1150px; margin: 2em auto; color: #222;
       line-height: 1.45; padding: 0 1em; }
h1 { border-bottom: 2px solid #444; } h2 { margin-top: 2.2em; border-bottom: 1px solid #aaa; }
table { border-collapse: collapse; margin: 0.6em 0 1em; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
td { white-space: nowrap; }
th { background: #f0f0f0; } td:first-child, th:first-child { text-align: left; }
table.result td:last-child, table.result th:last-child { text-align: left; }
tr.bad td { background: #fff1f0; } .bad { color: #b00; } .warn { color: #b00; }
.note { color: #555; font-size: 0.9em; } code { font-size: 0.95em; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #555; font-size: 0.85em; }
.scroll { overflow-x: auto; max-width: 100%; }
"""


def _page(title: str, root: Path, sections: list[str]) -> str:
    body = "\n".join(sections)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>"
        f'<p class="note">Written by <code>crank estimate</code> from the files in '
        f"<code>{html.escape(str(root))}</code>; every figure is embedded, the page needs "
        "nothing else.</p>"
        f"{body}</body></html>\n"
    )
