"""Starter-motor FMUs of Model 1 and Model 2 (thesis §3.2, MODEL.md §2)."""

from __future__ import annotations

from ..physics import starter as phys
from ..spec import STARTER_MOTOR1, STARTER_MOTOR2
from .base import CrankSlave, SlaveError


class StarterMotor1(CrankSlave):
    """Model 1: current state with inductance L_em; outputs depend on the state only."""

    spec = STARTER_MOTOR1
    states = ("I",)
    atol = (1e-4,)

    def initial_state(self) -> tuple[float, ...]:
        return (self.I_0,)

    def derivatives(self, x: list[float]) -> list[float]:
        return [phys.current_derivative_model1(x[0], self.U_b, self.omega, self)]

    def compute_outputs(self) -> None:
        self.T_em = phys.torque_model1(self.I, self)


class StarterMotor2(CrankSlave):
    """Model 2: algebraic current, so I and T_em feed straight through from U_b and omega."""

    spec = STARTER_MOTOR2

    def compute_outputs(self) -> None:
        R = phys.circuit_resistance_model2(self.omega, self)
        if R <= 0.0:
            raise SlaveError(
                f"omega = {self.omega:.4g} rad/s: reverse rotation beyond "
                f"-R_em/(kappa_em·K_g) = {-self.R_em / (self.kappa_em * self.K_g):.4g} rad/s "
                "makes the circuit resistance non-positive (outside the linear machine model)"
            )
        self.I = phys.current_model2(self.U_b, self.omega, self)
        self.T_em = phys.torque_model2(self.I, self.omega, self)
