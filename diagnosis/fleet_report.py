"""fleet.html: the fleet at a glance, one self-contained page (issue #24 item 4).

Like the estimation report (``estimation.report``), every figure is a PNG embedded as base64,
so the page can be mailed or archived and needs nothing else.  What it shows, in the order an
operator asks: the vehicles sorted by risk (days to replacement, then p_start now) in a table
that sorts on any column (a few lines of inline JavaScript); the fleet's distribution of SOC_0,
R_00 ratio and p_start at the design temperature; the trend of the worst vehicles (their
diagnoses with ±2σ, the weighted line with its band, the critical ratio); per vehicle type
where its calibration's cold-capacity law K_t(T) comes from (every p_start at the design
temperature rests on it); and every record or vehicle that was refused, with the reason.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cranking.outputs import write_text_atomic

from .trend import LineFit, date_of, risk_key

WORST = 4
"""Trend plots for this many vehicles, the most at risk."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: CI and servers have no display
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    _pyplot().close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(data: str, alt: str) -> str:
    return (
        f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{html.escape(alt)}</figcaption></figure>"
    )


def histograms(rows: Sequence[dict[str, Any]], design_C: float, p_min: float) -> str:
    """SOC_0, R_00 ratio and p_start at the design temperature over the diagnosed records."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), constrained_layout=True)
    column = f"p_start_{design_C:+g}C"
    for ax, key, label in (
        (axes[0], "SOC_0", "SOC_0 [-]"),
        (axes[1], "R_00_ratio", "R_00 / R_00,new [-]"),
        (axes[2], column, f"p_start at {design_C:+g} °C [-]"),
    ):
        values = np.array([r[key] for r in rows if isinstance(r.get(key), (int, float))], float)
        values = values[np.isfinite(values)]
        span = (0.0, 1.0) if key == column else None  # a probability: its whole range
        if values.size:
            bins = min(20, max(5, values.size // 2))
            ax.hist(values, bins=bins, range=span, color="#4477aa")
        ax.set_xlabel(label)
        ax.set_ylabel("records")
        ax.grid(alpha=0.3)
    axes[2].set_xlim(0.0, 1.02)
    axes[2].axvline(p_min, color="#cc3311", ls="--", label=f"--p-start-min {p_min:g}")
    axes[2].legend(fontsize=8)
    return _png(fig)


def trend_plot(vehicle: str, trend: dict[str, Any]) -> str:
    """A vehicle's R_00 ratio and SOC_0 over time: diagnoses ±2σ, weighted line with its ±2σ
    band, the critical ratio of the design start."""
    plt = _pyplot()
    s = trend["series"]
    days = np.array(s["days"])
    fig, (ax_r, ax_s) = plt.subplots(2, 1, figsize=(7, 4.6), sharex=True, constrained_layout=True)
    t0 = days.min()
    x = days - t0
    ax_r.errorbar(x, s["R_00_ratio"], 2 * np.array(s["R_00_ratio_std"]), fmt="o", ms=4,
                  capsize=2, label="diagnoses ±2σ")  # fmt: skip
    line = trend.get("R_00_line")
    end = x.max()
    if trend.get("replace_within_days") is not None:
        end = max(end, x.max() + trend["replace_within_days"] * 1.2)
    if line is not None:
        fit = LineFit(line["a"], line["b_per_day"], np.array(line["cov"]), line["t_ref_day"], 0, 0)
        grid = np.linspace(0.0, end, 100)
        mean, std = fit.at(grid + t0)
        ax_r.plot(grid, mean, color="#228833", label="weighted trend")
        ax_r.fill_between(grid, mean - 2 * std, mean + 2 * std, color="#228833", alpha=0.2)
    if trend.get("R_crit") is not None:
        ax_r.axhline(trend["R_crit"], color="#cc3311", ls="--",
                     label=f"no start at {trend['design_temperature_C']:+g} °C")  # fmt: skip
    ax_r.set_ylabel("R_00 / R_00,new")
    ax_r.legend(fontsize=7, loc="upper left")
    ax_r.grid(alpha=0.3)
    ax_r.set_title(f"{vehicle}: {trend['verdict']}", fontsize=9)
    ax_s.errorbar(x, s["SOC_0"], 2 * np.array(s["SOC_0_std"]), fmt="s", ms=4, capsize=2,
                  color="#aa3377")  # fmt: skip
    ax_s.set_ylabel("SOC_0")
    ax_s.set_xlabel(f"days since {date_of(t0)}")
    ax_s.grid(alpha=0.3)
    return _png(fig)


def _cell(value: Any, fmt: str = "{:.3g}") -> tuple[str, str]:
    """(shown text, sort key) of a table cell."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–", ""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return fmt.format(value), repr(float(value))
    return str(value), str(value)


def _table(head: Sequence[str], rows: Sequence[Sequence[tuple[str, str]]], cls: str) -> str:
    th = "".join(f'<th onclick="sortTable(this)">{html.escape(h)}</th>' for h in head)
    body = []
    for r in rows:
        tds = "".join(f'<td data-key="{html.escape(k)}">{html.escape(text)}</td>' for text, k in r)
        body.append(f"<tr>{tds}</tr>")
    rows_html = "".join(body)
    return f'<table class="{cls}"><thead><tr>{th}</tr></thead><tbody>{rows_html}</tbody></table>'


_SORT_JS = """
function sortTable(th) {
  const table = th.closest('table'), body = table.tBodies[0];
  const i = Array.from(th.parentNode.children).indexOf(th);
  const up = th.dataset.dir !== 'up'; th.dataset.dir = up ? 'up' : 'down';
  const key = r => r.children[i].dataset.key;
  const rows = Array.from(body.rows).sort((a, b) => {
    const x = key(a), y = key(b), nx = parseFloat(x), ny = parseFloat(y);
    const c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
    return up ? c : -c;
  });
  rows.forEach(r => body.appendChild(r));
}
"""

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; color: #222;
       line-height: 1.45; padding: 0 1em; }
h1 { border-bottom: 2px solid #444; } h2 { margin-top: 2em; border-bottom: 1px solid #aaa; }
table { border-collapse: collapse; margin: 0.6em 0 1em; font-size: 0.86em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; cursor: pointer; } td:first-child, th:first-child { text-align: left; }
td:last-child, th:last-child { text-align: left; } td { white-space: nowrap; }
td:last-child { white-space: normal; }
.note { color: #555; font-size: 0.9em; } img { max-width: 100%; border: 1px solid #ddd; }
figure { margin: 1em 0; display: inline-block; } figcaption { color: #555; font-size: 0.85em; }
"""


def fleet_html(
    rows: Sequence[dict[str, Any]],
    trends: dict[str, dict[str, Any]],
    design_C: float,
    p_min: float,
    source: str,
    calibrations: Sequence[tuple[str, str, str]] = (),
) -> str:
    """The page (see the module docstring); ``calibrations``: per vehicle type its calibration
    file and where that file's cold-capacity law K_t(T) comes from (every p_start at the
    design temperature cools the battery by it, so a reader must see whether it was measured
    or assumed)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    order = sorted(trends, key=lambda v: risk_key(trends[v]))
    head = ("vehicle", "type", "records", "last record", "R_00 ratio (last)",
            "R_00 ratio / year", "± σ", "design SOC", "critical R_00 ratio",
            f"p_start {design_C:+g} °C now", "replace within [days]", "verdict")  # fmt: skip
    table_rows = []
    for v in order:
        t = trends[v]
        table_rows.append([
            _cell(v), _cell(t.get("vehicle_type") or ""), _cell(t["records"], "{:d}"),
            _cell((t.get("last") or "")[:10]), _cell(t.get("R_00_ratio_last")),
            _cell(t.get("R_00_ratio_per_year"), "{:+.3f}"),
            _cell(t.get("R_00_ratio_per_year_std"), "{:.3f}"), _cell(t.get("design_SOC")),
            _cell(t.get("R_crit")), _cell(t.get("p_start_now"), "{:.2f}"),
            _cell(t.get("replace_within_days"), "{:d}"), _cell(t["verdict"]),
        ])  # fmt: skip
    sections = [
        f"<p>{len(rows)} records ({len(ok)} diagnosed, {len(failed)} refused) of "
        f"{len(trends)} vehicles. Design start: {design_C:+g} °C, p_start at least {p_min:g}. "
        "'Replace within N days' only where the R_00 ratio's trend is significant (two-sided "
        "5 %); see docs/fleet.md for the mathematics.</p>",
        "<h2>Vehicles by risk</h2>",
        '<p class="note">Click a column heading to sort.</p>',
        _table(head, table_rows, "vehicles"),
        "<h2>The fleet's records</h2>",
        _img(
            histograms(ok, design_C, p_min),
            "SOC_0, R_00 ratio and p_start at the design temperature over all diagnosed records",
        ),
        f"<h2>Trends of the {min(WORST, len(order))} vehicles most at risk</h2>",
    ]
    for v in order[:WORST]:
        if trends[v].get("R_00_line") is not None:
            sections.append(_img(trend_plot(v, trends[v]), f"{v}: R_00 ratio and SOC_0"))
    refused = [[_cell(r["key"]), _cell(r.get("vehicle") or "?"), _cell(r.get("reason"))]
               for r in failed]  # fmt: skip
    refused += [
        [_cell("(trend)"), _cell(v), _cell(trends[v]["verdict"])]
        for v in order
        if trends[v].get("R_00_line") is None
    ]
    if calibrations:
        sections.append("<h2>Calibrations</h2>")
        sections.append(
            _table(
                ("vehicle type", "calibration", "cold-capacity law K_t(T) from"),
                [[_cell(t or "(all)"), _cell(f), _cell(k)] for t, f, k in calibrations],
                "calibrations",
            )
        )
    sections.append(f"<h2>Refused ({len(refused)})</h2>")
    sections.append(
        _table(("record", "vehicle", "why"), refused, "refused") if refused else "<p>None.</p>"
    )
    body = "\n".join(sections)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>Fleet battery '
        f"report</title><style>{_CSS}</style><script>{_SORT_JS}</script></head><body>"
        "<h1>Fleet battery report</h1>"
        f'<p class="note">Written by <code>crank diagnose --records</code> from '
        f"<code>{html.escape(source)}</code>; every figure is embedded.</p>{body}</body></html>\n"
    )


def write_fleet_report(
    rows: Sequence[dict[str, Any]],
    trends: dict[str, dict[str, Any]],
    design_C: float,
    p_min: float,
    source: str,
    path: Path,
    calibrations: Sequence[tuple[str, str, str]] = (),
) -> Path:
    """fleet.html, written atomically."""
    write_text_atomic(path, fleet_html(rows, trends, design_C, p_min, source, calibrations))
    return path
