"""Virtual test cell: one measured-looking cold start from the cranking physics (thesis §2.4).

The thesis's data are test-cell crankings of a Scania DL5 sampled at 5 kHz (thesis §2.4, §4.1):
each record starts just before the starter is engaged and ends just after ignition (or after a
failed attempt). :func:`make_cranking` produces such a record from known ("true") parameters:

1. **Rest** (``t_pre``, 0.2–0.5 s drawn per record): starter off, I = 0, ω = 0, U_b = the
   open-circuit voltage E_m(SOC_0) of the rested battery.
2. **Crank**: the starter is engaged at ``t_pre`` and the coupled battery–starter–engine
   physics runs — by default the monolithic reference (:class:`cranking.reference.ReferenceModel`,
   DOP853 at the tolerances of :func:`cranking.reference.simulate_reference`), or the FMU
   co-simulation (``simulator="cosim"``, :class:`orchestrator.Master`, Gauss–Seidel with
   Newton loop solves, linearly interpolated onto the sample grid if its step differs).
   With ``battery="pybamm"`` the battery is PyBaMM's lead-acid string instead
   (:mod:`testcell.pybamm_battery`), in a co-simulation loop with the same starter and engine
   physics (:mod:`testcell.foreign_crank`); it also relaxes by itself after the crank, and its
   own state of charge is the record's SOC truth.
3. **End of the crank**, whichever comes first:

   * *ignition*: the engine has held its start speed for ``dwell`` (1 s). The speed that
     counts is the mean over the last firing interval (720°/n_cyl = 144° of crank angle), i.e.
     the instantaneous speed without its compression ripple; the start speed is
     :func:`start_speed` (80 rpm at +35 °C rising linearly to 120 rpm at −25 °C, clipped to
     that band: a cold engine needs faster compression to reach its ignition temperature);
   * *battery exhausted*: the depth of charge under load falls to ``DOC_ABORT`` (1e-3); below
     this the battery model's R_1 law is extrapolated and the reference stops with "battery
     empty", so the test cell releases the starter — the battery can no longer crank;
   * *too slow*: no ignition after ``max_crank`` (3 s) of cranking; the starter is released.

4. **After** (``t_post``, 0.4–0.8 s drawn per record): the starter current collapses
   exponentially (τ 8–15 ms drawn per record) and the battery relaxes (its own equations,
   driven by that current). After ignition the speed jumps towards a run speed of 600–800 rpm
   (time constant 50–80 ms, so ≈ 95 % within 0.15–0.24 s; a 3 % firing ripple grows in); after
   a failed start the engine coasts down under its own friction and compression (T_em = 0).

5. **Sensors** (:class:`Sensor`): per channel a constant offset (drawn per record), white noise
   and a 12-bit quantiser with saturation over a fixed range: current −1024…3072 A (1 A steps),
   voltage 0…32 V (7.8 mV steps), speed −512…1536 rpm (0.5 rpm steps). ``noise`` scales offset
   and noise (0: ideal sensors); ``adc_bits = 0`` switches the quantiser off.

Truth for checking estimators and the window isolation: the crank starts at the first sample
with the starter engaged (``t_start``) and ends at the first sample of the ignition or release
(``t_end``). Everything random comes from the ``numpy.random.Generator`` the caller passes in,
in a fixed order, so a record is a pure function of its settings, operating point and seed.
"""

from __future__ import annotations

import atexit
import dataclasses
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np

from cranking import artifacts
from cranking.reference import ReferenceModel
from cranking.step_check import check_step
from cranking.systems import full_parameters, operating_point, system
from estimation.record import RPM_PER_RAD_S, T_ZERO_CELSIUS, CrankingRecord, RecordMeta
from estimation.sensors import META_KEY as ACCURACY_KEY
from estimation.sensors import format_accuracy
from estimation.speed_sensor import EEC1_PERIOD, angle_window_mean, j1939_eec1
from estimation.units import UNITS
from fmus.physics import battery, engine
from orchestrator import Master, MasterOptions, read_ssp

from .foreign_crank import PybammCrank

Outcome = Literal["ignition", "battery exhausted", "too slow"]

THESIS_TEMPERATURES_C = (35.0, 10.0, 0.0, -10.0, -15.0, -20.0, -25.0)
"""The controlled test-cell temperatures of the thesis's campaign [°C] (thesis §2.4)."""

START_SPEED_BAND_RPM = ((35.0, 80.0), (-25.0, 120.0))
"""(temperature [°C], start speed [rpm]) at the warm and the cold end; linear in between,
clipped outside (MODEL.md §4: 60–100 rpm for a DI diesel, higher when cold)."""

DOC_ABORT = 1e-3
"""Depth of charge at which the battery counts as exhausted and the starter is released."""

CHECK_INTERVAL = 0.05
"""Simulated time [s] between tests of the end-of-crank conditions while integrating."""

U_NOMINAL = 24.0
"""Nominal system voltage [V] (two 12 V batteries in series)."""


def start_speed(temperature_C: float) -> float:
    """Speed [rad/s] the engine must hold for ``dwell`` to ignite at ``temperature_C`` °C."""
    (t_warm, n_warm), (t_cold, n_cold) = START_SPEED_BAND_RPM
    x = min(max((t_warm - temperature_C) / (t_warm - t_cold), 0.0), 1.0)
    return (n_warm + x * (n_cold - n_warm)) / RPM_PER_RAD_S


@dataclass(frozen=True)
class Sensor:
    """One measurement channel: offset and noise (1σ, scaled by ``CellSettings.noise``) and an ADC
    range [lo, hi) split into 2^bits steps. Values in the channel's ``unit``."""

    unit: str
    noise: float
    offset: float
    lo: float
    hi: float


SENSORS = {
    "I": Sensor("A", noise=3.0, offset=2.0, lo=-1024.0, hi=3072.0),
    "U_b": Sensor("V", noise=0.02, offset=0.01, lo=0.0, hi=32.0),
    "omega": Sensor("rpm", noise=1.0, offset=0.3, lo=-512.0, hi=1536.0),
}
"""Current clamp, voltage probe and speed pick-up (the speed ADC works in rpm)."""


@dataclass(frozen=True)
class CellSettings:
    """Settings that shape every record (besides the truth parameters and the operating point)."""

    model: int = 2
    sample_rate: float = 5000.0
    """[Hz]; the thesis's 5 kHz."""
    simulator: Literal["reference", "cosim"] = "reference"
    cosim_step: float = 1e-3
    """Communication step [s] of the co-simulation (ignored by the reference)."""
    battery: Literal["model", "pybamm"] = "model"
    """"model": the package's battery (MODEL.md §1) in the chosen simulator; "pybamm": PyBaMM's
    lead-acid string in the loop with the starter and engine physics at ``cosim_step``
    (:mod:`testcell.foreign_crank`), whatever ``simulator`` says."""
    compression_spread: tuple[float, ...] = ()
    """Per-cylinder relative deviation δ_k of the compression ratio of the true engine, in the
    order of the firing phases (E2 of docs/compression-spread.md); () for none. The FMUs have
    no such parameter, so it needs the reference (or the PyBaMM coupling)."""
    dwell: float = 1.0
    """How long [s] the engine must hold its start speed before it ignites."""
    max_crank: float = 3.0
    """Longest cranking [s] before the test cell gives up."""
    noise: float = 1.0
    """Scale of sensor offsets and noise (0: ideal sensors)."""
    adc_bits: int = 12
    """Quantiser resolution (0: none)."""
    sensors: Literal["test cell", "on-board"] = "test cell"
    """``"test cell"``: current, voltage and speed at ``sample_rate`` (the sensors above);
    ``"on-board"``: what a truck's CAN bus reports (:func:`_onboard_record`) — the speed as
    J1939 EEC1 sends it, the starter mode, the temperatures; no current, no voltage."""
    bus_period: float = EEC1_PERIOD
    """On-board: EEC1's broadcast period [s] (J1939: 10–20 ms)."""
    switch_phase: float = 0.0
    """How far [sample periods, 0 ≤ φ < 1] the starter's switch-on precedes the first sample
    with the starter engaged: a real starter closes between two samples (0: on the sample).
    The crank's samples then lie at crank times (j + φ)/fs (reference simulator, test-cell
    sensors only)."""

    def check(self) -> None:
        """ValueError naming the setting if one is out of range: as the option of `crank
        campaign` that sets it (the field's name with dashes), since that is what a user typed."""
        if self.model not in (1, 2):
            raise ValueError(f"--model {self.model!r}: use 1 or 2")
        if self.simulator not in ("reference", "cosim"):
            raise ValueError(f"--simulator {self.simulator!r}: use reference or cosim")
        if self.battery not in ("model", "pybamm"):
            raise ValueError(f"--battery {self.battery!r}: use model or pybamm")
        if not all(
            isinstance(d, float) and math.isfinite(d) and -0.2 <= d <= 0.2
            for d in self.compression_spread
        ):
            raise ValueError(
                f"--compression-spread {list(self.compression_spread)!r}: use per-cylinder "
                "values in [-0.2, 0.2]"
            )
        if self.compression_spread and self.simulator != "reference":
            raise ValueError(
                "--compression-spread: the FMUs have no per-cylinder compression; it needs "
                f"--simulator reference, not {self.simulator!r}"
            )
        if self.battery == "pybamm" and self.simulator != "reference":
            raise ValueError(
                "--battery pybamm has its own coupling (testcell.foreign_crank); --simulator "
                f"{self.simulator!r} is not used with it: leave it at reference"
            )
        if not (math.isfinite(self.sample_rate) and 10.0 <= self.sample_rate <= 100_000.0):
            raise ValueError(f"--sample-rate {self.sample_rate!r} Hz: use 10 … 100000")
        for name in ("dwell", "max_crank", "cosim_step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                option = "--" + name.replace("_", "-")
                raise ValueError(f"{option} {value!r} s: must be > 0")
        if self.dwell >= self.max_crank:
            raise ValueError(
                f"--dwell {self.dwell:g} s must be shorter than --max-crank {self.max_crank:g} s"
            )
        if not (math.isfinite(self.noise) and self.noise >= 0):
            raise ValueError(f"--noise {self.noise!r}: must be >= 0")
        if not (isinstance(self.adc_bits, int) and 0 <= self.adc_bits <= 24):
            raise ValueError(f"--adc-bits {self.adc_bits!r}: use an integer 0 … 24")
        if self.sensors not in ("test cell", "on-board"):
            raise ValueError(f"--sensors {self.sensors!r}: use test-cell or on-board")
        if not (math.isfinite(self.bus_period) and 0.001 <= self.bus_period <= 0.1):
            raise ValueError(f"--bus-period {self.bus_period!r} s: use 0.001 … 0.1")
        if not (math.isfinite(self.switch_phase) and 0.0 <= self.switch_phase < 1.0):
            raise ValueError(f"switch_phase must be in [0, 1), got {self.switch_phase!r}")
        if self.switch_phase and (self.simulator != "reference" or self.sensors != "test cell"):
            raise ValueError("switch_phase needs the reference simulator and test-cell sensors")
        if self.sensors == "on-board" and self.bus_period * self.sample_rate < 1.0:
            raise ValueError(
                f"--bus-period {self.bus_period:g} s is shorter than the sample interval "
                f"{1.0 / self.sample_rate:g} s (--sample-rate {self.sample_rate:g} Hz) it is "
                "read from"
            )


@dataclass
class Cranking:
    """A made record and the truth behind it."""

    record: CrankingRecord
    outcome: Outcome
    t_start: float
    """Record time [s] of the first sample with the starter engaged."""
    t_switch_on: float
    """Record time [s] the starter was switched on: ``t_start`` less ``switch_phase``
    sample periods."""
    t_end: float
    """Record time [s] of the first sample of ignition or starter release."""
    SOC_start: float
    SOC_end: float
    """SOC at the end of the record, w.r.t. the capacity at T_amb (as SOC_0 is)."""
    charge: float
    """Charge extracted from the battery during the record [A·s]."""
    truth: dict[str, np.ndarray]
    """Noise-free signals (SI): I, U_b, omega, SOC, at the times ``t`` (record time: the
    record's own grid, or the cell's finer one under an on-board record)."""

    @property
    def ignition(self) -> bool:
        return self.outcome == "ignition"


# --------------------------------------------------------------------------------------------
# The crank: physics until ignition, exhaustion or give-up


@dataclass
class _Trace:
    """Samples of the crank on the grid k/fs (crank time, t = 0 at engagement)."""

    t: list[float]
    I: list[float]
    U_b: list[float]
    omega: list[float]
    theta: list[float]
    DOC: list[float]
    battery: list[tuple[float, float, float, float, float]]
    """(Q_e, I_avg, V_c, T_bat, I_1) per sample, to restart the battery after the crank."""


def _end_of_crank(
    trace: _Trace, cell: CellSettings, omega_start: float, interval: float
) -> tuple[int, Outcome] | None:
    """Sample index and reason of the end of the crank, if it has happened in ``trace``.

    Samples past ``max_crank`` (the integrator overshoots a chunk) are not looked at.
    """
    n_max = round(cell.max_crank * cell.sample_rate)
    n = min(len(trace.t), n_max + 1)
    doc = np.asarray(trace.DOC[:n])
    exhausted = np.flatnonzero(doc <= DOC_ABORT)
    k_doc = int(exhausted[0]) if exhausted.size else None
    t = np.asarray(trace.t[:n])
    fast = angle_window_mean(t, np.asarray(trace.theta[:n]), interval) >= omega_start
    m = round(cell.dwell * cell.sample_rate)
    # the first sample i with fast[i - m .. i] all true: the start speed held for ``dwell``
    slow_count = np.concatenate(([0], np.cumsum(~fast)))
    i = np.arange(m, n)
    held = slow_count[i + 1] - slow_count[i - m] == 0
    k_ign = int(i[held][0]) if held.any() else None
    if k_doc is not None and (k_ign is None or k_doc < k_ign):
        return k_doc, "battery exhausted"
    if k_ign is not None:
        return k_ign, "ignition"
    if n == n_max + 1:
        return n_max, "too slow"
    return None


class _ReferenceCrank:
    """The monolithic reference, stepped with DOP853 and sampled from its dense output."""

    def __init__(self, cell: CellSettings, parameters: dict[str, Any]) -> None:
        from scipy.integrate import DOP853

        self.m = ReferenceModel(cell.model, parameters, cell.compression_spread)
        x0 = self.m.initial_state()
        # The tolerances of cranking.reference.simulate_reference (converged, see its docstring).
        atol = self.m.atol()
        self.solver = DOP853(
            self.m.rhs, 0.0, x0, t_bound=cell.max_crank + 1.0, rtol=1e-10, atol=atol
        )
        self.fs = cell.sample_rate
        self.phase = cell.switch_phase
        self.k = 0

    def _sample(self, trace: _Trace, x: list[float], t: float) -> None:
        a = self.m.algebraic(x)
        trace.t.append(t)
        trace.I.append(a["I"])
        trace.U_b.append(a["U_b"])
        trace.omega.append(x[-1])
        trace.theta.append(x[-2])
        trace.DOC.append(a["DOC"])
        trace.battery.append((x[0], x[1], x[2], x[3], self.m.battery_current(x)))

    def advance(self, trace: _Trace, t_stop: float) -> None:
        s = self.solver
        if self.k == 0 and self.phase == 0.0:
            self._sample(trace, list(map(float, s.y)), 0.0)
            self.k = 1
        while s.t < t_stop:
            message = s.step()
            if s.status == "failed":
                raise RuntimeError(f"reference solver failed: {message}")
            dense = s.dense_output()
            while (self.k + self.phase) / self.fs <= s.t:
                t = (self.k + self.phase) / self.fs
                self._sample(trace, dense(t).tolist(), t)
                self.k += 1
            if self.m.algebraic(s.y.tolist())["DOC"] <= DOC_ABORT:
                break  # the sampled DOC crosses the limit now or at the next sample


_MASTERS: dict[tuple[int, float], Any] = {}
"""One co-simulation master per (model, step) and process: instantiating FMUs is slow."""


def _close_masters() -> None:
    while _MASTERS:
        _MASTERS.popitem()[1].close()


atexit.register(_close_masters)


class _CosimCrank:
    """The FMU co-simulation, advanced in chunks and interpolated onto the sample grid."""

    def __init__(self, cell: CellSettings, parameters: dict[str, Any]) -> None:
        s = system(cell.model)
        self.names = {
            "I": f"{s.starter}.I",
            "U_b": f"{s.battery}.U_b",
            "omega": f"{s.engine}.omega",
            "theta": f"{s.engine}.theta",
            "DOC": f"{s.battery}.DOC",
            "Q_e": f"{s.battery}.Q_e",
            "I_avg": f"{s.battery}.I_avg",
            "V_c": f"{s.battery}.V_c",
            "T_bat": f"{s.battery}.T_bat",
            "I_1": f"{s.battery}.I_1",
        }
        key = (cell.model, cell.cosim_step)
        if key not in _MASTERS:
            options = MasterOptions(
                algorithm="gauss-seidel",
                step=cell.cosim_step,
                loop_solver="newton",
                record=tuple(self.names.values()),
            )
            _MASTERS[key] = Master(read_ssp(artifacts.ssp_path(cell.model)), options)
        self.master = _MASTERS[key]
        self.master.start(parameters)
        self.fs = cell.sample_rate
        self.k = 0
        self.row = 0
        # the recording's row of the last chunk's end: the first row the next chunk reads

    def advance(self, trace: _Trace, t_stop: float) -> None:
        self.master.advance_to(t_stop)
        # Only this chunk's rows and the point before them, which brackets its first sample
        # (interpolation between the same two points: the same values).
        res = self.master.result(since=self.row)
        self.row += res.time.size - 1
        n = math.floor(t_stop * self.fs + 1e-9)
        t_new = np.arange(self.k, n + 1) / self.fs
        cols = {k: np.interp(t_new, res.time, res[v]) for k, v in self.names.items()}
        trace.t.extend(t_new.tolist())
        for name in ("I", "U_b", "omega", "theta", "DOC"):
            getattr(trace, name).extend(cols[name].tolist())
        trace.battery.extend(
            zip(*(cols[k].tolist() for k in ("Q_e", "I_avg", "V_c", "T_bat", "I_1")), strict=True)
        )
        self.k = n + 1


def _driver(cell: CellSettings) -> type:
    if cell.battery == "pybamm":
        return PybammCrank
    return _ReferenceCrank if cell.simulator == "reference" else _CosimCrank


def _crank(
    cell: CellSettings, parameters: dict[str, Any], omega_start: float, interval: float
) -> tuple[_Trace, int, Outcome, Any]:
    """The crank until its end (`_end_of_crank`): trace, end sample, outcome and the driver."""
    sim = _driver(cell)(cell, parameters)
    trace = _Trace([], [], [], [], [], [], [])
    t = 0.0
    while True:
        # Finer chunks near exhaustion, so that a co-simulated battery never runs empty.
        chunk = CHECK_INTERVAL if not trace.DOC or trace.DOC[-1] > 0.02 else CHECK_INTERVAL / 10
        t = min(t + chunk, cell.max_crank)
        sim.advance(trace, t)
        end = _end_of_crank(trace, cell, omega_start, interval)
        if end is not None:
            return trace, *end, sim


# --------------------------------------------------------------------------------------------
# After the crank: current collapse, battery relaxation, ignition or coast-down


def _after(
    cell: CellSettings,
    parameters: dict[str, Any],
    trace: _Trace,
    k_end: int,
    outcome: Outcome,
    n_post: int,
    tau_I: float,
    tau_run: float,
    omega_run: float,
    with_battery: bool = True,
) -> dict[str, np.ndarray]:
    """Signals for the ``n_post`` samples after the end of the crank (sample ``k_end``).

    Without ``with_battery`` (a foreign battery relaxes by itself) only I and omega.
    """
    from scipy.integrate import solve_ivp

    m = ReferenceModel(cell.model, parameters, cell.compression_spread)
    pb = m.pb
    t_e = trace.t[k_end]
    I_e = trace.I[k_end]
    t_eval = t_e + np.arange(1, n_post + 1) / cell.sample_rate
    coast = outcome != "ignition"

    def current(t: float) -> float:
        return I_e * math.exp(-(t - t_e) / tau_I)

    nb = m.n_battery  # I_1 a state only where it differs from I_avg (cranking.reference)

    def rhs(t: float, y: np.ndarray) -> list[float]:
        y = y.tolist()
        I = current(t)
        out = (
            list(battery.derivatives(y[0], y[1], y[2], y[3], m.battery_current(y), I, pb))[:nb]
            if with_battery
            else []
        )
        if coast:
            theta, omega = y[-2], y[-1]
            terms = engine.EngineTerms(theta, omega, m.const)
            out += [omega, engine.acceleration(terms, omega, 0.0, m.J, m.pe)]
        return out

    y0 = list(trace.battery[k_end][:nb]) if with_battery else []
    if coast:
        y0 += [trace.theta[k_end], trace.omega[k_end]]
    I = np.array([current(t) for t in t_eval])
    if not y0:  # a foreign battery after an ignition: nothing to integrate here
        sol = SimpleNamespace(y=np.empty((0, n_post)))
    else:
        sol = solve_ivp(
            rhs, (t_e, t_eval[-1]), y0, method="DOP853", t_eval=t_eval, rtol=1e-9, atol=1e-9
        )
        if not sol.success:
            raise RuntimeError(f"after-crank solver failed: {sol.message}")
    if coast:
        omega = sol.y[-1]
    else:
        w_e = trace.omega[k_end]
        rise = 1.0 - np.exp(-(t_eval - t_e) / tau_run)
        firing = 0.5 * m.pe.n_cyl * omega_run / (2.0 * math.pi)  # firings per second
        ripple = 0.03 * omega_run * rise * np.sin(2.0 * math.pi * firing * (t_eval - t_e))
        omega = w_e + (omega_run - w_e) * rise + ripple
    if not with_battery:
        return {"I": I, "omega": omega}
    U_b = np.array(
        [
            battery.BatteryState(*y[:4], m.battery_current(y), i, pb).U_b
            for y, i in zip(sol.y.T.tolist(), I, strict=True)
        ]
    )
    return {"I": I, "U_b": U_b, "omega": omega, "Q_e": sol.y[0]}


# --------------------------------------------------------------------------------------------
# Sensors


def _exact_rpm_si(rpm: np.ndarray) -> np.ndarray:
    """rad/s values that the CSV writer turns back into exactly ``rpm`` (short file text)."""
    unit = UNITS["rpm"]
    si = unit.to_si(rpm)
    for _ in range(2):
        bad = unit.from_si(si) != rpm
        if not bad.any():
            break
        up = np.nextafter(si, np.inf)
        down = np.nextafter(si, -np.inf)
        si = np.where(bad & (unit.from_si(up) == rpm), up, si)
        bad = unit.from_si(si) != rpm
        si = np.where(bad & (unit.from_si(down) == rpm), down, si)
    return si


def _measure(
    truth: np.ndarray, sensor: Sensor, cell: CellSettings, offset: float, noise: np.ndarray
) -> np.ndarray:
    x = truth + cell.noise * (sensor.offset * offset + sensor.noise * noise)
    if cell.adc_bits:
        q = (sensor.hi - sensor.lo) / 2**cell.adc_bits
        codes = np.clip(np.round((x - sensor.lo) / q), 0, 2**cell.adc_bits - 1)
        x = sensor.lo + codes * q
    return x


def sensor_accuracy(cell: CellSettings) -> dict[str, float]:
    """The sensors' offset 1σ in SI, as their data sheet would state it: the test cell knows
    its sensors and writes this into every record (``estimation.sensors``)."""
    per_unit = {"V": 1.0, "A": 1.0, "rpm": 1.0 / RPM_PER_RAD_S}
    return {c: cell.noise * s.offset * per_unit[s.unit] for c, s in SENSORS.items()}


# --------------------------------------------------------------------------------------------


def _check_cosim_step(
    cell: CellSettings, params: dict[str, Any], trace: _Trace, k_end: int, SOC_0: float
) -> None:
    """The step check of ``crank simulate`` (cranking.step_check.check_step) on the crank just
    co-simulated: a record made at a step the check refuses is not written (--cosim-step
    0.05 made records cranking at 1466 rpm).  SOC is taken constant at SOC_0 (a crank uses
    about 0.1 % of the charge; it enters the check only through R_0).  A warning refuses the
    record too: the records are truth data."""
    n = k_end + 1
    columns = {
        "time": np.asarray(trace.t[:n]),
        "omega": np.asarray(trace.omega[:n]),
        "I": np.asarray(trace.I[:n]),
        "SOC": np.full(n, SOC_0),
    }
    check = check_step(cell.model, params, columns, cell.cosim_step)
    if check.verdict == "refused":
        raise ValueError(check.reasons[0].replace("--step", "--cosim-step"))
    if check.verdict == "warning":
        # What `crank simulate` only warns about makes no truth: at --cosim-step 0.02 Model 1
        # records cranked at 458 rpm against the reference's 287 (2.6 steps per compression).
        raise ValueError(
            f"--cosim-step {cell.cosim_step:g} s: "
            + check.reasons[0].replace("--step", "--cosim-step")
            + "; a campaign's records are the truth later fits are held to, so its step "
            "must pass the step check without a warning"
        )


def make_cranking(
    cell: CellSettings,
    parameters: dict[str, Any],
    temperature_C: float,
    SOC_0: float,
    rng: np.random.Generator,
    meta: RecordMeta | None = None,
) -> Cranking:
    """One cold start at ``temperature_C`` °C from ``SOC_0``; ``parameters`` is the complete
    truth set of Model ``cell.model`` (its T_amb/SOC_0 are replaced by the operating point)."""
    cell.check()
    s = system(cell.model)
    params = full_parameters(
        cell.model, parameters, operating_point(cell.model, temperature_C, SOC_0)
    )
    fs = cell.sample_rate
    n_pre = round(rng.uniform(0.2, 0.5) * fs)
    n_post = round(rng.uniform(0.4, 0.8) * fs)
    tau_I = rng.uniform(0.008, 0.015)
    tau_run = rng.uniform(0.05, 0.08)
    omega_run = rng.uniform(600.0, 800.0) / RPM_PER_RAD_S
    offsets = {name: rng.standard_normal() for name in SENSORS}

    pe = params[s.engine]
    interval = 4.0 * math.pi / pe["n_cyl"]
    omega_start = start_speed(temperature_C)
    trace, k_end, outcome, sim = _crank(cell, params, omega_start, interval)
    if cell.simulator == "cosim":
        _check_cosim_step(cell, params, trace, k_end, SOC_0)
    foreign = cell.battery == "pybamm"
    post = _after(
        cell, params, trace, k_end, outcome, n_post, tau_I, tau_run, omega_run, not foreign
    )
    k = k_end + 1
    if foreign:  # PyBaMM relaxes after the crank; its own SOC and charge are the truth
        times = np.arange(1, n_post + 1) / fs
        relaxed = sim.after(trace.t[k_end], trace.I[k_end], tau_I, times)
        post["U_b"] = relaxed["U_b"]
        rest_U = sim.battery.rest_voltage
        SOC = np.concatenate([np.full(n_pre, sim.battery.SOC_0), trace.DOC[:k], relaxed["SOC"]])
        charge = float(relaxed["charge"][-1])
    else:
        pb = SimpleNamespace(**params[s.battery])
        Q_0 = battery.initial_charge(pb)
        C_amb = battery.capacity(0.0, pb.T_amb, pb)
        rest_U = battery.BatteryState(Q_0, 0.0, 0.0, pb.T_amb, 0.0, 0.0, pb).U_b
        Q_e = np.concatenate([np.full(n_pre, Q_0), [b[0] for b in trace.battery[:k]], post["Q_e"]])
        SOC = 1.0 - Q_e / C_amb
        charge = float(Q_e[-1] - Q_0)
    truth = {
        "I": np.concatenate([np.zeros(n_pre), trace.I[:k], post["I"]]),
        "U_b": np.concatenate([np.full(n_pre, rest_U), trace.U_b[:k], post["U_b"]]),
        "omega": np.concatenate([np.zeros(n_pre), trace.omega[:k], post["omega"]]),
        "SOC": SOC,
    }
    n = SOC.size
    t = np.arange(n) / fs
    noise = {name: rng.standard_normal(n) for name in SENSORS}
    I = _measure(truth["I"], SENSORS["I"], cell, offsets["I"], noise["I"])
    U_b = _measure(truth["U_b"], SENSORS["U_b"], cell, offsets["U_b"], noise["U_b"])
    rpm = _measure(
        truth["omega"] * RPM_PER_RAD_S, SENSORS["omega"], cell, offsets["omega"], noise["omega"]
    )
    meta = meta or RecordMeta()
    meta = dataclasses.replace(
        meta,
        T_amb=temperature_C + T_ZERO_CELSIUS,
        SOC_0=SOC_0,
        fs=fs,
        U_nom=U_NOMINAL,
        extra={**meta.extra, ACCURACY_KEY: format_accuracy(sensor_accuracy(cell))},
    )
    t_start, t_end = float(t[n_pre]), float(t[n_pre + k_end])
    if cell.sensors == "on-board":
        post_theta = (
            trace.theta[k_end]
            + np.cumsum(
                0.5 * (np.concatenate(([trace.omega[k_end]], post["omega"][:-1])) + post["omega"])
            )
            / fs
        )
        theta = np.concatenate([np.zeros(n_pre), trace.theta[:k], post_theta])
        phase = float(rng.uniform(0.0, cell.bus_period))
        record, shift = _onboard_record(
            cell, t, truth["omega"], theta, (t_start, t_end), outcome, pe["n_cyl"], phase, meta
        )
        t_start, t_end = t_start + shift, t_end + shift
        truth["t"] = t + shift
    else:
        truth["t"] = t
        record = CrankingRecord(t=t, I=I, U_b=U_b, omega=_exact_rpm_si(rpm), meta=meta)
    return Cranking(
        record=record,
        outcome=outcome,
        t_start=t_start,
        t_switch_on=t_start - cell.switch_phase / fs,
        t_end=t_end,
        SOC_start=SOC_0,
        SOC_end=float(truth["SOC"][-1]),
        charge=charge,
        truth=truth,
    )


ONBOARD_REST = 1.5
"""On-board records get this much more rest [s] before the switch-on (1.7–2.0 s in all):
the log reader wants 0.5 s of standstill before a crank and keeps 2 s (estimation.onboard)."""
STARTER_FINISHED_FOR = 0.1
"""How long [s] the starter mode says 3 ("start finished") after an ignition, then 0."""


def _onboard_record(
    cell: CellSettings,
    t: np.ndarray,
    omega: np.ndarray,
    theta: np.ndarray,
    window: tuple[float, float],
    outcome: Outcome,
    n_cyl: int,
    phase: float,
    meta: RecordMeta,
) -> tuple[CrankingRecord, float]:
    """The crank as a truck's bus reports it (issue #19 item 5), and the shift [s] from the
    cell's time to the record's.

    Speed: J1939 EEC1 (:func:`estimation.speed_sensor.j1939_eec1`: the mean over one firing
    interval, every ``bus_period``, 0.125 rpm steps) of the true trajectory, the bus clock at
    a random ``phase`` after the switch-on.  Starter mode (SPN 1675): 2 while the starter is
    engaged, 3 for 0.1 s after an ignition, else 0.  Temperatures at 1 Hz (ET1, AMB) of a
    cold-soaked engine: ambient, oil and coolant all at the cell's temperature (MODEL.md:
    T_oil = ϑ_amb), held between their frames.  The record's time starts at its first frame,
    as a log's does.
    """
    sensor = j1939_eec1(cell.bus_period)
    # ONBOARD_REST more standstill in front: the cell's t = 0 is the record's ONBOARD_REST
    t_ext = np.concatenate(([0.0], t + ONBOARD_REST))
    omega_ext = np.concatenate(([0.0], omega))
    theta_ext = np.concatenate(([0.0], theta))
    t_on, t_off = window[0] + ONBOARD_REST, window[1] + ONBOARD_REST
    first = t_on + phase - math.floor((t_on + phase) / sensor.period) * sensor.period
    at, omega_q = sensor.read(t_ext, theta_ext, omega_ext, n_cyl, t_range=(first, t_ext[-1]))
    # the same 0.125 rpm counts in rpm (exact binary fractions): the file's text is the bus's
    rpm = np.round(omega_q * RPM_PER_RAD_S / 0.125) * 0.125
    mode = np.where((at >= t_on) & (at < t_off), 2.0, 0.0)
    if outcome == "ignition":
        mode[(at >= t_off) & (at < t_off + STARTER_FINISHED_FOR)] = 3.0
    shift = float(at[0])
    T = float(meta.T_amb)
    record = CrankingRecord(
        t=np.round(at - shift, 6),
        I=None,
        U_b=None,
        omega=_exact_rpm_si(rpm),
        channels={
            "starter_mode": mode,
            "T_amb": np.full(at.size, T),
            "T_oil": np.full(at.size, T),
            "T_cool": np.full(at.size, T),
        },
        meta=dataclasses.replace(
            meta,
            fs=1.0 / sensor.period,
            extra={
                **{k: v for k, v in meta.extra.items() if k != ACCURACY_KEY},
                "speed_sensor": sensor.describe(),
            },
        ),
    )
    return record, ONBOARD_REST - shift


@dataclass
class StartAttempt:
    """One cranking until ignition, exhaustion or give-up, without rest, sensors or run-up."""

    t: np.ndarray
    """Crank time [s] (0 at engagement) on the cell's sample grid, up to the end of the crank."""
    omega: np.ndarray
    I: np.ndarray
    U_b: np.ndarray
    DOC: np.ndarray
    outcome: Outcome
    omega_start: float
    """The start speed [rad/s] the engine had to hold (:func:`start_speed`)."""
    theta: np.ndarray
    """Crank angle [rad] at ``t``."""
    firing_interval: float
    """The crank angle of one firing interval, 4π/n_cyl [rad] (the start rule's window)."""

    @property
    def ignition(self) -> bool:
        return self.outcome == "ignition"


def attempt_start(
    cell: CellSettings, parameters: dict[str, Any], temperature_C: float, SOC_0: float
) -> StartAttempt:
    """The crank part of :func:`make_cranking`: the same physics and end-of-crank rules, so a
    forecast or a "truth" check asks exactly the question the test cell answers — does this
    battery start this engine at ``temperature_C`` from ``SOC_0``?"""
    cell.check()
    s = system(cell.model)
    params = full_parameters(
        cell.model, parameters, operating_point(cell.model, temperature_C, SOC_0)
    )
    interval = 4.0 * math.pi / params[s.engine]["n_cyl"]
    omega_start = start_speed(temperature_C)
    trace, k_end, outcome, _ = _crank(cell, params, omega_start, interval)
    k = k_end + 1
    return StartAttempt(
        t=np.asarray(trace.t[:k]),
        omega=np.asarray(trace.omega[:k]),
        I=np.asarray(trace.I[:k]),
        U_b=np.asarray(trace.U_b[:k]),
        DOC=np.asarray(trace.DOC[:k]),
        outcome=outcome,
        omega_start=omega_start,
        theta=np.asarray(trace.theta[:k]),
        firing_interval=interval,
    )
