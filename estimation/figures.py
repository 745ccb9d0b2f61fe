"""PNG figures of a stage's result, like thesis Figs. 4.2, 4.3, 4.4–4.9 and 4.10–4.23.

Each function draws from the dicts of ``estimates.json`` (and a record's signals) and writes
one PNG; none of them computes an estimate.  matplotlib runs headless (Agg).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .outputs import Signals, number
from .tables import final_fit, fit_percent, record_flag, sorted_records, undetermined, unit_of


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: CI and servers have no display
    import matplotlib.pyplot as plt

    return plt


_LABELS = {"U_b": ("battery voltage U_b", "V"), "I": ("current I", "A"), "rpm": ("speed", "rpm")}
_DPI = 100


def _temperature_colours(temperatures: Sequence[float]):
    """A colour per temperature on a cold (blue) to warm (red) scale, and its colour map."""
    plt = _pyplot()
    cmap = plt.get_cmap("turbo")  # dark ends, no white middle: every marker stays visible
    finite = [t for t in temperatures if math.isfinite(t)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    span = hi - lo or 1.0
    return [cmap(0.1 + 0.8 * (t - lo) / span) if math.isfinite(t) else "0.5" for t in temperatures]


def short_name(file: str) -> str:
    """``crank_-20C_01.csv`` → ``-20C_01``: the part of a record's name a tick label needs."""
    stem = Path(file).stem
    return stem.removeprefix("crank_")


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    _pyplot().close(fig)
    return path


def estimation_time(estimates: dict[str, Any], path: Path) -> Path:
    """Wall time of each record's fit against its number of samples (thesis Figs. 4.2, 4.10).

    The thesis found the battery fit linear in the record length and the cranking fits not;
    a least-squares line through the origin and its slope make the same check readable.
    """
    plt = _pyplot()
    rows = [
        r
        for r in estimates["records"]
        if r.get("role", "estimation") == "estimation" and r.get("status", "ok") == "ok"
    ]
    n = np.array([number(r.get("samples")) for r in rows])
    t = np.array([number(r.get("wall_time_s")) for r in rows])
    temps = [number(r.get("temperature_C")) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    ok = np.isfinite(n) & np.isfinite(t)
    ax.scatter(n[ok], t[ok], c=np.array(_temperature_colours(temps))[ok], edgecolor="k", zorder=3)
    for x, y, r in zip(n[ok], t[ok], np.array(rows, dtype=object)[ok], strict=True):
        ax.annotate(
            short_name(r["file"]), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points"
        )
    if ok.sum() >= 2 and np.dot(n[ok], n[ok]) > 0:
        slope = float(np.dot(n[ok], t[ok]) / np.dot(n[ok], n[ok]))
        xs = np.array([0.0, n[ok].max() * 1.05])
        ax.plot(xs, slope * xs, "k--", lw=0.8, label=f"{1000 * slope:.3g} s per 1000 samples")
        ax.legend(loc="upper left")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("samples in the fitted window")
    ax.set_ylabel("wall time of the fit [s]")
    ax.set_title(f"{_stage_title(estimates)}: estimation time against record length")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _stage_title(estimates: dict[str, Any]) -> str:
    if estimates["stage"] == "battery":
        return "Battery stage"
    return f"Cranking stage, Model {estimates.get('model')}"


def _log_axis(values: np.ndarray) -> bool:
    """Use a log axis when positive values span more than a factor of 30 (degenerate corners)."""
    v = values[np.isfinite(values)]
    return bool(v.size and (v > 0).all() and v.max() / v.min() > 30)


def parameter_values(
    estimates: dict[str, Any], path: Path, truth: Mapping[str, float] | None = None
) -> Path:
    """Each free parameter per estimation record with ±2σ bars (thesis Figs. 4.3, 4.11–4.17).

    Filled markers: the record determines the parameter; open markers: at a bound or
    undetermined (excluded from the weighting).  The band is the weighted value (4.1) ± 2σ
    (4.2); the orange line the joint fit (parameters.json) when it ran; the dashed line the
    start value; a dotted line the truth, when known.
    """
    plt = _pyplot()
    records = [
        r
        for r in sorted_records(estimates["records"])
        if r.get("role", "estimation") == "estimation" and r.get("status", "ok") == "ok"
    ]
    names = list(estimates["free"])
    cols = 2 if len(names) > 1 else 1
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(11 if cols == 2 else 6, 2.6 * rows + 0.6),
        squeeze=False,
        constrained_layout=True,
    )
    colours = _temperature_colours([number(r.get("temperature_C")) for r in records])
    x = np.arange(len(records))
    weighted = estimates.get("weighted") or {}
    joint = (estimates.get("joint") or {}).get("parameters") or {}
    start = estimates.get("start") or {}
    verdicts = undetermined(estimates)
    for ax, name in zip(axes.flat, names, strict=False):
        entries = [(r.get("parameters") or {}).get(name) for r in records]
        v = np.array([number((e or {}).get("value")) for e in entries])
        s = np.array([number((e or {}).get("std")) for e in entries])
        flags = [record_flag(e) for e in entries]
        log = _log_axis(v)
        for i in range(len(records)):
            if not math.isfinite(v[i]):
                continue
            filled = flags[i] == "ok"
            lo = v[i] - 2 * s[i] if math.isfinite(s[i]) else v[i]
            hi = v[i] + 2 * s[i] if math.isfinite(s[i]) else v[i]
            if log:
                lo = max(lo, v[i] / 1e3)
            ax.plot([x[i], x[i]], [lo, hi], color=colours[i], lw=1.5)
            ax.plot(
                x[i],
                v[i],
                "o",
                ms=6,
                mec="k",
                mfc=colours[i] if filled else "white",
            )
        w = weighted.get(name) or {}
        wv, ws = number(w.get("value")), number(w.get("std"))
        if math.isfinite(wv):
            ax.axhline(wv, color="k", lw=1.0, label="weighted (4.1)")
            if math.isfinite(ws):
                band_lo = max(wv - 2 * ws, wv / 1e3) if log else wv - 2 * ws
                ax.axhspan(band_lo, wv + 2 * ws, color="k", alpha=0.12, label="±2σ (4.2)")
        jv = number((joint.get(name) or {}).get("value"))
        if math.isfinite(jv):
            ax.axhline(jv, color="tab:orange", lw=1.8, label="joint fit (parameters.json)")
        if truth and math.isfinite(number(truth.get(name))):
            ax.axhline(number(truth[name]), color="tab:purple", ls=":", lw=1.5, label="truth")
        ok = np.array([f == "ok" for f in flags]) & np.isfinite(s)
        bars = [*(v[ok] - 2 * s[ok]), *(v[ok] + 2 * s[ok])]
        _limit_to_values(ax, v, [wv, jv, number((truth or {}).get(name)), *bars], log)
        sv = number(start.get(name))
        lo_y, hi_y = ax.get_ylim()
        if lo_y <= sv <= hi_y:
            ax.axhline(sv, color="tab:green", ls="--", lw=1.0, label="start")
        elif math.isfinite(sv):
            ax.text(
                0.01,
                0.97,
                f"start {sv:.4g} (off the axis)",
                transform=ax.transAxes,
                va="top",
                fontsize=7,
                color="tab:green",
            )
        unit = unit_of(name)
        tag = "  — undetermined" if name in verdicts else ""
        ax.set_title(f"{name}{tag}", fontsize=10, color="tab:red" if tag else "k")
        ax.set_ylabel(f"[{unit}]" if unit else "")
        ax.set_xticks(x)
        ax.set_xticklabels([short_name(r["file"]) for r in records], rotation=60, fontsize=7)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    legend: dict[str, Any] = {}
    for ax in axes.flat[: len(names)]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(lab, h)
    if legend:
        fig.legend(
            legend.values(),
            legend.keys(),
            loc="outside lower center",
            ncols=len(legend),
            fontsize=8,
        )
    fig.suptitle(
        f"{_stage_title(estimates)}: estimates per record with ±2σ "
        "(open marker: at a bound or undetermined; bars cut at the axes)",
        fontsize=11,
    )
    return _save(fig, path)


def _limit_to_values(ax, values: np.ndarray, lines: Sequence[float], log: bool) -> None:
    """Scale the axis to the estimates and reference lines, not to huge error bars.

    An undetermined parameter's ±2σ can be many times its value; bars are cut at the axes so
    that the estimates themselves stay readable.
    """
    pts = np.array([*values[np.isfinite(values)], *[v for v in lines if math.isfinite(v)]])
    if pts.size == 0:
        return
    if log:
        pts = pts[pts > 0]
        ax.set_yscale("log")
        ax.set_ylim(pts.min() / 3, pts.max() * 3)
        return
    lo, hi = pts.min(), pts.max()
    pad = 0.25 * (hi - lo) if hi > lo else 0.1 * abs(hi) or 1.0
    ax.set_ylim(lo - pad, hi + pad)


def start_versus_final(estimates: dict[str, Any], path: Path) -> Path:
    """Where the optimiser went: final estimate (parameters.json) / start value per parameter,
    and each record's fit at both (a held-out record's at the final estimate)."""
    plt = _pyplot()
    names = list(estimates["free"])
    weighted = estimates.get("weighted") or {}
    start = estimates.get("start") or {}
    outputs = list(estimates.get("outputs") or [])
    records = [r for r in sorted_records(estimates["records"]) if r.get("status", "ok") == "ok"]
    fig, (a1, a2) = plt.subplots(
        1,
        2,
        figsize=(12, max(3.5, 0.42 * max(len(names), len(records)) + 1.5)),
        constrained_layout=True,
        width_ratios=(1, 1.3),
    )
    final = estimates.get("final") or {}
    ratios, errs = [], []
    for name in names:
        w = final.get(name) or weighted.get(name) or {}  # parameters.json's value
        sv, wv, ws = number(start.get(name)), number(w.get("value")), number(w.get("std"))
        ratio = wv / sv if sv and math.isfinite(wv) else math.nan
        ratios.append(ratio)
        errs.append(2 * ws / abs(sv) if sv and math.isfinite(ws) else math.nan)
    y = np.arange(len(names))
    r = np.array(ratios)
    verdicts = undetermined(estimates)
    colours = ["tab:red" if n in verdicts else "tab:blue" for n in names]
    shown = np.isfinite(r) & (r > 0)
    a1.scatter(r[shown], y[shown], c=np.array(colours)[shown], zorder=3)
    for i in np.flatnonzero(shown):
        if math.isfinite(errs[i]):
            lo = max(r[i] - errs[i], r[i] / 1e3)
            a1.plot([lo, r[i] + errs[i]], [y[i], y[i]], color=colours[i], lw=1.2)
    a1.axvline(1.0, color="k", lw=0.8)
    a1.set_xscale("log")
    span = float(np.max(np.abs(np.log10(r[shown])))) if shown.any() else 0.0
    span = math.ceil(span + 0.3)
    a1.set_xlim(10.0**-span, 10.0**span)
    for i in range(len(names)):
        text = f"×{r[i]:.3g}" if shown[i] else "no estimate"
        a1.annotate(
            text,
            (r[i] if shown[i] else 10.0**-span, y[i]),
            xytext=(4, 5),
            textcoords="offset points",
            fontsize=7,
            color=colours[i],
        )
    a1.set_yticks(y)
    a1.set_yticklabels(names, fontsize=8)
    a1.invert_yaxis()
    a1.set_xlabel("final estimate (parameters.json) / start value (±2σ; red: undetermined)")
    a1.set_title("parameters: start → estimate", fontsize=10)
    a1.grid(True, alpha=0.3, which="both")
    out = outputs[0] if outputs else None
    if out is not None and records:
        yy = np.arange(len(records))
        f0 = np.array([fit_percent(rr.get("start_fit"), out) for rr in records])
        f1 = np.array([fit_percent(final_fit(estimates, rr), out) for rr in records])
        a2.barh(yy - 0.2, np.clip(f0, -100, 100), height=0.4, color="tab:green", label="start")
        a2.barh(yy + 0.2, np.clip(f1, -100, 100), height=0.4, color="tab:blue", label="estimate")
        a2.set_yticks(yy)
        a2.set_yticklabels(
            [f"{short_name(rr['file'])} ({rr.get('role', '')[:5]})" for rr in records], fontsize=8
        )
        a2.invert_yaxis()
        a2.set_xlim(
            min(0.0, float(np.nanmin(np.clip(f0, -100, 100))) if np.isfinite(f0).any() else 0.0),
            100,
        )
        a2.set_xlabel(f"{out} Fit [%] (clipped at −100 %)")
        a2.legend(loc="lower left", fontsize=8)
        a2.grid(True, alpha=0.3, axis="x")
        a2.set_title(f"records: {out} fit at the start values and at the estimate", fontsize=10)
    else:
        a2.set_visible(False)
    fig.suptitle(f"{_stage_title(estimates)}: start values against the final estimate", fontsize=11)
    return _save(fig, path)


def signals_figure(
    signals: Signals, path: Path, title: str, fits: Mapping[str, float] | None = None
) -> Path:
    """Measured, simulated-at-estimate and simulated-at-start signals of one record.

    Like the thesis's verification plots (Figs. 4.4–4.9, 4.18–4.23): one panel per signal; a
    signal that is only measured (the battery stage's input current) is drawn alone.
    """
    plt = _pyplot()
    keys = [k for k in ("I", "U_b", "rpm") if k in signals.measured or k in signals.simulated]
    keys += [k for k in signals.measured if k not in keys]
    fig, axes = plt.subplots(
        len(keys),
        1,
        sharex=True,
        figsize=(8, 1.9 * len(keys) + 0.8),
        squeeze=False,
        constrained_layout=True,
    )
    legend_drawn = False
    for ax, key in zip(axes[:, 0], keys, strict=True):
        if key in signals.measured:
            ax.plot(signals.time, signals.measured[key], color="0.55", lw=0.8, label="measured")
        if key in signals.start:
            ax.plot(
                signals.time,
                signals.start[key],
                color="tab:green",
                ls="--",
                lw=0.9,
                label="start values",
            )
        if key in signals.simulated:
            ax.plot(
                signals.time, signals.simulated[key], color="tab:blue", lw=1.1, label="estimate"
            )
        name, unit = _LABELS.get(key, (key, signals.units.get(key, "")))
        unit = signals.units.get(key, unit)
        fit = (fits or {}).get(key)
        label = f"{name} [{unit}]" if unit else name
        ax.set_ylabel(label, fontsize=9)
        if fit is not None and math.isfinite(fit):
            ax.text(
                0.99,
                0.95,
                f"Fit {fit:.1f} %",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=9,
                bbox={"fc": "white", "ec": "0.7", "alpha": 0.8},
            )
        ax.grid(True, alpha=0.3)
        if (key in signals.simulated or key in signals.start) and not legend_drawn:
            ax.legend(loc="best", fontsize=7)
            legend_drawn = True
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].set_title(title, fontsize=10)
    return _save(fig, path)


JOINT_FIT = "joint fit"
"""The joint fit's row among the records' in the multi-start figures and table."""


def multistart_fits(estimates: dict[str, Any]) -> list[dict[str, Any]]:
    """Estimation records whose fit ran the multi-start phase (``global_phase`` with runs),
    then the joint fit's phase (over the joint cost) as a row named ``JOINT_FIT``."""
    rows = [
        r
        for r in sorted_records(estimates["records"])
        if r.get("role", "estimation") == "estimation"
        and ((r.get("global_phase") or {}).get("runs"))
    ]
    joint = estimates.get("joint") or {}
    if (joint.get("global_phase") or {}).get("runs"):
        rows.append({"file": JOINT_FIT, "temperature_C": None, **joint})
    return rows


def multistart_waterfall(estimates: dict[str, Any], path: Path) -> Path | None:
    """Final cost of every start of each record's multi-start phase, sorted (the waterfall
    plot of multi-start estimation), as 1 + ΔSSR/s² on a log scale (ΔSSR above the best fit,
    s² = SSR_best/(N − p)), so that the best sits at 1 and the equal-cost band, ΔSSR/s² ≤
    χ²_{p,0.95} (shaded), spans a readable decade: starts inside it reached the best.
    Filled: refined to convergence; open: short fit only.  None without a multi-start."""
    rows = multistart_fits(estimates)
    if not rows:
        return None
    plt = _pyplot()
    cols = min(len(rows), 4)
    nrows = math.ceil(len(rows) / cols)
    fig, axes = plt.subplots(
        nrows,
        cols,
        figsize=(max(3.2 * cols + 0.6, 6.5), 2.8 * nrows + 0.9),  # room for the title
        constrained_layout=True,
        sharey=True,
    )
    axes = np.atleast_1d(axes).ravel()
    colours = _temperature_colours([number(r.get("temperature_C")) for r in rows])
    for ax, r, colour in zip(axes, rows, colours, strict=False):
        phase = r["global_phase"]
        runs = sorted(phase["runs"], key=lambda run: number(run["cost"]))
        cost = np.array([number(run["cost"]) for run in runs])
        refined = np.array([bool(run["refined"]) for run in runs])
        best, tol = number(phase["best_cost"]), number(phase["tolerance_cost"])
        chi2 = number(phase["chi2_p_95"])
        y = 1.0 + (cost - best) * chi2 / tol if tol > 0 else np.ones_like(cost)
        rank = np.arange(1, cost.size + 1)
        ax.axhspan(1.0, 1.0 + chi2, color="tab:green", alpha=0.25, lw=0, label="equal cost")
        ax.plot(rank, y, "-", color="0.6", lw=0.8, zorder=2)
        ax.scatter(rank[refined], y[refined], color=colour, edgecolor="k", zorder=3)
        ax.scatter(rank[~refined], y[~refined], facecolor="white", edgecolor=colour, zorder=3)
        user = next(i for i, run in enumerate(runs) if run["origin"] == "start")
        label = "start values" if r["file"] != JOINT_FIT else f"from {r.get('started_from')}"
        ax.annotate(
            label, (rank[user], y[user]), fontsize=7, xytext=(4, 4),
            textcoords="offset points",
        )  # fmt: skip
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
        ax.set_xlabel("start, sorted by final cost")
        flag = "\npossibly not global" if phase.get("possibly_not_global") else ""
        ax.set_title(
            f"{short_name(r['file'])}: {phase['hits']}/{phase['starts']} reached "
            f"({phase['stopped']}){flag}",
            fontsize=8,
            color="tab:red" if flag else "k",
        )
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes[len(rows) :]:
        ax.set_visible(False)
    for ax in axes[::cols]:
        ax.set_ylabel("1 + ΔSSR/s²")
    axes[0].legend(loc="upper left", fontsize=7)
    fig.suptitle(
        f"{_stage_title(estimates)}: multi-start waterfall per record (and joint fit)\n"
        "(ΔSSR above the record's best fit, s² its residual variance)",
        fontsize=10,
    )
    return _save(fig, path)


def multistart_parameters(estimates: dict[str, Any], path: Path) -> Path | None:
    """Where the starts ended, in the scaled space (log10 or linear, ``estimation.space``)
    mapped onto [0, 1] between each parameter's bounds (parallel coordinates): coloured
    lines are the starts that reached each record's best cost, grey the others.  Lines that
    coincide are a well-found minimum; lines that spread over a parameter at the same cost
    show it undetermined.  None without a multi-start."""
    rows = multistart_fits(estimates)
    if not rows:
        return None
    plt = _pyplot()
    names = list(estimates["free"])
    fig, ax = plt.subplots(
        figsize=(max(7.0, 0.75 * len(names) + 2.5), 4.6), constrained_layout=True
    )
    x = np.arange(len(names))
    colours = _temperature_colours([number(r.get("temperature_C")) for r in rows])
    for r, colour in zip(rows, colours, strict=True):
        phase = r["global_phase"]
        lo, hi = np.array(phase["lower"], float), np.array(phase["upper"], float)
        if lo.size != len(names):
            continue  # a refit over a subset of the parameters: not on these axes
        best, tol = number(phase["best_cost"]), number(phase["tolerance_cost"])
        shown = False
        for run in phase["runs"]:
            y = (np.array(run["u_end"], float) - lo) / np.where(hi > lo, hi - lo, 1.0)
            if number(run["cost"]) <= best + tol:
                label = None if shown else short_name(r["file"])
                ax.plot(x, y, "-o", color=colour, lw=1.4, ms=3.5, zorder=3, label=label)
                shown = True
            else:
                ax.plot(x, y, "-", color="0.75", lw=0.6, alpha=0.6, zorder=1)
    ax.set_xticks(x, [n.split(".", 1)[1] for n in names], rotation=45, ha="right")
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("end point, scaled: lower bound 0 … upper bound 1")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(fontsize=7, ncol=2, title="reached the best", title_fontsize=7)
    ax.set_title(
        f"{_stage_title(estimates)}: the starts that reached the best cost (grey: the others)",
        fontsize=10,
    )
    return _save(fig, path)
