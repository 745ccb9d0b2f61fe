"""What a diagnosis tells its reader: diagnosis.json, a plain-language summary, one figure.

The JSON keeps the shape of issue #12 (``record``, ``temperature_C``, ``sensors``,
``estimates`` with value/std per quantity, ``forecast`` per temperature) and adds what an
engineer needs to judge it: intervals and how they were made, correlations, the
identifiability verdict, the fit, the calibration used, wall times.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.console import json_ready

QUANTITY_WORDS = {
    "SOC_0": "state of charge",
    "R_00_ratio": "internal resistance relative to a new battery",
    "C_0_ratio": "capacity relative to a new battery",
}


def _likelihood(p: float | None, starts: bool) -> str:
    """Words for a start probability (the run at the estimate decides when there are no draws)."""
    if p is None:
        return "will still start" if starts else "will not start"
    if p >= 0.9:
        return "will almost certainly still start"
    if p >= 0.6:
        return "will probably still start"
    if p > 0.4:
        return "may or may not start"
    if p > 0.1:
        return "will probably not start"
    return "will almost certainly not start"


def summary_text(diagnosis: dict[str, Any]) -> str:
    """One paragraph a driver or a fleet manager can act on."""
    est = diagnosis["estimates"]
    soc = est["SOC_0"]
    r = est["R_00_ratio"]
    c = est["C_0_ratio"]
    temps = diagnosis.get("temperatures", {})
    apart = [  # only the temperatures that differ from the ambient
        f"{word} {temps[key]:+.0f} °C"
        for key, word in (("oil_C", "oil"), ("battery_C", "battery"))
        if key in temps and abs(temps[key] - diagnosis["temperature_C"]) >= 0.5
    ]
    text = (
        f"From this cranking at {diagnosis['temperature_C']:+.0f} °C"
        f"{' (' + ', '.join(apart) + ')' if apart else ''} "
        f"({diagnosis['sensors_words']}), "
    )
    sep = diagnosis.get("separability", {})
    if sep.get("statement"):  # only a combination is determined: no number for either
        text += sep["statement"][0].lower() + sep["statement"][1:] + " "
    else:
        if soc["value"] is not None and not 0.0 <= soc["value"] <= 1.0:
            text += (
                f"the fit ended outside the physical range (SOC {100 * soc['value']:.0f} %), so "
                "no state of charge is reported: the record does not match the calibration "
                "or the temperature given"
            )
        elif soc["value"] is None:
            text += "the state of charge could not be determined"
        else:
            text += (
                f"the battery is about {100 * soc['value']:.0f} % charged "
                f"(± {100 * soc['std']:.1g} points, 1σ)"
            )
        if r["value"] is not None and r["value"] <= 0.0:
            text += f" and the fit's resistance ({r['value']:.2f} × new) is not physical. "
        elif r["value"] is None:
            text += " and its internal resistance could not be determined. "
        else:
            text += (
                f" and its internal resistance is about {r['value']:.2f} × that of a new one "
                f"(± {r['std']:.1g}). "
            )
    if c["identifiable"]:
        text += (
            f"Its capacity is about {100 * c['value']:.0f} % of a new battery's"
            f" (± {100 * c['std']:.0f} points). "
        )
    else:
        text += (
            "Its capacity cannot be told from one cranking (a crank takes about 0.1 % of the "
            "charge), so it is not reported. "
        )
    physical = soc["value"] is None or 0.0 <= soc["value"] <= 1.0
    for f in diagnosis["forecast"]:
        if str(f.get("outcome", "")).startswith("failed") or not physical:
            why = f["outcome"] if physical else "the estimate is outside the physical range"
            text += (
                f"At {f['temperature_C']:+.0f} °C no forecast can be given ({why}; "
                f"{f.get('failed_simulations', 0)} of {f['samples']} draws failed too). "
            )
            continue
        if f["SOC_0"] <= 0.0 and not f["starts"] and not f["p_start"]:  # no draw starts either
            text += (
                f"At {f['temperature_C']:+.0f} °C it will not start: the charge already drawn "
                "is more than the battery holds that cold (its capacity falls with the "
                "temperature), so it is empty there. "
            )
            continue
        word = _likelihood(f["p_start"], f["starts"])
        band = "" if f["mean_rpm_std"] is None else f" ± {f['mean_rpm_std']:.1f}"
        if f.get("mean_rpm_interval_95"):
            lo, hi = f["mean_rpm_interval_95"]
            band += f" (95 % interval {lo:.0f}–{hi:.0f})"
        p = "" if f["p_start"] is None else f" (probability {f['p_start']:.0%})"
        text += (
            f"At {f['temperature_C']:+.0f} °C (SOC {100 * f['SOC_0']:.0f} % there, the same "
            f"charge in a colder battery) it {word} the engine{p}: "
            f"expected mean cranking speed {f['mean_rpm']:.0f}{band} rpm, lowest "
            f"{f['min_rpm']:.0f} rpm, against the {f['start_speed_rpm']:.0f} rpm the engine needs. "
        )
    text += _capacity_law(diagnosis)
    text += _dominant_source(diagnosis)
    if diagnosis.get("warnings"):
        text += "Note: " + " ".join(diagnosis["warnings"])
    return text.strip()


SIGMA_NOTE = (
    "σ: noise (HAC) + sensor offsets, time step,\nconvergence, calibration "
    "(diagnosis.json: uncertainty);\nbars: interval_2sigma (SOC_0, R_00: profile likelihood)"
)
"""The estimates panel's note on σ (``interval_method`` is too long for a figure)."""

SOURCE_WORDS = {
    "noise": "the sensors' noise",
    "sensor offsets": "the sensors' possible constant offsets",
    "discretisation": "the co-simulation's time step",
    "convergence": "where the fit stopped",
    "calibration": "the engine and starter calibration's own uncertainty",
    "switch-on instant": "not knowing when the starter was switched on",
    "model error": "the battery model's error on its calibration's records",
    "extrapolation": "extrapolating the battery model beyond its calibration's SOC range",
}


def _capacity_law(diagnosis: dict[str, Any]) -> str:
    """The sentence that says on which K_t table the forecast's cooling rests (where a forecast
    is colder than the battery: the law does not enter otherwise)."""
    law = diagnosis.get("capacity_law") or {}
    temps, kts = law.get("temperature_C") or [], law.get("K_t") or []
    if len(temps) < 2 or not law.get("source"):
        return ""
    colder = [(t, k) for t, k in zip(temps[1:], kts[1:], strict=True) if t < temps[0] - 0.5]
    if not colder:
        return ""
    at = ", ".join(f"{k:.3g} at {t:+.0f} °C" for t, k in colder)
    return (
        f"The colder battery's capacity (relative {kts[0]:.3g} at {temps[0]:+.0f} °C, {at}) "
        f"is that of its K_t table, from {law['source']}. "
    )


def _dominant_source(diagnosis: dict[str, Any]) -> str:
    """Which source of ``uncertainty`` (diagnosis.uncertainty) dominates the SOC's σ."""
    shares = {
        k: v["variance_share"].get("SOC_0") for k, v in diagnosis.get("uncertainty", {}).items()
    }
    shares = {k: v for k, v in shares.items() if v is not None}
    if not shares:
        return ""
    top = max(shares, key=shares.__getitem__)
    return (
        f"Most of the uncertainty of the state of charge ({shares[top]:.0%} of its variance) "
        f"comes from {SOURCE_WORDS.get(top, top)}. "
    )


def diagnosis_json(diagnosis: dict[str, Any]) -> str:
    """The text of diagnosis.json: everything but the plotted traces (they are in the figure)."""
    shown = dict(diagnosis)
    shown.pop("signals", None)
    shown["forecast"] = [{k: v for k, v in f.items() if k != "trace"} for f in shown["forecast"]]
    return json.dumps(json_ready(shown), indent=2, allow_nan=False) + "\n"


def figure(diagnosis: dict[str, Any], path: Path) -> Path:
    """Four panels: the fit, the estimates with their intervals, the forecast cranks, the
    forecast band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    _fit_panel(axes[0, 0], diagnosis)
    _estimates_panel(axes[1, 0], diagnosis)
    _traces_panel(axes[0, 1], diagnosis)
    _forecast_panel(axes[1, 1], diagnosis)
    fig.suptitle(
        f"Battery diagnosis of {Path(diagnosis['record']).name} at "
        f"{diagnosis['temperature_C']:+.0f} °C, sensors: {diagnosis['sensors']}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fit_panel(ax, d: dict[str, Any]) -> None:
    s = d["signals"]
    t = np.asarray(s["time_s"])
    ax.plot(t, s["rpm_measured"], color="0.6", lw=0.8, label="measured")
    ax.plot(t, s["rpm_simulated"], color="C0", lw=1.4, label="simulated at the estimate")
    fit = d["fit"]["rpm"]["fit_percent"]
    ax.set(xlabel="time since switch-on [s]", ylabel="engine speed [rpm]")
    ax.set_title(f"measured vs simulated speed (fit {fit:.1f} %)")
    if "U_b_measured" in s:
        ax2 = ax.twinx()
        ax2.plot(t, s["U_b_measured"], color="0.8", lw=0.6)
        ax2.plot(t, s["U_b_simulated"], color="C3", lw=1.0, label="U_b simulated")
        ax2.set_ylabel("battery voltage [V]", color="C3")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)


def _estimates_panel(ax, d: dict[str, Any]) -> None:
    labels, values, errors, notes = [], [], [], []
    for name in ("SOC_0", "R_00_ratio", "C_0_ratio"):
        e = d["estimates"][name]
        labels.append(name)
        if e["value"] is None:
            values.append(np.nan)
            errors.append((0.0, 0.0))
            notes.append("not identifiable")
        else:
            lo, hi = e["interval_2sigma"]
            values.append(e["value"])
            errors.append((e["value"] - lo, hi - e["value"]))
            notes.append(f"{e['value']:.3f} −{errors[-1][0]:.3f}/+{errors[-1][1]:.3f}")
    y = np.arange(len(labels))[::-1]
    ax.errorbar(values, y, xerr=np.array(errors).T, fmt="o", color="C0", capsize=5)
    ax.axvline(1.0, color="0.5", ls=":", lw=1)
    for yi, note, v in zip(y, notes, values, strict=True):
        ax.annotate(
            note,
            (1.0 if np.isnan(v) else v, yi),
            textcoords="offset points",
            xytext=(0, 8),
            ha="center",
            fontsize=8,
        )
    ax.set_yticks(y, labels)
    ax.set_ylim(-0.7, len(labels) - 0.3)
    finite = [v for v in values if np.isfinite(v)]
    ax.set_xlim(0.0, max(2.0, 1.15 * max(finite, default=1.0)))
    ax.set_xlabel("estimate (SOC_0 as a fraction; ratios to a new battery, 1 = new)")
    ax.set_title("battery condition with its 95 % (±2σ) interval")
    ax.text(0.02, 0.02, SIGMA_NOTE, transform=ax.transAxes, fontsize=7, color="0.3")
    ax.grid(alpha=0.3, axis="x")


def _traces_panel(ax, d: dict[str, Any]) -> None:
    for k, f in enumerate(d["forecast"]):
        if f.get("trace") is None:
            continue
        color = f"C{k + 1}"
        ax.plot(
            f["trace"]["time_s"],
            f["trace"]["rpm"],
            color=color,
            lw=1.0,
            label=f"{f['temperature_C']:+.0f} °C, SOC {f['SOC_0']:.2f}: {f['outcome']}",
        )
        ax.axhline(f["start_speed_rpm"], color=color, ls="--", lw=0.8)
    ax.set(xlabel="time since switch-on [s]", ylabel="engine speed [rpm]")
    ax.set_title("forecast cranks at the estimate (dashed: start speed)")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)


def _forecast_panel(ax, d: dict[str, Any]) -> None:
    fc = d["forecast"]
    T = np.array([f["temperature_C"] for f in fc])
    order = np.argsort(T)
    T = T[order]
    fc = [fc[i] for i in order]
    mean = np.array([f["mean_rpm"] for f in fc])
    low = np.array([f["min_rpm"] for f in fc])
    ax.plot(T, mean, "o-", color="C0", label="mean cranking speed")
    ax.plot(T, low, "s-", color="C2", label="lowest speed (compression troughs)")
    for key, color in (("mean_rpm_band", "C0"), ("min_rpm_band", "C2")):
        bands = [f[key] for f in fc]
        if all(b is not None for b in bands):
            b = np.array(bands)
            ax.fill_between(T, b[:, 0], b[:, 1], color=color, alpha=0.2)
    ax.plot(
        T,
        [f["start_speed_rpm"] for f in fc],
        "k--",
        marker="_",
        markersize=30,
        lw=1,
        label="start speed",
    )
    for f in fc:
        p = "" if f["p_start"] is None else f"p_start {f['p_start']:.2f}"
        ax.annotate(
            p,
            (f["temperature_C"], f["mean_rpm"]),
            textcoords="offset points",
            xytext=(0, 8),
            ha="center",
            fontsize=8,
        )
    ax.set(xlabel="ambient temperature [°C]", ylabel="engine speed [rpm]")
    ax.set_title("forecast with 5–95 % band of the draws")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
