"""Options of the master algorithm, validated once when they are made."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from .errors import ConfigurationError
from .loops import Tolerance


@dataclass(frozen=True)
class MasterOptions:
    """How the master couples the FMUs. Defaults suit a stiff electro-mechanical system.

    Stepping
      algorithm: "jacobi" (all components step from the same communication point) or
        "gauss-seidel" (components step in `order`, each using the end-of-step outputs of
        those already stepped).
      step: the communication step [s]; with `adaptive` the initial step.
      extrapolation: 0 or 1, how inputs from components not yet stepped are predicted. Inputs
        are held constant over a step (pythonfmu FMUs cannot interpolate inputs); order 0 holds
        the value at the start of the step, order 1 the linear extrapolant's value at the
        midpoint t + h/2, which makes the coupling error second order.
      order: explicit Gauss-Seidel order (component names); None derives it from the
        dependencies (`CouplingGraph.gauss_seidel_order`).

    Algebraic loops (solved at initialization and at every communication point)
      loop_solver: "newton" (finite-difference Jacobian, reused while it converges),
        "fixed-point" (Aitken-accelerated) or "none" (one pass with the previous values, i.e.
        the loop is closed with a delay).
      loop_rtol, loop_atol, loop_max_iterations: convergence test and limit.

    Strong coupling (needs canGetAndSetFMUstate)
      strong_coupling: repeat each step from the saved FMU states until the held inputs agree
        with the end-of-step outputs (order 0: held = end value; order 1: held = step midpoint).
      coupling_solver: "newton" (finite-difference Jacobian over the held inputs, one extra
        step per signal when it is (re)computed, reused across steps) or "fixed-point"
        (Aitken-accelerated; cheap, but a scalar relaxation cannot damp the rotating error of
        a feedthrough loop, whose iteration matrix has imaginary eigenvalues).
      coupling_rtol, coupling_atol, coupling_max_iterations: its test and limit.

    Step control (needs canGetAndSetFMUstate)
      adaptive: step doubling. One step h and two steps h/2 from the same saved state; the
        difference on the coupling signals, scaled by atol + rtol·|y|, is the error estimate.
        The two half steps are kept when the scaled error is <= 1, else the step is rejected.
      rtol, atol, h_min, h_max: error scaling and step bounds; safety, min_factor, max_factor:
        the usual step-size controller constants.

    Failure handling
      on_nonconvergence: "raise" a `ConvergenceError`, or "warn", record the event in the
        summary and continue with the last iterate (or, for the step control, accept h_min).
      logging: pass loggingOn to the FMUs (their messages end up in `FMUError`).

    Recording
      record: signals to record as "component.variable"; None records every output.
    """

    algorithm: Literal["jacobi", "gauss-seidel"] = "gauss-seidel"
    step: float = 1e-3
    extrapolation: Literal[0, 1] = 0
    order: tuple[str, ...] | None = None
    loop_solver: Literal["newton", "fixed-point", "none"] = "newton"
    loop_rtol: float = 1e-10
    loop_atol: float = 1e-10
    loop_max_iterations: int = 50
    strong_coupling: bool = False
    coupling_solver: Literal["newton", "fixed-point"] = "newton"
    coupling_rtol: float = 1e-8
    coupling_atol: float = 1e-10
    coupling_max_iterations: int = 30
    adaptive: bool = False
    rtol: float = 1e-4
    atol: float = 1e-6
    h_min: float = 1e-9
    h_max: float = math.inf
    safety: float = 0.9
    min_factor: float = 0.2
    max_factor: float = 4.0
    on_nonconvergence: Literal["raise", "warn"] = "raise"
    logging: bool = True
    record: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        choices = {
            "algorithm": ("jacobi", "gauss-seidel"),
            "extrapolation": (0, 1),
            "loop_solver": ("newton", "fixed-point", "none"),
            "coupling_solver": ("newton", "fixed-point"),
            "on_nonconvergence": ("raise", "warn"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigurationError(
                    f"MasterOptions.{name} = {getattr(self, name)!r}; choose one of {allowed}"
                )
        positive = ("step", "loop_rtol", "coupling_rtol", "rtol", "h_min", "h_max", "safety")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigurationError(f"MasterOptions.{name} must be > 0")
        for name in ("loop_atol", "coupling_atol", "atol"):
            if getattr(self, name) < 0:
                raise ConfigurationError(f"MasterOptions.{name} must be >= 0")
        for name in ("loop_max_iterations", "coupling_max_iterations"):
            if getattr(self, name) < 1:
                raise ConfigurationError(f"MasterOptions.{name} must be >= 1")
        if not 0 < self.min_factor < 1 < self.max_factor:
            raise ConfigurationError("MasterOptions: need 0 < min_factor < 1 < max_factor")
        if self.h_min > self.h_max:
            raise ConfigurationError("MasterOptions: h_min > h_max")

    @property
    def loop_tolerance(self) -> Tolerance:
        return Tolerance(self.loop_rtol, self.loop_atol)

    @property
    def coupling_tolerance(self) -> Tolerance:
        return Tolerance(self.coupling_rtol, self.coupling_atol)

    @property
    def step_tolerance(self) -> Tolerance:
        return Tolerance(self.rtol, self.atol)

    @property
    def coupling_order(self) -> int:
        """Order p of the coupling error (local error O(h^(p+1))), for the step controller."""
        return 1 + self.extrapolation

    @property
    def needs_states(self) -> bool:
        return self.strong_coupling or self.adaptive
