"""Synthetic test-cell crankings with a known start and end, for the window-isolation tests.

Shaped after the thesis's Figure 2.8 and MODEL.md §4: an idle segment, the starter's inrush
(~1500–1800 A) decaying to a 400–600 A plateau with compression ripple, the engine speed rising to
150–250 rpm with ripple at 2.5 × the revolution frequency (5 cylinders, 4 strokes), and at the end
either ignition (speed jumps to ~700 rpm, current collapses), a failed start (current collapses,
speed coasts to 0) or no end at all. Sensor noise, quantisation and a current offset make it
measurement-like. This is a signal generator, not the physical model: it only has to make the
window detector's job realistic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from estimation.record import RPM_PER_RAD_S, T_ZERO_CELSIUS, CrankingRecord, RecordMeta


@dataclass(frozen=True)
class SynthSpec:
    fs: float = 5000.0
    t_pre: float = 0.4
    """Idle before the crank [s]; 0 puts the onset on the first sample."""
    t_crank: float = 1.6
    """Onset to ignition / release [s] (to the end of the record for ``outcome="none"``)."""
    t_post: float = 0.6
    outcome: Literal["ignition", "failed", "none"] = "ignition"
    I_base: float = 6.0
    I_offset: float = 2.5
    """Current clamp offset [A]."""
    I_peak: float = 1700.0
    I_plateau: float = 500.0
    rpm_crank: float = 200.0
    rpm_run: float = 700.0
    ripple_I: float = 0.18
    """Current ripple amplitude as a fraction of the plateau."""
    ripple_rpm: float = 0.12
    U_rest: float = 25.4
    R_int: float = 0.0064
    tau_rise: float = 0.003
    tau_inrush: float = 0.12
    tau_spin: float = 0.18
    tau_ignition: float = 0.12
    tau_collapse: float = 0.015
    release_delay: float = 0.0
    """Ignition only: the starter keeps drawing current this long [s] after ignition, so that
    only the speed marks the end."""
    t_coast: float = 0.5
    noise_I: float = 3.0
    noise_U: float = 0.02
    noise_rpm: float = 1.0
    q_I: float = 0.5
    q_U: float = 0.01
    q_rpm: float = 0.25
    T_amb_C: float = -10.0
    spikes: tuple[tuple[float, str, float], ...] = ()
    """Single-sample spikes: (time [s], ``"I"`` or ``"rpm"``, added value)."""
    seed: int = 0


@dataclass(frozen=True)
class SynthTruth:
    t_start: float
    t_end: float
    reason: str


def _quantise(x: np.ndarray, q: float) -> np.ndarray:
    return np.round(x / q) * q


def make_cranking(spec: SynthSpec | None = None) -> tuple[CrankingRecord, SynthTruth]:
    """A record and its true window (onset, end, reason) for the given spec."""
    s = spec or SynthSpec()
    rng = np.random.default_rng(s.seed)
    dt = 1.0 / s.fs
    t_on = s.t_pre
    t_stop = t_on + s.t_crank
    n = round((s.t_pre + s.t_crank + (0.0 if s.outcome == "none" else s.t_post)) * s.fs) + 1
    t = np.arange(n) * dt
    tau = np.clip(t - t_on, 0.0, None)
    on = t >= t_on

    # Cranking without an end: mean speed, crank angle (for the ripple phase), current.
    rpm_mean = s.rpm_crank * (1.0 - np.exp(-tau / s.tau_spin)) * on
    theta = np.cumsum(rpm_mean / RPM_PER_RAD_S) * dt + rng.uniform(0.0, 2.0 * math.pi)
    ripple = np.cos(2.5 * theta)
    level = rpm_mean / s.rpm_crank
    rise = 1.0 - np.exp(-tau / s.tau_rise)
    I_crank = (s.I_plateau + (s.I_peak - s.I_plateau) * np.exp(-tau / s.tau_inrush)) * rise
    I_crank += s.ripple_I * s.I_plateau * ripple * level
    rpm = rpm_mean * (1.0 - s.ripple_rpm * ripple)
    current = s.I_base + I_crank * on

    after = t >= t_stop
    sigma = np.clip(t - t_stop, 0.0, None)
    if s.outcome in ("ignition", "failed"):
        t_release = t_stop + (s.release_delay if s.outcome == "ignition" else 0.0)
        released = np.clip(t - t_release, 0.0, None)
        current = np.where(
            t >= t_release,
            s.I_base + (current - s.I_base) * np.exp(-released / s.tau_collapse),
            current,
        )
    if s.outcome == "ignition":
        rpm = rpm + after * (s.rpm_run - s.rpm_crank) * (1.0 - np.exp(-sigma / s.tau_ignition))
        reason, t_end = "ignition", t_stop
    elif s.outcome == "failed":
        rpm = np.where(after, rpm * np.clip(1.0 - sigma / s.t_coast, 0.0, None), rpm)
        reason, t_end = "current collapse", t_stop
    else:
        reason, t_end = "end of record", float(t[-1])

    U_b = s.U_rest - s.R_int * (current - s.I_base)
    current = current + s.I_offset + rng.normal(0.0, s.noise_I, n)
    U_b = U_b + rng.normal(0.0, s.noise_U, n)
    rpm = rpm + rng.normal(0.0, s.noise_rpm, n)
    for t_spike, channel, value in s.spikes:
        k = round(t_spike * s.fs)
        if channel == "I":
            current[k] += value
        else:
            rpm[k] += value
    rec = CrankingRecord(
        t=t,
        I=_quantise(current, s.q_I),
        U_b=_quantise(U_b, s.q_U),
        omega=_quantise(rpm, s.q_rpm) / RPM_PER_RAD_S,
        channels={"T_amb": np.full(n, s.T_amb_C + T_ZERO_CELSIUS)},
        meta=RecordMeta(
            T_amb=s.T_amb_C + T_ZERO_CELSIUS,
            SOC_0=0.9,
            fs=s.fs,
            U_nom=24.0,
            engine="synthetic 5-cylinder",
            series="synth",
            lapse=1,
            source="cranking_synth",
        ),
    )
    return rec, SynthTruth(t_start=t_on, t_end=t_end, reason=reason)
