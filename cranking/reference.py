"""Monolithic reference: the same physics functions as the FMUs, integrated as one ODE.

The yardstick for coupling error (issue "master"): no co-simulation, no communication step,
no held inputs — the battery, starter and engine equations of ``fmus.physics`` evaluated
together in one right-hand side and integrated by ``scipy.integrate.solve_ivp`` at tight
tolerance.  There is no second copy of any equation here; only the wiring of MODEL.md §A:

* Model 1 (states Q_e, I_avg, V_c, T_bat, [I_1], I, θ, ω): U_b = E_m − I·R_0 − V_c (B10)
  (− eta_ct of (B12) when on) drives L_em·dI/dt (S3); T_em = κ₁·I² (S2);
* Model 2 (states Q_e, I_avg, V_c, T_bat, [I_1], θ, ω): the battery–starter loop is solved
  exactly, I = (E_m − V_c)/(R_0 + R_em + κ·K_g·ω) (MODEL.md §2.1), since E_m, R_0 and V_c
  depend on states only (charge form: V_c = R_1·I_1; thesis form: V_c is a state); with the
  charge-transfer term (B12) on, I solves (R_0 + R_em + κ·K_g·ω)·I + eta_ct(I) = E_m − V_c
  (``loop_current``).

The RC-branch current I_1 is a state only where it differs from I_avg (``tau_avg`` > 0,
docs/battery.md (B4′)); otherwise I_avg is passed for it, so that the solver's RMS error
norm, and with it every result, is the one of the thesis structure.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from fmus.consistency import battery_problems, engine_problems
from fmus.parameters import ParameterSet
from fmus.physics import battery, engine, starter
from fmus.physics.units import RPM_PER_RAD_S

from .systems import system

LOOP_TOLERANCE = 1e-12
"""Relative step at which ``loop_current``'s Newton iteration stops [-]."""

EMPTY_DOC = 1e-3
"""DOC at which the reference stops: the battery counts as empty (the FMU's limit is 1e-6)."""

SIGNALS = ("U_b", "I", "T_em", "omega", "rpm", "theta", "SOC", "DOC", "T_p", "T_f", "T_bat")


@dataclass
class ReferenceResult:
    """Signals on the requested time grid (SI; ``rpm`` for convenience) and solver facts."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    summary: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.time if name == "time" else self.signals[name]


class ReferenceModel:
    """Right-hand side of Model 1 or 2 with one parameter set."""

    def __init__(
        self, model: int, parameters: ParameterSet, compression: tuple[float, ...] = ()
    ) -> None:
        """``compression``: per-cylinder compression-ratio deviations of a test-cell truth
        (``fmus.physics.engine.EngineConstants``; the FMUs have none)."""
        s = system(model)
        self.model = model
        self.pb = SimpleNamespace(**parameters[s.battery])
        for problem in battery_problems(self.pb):  # what the Battery FMU refuses, refused here
            raise ValueError(f"{s.battery}: {problem}")
        self.pb.Kt_table = battery.kt_table(self.pb)
        self.ps = SimpleNamespace(**parameters[s.starter])
        self.pe = SimpleNamespace(**parameters[s.engine])
        self.friction_set = engine.FRICTION_SET[model]
        self.const = engine.EngineConstants(self.pe, self.friction_set, compression)
        self.J = getattr(self.pe, engine.INERTIA[model])
        for problem in engine_problems(self.pe, self.J):
            raise ValueError(f"{s.engine}: {problem}")

        self.n_battery = 5 if self.pb.tau_avg > 0.0 else 4
        """Battery states: I_1 only where it differs from I_avg (see the module docstring)."""

    def initial_state(self) -> list[float]:
        x = [battery.initial_charge(self.pb), 0.0, 0.0, self.pb.T_amb, 0.0][: self.n_battery]
        if self.model == 1:
            x.append(self.ps.I_0)
        return [*x, self.pe.theta_0, self.pe.omega_0]

    def atol(self) -> list[float]:
        """Absolute tolerances of the states (converged, see ``simulate_reference``)."""
        battery_atol = [1e-3, 1e-7, 1e-9, 1e-9, 1e-7][: self.n_battery]
        return [*battery_atol, *([1e-5] if self.model == 1 else []), 1e-9, 1e-7]

    def battery_current(self, x: list[float]) -> float:
        """I_1 of state ``x``: its own state, or I_avg where the two are one lag."""
        return x[4] if self.n_battery == 5 else x[1]

    def algebraic(self, x: list[float]) -> dict[str, float]:
        """Current, voltage and torques at state ``x`` (the coupling, solved exactly)."""
        Q_e, I_avg, V_c, T_bat = x[0], x[1], x[2], x[3]
        I_1 = self.battery_current(x)
        theta, omega = x[-2], x[-1]
        if self.model == 1:
            I = x[self.n_battery]
            bat = battery.BatteryState(Q_e, I_avg, V_c, T_bat, I_1, I, self.pb)
            T_em = starter.torque_model1(I, self.ps)
        else:
            open_circuit = battery.BatteryState(Q_e, I_avg, V_c, T_bat, I_1, 0.0, self.pb)
            R_total = open_circuit.R_0 + starter.circuit_resistance_model2(omega, self.ps)
            I = (open_circuit.E_m - open_circuit.V_c) / R_total
            if self.pb.charge_transfer:
                I = loop_current(I, R_total, open_circuit, T_bat, self.pb)
            bat = battery.BatteryState(Q_e, I_avg, V_c, T_bat, I_1, I, self.pb)
            T_em = starter.torque_model2(I, omega, self.ps)
        terms = engine.EngineTerms(theta, omega, self.const)
        return {
            "I": I,
            "U_b": bat.U_b,
            "SOC": bat.SOC,
            "DOC": bat.DOC,
            "T_em": T_em,
            "terms": terms,
        }

    def rhs(self, t: float, x: np.ndarray) -> list[float]:
        x = x.tolist()  # plain floats: the physics is scalar Python, numpy scalars are slow
        a = self.algebraic(x)
        I, terms = a["I"], a["terms"]
        dbat = battery.derivatives(x[0], x[1], x[2], x[3], self.battery_current(x), I, self.pb)
        omega = x[-1]
        domega = engine.acceleration(terms, omega, a["T_em"], self.J, self.pe)
        out = list(dbat[: self.n_battery])
        if self.model == 1:
            out.append(starter.current_derivative_model1(I, a["U_b"], omega, self.ps))
        return [*out, omega, domega]


def loop_current(I_linear: float, R_total: float, open_circuit, T_bat: float, pb) -> float:
    """The Model 2 current with the charge-transfer term (B12): the root of
    g(I) = R_total·I + eta_ct(I) − (E_m − V_c), by Newton from the linear solution
    ``I_linear`` (where eta_ct is left out).  g is increasing and, for I > 0, concave, so the
    iteration converges monotonically after its first step."""
    drive = open_circuit.E_m - open_circuit.V_c
    soc = open_circuit.SOC
    I = I_linear
    for _ in range(50):
        g = R_total * I + battery.overpotential(I, soc, T_bat, pb) - drive
        step = g / (R_total + battery.overpotential_slope(I, soc, T_bat, pb))
        I -= step
        if abs(step) <= LOOP_TOLERANCE * max(abs(I), 1.0):
            return I
    raise RuntimeError(f"Model 2 loop with (B12) did not converge (I = {I:.6g} A)")


def simulate_reference(
    model: int,
    parameters: ParameterSet,
    duration: float,
    step: float = 1e-3,
    rtol: float = 1e-10,
    max_step: float = np.inf,
) -> ReferenceResult:
    """Integrate Model ``model`` for ``duration`` s; outputs every ``step`` s.

    DOP853 at rtol 1e-10 is converged: against max_step = 2e-4 s (MODEL.md §3.8) or
    rtol = 1e-9 the crank of 3 s differs by < 1e-3 rpm and < 6e-3 A (measured at −20 °C,
    both models), at a fifth of the cost.  Raises RuntimeError if the solver fails or the
    battery runs empty.
    """
    # scipy.integrate costs every ``crank`` command ~0.3 s of start-up: only a run needs it.
    from scipy.integrate import solve_ivp

    m = ReferenceModel(model, parameters)
    n = round(duration / step)
    t_eval = np.linspace(0.0, n * step, n + 1)
    atol = m.atol()

    def empty(t: float, x: np.ndarray) -> float:
        # Terminal event: near DOC -> 0 the RC branch's ln(DOC) makes the ODE so stiff that the
        # explicit solver would crawl instead of failing.
        return m.algebraic(np.asarray(x, dtype=float).tolist())["DOC"] - EMPTY_DOC

    empty.terminal = True  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    sol = solve_ivp(
        m.rhs,
        (0.0, t_eval[-1]),
        m.initial_state(),
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
        max_step=max_step,
        events=empty,
    )
    wall = time.perf_counter() - t0
    if sol.status == 1:
        raise RuntimeError(
            f"battery empty at t = {sol.t_events[0][0]:.6g} s (DOC fell to {EMPTY_DOC:g})"
        )
    if not sol.success:
        raise RuntimeError(f"reference solver failed: {sol.message}")
    signals: dict[str, list[float]] = {k: [] for k in SIGNALS}
    for x in sol.y.T.tolist():
        a = m.algebraic(x)
        terms = a["terms"]
        values = {
            "U_b": a["U_b"],
            "I": a["I"],
            "T_em": a["T_em"],
            "omega": x[-1],
            "rpm": x[-1] * RPM_PER_RAD_S,
            "theta": x[-2],
            "SOC": a["SOC"],
            "DOC": a["DOC"],
            "T_p": terms.T_p,
            "T_f": terms.T_f * np.tanh(x[-1] / m.pe.omega_s),
            "T_bat": x[3],
        }
        for k in SIGNALS:
            signals[k].append(values[k])
    arrays = {k: np.asarray(v) for k, v in signals.items()}
    return ReferenceResult(t_eval, arrays, {"wall_time": wall, "rhs_evaluations": float(sol.nfev)})
