"""Will this battery start the engine on a colder morning?  The forecast of a diagnosis.

With an estimated battery condition (SOC_0, R_00/R_00,new, C_0/C_0,new and their covariance)
the cranking is simulated at colder ambient temperatures through the FMU co-simulation, with
the virtual test cell's own end-of-crank rules (:func:`testcell.cell.attempt_start`): the
engine starts when its speed, averaged over one firing interval, has held the start speed
(:func:`testcell.cell.start_speed`) for the dwell time before the battery is exhausted or the
cell gives up.  The same question put to the monolithic reference with the *true* battery is
the "truth" the virtual fleet check compares with.

**Charge, not SOC, is kept when the battery cools.**  SOC is the share of the capacity at the
current temperature, SOC = 1 − Q_e/C(0, T) (MODEL.md (B5)), and the capacity shrinks with
K_t(T) (B2).  A battery diagnosed at T_d with SOC_d has extracted Q_e = (1 − SOC_d)·K_c·C_0·K_t(T_d)
(MODEL.md §3.8); at T_f it therefore starts from SOC_f = 1 − (1 − SOC_d)·K_t(T_d)/K_t(T_f).
C_0 cancels, which is one more reason why capacity fade hardly shows in a cranking.

**Uncertainty** is propagated by sampling: the condition is drawn from the normal distribution
of the estimate (scrambled Sobol points, ``draw_conditions``; clipped to the physical
ranges), each draw is cranked at every forecast temperature in worker processes (pythonfmu
FMUs share the GIL, so processes, not threads), and the spread of the outcomes is the band.
``p_start`` is the share of the draws that start.
Independently of the draws, the estimate is cranked ± 1σ along each principal axis of the
covariance (``axis_conditions``): the linearised σ of the forecast mean speed and its 95 %
interval (``mean_rpm_interval_95``) — the state of function, which stays determined when the
data cannot tell SOC_0 and R_00 apart (docs/onboard.md).

**Draws only where they are needed** (issue 24: they were 44 % of a record's co-simulation
steps).  Every attempt also gives its start margin [rpm] (``start_margin``), and the quadratic
surface of the margin through the estimate's and the axis runs gives p_start without a draw
where the start/no-start boundary lies beyond ≈ 2.6σ (``p_start_method`` "surface"; the spread
then from the same runs' surfaces of the speeds); only the other temperatures are drawn
("draws", as before).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimation.execution import map_interruptible
from estimation.multistart import sobol_points
from estimation.residuals import exhaustion
from estimation.speed_sensor import angle_window_mean
from fmus.parameters import ParameterSet, merge
from fmus.physics import battery
from fmus.physics.units import RPM_PER_RAD_S, T_ZERO_CELSIUS
from testcell.cell import CellSettings, attempt_start, start_speed

from . import DEFAULT_FORECAST_TEMPERATURES_C as DEFAULT_TEMPERATURES_C
from . import DEFAULT_SAMPLES
from .start_margin import AxisSurface, band, decided_p_start, normal_points, start_margin_rpm

SOC_RANGE = (0.02, 1.0)
"""Drawn SOC values are clipped to this range (the FMU accepts (0, 1])."""
RATIO_RANGE = (0.2, 10.0)
"""Drawn R_00 and C_0 ratios are clipped to this range (a ratio must stay positive)."""


@dataclass(frozen=True)
class BatteryCondition:
    """A battery's condition relative to its new state; ratios multiply R_00,new and C_0,new."""

    SOC_0: float
    R_00_ratio: float
    C_0_ratio: float = 1.0

    def parameters(self, new_battery: dict[str, float]) -> dict[str, float]:
        """The Battery FMU parameters of this condition (SOC_0 is set per operating point)."""
        return {
            "R_00": self.R_00_ratio * new_battery["R_00"],
            "C_0": self.C_0_ratio * new_battery["C_0"],
        }


def relative_capacity(T_C: float, p_battery: dict[str, Any]) -> float:
    """K_t at ``T_C`` [°C] from the battery's table (MODEL.md (B2), §1.5)."""
    return battery.interpolate_kt(T_C + T_ZERO_CELSIUS, battery.kt_table(_Attrs(p_battery)))


def soc_when_cooled(SOC_d: float, T_d_C: float, T_f_C: float, p_battery: dict[str, Any]) -> float:
    """SOC at T_f of a battery with SOC_d at T_d and the same extracted charge (see above)."""
    K_d = relative_capacity(T_d_C, p_battery)
    K_f = relative_capacity(T_f_C, p_battery)
    if K_f <= 0.0:
        raise ValueError(f"forecast temperature {T_f_C:g} °C: K_t = {K_f:.3g}, electrolyte frozen")
    return 1.0 - (1.0 - SOC_d) * K_d / K_f


class _Attrs:
    """Attribute access to a parameter dict (the physics functions read ``p.name``)."""

    def __init__(self, values: dict[str, Any]) -> None:
        self.__dict__.update(values)


@dataclass(frozen=True)
class StartResult:
    """One simulated start: what a driver (and the test cell) would see."""

    temperature_C: float
    SOC_0: float
    outcome: str
    """"ignition", "battery exhausted", "too slow", or "failed: …" (a simulation error)."""
    mean_rpm: float
    """Mean over the second half of the crank of the firing-interval mean speed [rpm]
    (``firing_mean_rpm``)."""
    min_rpm: float
    """Lowest speed over the second half of the crank [rpm]: the compression troughs."""
    crank_time_s: float
    start_speed_rpm: float
    time: np.ndarray | None = None
    rpm: np.ndarray | None = None
    margin_rpm: float | None = None
    """The start margin [rpm] (``start_margin.start_margin_rpm``): > 0 for an ignition, < 0
    for a crank too slow, None for an exhausted battery or a failed run."""

    @property
    def starts(self) -> bool:
        return self.outcome == "ignition"


def simulate_start(
    model: int,
    parameters: ParameterSet,
    temperature_C: float,
    SOC_0: float,
    simulator: str = "cosim",
    keep_trace: bool = False,
    cosim_step: float = 1e-3,
    cell: CellSettings | None = None,
) -> StartResult:
    """Crank once at ``temperature_C`` from ``SOC_0`` and summarise (runs in a worker).

    ``cell``: the test cell that cranks, when the truth is not the package's uniform engine
    and battery (a compression-spread engine, PyBaMM's battery: benchmarks/fidelity.py); its
    model must be ``model``.  Default: Model ``model``'s cell at 1 kHz with ``simulator``."""
    if cell is None:
        cell = CellSettings(
            model=model, sample_rate=1000.0, simulator=simulator, cosim_step=cosim_step
        )
    elif cell.model != model:
        raise ValueError(f"simulate_start: a Model {cell.model} cell for Model {model}")
    n_start = start_speed(temperature_C) * RPM_PER_RAD_S
    if SOC_0 <= 0.0:
        # The charge already drawn is all that the battery holds this cold (soc_when_cooled:
        # SOC = 1 − Q_e/C(0, T), MODEL.md (B5)): the test cell would release the starter at
        # once (depth of charge below DOC_ABORT), so it is an exhausted battery, a clear
        # no-start — not a simulation to try (the Battery FMU refuses SOC_0 ≤ 0 as an error).
        return StartResult(temperature_C, SOC_0, "battery exhausted", 0.0, 0.0, 0.0, n_start)
    try:
        a = attempt_start(cell, parameters, temperature_C, SOC_0)
    except Exception as e:  # a diverging or failing FMU is a failed start, not a crash
        if exhaustion(e) is not None:
            # The Battery FMU ran empty (DOC ≤ DOC_MIN, MODEL.md (B6)) inside one of the test
            # cell's check intervals, before the cell saw DOC fall to DOC_ABORT: the cell's
            # own "battery exhausted" (a battery at SOC 0.01 at −25 °C empties in 33 ms).
            return StartResult(temperature_C, SOC_0, "battery exhausted", 0.0, 0.0, 0.0, n_start)
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        return StartResult(temperature_C, SOC_0, f"failed: {first}", 0.0, 0.0, 0.0, n_start)
    late = a.t >= 0.5 * a.t[-1]
    rpm = a.omega * RPM_PER_RAD_S
    return StartResult(
        temperature_C=temperature_C,
        SOC_0=SOC_0,
        outcome=a.outcome,
        mean_rpm=firing_mean_rpm(a.t, a.theta, a.firing_interval),
        min_rpm=float(np.min(rpm[late])),
        crank_time_s=float(a.t[-1]),
        start_speed_rpm=n_start,
        time=a.t if keep_trace else None,
        rpm=rpm if keep_trace else None,
        margin_rpm=start_margin_rpm(
            a.t, a.theta, a.firing_interval, a.omega_start, a.outcome, cell.dwell, cell.sample_rate
        ),
    )


def firing_mean_rpm(t: np.ndarray, theta: np.ndarray, interval: float) -> float:
    """The forecast's mean cranking speed [rpm]: the mean over the second half of the crank
    (t ≥ t_end/2) of the speed averaged over the last firing interval, (N1) — the speed a
    J1939 EEC1 reading gives (docs/onboard.md, (N6)).

    Not the mean of the instantaneous speed: a window whose ends fall on the 1 ms sample grid
    cuts the compression ripple (±30–40 rpm at one firing per 0.15 s) at an arbitrary phase, so
    that mean jumps by up to 0.05 rpm whenever the end of the crank moves by one sample — with
    the step size or a small change of the battery — which neither the ±1σ runs nor step
    halving can measure.  The firing-interval mean has no ripple: its mean moves smoothly."""
    late = t >= 0.5 * t[-1]
    n = angle_window_mean(t, theta, interval, partial=True)
    return float(np.mean(n[late]) * RPM_PER_RAD_S)


def _start_task(args: tuple) -> StartResult:
    return simulate_start(*args)


def draw_conditions(
    mean: BatteryCondition,
    names: Sequence[str],
    cov: np.ndarray | None,
    samples: int,
    seed: int = 0,
) -> list[BatteryCondition]:
    """``samples`` conditions from N(mean, cov) over the estimated ``names`` (others fixed).

    Randomised quasi-Monte Carlo: a scrambled Sobol sequence (seeded by ``seed``) through
    the normal quantile and the covariance's eigen-decomposition, not independent draws.
    Each draw is unbiased as before, but the points fill the distribution evenly, so the
    share that starts (an outcome bounded by a smooth curve in the condition's plane) and
    the spread of the speeds have the Monte-Carlo error of about twice as many independent
    draws (``DEFAULT_SAMPLES``)."""
    if cov is None or samples == 0:
        return []
    from scipy.stats import norm

    centre = np.array([getattr(mean, n) for n in names])
    cov = np.asarray(cov, dtype=float)
    if not np.all(np.isfinite(cov)):
        return []
    lam, vec = np.linalg.eigh(cov)
    root = vec * np.sqrt(np.clip(lam, 0.0, None))
    z = norm.ppf(sobol_points(len(names), samples, seed))
    draws = centre + z @ root.T
    return [_clipped(mean, names, row) for row in draws]


def forecast(
    model: int,
    base: ParameterSet,
    new_battery: dict[str, Any],
    estimate: BatteryCondition,
    names: Sequence[str],
    cov: np.ndarray | None,
    diagnosis_temperature_C: float,
    temperatures_C: Sequence[float] = DEFAULT_TEMPERATURES_C,
    samples: int = DEFAULT_SAMPLES,
    executor: Executor | None = None,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Expected cranking at each of ``temperatures_C`` with its band, one dict per temperature.

    ``base`` holds the calibrated engine and starter (and the new battery); ``names`` and
    ``cov`` are the estimated quantities and their covariance.  The run at the estimate itself
    decides ``starts``.  With ``samples`` > 0, ``p_start`` and the spread come from the start
    margin's surface through the estimate and its ±1σ axis runs where it decides
    (``start_margin``: the boundary beyond ≈ 2.6σ), else from ``samples`` draws as before.
    """
    draws = draw_conditions(estimate, names, cov, samples, seed)
    axes = axis_conditions(estimate, names, cov)
    tasks = []
    for T in temperatures_C:
        for k, c in enumerate([estimate, *axes]):
            tasks.append(
                (*_start_args(model, base, new_battery, c, diagnosis_temperature_C, T), k == 0)
            )
            if k == 0 and axes:  # the estimate again at half the step: its step error
                tasks.append((*tasks[-1][:5], False, HALF_STEP))
    results = map_interruptible(executor, _start_task, tasks)
    n, m = 1 + len(axes) + (1 if axes else 0), len(axes)
    z = normal_points(len(names), seed) if draws and axes_unclipped(estimate, names, cov) else None
    runs, decided = [], []
    for i in range(len(temperatures_C)):
        central, half = results[i * n], results[i * n + 1] if axes else None
        on_axes = results[i * n + n - m : (i + 1) * n]
        runs.append((central, half, on_axes))
        decided.append(None if z is None else _surface_p_start(central, on_axes, z))
    undecided = [T for T, p in zip(temperatures_C, decided, strict=True) if p is None]
    drawn = map_interruptible(
        executor,
        _start_task,
        [
            (*_start_args(model, base, new_battery, c, diagnosis_temperature_C, T), False)
            for T in undecided
            for c in draws
        ],
    )
    out = []
    for T, (central, half, on_axes), p in zip(temperatures_C, runs, decided, strict=True):
        if p is None:
            k = undecided.index(T) * len(draws)
            entry = _summarise(T, central, drawn[k : k + len(draws)])
            entry["p_start_method"] = "draws" if draws else None
        else:
            entry = _summarise_surface(T, central, on_axes, z, p)
        entry.update(_linearised(central, on_axes, half))
        out.append(entry)
    return out


def _start_args(
    model: int,
    base: ParameterSet,
    new_battery: dict[str, Any],
    c: BatteryCondition,
    diagnosis_temperature_C: float,
    T: float,
) -> tuple:
    """``simulate_start``'s first five arguments for condition ``c`` cranked at ``T``."""
    params = merge(base, {"Battery": c.parameters(new_battery)})
    soc = soc_when_cooled(c.SOC_0, diagnosis_temperature_C, T, new_battery)
    return (model, params, T, soc, "cosim")


def _surface_p_start(
    central: StartResult, on_axes: list[StartResult], z: np.ndarray
) -> float | None:
    """p_start from the start margin's surface, or None: draws needed (``start_margin``).
    Every run must have a margin and agree with the estimate's outcome."""
    runs = [central, *on_axes]
    if any(r.margin_rpm is None or r.starts != central.starts for r in runs):
        return None
    margin = AxisSurface.through(
        central.margin_rpm,
        [r.margin_rpm for r in on_axes[0::2]],
        [r.margin_rpm for r in on_axes[1::2]],
    )
    return decided_p_start(margin, z)


def _summarise_surface(
    T: float, central: StartResult, on_axes: list[StartResult], z: np.ndarray, p: float
) -> dict[str, Any]:
    """``_summarise``'s entry where the surface decided: no draws; the spread of the mean and
    lowest speeds from their quadratic surfaces through the same runs, on the same points."""
    spread = {}
    for key in ("mean_rpm", "min_rpm"):
        surface = AxisSurface.through(
            getattr(central, key),
            [getattr(r, key) for r in on_axes[0::2]],
            [getattr(r, key) for r in on_axes[1::2]],
        )
        values = surface.at(z)
        spread[key] = (float(np.std(values, ddof=1)), band(values))
    entry = _summarise(T, central, [])
    entry.update(
        mean_rpm_std=spread["mean_rpm"][0],
        min_rpm_std=spread["min_rpm"][0],
        mean_rpm_band=spread["mean_rpm"][1],
        min_rpm_band=spread["min_rpm"][1],
        p_start=p,
        p_start_method="surface",
    )
    return entry


def axis_conditions(
    mean: BatteryCondition, names: Sequence[str], cov: np.ndarray | None
) -> list[BatteryCondition]:
    """The estimate moved by ± one standard deviation along each principal axis of ``cov``
    (its eigenvectors e_i, scaled by √λ_i), clipped like the draws: 2 conditions per axis.

    Along the axes the SOC_0–R_00 valley is followed, not cut across: with speed alone the
    long axis is the valley, where the cranking speed hardly changes, and the short one the
    combination the data fix."""
    if cov is None or not len(names) or not np.all(np.isfinite(cov)):
        return []
    lam, vec = np.linalg.eigh(np.asarray(cov, float))
    centre = np.array([getattr(mean, n) for n in names])
    out = []
    for k in range(len(names)):
        step = math.sqrt(max(lam[k], 0.0)) * vec[:, k]
        for sign in (1.0, -1.0):
            out.append(_clipped(mean, names, centre + sign * step))
    return out


def _clipped(mean: BatteryCondition, names: Sequence[str], point: np.ndarray) -> BatteryCondition:
    """The condition at ``point`` (values of ``names``; the others ``mean``'s), clipped to the
    physical ranges ``SOC_RANGE`` and ``RATIO_RANGE``: a draw or an axis run of the forecast."""
    values = dict(zip(names, point.tolist(), strict=True))
    values["SOC_0"] = float(np.clip(values.get("SOC_0", mean.SOC_0), *SOC_RANGE))
    for key in ("R_00_ratio", "C_0_ratio"):
        values[key] = float(np.clip(values.get(key, getattr(mean, key)), *RATIO_RANGE))
    return BatteryCondition(**values)


def axes_unclipped(mean: BatteryCondition, names: Sequence[str], cov: np.ndarray | None) -> bool:
    """Whether every ±1σ axis condition lies inside the physical ranges, unclipped: the start
    margin's surface through them (``start_margin``) assumes the runs at exactly ±1σ; a
    clipped one (SOC_0 within 1σ of full) would flatten its slope, so the forecast draws."""
    if cov is None or not len(names) or not np.all(np.isfinite(cov)):
        return False
    lam, vec = np.linalg.eigh(np.asarray(cov, float))
    centre = np.array([getattr(mean, n) for n in names])
    ranges = [SOC_RANGE if n == "SOC_0" else RATIO_RANGE for n in names]
    for k in range(len(names)):
        step = math.sqrt(max(lam[k], 0.0)) * vec[:, k]
        for point in (centre + step, centre - step):
            if any(not lo <= x <= hi for x, (lo, hi) in zip(point, ranges, strict=True)):
                return False
    return True


INTERVAL_K = 1.96
"""Coverage factor of ``mean_rpm_interval_95`` (normal, 95 %)."""
HALF_STEP = 5e-4
"""[s] the forecast's communication step halved (its own is 1 ms): the step-halving estimate
of its discretisation error, as in the diagnosis's budget (Richardson)."""
COSIM_ORDER = 1.0
"""The forecast cranks through the test cell's co-simulation (``attempt_start``), which holds
the coupled inputs over a step (extrapolation 0): first order."""


def _linearised(
    central: StartResult, on_axes: list[StartResult], half: StartResult | None = None
) -> dict[str, Any]:
    """σ of the forecast mean speed (docs/onboard.md, (N5)): from the ±1σ runs along the
    principal axes the first-order term σ_c² = Σ_i a_i², a_i = (n(+e_i) − n(−e_i))/2, and the
    second-order one σ_2² = ½ Σ_i b_i², b_i = n(+e_i) + n(−e_i) − 2 n(x̂) (GUM 5.1.2, normal
    inputs: the curvature along each axis, which the central difference a_i cancels); the
    co-simulation's step error from one run at half the step, σ_h = |n_h − n_{h/2}|·2^p/(2^p − 1);
    the 95 % interval is n(x̂) ± 1.96·√(σ_c² + σ_2² + σ_h²)."""
    if not on_axes:
        return {"mean_rpm_std_linear": None, "mean_rpm_interval_95": None}
    plus = np.array([r.mean_rpm for r in on_axes[0::2]])
    minus = np.array([r.mean_rpm for r in on_axes[1::2]])
    std_condition = float(np.sqrt(np.sum(((plus - minus) / 2.0) ** 2)))
    std_curvature = float(np.sqrt(0.5 * np.sum((plus + minus - 2.0 * central.mean_rpm) ** 2)))
    q = 2.0**COSIM_ORDER / (2.0**COSIM_ORDER - 1.0)
    std_step = 0.0 if half is None else q * abs(central.mean_rpm - half.mean_rpm)
    std = math.sqrt(std_condition**2 + std_curvature**2 + std_step**2)
    return {
        "mean_rpm_std_linear": std,
        "mean_rpm_std_parts": {
            "condition": std_condition,
            "curvature": std_curvature,
            "time_step": std_step,
        },
        "mean_rpm_interval_95": [
            central.mean_rpm - INTERVAL_K * std,
            central.mean_rpm + INTERVAL_K * std,
        ],
        "axis_starts": [r.starts for r in on_axes],
    }


def _summarise(T: float, central: StartResult, spread: list[StartResult]) -> dict[str, Any]:
    mean_rpm = np.array([r.mean_rpm for r in spread])
    min_rpm = np.array([r.min_rpm for r in spread])
    ran = [r for r in spread if not r.outcome.startswith("failed")]
    entry: dict[str, Any] = {
        "temperature_C": T,
        "SOC_0": central.SOC_0,
        "start_speed_rpm": central.start_speed_rpm,
        "mean_rpm": central.mean_rpm,
        "mean_rpm_std": float(np.std(mean_rpm, ddof=1)) if len(spread) > 1 else None,
        "min_rpm": central.min_rpm,
        "min_rpm_std": float(np.std(min_rpm, ddof=1)) if len(spread) > 1 else None,
        "starts": central.starts,
        "outcome": central.outcome,
        "crank_time_s": central.crank_time_s,
        "start_margin_rpm": central.margin_rpm,
        # A draw whose simulation failed is no evidence of a start or a failed start.
        "p_start": float(np.mean([r.starts for r in ran])) if ran else None,
        "samples": len(spread),
        "failed_simulations": len(spread) - len(ran),
        "mean_rpm_band": _band(mean_rpm),
        "min_rpm_band": _band(min_rpm),
        "trace": None
        if central.time is None
        else {"time_s": central.time.tolist(), "rpm": central.rpm.tolist()},
    }
    return entry


def _band(values: np.ndarray) -> list[float] | None:
    """The central 90 % of ``values`` (5th and 95th percentile), None without draws."""
    if values.size < 2 or not np.all(np.isfinite(values)):
        return None
    lo, hi = np.percentile(values, [5.0, 95.0])
    return [float(lo), float(hi)] if math.isfinite(lo) else None
