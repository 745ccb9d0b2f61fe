"""Prediction errors of one record: measured minus simulated, as the optimiser needs them.

Two kinds, both picklable so that worker processes (or Dask workers) can evaluate them:

* ``BatteryResiduals`` (thesis §4.2): ``Battery.fmu`` alone, driven by the record's measured
  current; residual = measured − simulated ``U_b`` [V].
* ``CrankingResiduals`` (thesis §4.3): the coupled Model 1/2 co-simulation
  (``orchestrator.Master`` on ``build/ModelN.ssp``, Gauss-Seidel, the Model 2 loop solved),
  started at the switch-on instant; residual per output = (measured − simulated)/spread of the
  measured signal, so that rpm, current and voltage weigh alike.

The FMU instances are not pickled: each process builds them on first use and keeps them in a
module-level cache (``_SIMULATORS``) shared by every residual object of that process, so a
worker pays the instantiation once, not per task.  A simulation that fails (fmi2Error, an empty
battery, a loop that does not converge) gives a penalised residual and the error text, never
an exception, so one bad trial point cannot end a fit.  A model battery that runs empty
within a battery-stage record (a trial point with a sub-second tau_1 at low SOC) is not a
failure: it delivers U_b = 0 V from that sample on, so the residual grows with how early it
empties, and the Fit figures name the reason (``battery_empty``).

No simulation of a fit runs without bound, and the bound is the same on every machine: a
trial point can make the FMUs stiff (a starter inductance L_em = 1e-7 H at the edge of a
multi-start's box made one Model 1 simulation run longer than 12 minutes), each communication
step then taking thousands of internal substeps.  Every FMU counts its substeps over the run
and stops it once they exceed ``fmus.slaves.base.SUBSTEPS_FLOOR`` + ``SUBSTEPS_PER_S`` per
simulated second (a mean substep below 1 µs), with an error that starts with ``TOO_STIFF``: a
penalised residual with that reason, like any failed simulation, and counted apart
(``too_stiff``) in the fit's figures.  A count, not a clock: the same point is penalised or
not on a loaded machine and an idle one alike.
"""

from __future__ import annotations

import atexit
import math
import pickle
import shutil
import tempfile
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cranking.systems import system
from fmus.parameters import ParameterSet
from fmus.physics.battery import EMPTY
from fmus.physics.units import RPM_PER_RAD_S
from fmus.slaves.base import TOO_STIFF
from orchestrator import Master, MasterOptions, read_ssp
from orchestrator.console import check_interrupt, disk_full, one_line
from orchestrator.errors import FMUError
from orchestrator.slave import Slave

from .record import CrankingRecord
from .sensors import CHANNELS, SensorAccuracy
from .space import ParameterSpace
from .speed_sensor import SpeedSensor, cell_sensor

OUTPUT_CHANNELS = {"U_b": ("U_b", 1.0), "I": ("I", 1.0), "rpm": ("omega", RPM_PER_RAD_S)}
"""Fitted output → (sensor channel, output units per SI unit of that channel's offset)."""

CURRENT_PROBE = 1.0
"""[A] shift of the measured current for the input-offset sensitivity (one extra simulation;
the battery is linear in I over far more than this)."""

RECORD = "Record"
"""Section of a ParameterSet holding the record's own unknowns, not an FMU's parameters:
``t_0``, the switch-on instant [s, record time] (``CrankingResiduals``).  The master gets only
the FMUs' sections."""

PENALTY = 10.0
"""A failed simulation's residual: PENALTY·(signal scale) on every sample, far above any fit."""

_SIMULATORS: dict[tuple, Any] = {}
"""Per process: FMU instances keyed by what they are (battery FMU path, or model + SSP + step)."""

_IN_PROCESS = threading.RLock()
"""Held while this process runs a simulation: the stages drive several records' fits from
threads (their simulations go to worker processes), and the few they run here (the fit figures
at the estimate) must not share an FMU instance at the same time."""


_TRAJECTORIES: OrderedDict[tuple, Any] = OrderedDict()
"""Per process: the last ``TRAJECTORY_MEMO`` co-simulations of ``CrankingResiduals``, by what
determines them (the master's key, the exact pickled FMU parameters, the duration)."""
TRAJECTORY_MEMO = 10
"""A diagnosis simulates its estimate up to five times (the fit's last trial point, the core's
closing evaluation, its Fit %, the C_0 verdict's point, the signals for the report), each
through another residuals object or scaled space, and the closing's central Jacobian is the
last one the fit's Gauss–Newton loop measured (its point and 4 neighbours, and up to 3 trial
points after them: ``diagnosis.descent``); the runs are deterministic, so one is kept and the
others read it (benchmarks/README.md, issue 24)."""


def _memo_key(key: tuple, parameters: dict, duration: float) -> tuple:
    """What a run of ``_trajectory`` depends on; equal keys give the same run to the bit (a
    parameter set built in another order only misses)."""
    return (key, pickle.dumps(parameters, protocol=pickle.HIGHEST_PROTOCOL), duration)


def _remember(memo_key: tuple, res: Any) -> None:
    _TRAJECTORIES[memo_key] = res
    _TRAJECTORIES.move_to_end(memo_key)
    while len(_TRAJECTORIES) > TRAJECTORY_MEMO:
        _TRAJECTORIES.popitem(last=False)


def _close_simulators() -> None:
    while _SIMULATORS:
        _SIMULATORS.popitem()[1].close()


atexit.register(_close_simulators)


def fit_figures(measured: np.ndarray, simulated: np.ndarray) -> dict[str, float]:
    """Fit % = 100·(1 − NRMSE), NRMSE = ‖y − ŷ‖/‖y − ȳ‖ (System Identification Toolbox), MSE."""
    error = float(np.linalg.norm(measured - simulated))
    spread = float(np.linalg.norm(measured - np.mean(measured)))
    nrmse = error / spread if spread > 0 else math.inf
    return {
        "fit_percent": 100.0 * (1.0 - nrmse),
        "nrmse": nrmse,
        "mse": float(np.mean((measured - simulated) ** 2)),
    }


class BatterySimulator:
    """One Battery.fmu instance driven sample by sample with a current signal."""

    def __init__(self, fmu: Path) -> None:
        from fmpy import extract

        self._dir = tempfile.mkdtemp(prefix="crank-battery-")
        try:
            unzipped = Path(extract(str(fmu), unzipdir=self._dir))
        except OSError as e:  # zipfile's write names no path (a full disk)
            shutil.rmtree(self._dir, ignore_errors=True)
            raise OSError(
                e.errno, f"{fmu.name} cannot be extracted there: {e.strerror}", self._dir
            ) from e
        self.slave = Slave("Battery", unzipped, False)
        self.vr_I = (self.slave.real_vr("I"),)
        self.vr_U = (self.slave.real_vr("U_b"),)
        self.exhausted: str | None = None
        """Why the last ``run`` ended early (the FMU's "battery empty" message), else None."""

    def run(
        self,
        parameters: dict[str, Any],
        t: np.ndarray,
        I: np.ndarray,
    ) -> np.ndarray:
        """U_b on the samples ``t``, the current held at the step's end sample over each step.

        Holding the end sample (backward rectangle) instead of the step mean changes the
        extracted charge by only h·(I_end − I_0)/2 over the whole record (the differences
        telescope), and it needs one setReal per sample: U_b at t_k is then read with I_k,
        as the feedthrough demands.  Where the model battery runs empty (the FMU's fmi2Error
        "battery empty ...") U_b is 0 V from that sample on and ``exhausted`` says why; any
        other failure raises (a run too stiff to simulate among them: ``TOO_STIFF``).
        """
        self.exhausted = None
        s = self.slave
        if s.used:
            s.reset()
        s.setup_experiment(float(t[0]))
        s.set_start_values(parameters)
        s.enter_initialization_mode()
        s.set_real(self.vr_I, (I[0],))
        s.exit_initialization_mode()
        out = np.empty(t.size)
        out[0] = s.get_real(self.vr_U)[0]
        tk = t.tolist()
        Ik = I.tolist()
        set_I, step, get_U = s.set_real, s.do_step, s.get_real
        vr_I, vr_U = self.vr_I, self.vr_U
        for k in range(1, len(tk)):
            set_I(vr_I, (Ik[k],))
            try:
                step(tk[k - 1], tk[k] - tk[k - 1])
            except FMUError as e:
                self.exhausted = exhaustion(e)
                if self.exhausted is None:
                    raise
                out[k:] = 0.0
                break
            out[k] = get_U(vr_U)[0]
        return out

    def close(self) -> None:
        self.slave.close()
        shutil.rmtree(self._dir, ignore_errors=True)


def too_stiff(error: str | None) -> bool:
    """Whether a failed evaluation's ``error`` is a run an FMU stopped as too stiff to
    simulate (its substep budget, ``fmus.slaves.base.SubstepBudget``)."""
    return error is not None and TOO_STIFF in error


def exhaustion(error: Exception) -> str | None:
    """The Battery FMU's "battery empty at t = ..." message in ``error`` (its log), or None
    if the error is something else."""
    for line in str(error).splitlines():
        if EMPTY in line:
            return line[line.index(EMPTY) :].strip()
    return None


def _simulator(key: tuple, make):
    sim = _SIMULATORS.get(key)
    if sim is None:
        sim = _SIMULATORS[key] = make()
    return sim


def battery_key(fmu: Path) -> tuple:
    """Key of the battery stage's FMU instance in ``_SIMULATORS``."""
    return ("battery", str(fmu))


def cosim_key(model: int, ssp: Path, step: float) -> tuple:
    """Key of the cranking stage's co-simulation master in ``_SIMULATORS``."""
    return ("cosim", model, str(ssp), step)


def warm_up(key: tuple) -> None:
    """Make this process's FMU instance for ``key`` (``battery_key`` or ``cosim_key``)
    before the first simulation needs it: run as a worker-pool initializer, it lets the
    workers extract and instantiate their FMUs while the main process still loads the
    records.  A failure here is left for that first simulation, which reports it as a
    penalised residual."""
    with _IN_PROCESS:
        try:
            if key[0] == "battery":
                _simulator(key, lambda: BatterySimulator(Path(key[1])))
            else:
                _, model, ssp, step = key
                _simulator(key, lambda: _make_master(model, Path(ssp), step))
        except Exception:
            _drop_simulator(key)


def _drop_simulator(key: tuple) -> None:
    sim = _SIMULATORS.pop(key, None)
    if sim is not None:
        sim.close()


def _make_master(model: int, ssp: Path, step: float):
    """The co-simulation master of Model ``model`` as the cranking stage runs it."""
    s = system(model)
    names = (f"{s.engine}.omega", f"{s.engine}.theta", f"{s.starter}.I", f"{s.battery}.U_b")
    options = MasterOptions(
        algorithm="gauss-seidel",
        step=step,
        extrapolation=1,
        loop_solver="newton",
        record=names,
        logging=False,
    )
    return Master(read_ssp(ssp), options)


@dataclass
class Evaluation:
    """One residual evaluation: the vector and, if the simulation failed, why."""

    r: np.ndarray
    error: str | None = None
    columns: dict[int, np.ndarray] | None = None
    """∂r/∂u_j at this point for the coordinates j the residuals give without a simulation of
    their own (``known_columns``; a switch-on instant's, ``CrankingResiduals``); None: none."""


class _Residuals:
    """What both kinds share: measured data on the fit window, penalty, evaluate/__call__,
    the sensitivities to the sensors' constant offsets."""

    outputs: tuple[str, ...]
    space: ParameterSpace
    label: str
    accuracy: SensorAccuracy | None = None
    """The sensors' remaining constant-offset 1σ (``estimation.sensors``); None: none declared."""

    def measured(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _simulate(self, parameters: ParameterSet) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _weights(self) -> dict[str, float]:
        """Residual per output = weight·(measured − simulated)."""
        raise NotImplementedError

    known_columns: tuple[int, ...] = ()
    """Coordinates of u whose Jacobian column ``evaluate`` returns with the residuals
    (``Evaluation.columns``), so that a finite-difference Jacobian need not simulate them."""

    def simulate(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Time (on the record's samples, record time) and each simulated output at ``u``."""
        with _IN_PROCESS:
            return self._simulate(self.space.to_parameters(u))

    def _simulate_with_columns(
        self, u: np.ndarray
    ) -> tuple[dict[str, np.ndarray], dict[int, np.ndarray] | None]:
        """Hook: ``simulate(u)`` and the ``known_columns`` from the same simulation (none)."""
        return self.simulate(u), None

    def evaluate(self, u: np.ndarray) -> Evaluation:
        """Residual vector at the scaled point ``u``; a failed simulation is penalised."""
        measured = self.measured()
        weights = self._weights()
        check_interrupt()  # Ctrl-C between simulations, never inside an FMU call
        try:
            sim, columns = self._simulate_with_columns(u)
            r = self.residuals_of(sim)
            if not np.all(np.isfinite(r)):
                raise FloatingPointError("simulation produced non-finite values")
            return Evaluation(r, columns=columns)
        except Exception as e:  # any failure of the FMUs or the master is a penalty
            check_interrupt()  # ... unless it was the user's Ctrl-C
            if disk_full(e):  # ... or a full disk (extracting the FMUs): no trial point's fault
                raise
            self._on_failure()
            n = sum(measured[k].size for k in self.outputs)
            scale = [PENALTY * weights[k] * self.spread[k] for k in self.outputs]
            r = np.concatenate(
                [np.full(measured[k].size, s) for k, s in zip(self.outputs, scale, strict=True)]
            )
            assert r.size == n
            return Evaluation(r, f"{type(e).__name__}: {one_line(e)}")

    def residuals_of(self, sim: dict[str, np.ndarray]) -> np.ndarray:
        """The residual vector of a simulation (``simulate``): weight·(measured − simulated)
        per output, the outputs one after the other (what ``evaluate`` returns for it)."""
        measured, weights = self.measured(), self._weights()
        return np.concatenate([weights[k] * (measured[k] - sim[k]) for k in self.outputs])

    def __call__(self, u: np.ndarray) -> np.ndarray:
        return self.evaluate(u).r

    def offset_sensitivities(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """(∂r/∂δ_c as columns, their σ_c, {channel: what}) at ``u`` for every sensor with a
        declared offset: an output's column is its residual weight on its own block (an
        offset of the measured signal shifts its residuals alike), an input's comes from one
        extra simulation (``_input_offsets``)."""
        measured = self.measured()
        sizes = [measured[k].size for k in self.outputs]
        columns, sigma, described = [], [], {}
        if self.accuracy is None:
            return np.zeros((sum(sizes), 0)), np.zeros(0), {}
        weights = self._weights()
        start = 0
        for k, n in zip(self.outputs, sizes, strict=True):
            channel, per_si = OUTPUT_CHANNELS[k]
            if self.accuracy.sigma[channel] > 0:
                col = np.zeros(sum(sizes))
                col[start : start + n] = weights[k] * per_si
                columns.append(col)
                sigma.append(self.accuracy.sigma[channel])
                described[channel] = self._describe(channel, "output")
            start += n
        for channel, col in self._input_offsets(u).items():
            columns.append(col)
            sigma.append(self.accuracy.sigma[channel])
            described[channel] = self._describe(channel, "input")
        if not columns:
            return np.zeros((sum(sizes), 0)), np.zeros(0), {}
        return np.column_stack(columns), np.array(sigma), described

    def _describe(self, channel: str, role: str) -> dict[str, Any]:
        assert self.accuracy is not None
        return {
            "sigma": self.accuracy.sigma[channel],
            "unit": CHANNELS[channel],
            "source": self.accuracy.source[channel],
            "role": role,
        }

    def _input_offsets(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Hook: ∂r/∂δ of the measured inputs that drive the simulation (none by default)."""
        return {}

    def _on_failure(self) -> None:
        """Hook: drop FMU instances that a failure may have left unusable."""

    @property
    def spread(self) -> dict[str, float]:
        m = self.measured()
        return {k: float(np.std(m[k])) or 1.0 for k in self.outputs}

    def fit(self, u: np.ndarray) -> dict[str, dict[str, float]]:
        """Fit %, NRMSE and MSE per output at ``u`` (in the signals' own units)."""
        return self.figures(self.simulate(u))

    def figures(self, sim: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
        """Fit %, NRMSE and MSE per output of a simulation (``simulate``) of this record."""
        measured = self.measured()
        return {k: fit_figures(measured[k], sim[k]) for k in self.outputs}


class BatteryResiduals(_Residuals):
    """Battery stage of one record: measured − simulated U_b [V] with the measured current.

    The fit window runs from ``margins[0]`` before the cranking's switch-on (the resting
    voltage anchors the EMF) to ``margins[1]`` after its end (the relaxation separates R_0 from
    the RC branch); SOC_0 and T_amb come from ``base`` (the record's operating point).
    """

    outputs = ("U_b",)

    def __init__(
        self,
        record: CrankingRecord,
        base: ParameterSet,
        space: ParameterSpace,
        *,
        t_window: tuple[float, float],
        fmu: Path,
        label: str = "",
        accuracy: SensorAccuracy | None = None,
    ) -> None:
        inside = (record.t >= t_window[0]) & (record.t <= t_window[1])
        self.t = record.t[inside]
        self.I = record.I[inside]
        self.U_b = record.U_b[inside]
        self.space = space.with_base(base)
        self.fmu = Path(fmu)
        self.label = label
        self.accuracy = accuracy

    @property
    def n(self) -> int:
        return self.t.size

    def measured(self) -> dict[str, np.ndarray]:
        return {"time": self.t, "U_b": self.U_b, "I": self.I}

    def _weights(self) -> dict[str, float]:
        return {"U_b": 1.0}

    def _key(self) -> tuple:
        return battery_key(self.fmu)

    def _simulate(self, parameters: ParameterSet) -> dict[str, Any]:
        sim = _simulator(self._key(), lambda: BatterySimulator(self.fmu))
        out: dict[str, Any] = {
            "time": self.t,
            "U_b": sim.run(parameters["Battery"], self.t, self.I),
        }
        if sim.exhausted is not None:
            out["battery_empty"] = sim.exhausted
        return out

    def figures(self, sim: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Fit figures; with the model battery exhausted within the record, the U_b figures
        also hold the reason (``battery_empty``): the fit is penalised, not failed."""
        out: dict[str, dict[str, Any]] = dict(super().figures(sim))
        if sim.get("battery_empty"):
            out["U_b"] = {**out["U_b"], "battery_empty": sim["battery_empty"]}
        return out

    def _on_failure(self) -> None:
        _drop_simulator(self._key())

    def _input_offsets(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """The measured current drives the FMU: an offset δ_I of the clamp gives
        ∂r/∂δ_I = −∂U_b,sim/∂I, from one simulation with the current shifted by CURRENT_PROBE."""
        if self.accuracy is None or self.accuracy.sigma["I"] <= 0:
            return {}
        battery = self.space.to_parameters(u)["Battery"]
        with _IN_PROCESS:
            try:
                sim = _simulator(self._key(), lambda: BatterySimulator(self.fmu))
                base = sim.run(battery, self.t, self.I)
                shifted = sim.run(battery, self.t, self.I + CURRENT_PROBE)
            except Exception:  # the estimate itself simulated; a failure here leaves I out
                self._on_failure()
                return {}
        return {"I": -(shifted - base) / CURRENT_PROBE}


class CrankingResiduals(_Residuals):
    """Cranking stage of one record through the co-simulation of Model ``model``.

    The simulation starts at the switch-on instant t_0 (t = 0 of the FMUs) and runs to the
    end of the cranking window; it is interpolated linearly onto the record's samples from
    ``t_switch`` on.  t_0 is ``t_switch`` unless the parameter set holds ``Record.t_0``
    (``RECORD``): then it is a continuous unknown of the fit — the simulation is shifted, not
    the samples, so the residuals change smoothly with it (docs/onboard.md, (N3)).  A sample
    before t_0 sees the simulation's first value (at rest: speed 0).  The speed is compared
    as ``speed_sensor`` reads it (``estimation.speed_sensor``, default the test-cell sensor:
    the instantaneous speed; J1939 EEC1: the mean over the last firing interval of the
    simulated crank angle, (N2) within the first one, unquantised).  Residuals of each output
    are divided by the measured signal's standard deviation and by √(samples), so that every
    output contributes alike whatever its unit and length.

    With ``t0_shift`` [s] (and ``Record.t_0`` free) ``evaluate`` also returns t_0's Jacobian
    column, with no simulation of its own: shifting the switch-on instant shifts the simulated
    readings along the record's time, y_i(t_0) = ŷ(t_i − t_0) with ŷ the sensor's reading of
    the one trajectory, so ∂r_i/∂t_0 = w·ŷ'(t_i − t_0) (r = w·(m − y)), the time derivative of
    the simulated signal.  It is taken as the central difference (ŷ(τ + h) − ŷ(τ − h))/2h of
    that trajectory's readings, h = ``t0_shift``, each side cut at t_0's bounds: the
    column a central finite difference of the fit measured with two simulations (their
    trajectories are the same, only shifted; at the last sample, whose τ + h lies beyond the
    trajectory's end, it is one-sided).  The cut matters: the readings are piecewise linear
    between communication points (1 ms), so where t_0 sits on a sample instant (an upper
    bound, where a diagnosis's t_0 often ends) every sample sits on a kink, and the one-sided
    and the central difference differ by the signal's change of slope over a step — measured
    on the 2 × 3 fleet, σ of SOC_0 and R_00 moved by −10 … +21 % with the uncut difference
    (benchmarks/README.md, issue 24).
    """

    def __init__(
        self,
        record: CrankingRecord,
        model: int,
        base: ParameterSet,
        space: ParameterSpace,
        *,
        t_switch: float,
        t_end: float,
        ssp: Path,
        outputs: tuple[str, ...] = ("rpm",),
        step: float = 1e-3,
        label: str = "",
        accuracy: SensorAccuracy | None = None,
        speed_sensor: SpeedSensor | None = None,
        t0_shift: float | None = None,
    ) -> None:
        inside = (record.t >= t_switch) & (record.t <= t_end)
        self.t = record.t[inside]
        self._measured = {
            "time": self.t,
            "rpm": record.rpm[inside],
            **{k: getattr(record, k)[inside] for k in ("I", "U_b") if record.has(k)},
        }
        self.model = model
        self.outputs = tuple(outputs)
        self.t_switch = float(t_switch)
        self.speed_sensor = speed_sensor or cell_sensor(record.sample_rate)
        self.space = space.with_base(base)
        self.ssp = Path(ssp)
        self.step = step
        self.label = label
        self.accuracy = accuracy
        self.t0_shift = t0_shift

    @property
    def n(self) -> int:
        return self.t.size * len(self.outputs)

    @property
    def known_columns(self) -> tuple[int, ...]:
        """t_0's coordinate when ``t0_shift`` is set and t_0 is free (class docstring)."""
        key = f"{RECORD}.t_0"
        if self.t0_shift is None or key not in self.space.names:
            return ()
        return (self.space.names.index(key),)

    def measured(self) -> dict[str, np.ndarray]:
        return self._measured

    def _weights(self) -> dict[str, float]:
        m = self._measured
        return {
            k: 1.0 / ((float(np.std(m[k])) or 1.0) * math.sqrt(m[k].size)) for k in self.outputs
        }

    def _key(self) -> tuple:
        return cosim_key(self.model, self.ssp, self.step)

    def _trajectory(self, parameters: ParameterSet) -> tuple[Any, int]:
        """The co-simulation from the switch-on instant to the window's end, and n_cyl."""
        s = system(self.model)
        params = {c: parameters[c] for c in s.components}
        duration = float(self.t[-1] - self.switch_on(parameters))
        memo = _memo_key(self._key(), params, duration)
        res = _TRAJECTORIES.get(memo)
        if res is not None:
            _TRAJECTORIES.move_to_end(memo)
        else:
            master = _simulator(self._key(), lambda: _make_master(self.model, self.ssp, self.step))
            res = master.run(duration, parameters=params)
            _remember(memo, res)
        return res, int(params[s.engine]["n_cyl"])

    def _read(self, res: Any, t_0: float, n_cyl: int) -> dict[str, np.ndarray]:
        """The record's samples as the sensors read the trajectory ``res`` started at ``t_0``."""
        s = system(self.model)
        t_sim = res.time + t_0
        speed = self.speed_sensor.mean_speed(
            t_sim,
            res[f"{s.engine}.theta"],
            res[f"{s.engine}.omega"],
            np.minimum(self.t, t_sim[-1]),  # the stop time, in floating point
            n_cyl,
            partial=True,
        )
        out = {"I": res[f"{s.starter}.I"], "U_b": res[f"{s.battery}.U_b"]}
        return {
            "time": self.t,
            "rpm": speed * RPM_PER_RAD_S,
            **{k: np.interp(self.t, t_sim, v) for k, v in out.items()},
        }

    def _simulate(self, parameters: ParameterSet) -> dict[str, np.ndarray]:
        res, n_cyl = self._trajectory(parameters)
        return self._read(res, self.switch_on(parameters), n_cyl)

    def _simulate_with_columns(
        self, u: np.ndarray
    ) -> tuple[dict[str, np.ndarray], dict[int, np.ndarray] | None]:
        """The simulation at ``u`` and, with ``t0_shift``, t_0's column (class docstring)."""
        known = self.known_columns
        if not known:
            return self.simulate(u), None
        j = known[0]
        parameters = self.space.to_parameters(u)
        t_0 = self.switch_on(parameters)
        h = float(self.t0_shift)
        up = max(min(h, self.space.free[j].upper - t_0), 0.0)  # cut at t_0's bounds, as a
        down = max(min(h, t_0 - self.space.free[j].lower), 0.0)  # central difference is
        if up + down == 0.0:
            return self.simulate(u), None
        with _IN_PROCESS:
            res, n_cyl = self._trajectory(parameters)
            sim = self._read(res, t_0, n_cyl)
            later = self._read(res, t_0 + up, n_cyl) if up > 0.0 else sim  # ŷ(τ − up)
            earlier = self._read(res, t_0 - down, n_cyl) if down > 0.0 else sim  # ŷ(τ + down)
            beyond = self.t > res.time[-1] + t_0 - down  # ŷ(τ + down) past its end:
            back = up or down  # there the one-sided (ŷ(τ) − ŷ(τ − back))/back
            before = later if up > 0.0 else self._read(res, t_0 + back, n_cyl)
        weights = self._weights()
        dr_dt0 = []
        for k in self.outputs:
            dy = (later[k] - earlier[k]) / (up + down)
            dy[beyond] = (before[k][beyond] - sim[k][beyond]) / back
            dr_dt0.append(-weights[k] * dy)
        return sim, {j: np.concatenate(dr_dt0) * float(self.space.dvalue_du(u)[j])}

    def cost_within(self, u: np.ndarray, cap: float, chunk_steps: int = 100) -> float:
        """½‖r(u)‖², the cost ``evaluate(u)`` gives, where it is at most ``cap``; else a value
        above ``cap`` (the cost of the samples simulated when it passed it), possibly long
        before the window's end.

        The cost is a sum over the samples, each term fixed once the trajectory has passed its
        sample (the sensor reads the past only), so the run goes in chunks of
        ``chunk_steps`` communication steps and stops as soon as the samples so far cost more
        than ``cap``.  The chunks end on the master's grid (multiples of the step from t = 0),
        so a run that goes to the end is the one ``Master.run`` makes, to the bit.  What a
        start grid needs: only its best point's cost matters (``diagnosis.condition``).  A
        failed simulation is the penalised cost of ``evaluate``."""
        check_interrupt()
        parameters = self.space.to_parameters(u)
        t_0 = self.switch_on(parameters)
        weights = self._weights()
        s = system(self.model)
        duration = float(self.t[-1] - t_0)
        try:
            with _IN_PROCESS:
                master = _simulator(
                    self._key(), lambda: _make_master(self.model, self.ssp, self.step)
                )
                params = {c: parameters[c] for c in s.components}
                n_cyl = int(params[s.engine]["n_cyl"])
                master.start(params)
                n = chunk_steps
                while n * self.step < duration:
                    master.advance_to(n * self.step)
                    res = master.result()
                    if res.summary["termination"] is not None:  # ended early, as run's would
                        break
                    done = self.t <= res.time[-1] + t_0
                    sim = self._read(res, t_0, n_cyl)
                    partial = 0.5 * sum(
                        float(np.sum((weights[k] * (self._measured[k] - sim[k]))[done] ** 2))
                        for k in self.outputs
                    )
                    if partial > cap:
                        return partial
                    n += chunk_steps
                else:
                    master.advance_to(duration)
                res = master.result()
                _remember(_memo_key(self._key(), params, duration), res)
                r = self.residuals_of(self._read(res, t_0, n_cyl))
            if not np.all(np.isfinite(r)):
                raise FloatingPointError("simulation produced non-finite values")
            return 0.5 * float(r @ r)
        except Exception as e:
            check_interrupt()
            if disk_full(e):
                raise
            self._on_failure()
            e_full = self.evaluate(u)  # the penalty (or the error again) as evaluate has it
            return 0.5 * float(e_full.r @ e_full.r)

    def switch_on(self, parameters: ParameterSet) -> float:
        """The switch-on instant t_0 [s, record time] of ``parameters`` (class docstring)."""
        return float(parameters.get(RECORD, {}).get("t_0", self.t_switch))

    def _on_failure(self) -> None:
        master = _SIMULATORS.get(self._key())
        if master is not None and getattr(master, "_closed", False):
            _drop_simulator(self._key())
