"""The test cell's crank with a foreign battery: PyBaMM in the co-simulation loop (issue 20).

Two components exchange the battery current I and the terminal voltage U_b at communication
points t_k = k·h (h = ``CellSettings.cosim_step``):

* the **battery**, :class:`testcell.pybamm_battery.PybammBattery` (PyBaMM's DAE, its own IDAKLU
  solver and state);
* the **drivetrain**, starter and engine of Model 1 or 2: the same ``fmus.physics`` functions as
  the FMUs and the reference (:class:`cranking.reference.ReferenceModel` supplies the parameters),
  integrated by DOP853 over each step.

Why not a PyBaMM FMU under the package's master: the master couples FMI slaves only, and the
package's FMU plumbing (variable tables, parameter defaults, status shim, state serialisation,
the build) is made for physics written in plain Python; a PyBaMM FMU would need PyBaMM from the
host environment at run time, could not serialise its solver state, and would have to re-solve
PyBaMM's potentials at every loop iteration anyway. The loop here does what the master does
for the Model 2 loop — a Newton solve of U_b ⇄ I at every communication point, from the
components' own evaluations — with PyBaMM called through its public step API.

One step t_k → t_k+1 (equations F1–F3 of docs/foreign-battery.md):

(F1) at t_k the battery is linearised about the coupled point, U_b(I) ≈ U_k − r_k·(I − I_k),
     r_k = −∂U_b/∂I from PyBaMM: the secant of the last two Newton evaluations of (F3) (Model 2,
     when they are ≥ 1 A apart; else r_k−1), or a probe at I_k·(1 + 1e-3) + 1 A (Model 1);
     the drivetrain integrates with
     this source over the step (Model 2: I = (U_k + r_k·I_k)/(r_k + R_em + κ_em·K_g·ω), S3 with
     L_em → 0; Model 1: L_em·dI/dt = U_b(I) − R_em·I − κ_em·ω·I, S3) and the charge
     q = ∫ I dt;
(F2) PyBaMM is stepped over h at the constant current q/h, so the charge it delivers is the
     charge the starter drew (no coupling error in the SOC);
(F3) at t_k+1 the loop is closed with PyBaMM's own voltage: Model 2 solves
     I·(R_em + κ_em·K_g·ω) = U_b^PyBaMM(I) by Newton (slope R_circ + r) until the voltage
     residual is below ``LOOP_TOLERANCE``; Model 1's current is the starter's state and U_b is
     PyBaMM's voltage at it. So at every communication point the recorded U_b is PyBaMM's
     terminal voltage at the very current the starter draws.

Between communication points the record's samples are interpolated linearly, as for the FMU
co-simulation of :mod:`testcell.cell`. An exhausted battery (PyBaMM's cell cut-off, or its
solver failing at the end of the discharge) ends the crank as "battery exhausted".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cranking.reference import ReferenceModel
from cranking.systems import system
from fmus.physics import engine, starter

from .pybamm_battery import PreparationError, PybammBattery, PybammError

LOOP_TOLERANCE = 1e-5
"""|I·R_circ − U_b^PyBaMM(I)| [V] at which the Model 2 loop counts as closed (F3)."""

LOOP_ITERATIONS = 20
"""Newton iterations before a communication point counts as not converged."""

PROBE_RELATIVE = 1e-3
"""Relative current step of the probe that gives the battery's slope r_k (F1)."""


class LoopError(RuntimeError):
    """The battery–starter loop did not close at a communication point."""


@dataclass
class CouplingPoint:
    """The coupled system at one communication point (SI)."""

    t: float
    I: float
    U_b: float
    omega: float
    theta: float
    SOC: float
    charge: float
    """Charge [A·s] PyBaMM has delivered since the crank began."""
    residual: float
    """|I·R_circ(ω) − U_b| [V] left by the loop solve (Model 2; 0 for Model 1)."""
    iterations: int


class Drivetrain:
    """Starter and engine of Model ``model`` driven by a linearised battery (F1)."""

    def __init__(
        self, model: int, parameters: dict[str, Any], compression: tuple[float, ...] = ()
    ) -> None:
        self.ref = ReferenceModel(model, parameters, compression)
        self.model = model

    def initial_state(self) -> list[float]:
        m = self.ref
        return [*([m.ps.I_0] if self.model == 1 else []), m.pe.theta_0, m.pe.omega_0]

    def current(self, x: list[float], U_oc: float, r: float) -> float:
        """Starter current [A] at state x with the source U_b = U_oc − r·I."""
        if self.model == 1:
            return x[0]
        return U_oc / (r + starter.circuit_resistance_model2(x[-1], self.ref.ps))

    def rhs(self, x: list[float], U_oc: float, r: float) -> list[float]:
        m = self.ref
        theta, omega = x[-2], x[-1]
        I = self.current(x, U_oc, r)
        terms = engine.EngineTerms(theta, omega, m.const)
        if self.model == 1:
            T_em = starter.torque_model1(I, m.ps)
            out = [starter.current_derivative_model1(I, U_oc - r * I, omega, m.ps)]
        else:
            T_em = starter.torque_model2(I, omega, m.ps)
            out = []
        return [*out, omega, engine.acceleration(terms, omega, T_em, m.J, m.pe), I]

    def step(self, x: list[float], h: float, U_oc: float, r: float) -> tuple[list[float], float]:
        """State after h [s] and the charge [A·s] drawn over the step."""
        from scipy.integrate import solve_ivp  # at the first step: not at every start-up

        atol = [*([1e-5] if self.model == 1 else []), 1e-9, 1e-7, 1e-6]
        sol = solve_ivp(
            lambda t, y: self.rhs(y.tolist()[:-1], U_oc, r),
            (0.0, h),
            [*x, 0.0],
            method="DOP853",
            rtol=1e-10,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"drivetrain solver failed: {sol.message}")
        end = sol.y[:, -1].tolist()
        return end[:-1], end[-1]


class PybammCrank:
    """The coupled crank, advanced in chunks like the test cell's other drivers."""

    def __init__(self, cell: Any, parameters: dict[str, Any]) -> None:
        s = system(cell.model)
        pb = parameters[s.battery]
        self.battery = PybammBattery(pb["T_amb"], pb["SOC_0"])
        self.drive = Drivetrain(cell.model, parameters, cell.compression_spread)
        self.h = cell.cosim_step
        self.fs = cell.sample_rate
        self.k = 0
        self.exhausted = False
        self.x = self.drive.initial_state()
        try:
            self.r = self._slope(0.0)
            self.points = [self._couple(0.0, self.x, guess=None)]
        except PybammError as e:  # so empty that PyBaMM cannot even start the crank
            raise PreparationError(
                f"PyBaMM fails at the start of the crank at SOC {pb['SOC_0']:g}: {e}"
            ) from None
        self.states = [(0.0, self.battery.state)]
        """(t, PyBaMM state) at the communication points of the current chunk."""

    # -- one communication point -------------------------------------------------------------
    def _slope(self, I: float) -> float:
        """r = −∂U_b/∂I at the committed battery state (F1)."""
        dI = PROBE_RELATIVE * abs(I) + 1.0
        return (self.battery.voltage(I) - self.battery.voltage(I + dI)) / dI

    def _couple(self, t: float, x: list[float], guess: float | None) -> CouplingPoint:
        """Close the loop at the committed battery state (F3); update the slope r (F1)."""
        b, ps = self.battery, self.drive.ref.ps
        theta, omega = x[-2], x[-1]
        if self.drive.model == 1:
            I = x[0]
            U, residual, n = b.voltage(I), 0.0, 0
            self.r = self._slope(I)
        else:
            R = starter.circuit_resistance_model2(omega, ps)
            I = b.voltage(0.0) / (R + self.r) if guess is None else guess
            last: tuple[float, float] | None = None
            for n in range(1, LOOP_ITERATIONS + 1):  # noqa: B007 (n is the count kept)
                U = b.voltage(I)
                if last is not None and abs(I - last[0]) >= 1.0:
                    self.r = (last[1] - U) / (I - last[0])
                last = (I, U)
                residual = I * R - U
                if abs(residual) <= LOOP_TOLERANCE:
                    break
                I -= residual / (R + self.r)
            else:
                raise LoopError(
                    f"battery-starter loop not closed at t = {t:.6g} s: residual "
                    f"{residual:.3g} V after {LOOP_ITERATIONS} iterations"
                )
            residual = abs(residual)
        return CouplingPoint(t, I, U, omega, theta, b.soc, b.charge(), residual, n)

    def _step(self) -> None:
        p = self.points[-1]
        U_oc = p.U_b + self.r * p.I
        x_new, q = self.drive.step(self.x, self.h, U_oc, self.r)
        t_new = p.t + self.h
        try:
            self.battery.advance(q / self.h, self.h)
            guess = self.drive.current(x_new, U_oc, self.r)
            point = self._couple(t_new, x_new, guess)
        except PybammError:
            # The cut-off or a solver failure at the end of the discharge: the battery can no
            # longer crank; the test cell releases the starter here.
            self.exhausted = True
            point = CouplingPoint(t_new, p.I, p.U_b, x_new[-1], x_new[-2], 0.0, p.charge, 0, 0)
        self.x = x_new
        self.points.append(point)
        if not self.exhausted:
            self.states.append((t_new, self.battery.state))

    def run_to(self, t_stop: float) -> None:
        """Communication steps until t_stop [s] (or an exhausted battery)."""
        while self.points[-1].t < t_stop - 1e-12 and not self.exhausted:
            self._step()

    # -- the test cell's driver interface ----------------------------------------------------
    def advance(self, trace: Any, t_stop: float) -> None:
        self.states = self.states[-1:]
        self.run_to(t_stop)
        pts = self.points
        t_pts = np.array([p.t for p in pts])
        t_last = t_pts[-1] if not self.exhausted else t_stop
        n = math.floor(min(t_stop, t_last) * self.fs + 1e-9)
        t_new = np.arange(self.k, n + 1) / self.fs
        cols = {
            name: np.interp(t_new, t_pts, [getattr(p, name) for p in pts])
            for name in ("I", "U_b", "omega", "theta", "SOC", "charge")
        }
        if self.exhausted:
            cols["SOC"][t_new > t_pts[-2]] = 0.0  # the DOC column: ends the crank here
        trace.t.extend(t_new.tolist())
        for name in ("I", "U_b", "omega", "theta"):
            getattr(trace, name).extend(cols[name].tolist())
        trace.DOC.extend(cols["SOC"].tolist())
        trace.battery.extend(
            zip(cols["SOC"].tolist(), cols["charge"].tolist(), strict=True)  # type: ignore[arg-type]
        )
        self.k = n + 1

    def after(self, t_e: float, I_e: float, tau: float, times: np.ndarray) -> dict[str, Any]:
        """The battery after the crank ends at t_e: the starter current collapses from I_e with
        time constant τ; PyBaMM from the last communication point at or before t_e (held at I_e
        up to t_e), U_b, SOC and charge at ``times`` [s after t_e]."""
        t_c, state = next((tc, st) for tc, st in reversed(self.states) if tc <= t_e + 1e-12)
        b = self.battery
        b.state = state
        shift = 0.0
        if t_e - t_c > 1e-12:
            try:
                b.advance(I_e, t_e - t_c)
            except PybammError:
                b.state, shift = state, t_e - t_c
        return b.relax(I_e, tau, times + shift)
