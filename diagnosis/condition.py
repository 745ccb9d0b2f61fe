"""Battery condition from one cranking: SOC_0, R_00/R_00,new and, where the data tell, C_0/C_0,new.

Only the battery-condition quantities are free; the engine and starter stay at their
calibration and the battery's other parameters at the new battery's (``calibration``).  The
record is simulated through the co-simulation (``estimation.residuals.CrankingResiduals``)
and fitted with the estimation core (``estimation.optimiser.fit``); nothing here is a second
optimiser.  What this module adds, and why:

* **Start values from a grid.**  The measured speed carries the compression ripple, so a start
  a few per cent off in speed is out of phase after a second and the least-squares problem is
  strongly non-linear there.  A small grid over (SOC_0, R_00 ratio), evaluated in parallel,
  puts the local fit into the right valley.
* **Capacity fade only where the data tell.**  A 1–2 s crank takes about 0.1 % of the charge,
  so C_0 barely changes the signals.  The fit is made for SOC_0 and R_00 first; then the
  Jacobian is extended by C_0 at that estimate, and the estimation core's identifiability
  verdict (relative std > 100 %, at a bound, a zero singular value) decides whether C_0 is
  fitted and reported.
* **Uncertainty: every source, not only the noise.**  The reported covariance is the sum of
  the budget of ``diagnosis.uncertainty``: the noise term below, plus the sensor offsets the
  fit absorbs, the co-simulation's discretisation, the fit's stopping point and the
  calibration's own uncertainty, each propagated through a central-difference Jacobian.
* **Noise term for correlated residuals.**  s²(JᵀJ)⁻¹ assumes white residuals.  A cranking's
  residuals are not white: sensor offsets, the co-simulation's discretisation and small errors
  in the phase of the compression ripple last for a firing interval or longer.  The noise
  term is therefore the Newey–West (HAC) sandwich (JᵀJ)⁻¹ Ŝ (JᵀJ)⁻¹ over the residuals,
  with Bartlett weights up to a lag of one firing interval at the measured cranking speed
  (720°/n_cyl); for white residuals it equals s²(JᵀJ)⁻¹.  A strong correlation between SOC_0
  and R_00 (both lower the terminal voltage) is reported, but the marginal standard deviations
  already contain it, so it does not by itself withhold an estimate.
* **Intervals beyond the tangent.**  The reported ``interval_2sigma`` of SOC_0 and R_00 is a
  profile-likelihood interval along their valley (``diagnosis.profile``), not value ± 2σ: with
  the speed alone the valley is curved and flatter on one side, and the HAC noise term is an
  estimate with about 1.5·N/(lag + 1) degrees of freedom (``hac_dof``), so its coverage
  factor is a t quantile, not 2.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cranking import artifacts
from cranking.simulate import switch_on_time
from cranking.step_check import check_step
from cranking.systems import operating_point, system
from estimation import find_cranking_window
from estimation.checks import DataError
from estimation.optimiser import (
    Evaluator,
    FitResult,
    correlation,
    covariance,
    fit,
    jacobian_verdict,
    run_calls,
)
from estimation.record import CrankingRecord
from estimation.residuals import RECORD, CrankingResiduals
from estimation.sensors import (
    SensorAccuracy,
    remaining_accuracy,
    remove_zero_offsets,
    sensor_accuracy,
)
from estimation.space import FreeParameter, ParameterSpace
from estimation.speed_sensor import SpeedSensor, sensor_of
from estimation.window import starter_engaged
from fmus.parameters import merge
from fmus.physics.units import RPM_PER_RAD_S, T_ZERO_CELSIUS

from . import SENSORS, descent, profile, uncertainty
from .calibration import Calibration

SOC_BOUNDS = (0.02, 1.0)
R_RATIO_BOUNDS = (0.5, 5.0)
"""R_00/R_00,new: from a battery better than the reference to one of five times its resistance."""
C_RATIO_BOUNDS = (0.3, 1.5)
"""C_0/C_0,new: a battery below 30 % of its capacity is scrap whatever a fit says."""

GRID_SOC = (0.3, 0.55, 0.75, 0.95)
GRID_R_RATIO = (1.0, 1.5, 2.3)
"""Start grid (12 simulations): spans the fleet's conditions; the local fit does the rest.
Serially (a batch's worker) each point's run stops once its samples so far cost more than the
best point's whole window (``CrankingResiduals.cost_within``): the same best point, for
24–44 % of the grid's steps on the 2 × 3 fleet (benchmarks/README.md, issue 24)."""

FD_STEP = 3e-3
"""Finite-difference step in the scaled space (0.7 % of R_00, 0.0024 of SOC_0).  Larger than
the estimation core's default: the FMUs' adaptive sub-steps (rtol 1e-6) make the speed a
slightly rough function of the parameters, and along the SOC_0–R_00 valley the signal changes
so little that a small step measures mostly that roughness, and the fit creeps."""
FD_SCHEME = "central"
"""The fit's Jacobian is a central difference.  With a forward one, least squares stalled in
the narrow SOC_0–R_00 valley: its error, half the second derivative across the valley times
the step, is larger than the Gauss–Newton step still to go, so the steps shrink and the
tolerance ends the fit far from the minimum.  Measured on the on-board fleet (EEC1 20 ms,
benchmarks/README.md): new battery at 0 °C stopped at SOC_0 0.731 (true 0.70) with the cost
28.6 s² above the truth's, R × 2.0 SOC 0.6 at −10 °C at 0.655 with 39.7 s² above; from the
same starts the central fit ends at 0.704 and 0.594.  Twice the simulations per Jacobian,
about 25 more per fit."""
GN_NFEV = 120
"""Simulations the Gauss–Newton loop of a local fit may make (24 iterations; the fleet's
fits take 3–5)."""
TOLERANCE = 1e-4
"""ftol and xtol of the local fit.  Moving an estimate by one standard deviation changes the
cost by about 1/N of itself (N ≈ 1000 samples per output), so a relative change below 1e-4
is a tenth of that: further iterations along the SOC_0–R_00 valley buy nothing the reported
uncertainty would show, and each costs three simulations."""

MODEL_TERMS = ("model error", "extrapolation")
"""The budget's terms that stand for the model's error (``diagnosis.uncertainty``): they widen
the intervals with their own degrees of freedom (``profile.profile_intervals``)."""

POOR_FIT_PERCENT = 90.0
"""Below this Fit % of any fitted output the diagnosis warns (the fleet's fits are 96–98 %)."""
LONG_CRANK = 2.0
START_WINDOW = 1.2
"""A crank longer than LONG_CRANK [s] (a failed start runs 3 s) is first fitted on its first
START_WINDOW [s]: over 3 s the compression ripple's phase turns so far with the speed that
the cost has many narrow valleys, and the start grid's best point can lie in the wrong one
(fleet record R × 1.5, SOC 0.35 at −25 °C: cost 0.04 at SOC 0.95 against 0.0007 at the
truth).  On 1.2 s, as a start that ignites, the grid finds the right valley; the whole
window's fit then starts there."""
ENGINE_RTOL = 1e-8
"""Relative tolerance ``rtol`` of the engine FMU's embedded RK5(4) substeps in a diagnosis's
co-simulations (its default is 1e-6).  σ comes from a central-difference Jacobian over
``FD_STEP``, and along the SOC_0–R_00 valley's weakest direction the weighted residuals
change over one step by only 3.6e-4 (its singular value 0.12 × 3e-3).  At 1e-6 the
engine's accepted substeps change with the parameters, and each change makes the residuals
jump: along the valley their part off a smooth cubic was 3.6e-5 RMS, a tenth of that
signal, so the valley's column, and with it every term of σ, moved by ±10 % between
points 0.1σ apart — σ(SOC_0) 8.2, 9.8 and 9.0 e-3 at the Gauss–Newton, TRF and a shifted
start's end points of one 1 kHz speed-only record (benchmarks/README.md, issue 24, 25 Dec).
At 1e-8 the jumps are 6e-6 (1.7 % of the signal) and the three σ 8.0, 8.4 and 8.0 e-3;
1e-9 and 1e-10 gain little more (5.6e-6, 4.8e-6), the battery's own rtol and the master's
loop tolerance do not move the jumps, and a run costs 2 % more CPU.  The start attempts of
the forecast keep the FMUs' defaults (``diagnosis.forecast``)."""
CAPACITY_PROBE = 0.7
"""The capacity change the C_0 column of the Jacobian is measured over (30 % fade)."""

NAMES = {
    "Battery.SOC_0": "SOC_0",
    "Battery.R_00": "R_00_ratio",
    f"{RECORD}.t_0": "t_0",
    "Battery.C_0": "C_0_ratio",
}
"""Fitted parameter → reported quantity (ratios divide by the new battery's value; t_0 is the
switch-on instant in record time [s]), in the order of the fitted vector."""

T0_UNIT = 0.1
"""[s] scale of t_0 in the fit's space (``FreeParameter.unit``): FD_STEP is then 0.3 ms."""
T0_SHIFT = FD_STEP * T0_UNIT
"""[s] The shift over which t_0's Jacobian column is differenced from the simulation at the
current point (``CrankingResiduals``' ``t0_shift``): the central difference's own 0.3 ms, so
the column is the one the fit's two simulations per Jacobian measured for it before, now
without them — a third of each Jacobian (benchmarks/README.md, issue 24)."""
T0_MARGIN = 0.25
"""Bounds of t_0 beyond the interval that must hold it, in sample periods (see
``switch_on_bounds``)."""
LAG_N_CYL = 5
"""Cylinders assumed for an angle-window sensor when the engine's are not given (the DL5 of
the thesis; the CLI and the benchmark give the calibration's)."""
SPEED_ONSET_RPM = 0.5
"""An instantaneous speed above the rest reading by more than this [rpm] counts as turning
(speed onset); an angle-window sensor's first reading above rest does."""


@dataclass(frozen=True)
class PreparedRecord:
    """A record checked for a diagnosis, with its cranking window and temperature."""

    record: CrankingRecord
    path: Path
    temperature_C: float
    t_switch: float
    t_end: float
    window_reason: str
    zero_offsets: dict[str, Any]
    """Standstill readings subtracted from speed [rpm] and current [A]
    (``estimation.sensors.remove_zero_offsets``)."""
    speed_sensor: SpeedSensor
    """What the record's speed is (``estimation.speed_sensor``; record metadata or option)."""
    switch_on: dict[str, Any]
    """The switch-on instant as an unknown: ``start``, ``bounds`` [s, record time] and
    ``from`` (what placed them; ``switch_on_bounds``)."""
    temperatures: dict[str, Any]
    """``ambient_C``, ``oil_C``, ``battery_C`` (°C) and where each came from
    (``operating_temperatures``)."""

    @property
    def oil_C(self) -> float:
        return float(self.temperatures["oil_C"])

    @property
    def battery_C(self) -> float:
        return float(self.temperatures["battery_C"])


def switch_on_bounds(
    record: CrankingRecord,
    t_switch: float,
    sensor: SpeedSensor,
    sensors: tuple[str, ...],
    n_cyl: float,
) -> dict[str, Any]:
    """Where the switch-on instant t_0 can lie, where its fit starts, and the first sample the
    residuals use (docs/onboard.md, (N3)).

    * A record with current (a test cell), unless only an angle-window speed is fitted:
      ``t_switch`` is the first sample on the current's edge (half-way to the inrush peak,
      ``cranking.simulate.switch_on_time``), so the circuit closed after the last sample still
      at rest: t_0 in (t_switch − n/fs, t_switch] with n = 1 for Model 2's step and more where
      Model 1's inductance (S3) spreads the rise over milliseconds (``_periods_on_the_rise``);
      the fit starts half-way.  The residuals start at t_switch, after every admissible t_0
      (the inrush is a step: a sample before it would make the cost jump as t_0 passes it).
    * An angle-window speed (J1939 EEC1) alone: it reads 0 until the crank has turned one
      firing interval Δθ from rest, and its first reading above 0, n_1 at t_1, averages over
      the interval from (about) the onset.  The bounds are the starter mode's (the last
      reading without the starter engaged and the first with it: SPN 1675 comes in the same
      frame; the start half-way), else around t_1 − Δθ/n_1.  The residuals start at t_1: the
      zero readings before it carry the onset only through a step.
    * Any other speed alone: the first sample above the rest reading (``SPEED_ONSET_RPM``)
      comes after t_0, the one before it at rest; the residuals start at that last sample.

    The lower bound reaches ``T0_MARGIN`` sample periods further, so that an estimate at the
    edge is not a bound artefact."""
    t = record.t
    period = 1.0 / record.sample_rate
    has_current = getattr(record, "I", None) is not None
    angle_only = sensor.kind == "angle-window" and "I" not in sensors
    before = t < t_switch
    rest = float(np.median(record.rpm[before])) if before.any() else 0.0
    if has_current and not angle_only:
        n = _periods_on_the_rise(record, t_switch)
        lo, hi, first, start = (
            t_switch - n * period,
            t_switch,
            t_switch,
            t_switch - 0.5 * n * period,
        )
        how = "first sample on the current's edge" + (
            f", its rise {n} samples long" if n > 1 else ""
        )
    elif angle_only:
        moving = np.flatnonzero(record.rpm > rest + 0.5 * sensor.resolution_rpm)
        k = int(moving[0]) if moving.size else 0
        first = float(t[k])
        engaged = starter_engaged(record)
        if engaged is not None and engaged.any():
            j = int(np.argmax(engaged))
            lo = float(t[j - 1]) if j > 0 else float(t[j]) - period
            hi = float(t[j])
            start, how = 0.5 * (lo + hi), "starter mode: the last reading without, the first with"
        else:
            # the first whole window began at the onset or, if the reading came up to one
            # period after it completed, a few degrees later: t_1 − Δθ/n_1 is late by the
            # time the crank took for those degrees from rest
            window = sensor.window(int(n_cyl)) or 0.0
            late = first - window / max(float(record.omega[k]), 1e-9)
            lo, hi, start = late - 3 * period, min(late + period, first), late - period
            how = "the first whole-window reading n_1 at t_1: t_1 − Δθ/n_1, −3 … +1 readings"
    else:
        moving = np.flatnonzero(record.rpm > rest + SPEED_ONSET_RPM)
        k = int(moving[0]) if moving.size else 0
        hi = float(t[k])
        lo = first = float(t[k - 1]) if k > 0 else hi - period
        start, how = 0.5 * (lo + hi), "speed onset: the last sample at rest and the first above it"
    return {
        "start": float(start),
        "bounds": [float(lo - T0_MARGIN * period), float(hi)],
        "from": how,
        "first_sample": float(first),
    }


RISE_LEVEL = 0.05
"""Share of the inrush (peak less rest current) above which a sample counts as on the rise."""


def _periods_on_the_rise(record: CrankingRecord, t_switch: float) -> int:
    """Sample periods from the last current sample at rest to ``t_switch`` (at least 1).

    Model 2's current steps at switch-on (L_em -> 0, (S4)): the sample before ``t_switch`` is
    at rest and n = 1.  Model 1's L_em·dI/dt (S3) makes the current rise over milliseconds, so
    the sample half-way to the peak comes 2 ms (two samples at 1 kHz) after the switch-on; a
    range of one period would put the true t_0 outside the fit's bounds (the 0.05 low SOC of
    benchmarks/README.md, issue 20's cross-model diagnosis).  Walking back over the samples
    above ``RISE_LEVEL`` of the inrush finds where the rise began, whatever the model.
    """
    I = np.asarray(record.I, dtype=float)
    k = int(np.searchsorted(record.t, t_switch))
    rest = float(np.median(I[:k])) if k > 0 else 0.0
    level = rest + RISE_LEVEL * (float(np.max(I[k:])) - rest) if k < I.size else rest
    j = k - 1
    while j >= 0 and I[j] > level:
        j -= 1
    return max(1, k - j)


def fit_window_end(window, sensor: SpeedSensor, fs: float, n_cyl: float) -> float:
    """The last instant the fit uses: the window's end, moved earlier for an angle-window
    speed sensor by what it lags the event that ended the crank.

    A firing-interval mean is affected by a run-up or a coast-down from the first report
    after it began, but crosses a speed level (ignition, speed collapse) only about one
    firing interval later, and at 10–100 Hz the window cannot refine the crossing back to the
    onset as it does at 1 kHz: such an end moves back by one firing interval at the cranking
    speed and one report.  Reports in between mix cranking and run-up, which the
    co-simulation does not model (fleet record R × 1.5 at −25 °C, 20 ms: the last three
    reports 7–77 rpm above the cranking model, fit 67 % at the true battery).  An end found
    from the starter mode (J1939 SPN 1675, sent in the same EEC1 frame) is the first report
    after the starter let go: one report back.  The end of the record stays."""
    if sensor.kind != "angle-window" or window.reason == "end of record":
        return float(window.t_end)
    if window.method == "starter mode" or window.omega_crank <= 0:
        return float(window.t_end - 1.0 / fs)
    lag = (sensor.window(int(n_cyl)) or 0.0) / window.omega_crank + 1.0 / fs
    return float(window.t_end - lag)


def operating_temperatures(
    record: CrankingRecord, ambient_C: float, t_switch: float, t_end: float
) -> dict[str, Any]:
    """The temperatures of the operating point, apart where the record has them.

    The engine's friction follows its oil (μ(T_oil), eq. 3.39): the channel ``T_oil``, else
    ``T_cool`` (a warm engine's coolant and oil are near each other; after a cold soak both
    are at the ambient), else the ambient.  The battery follows its own temperature (B11): the
    channel ``T_bat``, else the ambient (after a cold soak it is the ambient; after a drive it
    is warmer, and the record should say so).  A channel's value is its median over the
    cranking window (the record's 1 Hz temperatures do not move in a crank), in °C."""

    def channel(name: str) -> float | None:
        x = record.channels.get(name)
        if x is None:
            return None
        inside = (record.t >= t_switch) & (record.t <= t_end)
        values = x[inside] if np.any(np.isfinite(x[inside])) else x
        value = float(np.nanmedian(values)) if np.any(np.isfinite(values)) else None
        return None if value is None else value - T_ZERO_CELSIUS

    out: dict[str, Any] = {"ambient_C": float(ambient_C)}
    for key, names in (("oil", ("T_oil", "T_cool")), ("battery", ("T_bat",))):
        for name in names:
            value = channel(name)
            if value is not None:
                out[f"{key}_C"], out[f"{key}_from"] = value, f"channel {name}"
                break
        else:
            out[f"{key}_C"], out[f"{key}_from"] = float(ambient_C), "ambient"
    return out


MAX_TEMPERATURE_MISMATCH_K = 10.0
"""Largest difference between ``--temperature`` and the ambient temperature the record states
(metadata ``T_amb``, or its ``T_amb`` channel) [K].  The option may correct a record's
reading (a truck's ambient sensor in the sun, a test cell's set point against its air), by
a few kelvin; beyond this the two contradict each other, and a fit at the option's
temperature explains a cold crank with a battery of the wrong condition: ``--temperature 30``
on a −10 °C record gave "SOC −50 % … will not start" (issue #22, class 3)."""

REFUSED_FIT_PERCENT = 50.0
"""Below this Fit % of a fitted output after the least-squares fit, no diagnosis is given: the
record does not match the calibration at the operating point (another temperature than the
one used, another engine, a damaged record), and an estimate of the battery from it would
only absorb the mismatch.  Fits of the fleet's records are 96–98 %; on-board J1939 speeds of
the same cranks 67 % and more (``fit_window_end``); the −10 °C record at +30 °C 46 %."""

MAX_SPEED_AT_SWITCH_ON_RPM = 30.0
"""Largest engine speed at the starter's switch-on of a crank from standstill [rpm]: a
speed sensor's noise and offset stay well below; a crank under way is at 100-300 rpm."""


def prepare_record(
    record: CrankingRecord,
    path: Path,
    temperature_C: float | None = None,
    sensors: str = "speed",
    speed_sensor: SpeedSensor | None = None,
    n_cyl: float | None = None,
) -> PreparedRecord:
    """Check what a diagnosis needs (DataError naming file, field and value otherwise).

    ``speed_sensor``: what the record's speed is (default: its metadata ``speed_sensor``,
    else the test-cell sensor).  ``n_cyl``: the engine's cylinders (calibration; default
    ``LAG_N_CYL``): the angle an angle-window speed averages over (``switch_on_bounds``,
    ``fit_window_end``)."""
    if temperature_C is None:
        if record.meta.T_amb is None:
            raise DataError(
                f"{path}: T_amb: the record has no temperature (metadata line "
                f"'T_amb [K]: …'); give it with --temperature",
                file=str(path),
                column="T_amb",
            )
        temperature_C = record.meta.T_amb - T_ZERO_CELSIUS
    else:
        _check_temperature_option(record, path, float(temperature_C))
    if not np.any(np.abs(record.rpm) > 5.0):
        peak = float(np.max(np.abs(record.rpm))) if len(record) else 0.0
        raise DataError(
            f"{path}: omega: no engine speed signal (largest |speed| {peak:.3g} rpm); "
            "a diagnosis needs the engine speed",
            file=str(path),
            column="omega",
            value=peak,
        )
    if record.meta.source == "":
        record.meta.source = str(path)
    window = find_cranking_window(record)
    t_switch = switch_on_time(record, window)
    if window.t_end - t_switch < 0.3:
        raise DataError(
            f"{path}: cranking window: {window.t_end - t_switch:.3f} s from switch-on at "
            f"{t_switch:.3f} s to {window.reason} at {window.t_end:.3f} s; at least 0.3 s needed",
            file=str(path),
            value=window.t_end - t_switch,
        )
    inside = (record.t >= t_switch) & (record.t <= window.t_end)
    if float(np.max(record.rpm[inside])) < 5.0:
        raise DataError(
            f"{path}: omega: the engine does not turn in the cranking window "
            f"{t_switch:.3f}–{window.t_end:.3f} s (largest speed "
            f"{float(np.max(record.rpm[inside])):.3g} rpm)",
            file=str(path),
            column="omega",
        )
    at_switch = float(np.abs(np.interp(t_switch, record.t, record.rpm)))
    if at_switch > MAX_SPEED_AT_SWITCH_ON_RPM:
        # The fit starts the simulated engine at rest at switch-on: a record that begins
        # mid-crank is fitted with nonsense (SOC 56 % ± 300 points), so refuse it.
        raise DataError(
            f"{path}: omega: the engine already turns at {at_switch:.0f} rpm at the switch-on "
            f"found at t = {t_switch:.3f} s: the record starts mid-crank; a diagnosis needs "
            "the crank from standstill (the record must begin before the starter engages)",
            file=str(path),
            column="omega",
            value=at_switch,
        )
    if speed_sensor is None:
        speed_sensor = sensor_of(record)
    record, offsets = remove_zero_offsets(record, t_switch)
    n_cyl = n_cyl or LAG_N_CYL
    switch_on = switch_on_bounds(record, t_switch, speed_sensor, SENSORS[sensors], n_cyl)
    t_end = fit_window_end(window, speed_sensor, record.sample_rate, n_cyl)
    if t_end - switch_on["first_sample"] < 0.3:
        raise DataError(
            f"{path}: cranking window: {t_end - switch_on['first_sample']:.3f} s from the "
            f"speed's onset at {switch_on['first_sample']:.3f} s to {t_end:.3f} s (before "
            f"{window.reason}, less the speed sensor's lag); at least 0.3 s needed",
            file=str(path),
        )
    return PreparedRecord(
        record,
        path,
        float(temperature_C),
        switch_on["first_sample"],
        t_end,
        window.reason,
        offsets,
        speed_sensor,
        switch_on,
        operating_temperatures(record, float(temperature_C), switch_on["first_sample"], t_end),
    )


def _check_temperature_option(record: CrankingRecord, path: Path, temperature_C: float) -> None:
    """Refuse a ``--temperature`` that contradicts the record's own ambient temperature by
    more than ``MAX_TEMPERATURE_MISMATCH_K`` (a record that states none is checked after the
    fit: ``REFUSED_FIT_PERCENT``)."""
    stated, where = record.meta.T_amb, "metadata 'T_amb [K]'"
    if stated is None and "T_amb" in record.channels:
        values = record.channels["T_amb"]
        if np.any(np.isfinite(values)):
            stated, where = float(np.nanmedian(values)), "channel T_amb"
    if stated is None:
        return
    stated_C = stated - T_ZERO_CELSIUS
    if abs(temperature_C - stated_C) > MAX_TEMPERATURE_MISMATCH_K:
        raise DataError(
            f"--temperature {temperature_C:+g} °C: the record {path} was taken at "
            f"{stated_C:+.1f} °C ({where}), {abs(temperature_C - stated_C):.0f} K apart (at "
            f"most {MAX_TEMPERATURE_MISMATCH_K:g} K): drop --temperature to use the record's, "
            "or correct the record",
            file=str(path),
            column="T_amb",
            value=temperature_C,
        )


def _check_calibration_step(
    res: CrankingResiduals,
    space: ParameterSpace,
    u: np.ndarray,
    cal: Calibration,
    executor: Executor | None = None,
) -> None:
    """The step check of ``crank simulate`` (``cranking.step_check.check_step``) on one
    simulation of the record at the start of the fit: a calibration the co-simulation cannot
    follow at the fit's step (an engine inertia of 0.01 kg·m²: h·k/J = 14) is refused before
    the fit, which would otherwise run on a diverging model (issue #22 class 2).  Simulated on
    a worker (whose FMUs the start grid made), not here."""
    (sim,) = run_calls(executor, [(res, "simulate", u)])
    parameters = space.to_parameters(u)
    soc = float(parameters["Battery"]["SOC_0"])
    columns = {
        "time": sim["time"],
        "omega": sim["rpm"] / RPM_PER_RAD_S,
        "I": sim.get("I", np.zeros_like(sim["time"])),
        "SOC": np.full(sim["time"].size, soc),
    }
    check = check_step(cal.model, parameters, columns, res.step)
    if check.verdict == "refused":
        reason = re.sub(r"; use --step <= \S+ s$", "", check.reasons[0])
        reason = reason.replace(f"--step {res.step:g} s", f"the fit's step {res.step:g} s")
        raise DataError(
            f"calibration {cal.sources.get('engine', 'parameters')}: {reason}; the calibration "
            "describes an engine and starter the diagnosis cannot simulate",
            column="calibration",
        )


def _check_plausible_fit(prep: PreparedRecord, fit: FitResult, sensors: str) -> None:
    """Refuse a diagnosis whose least-squares fit does not explain the record
    (``REFUSED_FIT_PERCENT``), before its uncertainty and forecast are computed."""
    for output, figures in fit.fit.items():
        if figures["fit_percent"] < REFUSED_FIT_PERCENT:
            raise DataError(
                f"{prep.path}: {output}: the model fits the measured {output} only to "
                f"{figures['fit_percent']:.0f} % (at least {REFUSED_FIT_PERCENT:g} % needed) at "
                f"{prep.temperature_C:+g} °C with the calibration (--sensors {sensors}): the "
                "record does not match it (another temperature, another engine, a damaged "
                "record); no diagnosis is given",
                file=str(prep.path),
                column=output,
                value=figures["fit_percent"],
            )


def condition_space(
    cal: Calibration,
    temperature_C: float,
    keys: tuple[str, ...],
    switch_on: dict[str, Any] | None = None,
    oil_C: float | None = None,
    battery_C: float | None = None,
) -> ParameterSpace:
    """The free battery-condition parameters over the calibration at the record's temperature
    (oil and battery apart where given: ``cranking.systems.operating_point``), the engine's
    integrator at ``ENGINE_RTOL``, and the switch-on instant ``Record.t_0`` when
    ``switch_on`` (start, bounds) is given."""
    nb = cal.new_battery
    bounds = {
        "Battery.SOC_0": (*SOC_BOUNDS, False),
        "Battery.R_00": (R_RATIO_BOUNDS[0] * nb["R_00"], R_RATIO_BOUNDS[1] * nb["R_00"], True),
        "Battery.C_0": (C_RATIO_BOUNDS[0] * nb["C_0"], C_RATIO_BOUNDS[1] * nb["C_0"], True),
    }
    base = merge(cal.parameters, operating_point(cal.model, temperature_C, 0.8, oil_C, battery_C))
    base = merge(base, {system(cal.model).engine: {"rtol": ENGINE_RTOL}})
    free = []
    for key in NAMES:
        if key in keys and key in bounds:
            free.append(FreeParameter("Battery", key.split(".")[1], *bounds[key]))
        elif key == f"{RECORD}.t_0" and switch_on is not None:
            lo, hi = switch_on["bounds"]
            free.append(FreeParameter(RECORD, "t_0", lo, hi, False, unit=T0_UNIT))
            base = merge(base, {RECORD: {"t_0": switch_on["start"]}})
    return ParameterSpace(free, base)


@dataclass
class ConditionFit:
    """The estimate of one sensor case, in reported quantities (SOC_0 and ratios)."""

    sensors: str
    outputs: tuple[str, ...]
    names: list[str]
    """Estimated quantities, e.g. ["SOC_0", "R_00_ratio"]."""
    value: np.ndarray
    cov: np.ndarray
    """Covariance of ``value``: the sum of the uncertainty budget's terms (``budget``)."""
    cov_noise: np.ndarray
    """HAC covariance of ``value`` (see the module docstring): the budget's noise term."""
    cov_white: np.ndarray
    """s²(JᵀJ)⁻¹ of ``value``, for comparison."""
    hac_lag: int
    result: FitResult
    """The estimation core's result of the final fit (FMU parameters)."""
    capacity: dict[str, Any]
    """The C_0 verdict: identifiable, reasons, rel_std, correlations."""
    reported: dict[str, bool]
    warnings: list[str]
    signals: dict[str, np.ndarray]
    fit: dict[str, dict[str, float]]
    t_switch: float
    wall_time: float
    nfev: int
    grid: dict[str, Any] = field(default_factory=dict)
    budget: dict[str, Any] = field(default_factory=dict)
    """Per source (``diagnosis.uncertainty``): std of each quantity, variance share, details."""
    intervals: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per quantity the 2σ interval and the method that made it (``diagnosis.profile``)."""

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    @property
    def corr(self) -> np.ndarray:
        s = self.std
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.cov / np.outer(s, s)

    def estimate(self, name: str) -> tuple[float | None, float | None]:
        if name not in self.names or not self.reported.get(name, False):
            return None, None
        i = self.names.index(name)
        return float(self.value[i]), float(self.std[i])


def _firing_lag(prep: PreparedRecord, n_cyl: int) -> int:
    """Samples in one firing interval (720°/n_cyl) at the record's median cranking speed."""
    r = prep.record
    inside = (r.t >= prep.t_switch) & (r.t <= prep.t_end)
    omega = float(np.median(r.omega[inside]))
    if not omega > 0:
        return 1
    period = 4.0 * math.pi / n_cyl / omega
    return max(1, round(period * r.sample_rate))


def hac_dof(n: int, lag: int) -> float:
    """Degrees of freedom of the HAC noise term: 2/Var(Ŝ)·Ŝ² with Var(Ŝ)/S² ≈ 2·Σ w_l²/n
    ≈ (4/3)(lag + 1)/n for Bartlett weights over n samples of one output block (Newey & West
    1994; the speed+voltage case counts one block, which errs on the safe side)."""
    return 1.5 * n / (lag + 1.0)


def hac_covariance(jac: np.ndarray, r: np.ndarray, blocks: int, lag: int) -> np.ndarray:
    """Newey–West covariance (JᵀJ)⁻¹ Ŝ (JᵀJ)⁻¹ of a least-squares estimate (scaled space).

    ``r`` holds ``blocks`` equal-length output blocks (rpm, U_b, …); autocovariances are taken
    within each block, with Bartlett weights 1 − l/(lag + 1).  The residual mean is not
    removed: a constant error (a sensor offset) is part of what the covariance must carry.
    """
    n = r.size // blocks
    S = np.zeros((jac.shape[1], jac.shape[1]))
    for b in range(blocks):
        g = jac[b * n : (b + 1) * n] * r[b * n : (b + 1) * n, None]
        S += g.T @ g
        for ell in range(1, min(lag, n - 1) + 1):
            c = g[ell:].T @ g[:-ell]
            S += (1.0 - ell / (lag + 1.0)) * (c + c.T)
    A = np.linalg.pinv(jac.T @ jac)
    return A @ S @ A


def _names(space: ParameterSpace) -> list[str]:
    """The reported names of a space's free parameters."""
    return [NAMES[k] for k in space.names]


def _per_reported(space: ParameterSpace, cal: Calibration) -> np.ndarray:
    """Reported value per physical value: 1/(the new battery's value) for the ratios."""
    nb = cal.new_battery
    return np.array([1.0 / nb[p.name] if p.name in ("R_00", "C_0") else 1.0 for p in space.free])


def _to_reported(space: ParameterSpace, cal: Calibration, u: np.ndarray) -> np.ndarray:
    """d(reported)/du: physical derivative divided by the new battery's value for ratios."""
    return space.dvalue_du(u) * _per_reported(space, cal)


def _reported_values(space: ParameterSpace, cal: Calibration, u: np.ndarray) -> np.ndarray:
    return space.unscale(u) * _per_reported(space, cal)


def _grid_start(residuals: CrankingResiduals, space: ParameterSpace, cal, executor) -> tuple:
    R_new = cal.new_battery["R_00"]
    rest = space.start[2:].tolist()  # the switch-on instant at its start
    points = [
        space.scale([soc, ratio * R_new, *rest]) for soc in GRID_SOC for ratio in GRID_R_RATIO
    ]
    lo, hi = space.bounds
    points = [np.clip(u, lo, hi) for u in points]
    if executor is None:  # in order, each run stopped once it costs more than the best so far
        costs: list[float] = []
        for u in points:
            costs.append(residuals.cost_within(u, min(costs, default=math.inf)))
    else:  # all at once on the workers
        costs = [0.5 * float(e.r @ e.r) for e in Evaluator(residuals, executor).many(points)]
    best = int(np.argmin(costs))
    return points[best], {
        "points": len(points),
        "best": dict(zip(_names(space), _reported_values(space, cal, points[best]), strict=True)),
        "best_cost": costs[best],
    }


def _verdict(space: ParameterSpace, u: np.ndarray, J: np.ndarray, r: np.ndarray):
    """The estimation core's identifiability verdict (``optimiser.jacobian_verdict``, what
    ``fit`` computes after a fit) for a Jacobian ``J`` extended by a column the fit did not
    move (the C_0 secant), residuals ``r`` at ``u``, no parameter at a bound."""
    ssr = float(r @ r)
    cov, sv = covariance(J, ssr)
    corr = correlation(cov)
    verdict = jacobian_verdict(space, u, J, ssr, cov, corr, sv, np.zeros(J.shape[1], bool))
    return verdict, sv, corr


def _reasons(verdict, name: str) -> list[str]:
    """Reasons that withhold an estimate: all but a high correlation (see module docstring),
    and for SOC_0 also its upper bound — a full battery is an answer, reported with a warning."""
    out = [w for w in verdict.undetermined.get(name, []) if not w.startswith("|corr|")]
    if name == "Battery.SOC_0":
        out = [w for w in out if w != "at a bound"]
    return out


def _local_fit(res, space: ParameterSpace, u0: np.ndarray, executor) -> FitResult:
    """Bounded Gauss–Newton on this module's central differences (``FD_SCHEME``, ``FD_STEP``)
    to ``TOLERANCE`` (``diagnosis.descent``: scipy's trust-region loop crept along the valley
    to t_0's bound, 30–67 simulations against 16–27), then the estimation core's closing at
    its end point without a step of its own (``fit`` with one evaluation: the central
    Jacobian, covariance and verdict); without the Fit at the space's start, which no
    diagnosis reports (two simulations)."""
    t0 = time.perf_counter()
    gn = descent.gauss_newton(
        res, space, u0, fd_step=FD_STEP, tol=TOLERANCE, max_nfev=GN_NFEV, executor=executor
    )
    closing = fit(
        res, space, gn.u, executor=executor, max_nfev=1, fd_step=FD_STEP,
        fd_scheme=FD_SCHEME, start_fit=False,
    )  # fmt: skip
    return dataclasses.replace(
        closing,
        nfev=gn.nfev + closing.nfev,
        success=gn.converged,
        message=f"Gauss–Newton: {gn.reason} after {gn.iterations} iteration(s)",
        wall_time=time.perf_counter() - t0,
        failures=gn.failures + closing.failures,
        too_stiff=gn.too_stiff + closing.too_stiff,
        last_error=closing.last_error or gn.last_error,
    )


def model_error_widening(
    names: list[str],
    value: np.ndarray,
    cov: np.ndarray,
    cov_noise: np.ndarray,
    std_model: np.ndarray,
    intervals: dict[str, dict[str, Any]],
    noise_dof: float,
) -> dict[str, dict[str, Any]]:
    """Per quantity the model-error term widened (``std_model`` > 0): its σ and interval
    without the term, put into ``intervals[name]["without_model_error"]`` too (the same
    profile, the term's variance taken out of σ_total and its degrees of freedom out of k)."""
    out = {}
    for k, name in enumerate(names):
        if not std_model[k] > 0:
            continue
        std_wo = math.sqrt(max(cov[k, k] - std_model[k] ** 2, 0.0))
        entry = intervals[name]
        without = profile.interval_of(
            float(value[k]), std_wo, math.sqrt(cov_noise[k, k]), noise_dof, entry.get("profile")
        )
        out[name] = {
            "std_model_error": float(std_model[k]),
            "std": std_wo,
            "interval_2sigma": without["interval_2sigma"],
            "coverage_factor": without["coverage_factor"],
        }
        entry["without_model_error"] = out[name]
    return out


def range_warning(soc: float, rng: Any, term: dict[str, Any] | None) -> str | None:
    """The line that says the estimate lies outside the SOC range of the calibration's records
    (the model extrapolated), and whether the calibration gave a trend to widen σ by; None
    inside."""
    d, _ = rng.beyond(soc)
    if d <= 0.0:
        return None
    lo, hi = rng.soc_range
    side = "below" if soc < lo else "above"
    text = (
        f"SOC_0 {soc:.3f} lies {side} the SOC range of the records the new battery was "
        f"calibrated on ({lo:.2f}–{hi:.2f}, {rng.source}): the model is extrapolated by {d:.2f}"
    )
    if term is None:
        return text + "; the calibration has no error trend toward that edge, σ is not widened."
    slope = term["slope"].get("SOC_0")
    return text + (
        f"; σ widened by the calibration's error trend toward that edge (SOC_0 error "
        f"{slope:+.3g} per unit SOC, {term['records']} records) over that distance."
    )


def widening_warning(widened: dict[str, dict[str, Any]], details: dict[str, Any]) -> str:
    """The one line that says the model-error terms (``MODEL_TERMS``: the calibration's
    declared model error, the extrapolation beyond its SOC range) widened the intervals, and by
    how much."""
    parts = []
    for name, w in widened.items():
        lo, hi = w["interval_2sigma"]
        parts.append(
            f"{name} σ {w['std']:.3g} → {math.hypot(w['std'], w['std_model_error']):.3g} "
            f"(95 % interval without it [{lo:.3f}, {hi:.3f}])"
        )
    why = []
    me = details.get("model error")
    if me:
        why.append(
            f"The new battery's model misfits its calibration's records ({me['records']} of "
            f"known state, {me['file']}): its model error"
        )
    if details.get("extrapolation"):
        why.append("its extrapolation beyond the calibration's SOC range")
    text = " and ".join(why)
    return f"{text[0].upper()}{text[1:]} widened the intervals: " + "; ".join(parts) + "."


def fit_condition(
    prep: PreparedRecord,
    cal: Calibration,
    sensors: str = "speed",
    executor: Executor | None = None,
    ssp: Path | None = None,
    progress: Callable[[str], None] | None = None,
    accuracy: SensorAccuracy | None = None,
) -> ConditionFit:
    """Fit the battery condition of ``prep`` for one sensor case (module docstring).

    ``accuracy``: the sensors' constant-offset uncertainty left after the zero readings (default:
    the record's declared accuracy, see ``estimation.sensors``); it and the calibration's own
    uncertainty enter the covariance (``diagnosis.uncertainty``).
    """
    t0 = time.perf_counter()
    outputs = SENSORS[sensors]
    ssp_file = artifacts.ssp_path(cal.model, ssp)
    s = system(cal.model)

    def residuals_for(space: ParameterSpace, t_end: float = prep.t_end) -> CrankingResiduals:
        return CrankingResiduals(
            prep.record,
            cal.model,
            space.base,
            space,
            t_switch=prep.t_switch,
            t_end=t_end,
            ssp=ssp_file,
            outputs=outputs,
            label=prep.path.name,
            speed_sensor=prep.speed_sensor,
            t0_shift=T0_SHIFT,
        )

    space2 = condition_space(
        cal, prep.temperature_C, ("Battery.SOC_0", "Battery.R_00"), prep.switch_on,
        prep.oil_C, prep.battery_C,
    )  # fmt: skip
    res2 = residuals_for(space2)
    long_crank = prep.t_end - prep.t_switch > LONG_CRANK
    start = residuals_for(space2, prep.t_switch + START_WINDOW) if long_crank else res2
    if progress:
        progress(f"{sensors}: start grid")
    u0, grid = _grid_start(start, space2, cal, executor)
    nfev = grid["points"]
    _check_calibration_step(res2, space2, u0, cal, executor)
    if long_crank:
        if progress:
            progress(f"{sensors}: least squares on the first {START_WINDOW:g} s")
        first = _local_fit(start, space2, u0, executor)
        u0, nfev = first.u, nfev + first.nfev
        grid["start_window_s"] = START_WINDOW
        grid["start_window_estimate"] = dict(
            zip(_names(space2), _reported_values(space2, cal, first.u), strict=True)
        )
    if progress:
        progress(
            f"{sensors}: least squares from SOC_0 {grid['best']['SOC_0']:.2f}, "
            f"R_00 ratio {grid['best']['R_00_ratio']:.2f}"
        )
    fit2 = _local_fit(res2, space2, u0, executor)
    nfev += fit2.nfev
    _check_plausible_fit(prep, fit2, sensors)

    # Can this record tell the capacity?  Extend the Jacobian by C_0 at the estimate: a
    # secant over the fleet's capacity fade (C_0 × CAPACITY_PROBE), because a finite
    # difference of 0.7 % would measure only the FMUs' integration roughness.
    space3 = condition_space(
        cal, prep.temperature_C, tuple(NAMES), prep.switch_on, prep.oil_C, prep.battery_C
    )
    space3 = ParameterSpace(space3.free, merge(space3.base, space2.to_parameters(fit2.u)))
    c = space3.names.index("Battery.C_0")  # the last column
    u3 = space3.scale([*fit2.x, cal.new_battery["C_0"]])
    res3 = residuals_for(space3)
    probe = u3.copy()
    probe[c] = space3.scale([*fit2.x, CAPACITY_PROBE * cal.new_battery["C_0"]])[c]
    ev3 = Evaluator(res3, executor)
    r3, r_probe = (e.r for e in ev3.many([u3, probe]))
    nfev += ev3.nfev
    J3 = np.column_stack([fit2.jac, (r_probe - r3) / (probe[c] - u3[c])])
    verdict3, sv3, corr3 = _verdict(space3, u3, J3, r3)
    c_reasons = _reasons(verdict3, "Battery.C_0")
    capacity = {
        "identifiable": not c_reasons,
        "reasons": c_reasons or None,
        "rel_std": verdict3.rel_std.get("Battery.C_0"),
        "probe_ratio": CAPACITY_PROBE,
        "singular_values": [float(v) for v in sv3],
        "correlation_with": {
            NAMES[n]: (float(corr3[c, i]) if math.isfinite(corr3[c, i]) else None)
            for i, n in enumerate(space3.names[:c])
        },
    }
    if capacity["identifiable"]:
        if progress:
            progress(f"{sensors}: capacity is identifiable here; fitting it too")
        final = _local_fit(res3, space3, u3, executor)
        space, res = space3, res3
        nfev += final.nfev
    else:
        final, space, res = fit2, space2, res2

    # The signals at the estimate (and from them its residuals) and the residuals at half the
    # step (the budget's discretisation term), simulated by the workers (whose FMUs are made)
    # at once rather than here; the same deterministic simulations wherever they run.
    sim, at_half = run_calls(
        executor,
        [(res, "simulate", final.u), (uncertainty.half_step(res), "evaluate", final.u)],
    )
    r = res.residuals_of(sim)
    blocks = len(outputs)
    lag = _firing_lag(prep, int(space.base[s.engine]["n_cyl"]))
    if final.failures == 0:  # the fit's closing Jacobian is central at the estimate (FD_SCHEME)
        jac = final.jac
    else:  # a simulation failed in the fit: one-sided columns where a side fails
        jac, n_jac = uncertainty.central_jacobian(
            res, final.u, space.bounds, FD_STEP, executor, r0=r, fallback=final.jac
        )
        nfev += n_jac
    cov_u = hac_covariance(jac, r, blocks, lag)
    white_u, _ = covariance(jac, float(r @ r))
    g = _to_reported(space, cal, final.u)
    names = _names(space)
    if accuracy is None:
        accuracy = remaining_accuracy(sensor_accuracy(prep.record), prep.zero_offsets)
    if progress:
        progress(f"{sensors}: uncertainty budget (step halving, calibration)")
    known_t0 = None
    if f"{RECORD}.t_0" in space.names:
        k = space.names.index(f"{RECORD}.t_0")
        keep = [i for i in range(space.p) if i != k]
        known_t0 = np.zeros_like(cov_u)
        known_t0[np.ix_(keep, keep)] = hac_covariance(jac[:, keep], r, blocks, lag)
    value = _reported_values(space, cal, final.u)
    soc = float(value[names.index("SOC_0")])
    budget = uncertainty.budget(
        res, final.u, r, jac, cov_u, accuracy, cal, executor, known_t0, at_half, (names, g), soc
    )
    nfev += budget.details["discretisation"].get("simulations", 1)
    nfev += budget.details["calibration"]["simulations"]
    cov = budget.total * np.outer(g, g)
    cov_noise = cov_u * np.outer(g, g)
    model_terms = [budget.terms[k] for k in MODEL_TERMS if k in budget.terms]
    std_model = np.sqrt(np.diag(sum(model_terms, np.zeros_like(cov_u)))) * g
    model_dof = min(
        [budget.details[k]["dof"] for k in MODEL_TERMS if k in budget.terms], default=math.inf
    )
    if progress:
        progress(f"{sensors}: profile-likelihood intervals")
    intervals = profile.profile_intervals(
        res, final.u, r, space.bounds, cov_u, white_u,
        lambda u: _reported_values(space, cal, u), names,
        np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov_noise)), FD_STEP,
        hac_dof(r.size // blocks, lag), executor, jac, std_model, model_dof,
    )  # fmt: skip
    nfev += sum(v.get("simulations", 0) for v in intervals.values())
    widened = model_error_widening(
        names, value, cov, cov_noise, std_model, intervals, hac_dof(r.size // blocks, lag)
    )
    reported = {n: not _reasons(final.verdict, k) for n, k in zip(names, space.names, strict=True)}
    if "C_0_ratio" not in names:
        reported["C_0_ratio"] = False
    warnings = []
    for k, n in zip(space.names, names, strict=True):
        why = final.verdict.undetermined.get(k, [])
        if "at a bound" in why:
            warnings.append(f"{n} ended at a bound of its range.")
    for output, figures in final.fit.items():
        if figures["fit_percent"] < POOR_FIT_PERCENT:
            warnings.append(
                f"The model fits the measured {output} only to {figures['fit_percent']:.0f} % "
                "(NRMSE fit): the estimate and its uncertainty are not to be trusted."
            )
    if cal.soc_range is not None:
        outside = range_warning(soc, cal.soc_range, budget.details.get("extrapolation"))
        if outside:
            warnings.append(outside)
    if widened:
        warnings.append(widening_warning(widened, budget.details))
    failed = [k for k, v in budget.details.items() if v.get("failed")]
    failed += [
        f"calibration {k}"
        for k, v in budget.details["calibration"]["parameters"].items()
        if v.get("failed")
    ]
    if failed:
        warnings.append(
            f"Uncertainty term(s) {', '.join(failed)} could not be simulated and are not in σ."
        )
    for output, used in budget.details["sensor offsets"]["channels"].items():
        if used["source"] == "default":
            warnings.append(
                f"The record declares no accuracy for {output}; a 1σ offset of "
                f"{used['sigma']:.3g} was assumed (metadata 'sensor_accuracy')."
            )
    measured = res.measured()
    signals = {"time_s": measured["time"] - prep.t_switch}
    for key in outputs:
        signals[f"{key}_measured"] = measured[key]
        signals[f"{key}_simulated"] = sim[key]
    return ConditionFit(
        sensors=sensors,
        outputs=outputs,
        names=names,
        value=value,
        cov=cov,
        cov_noise=cov_noise,
        cov_white=white_u * np.outer(g, g),
        hac_lag=lag,
        result=final,
        capacity=capacity,
        reported=reported,
        warnings=warnings,
        signals=signals,
        fit=final.fit,
        t_switch=prep.t_switch,
        wall_time=time.perf_counter() - t0,
        nfev=nfev + 1,
        grid=grid,
        budget=budget.reported(g, names),
        intervals=intervals,
    )
