"""Engine FMUs of Model 1 and Model 2 (thesis §3.3-3.4, MODEL.md §3)."""

from __future__ import annotations

import math
from collections.abc import Iterator

from ..consistency import engine_problems
from ..physics import engine as phys
from ..physics.units import RPM_PER_RAD_S
from ..spec import ENGINE1, ENGINE2
from .base import CrankSlave, SlaveError

OMEGA_LIMIT = 2000.0
"""|ω| [rad/s] (≈ 19 000 rpm) beyond which the crank state has diverged, not cranked."""


class _Engine(CrankSlave):
    """Crank dynamics θ̈ = f(θ, θ̇, T_em); the two models differ in J and the friction set."""

    states = ("theta", "omega")
    atol = (1e-8, 1e-6)
    model: int

    @property
    def friction_set(self) -> int:
        return phys.FRICTION_SET[self.model]

    def inertia(self) -> float:
        return getattr(self, phys.INERTIA[self.model])

    def cross_checks(self) -> Iterator[str]:
        return engine_problems(self, self.inertia())

    def prepare(self) -> None:
        self._const = phys.EngineConstants(self, self.friction_set)
        self._J = self.inertia()  # read by name once per parameter change, not per rhs call
        self.mu = self._const.mu

    def initial_state(self) -> tuple[float, ...]:
        return (self.theta_0, self.omega_0)

    def derivatives(self, x: list[float]) -> list[float]:
        terms = phys.EngineTerms(x[0], x[1], self._const)
        return [x[1], phys.acceleration(terms, x[1], self.T_em, self._J, self)]

    def max_step(self, x: list[float]) -> float:
        # A few degrees of crank angle per substep resolve the compression pulses of five
        # cylinders and keep the friction windows from being stepped over (MODEL.md §A).
        w = abs(x[1])
        if not w <= OMEGA_LIMIT:
            # Fail fast: the angle bound would otherwise shrink the substeps without end.
            raise SlaveError(
                f"crank speed omega = {x[1]:.4g} rad/s exceeds {OMEGA_LIMIT:g} rad/s: "
                f"the state diverged (input T_em = {self.T_em:.4g} N.m)"
            )
        return min(self.h_max, self.dtheta_max / w) if w > 0.0 else self.h_max

    def compute_outputs(self) -> None:
        terms = phys.EngineTerms(self.theta, self.omega, self._const)
        self.rpm = self.omega * RPM_PER_RAD_S
        self.T_p = terms.T_p
        self.T_f = terms.T_f * math.tanh(self.omega / self.omega_s)


class Engine1(_Engine):
    """Model 1: J_e with the starter armature lumped in, friction set (3.41)."""

    spec = ENGINE1
    model = 1


class Engine2(_Engine):
    """Model 2: aggregated J (eq. 3.21), friction set (3.43)."""

    spec = ENGINE2
    model = 2
