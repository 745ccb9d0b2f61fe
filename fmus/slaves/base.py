"""The FMI plumbing of the package, written once for FMI 2.0 and 3.0: sub-stepping, state, checks.

A concrete slave only says *what* its physics is (``derivatives``, ``compute_outputs``,
``initial_state`` ...); this base class does the rest from the variable table in
``fmus.spec``, for either FMI version: ``fmi2.py`` (pythonfmu) and ``fmi3.py`` (pythonfmu3)
put a small class in front of it that turns each variable into that library's variable
object (`_register`) and supplies its status enum (`_status`) and ``DefaultExperiment``
(`_experiment`). This module imports neither library, so an FMU carries only its own.

* registers every variable, in table order (value reference = position);
* keeps inputs and tunable parameters "dirty" so that outputs with direct feedthrough are
  recomputed when read after a ``setReal`` (a master can then solve the Model 2 loop at a
  communication point without stepping);
* integrates the states over ``doStep`` with the embedded RK5(4) of ``fmus.integrator``, and
  stops a run that the parameters make too stiff for it (``SubstepBudget``);
* registers every state (and the integrator's next substep) so that get/set/serialize FMU
  state restores a run bit for bit (pythonfmu saves registered variables only);
* never raises into pythonfmu: pythonfmu turns any Python exception into fmi2Fatal
  (pythonfmu3: fmi3Fatal), so problems are logged with status error and the call returns
  normally; the status shim in the FMI 2 binary (``fmus/shim``) then returns fmi2Error for
  that call, and an FMI 3 ``do_step`` returns fmi3Error (``fmi3.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any, ClassVar

from .. import native
from ..integrator import IntegrationError, integrate
from ..parameters import physical_defaults
from ..spec import FmuSpec, Var


class SlaveError(Exception):
    """A condition the FMU reports as an error (bad parameter, empty battery, divergence)."""


TOO_STIFF = "too stiff to simulate"
"""Start of the error a run stopped by its `SubstepBudget` logs (the estimation counts it)."""

SUBSTEPS_PER_S = 1e6
"""Internal substeps per simulated second, beyond one per communication step, that a run may
take on average: a mean substep of 1 µs.  Model 1's current is the stiff state: its time
constant L_em/(R_em + kappa_em·omega) falls below a microsecond at the small-L_em corner of
the estimation's box (L_em = 1e-7 H with kappa_em·omega of 10 Ω: 10 ns, 1.3e5 substeps per
1 ms step, about 18 minutes of CPU for a 1.2 s record).  A sample of 64 points of that box
(benchmarks/README.md, issue 21) ran at up to 7.2e5 substeps per second (4.4 CPU-s) and is
left alone; the physical defaults take 4e3 per second."""

SUBSTEPS_FLOOR = 20_000
"""Substeps beyond the rate that a run may take in all, for the inrush of its first steps."""


class SubstepBudget:
    """The internal substeps of one run (since instantiation, a reset or a restored state) and the
    check that they stay within SUBSTEPS_FLOOR + SUBSTEPS_PER_S·(simulated time) beyond one
    per communication step.  Counted, not timed, so the verdict is the same on every machine
    and every run of the same point; the run is stopped after the doStep that exceeds it,
    within one doStep's own limit (``fmus.integrator.MAX_SUBSTEPS``)."""

    __slots__ = ("simulated", "steps", "substeps")

    def __init__(self) -> None:
        self.substeps = 0
        self.steps = 0
        self.simulated = 0.0

    def add(self, substeps: int, h: float, t: float) -> None:
        """Count one doStep of ``substeps`` over ``h`` seconds ending at ``t``; SlaveError
        (TOO_STIFF) once the run is over its budget."""
        self.substeps += substeps
        self.steps += 1
        self.simulated += h
        allowed = SUBSTEPS_FLOOR + SUBSTEPS_PER_S * self.simulated
        if self.substeps - self.steps > allowed:
            raise SlaveError(
                f"{TOO_STIFF}: {self.substeps} internal substeps in {self.steps} communication "
                f"steps ({self.simulated:.4g} s simulated, up to t = {t:.4g} s), more than "
                f"{SUBSTEPS_FLOOR} + {SUBSTEPS_PER_S:.0e} per simulated second beyond one per "
                "step: the parameters make a state's time constant shorter than a microsecond "
                "(Model 1: L_em/(R_em + kappa_em·omega))"
            )


class CrankSlave:
    """FMI plumbing of the five cranking FMUs; subclasses set ``spec`` and the physics hooks.

    Not a slave by itself: ``fmi2.slave_class`` / ``fmi3.slave_class`` (and the FMUs' entry
    scripts) combine a subclass with the FMI version's plumbing and pythonfmu base class.
    """

    spec: ClassVar[FmuSpec]
    states: ClassVar[tuple[str, ...]] = ()
    """Names of the integrated states, in the order of ``derivatives``."""
    atol: ClassVar[tuple[float, ...]] = ()
    """Absolute tolerances of the states, same order (units of each state)."""

    author = "crank-cosim developers"
    license = "MIT"
    version = "0.1.0"

    # Supplied by the FMI version's plumbing class (fmi2.py, fmi3.py) and its pythonfmu base.
    _status: ClassVar[Any]
    """The library's status enum (members ``warning``, ``error``)."""
    _experiment: ClassVar[Callable[..., Any]]
    """The library's ``DefaultExperiment``."""
    instance_name: str
    vars: dict[int, Any]
    log: Callable[..., None]
    register_variable: Callable[..., None]

    def _register(self, var: Var) -> None:
        """Register `var` with the FMI library (its getter and setter: `_accessors`)."""
        raise NotImplementedError

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._report_python_fallback()
        self.description = self.spec.description
        self.default_experiment = self._experiment(
            start_time=0.0, stop_time=self.spec.stop_time, step_size=self.spec.step_size
        )
        defaults = physical_defaults()[self.spec.name]
        self._failed = False
        self._failure = ""
        self._params_dirty = True
        self._outputs_dirty = True
        self._in_init = False
        self._input_names = tuple(v.name for v in self.spec.of_kind("input"))
        self.h_sub = 1e-4
        self.n_sub = 0
        self._budget = SubstepBudget()
        for var in self.spec.variables:
            if var.kind == "parameter":
                setattr(self, var.name, defaults[var.name])
            elif not hasattr(self, var.name):
                setattr(self, var.name, var.start)
            self._register(var)

    def _report_python_fallback(self) -> None:
        """One warning if this FMU ships compiled physics that this Python cannot use.

        ``fmus.native`` has then loaded the Python modules instead (same results, slower).
        """
        package = type(self).__module__.split(".", 1)[0]
        reasons = native.fallbacks(package)
        if reasons:
            detail = "; ".join(f"{module}: {why}" for module, why in sorted(reasons.items()))
            self.log(
                f"{self.spec.name} '{self.instance_name}': compiled physics not used, running "
                f"the Python modules ({detail})",
                self._status.warning,
            )

    # ----------------------------------------------------------------- registration
    def _accessors(self, var: Var) -> tuple[Callable[[], Any], Callable[[Any], None]]:
        """The getter and setter a variable is registered with, by its kind."""
        name = var.name
        if var.kind == "parameter":
            return self._attribute_getter(name), self._parameter_setter(name)
        if var.kind == "input":
            return self._attribute_getter(name), self._input_setter(name)
        return self._output_getter(name), self._state_setter(name)

    def _attribute_getter(self, name: str):
        return lambda: getattr(self, name)

    def _parameter_setter(self, name: str):
        def set_parameter(value: Any) -> None:
            setattr(self, name, value)
            self._params_dirty = True
            self._outputs_dirty = True

        return set_parameter

    def _input_setter(self, name: str):
        # Only an output with direct feedthrough from this input can change before the next
        # doStep; other outputs are functions of the states.  Skipping the refresh otherwise
        # matters: a master writes every input once or twice per step.
        feeds_through = any(name in v.depends_on for v in self.spec.of_kind("output"))

        def set_input(value: float) -> None:
            if value != getattr(self, name) or value != value:  # (a NaN is always "new")
                setattr(self, name, value)
                if feeds_through or self._in_init:
                    self._outputs_dirty = True

        return set_input

    def _state_setter(self, name: str):
        def set_state(value: float) -> None:
            setattr(self, name, value)
            self._outputs_dirty = True

        return set_state

    def _output_getter(self, name: str):
        def get_output() -> float:
            if self._outputs_dirty:
                self._guarded(self._refresh)
            return getattr(self, name)

        return get_output

    # ----------------------------------------------------------------- error handling
    def _fail(self, message: str) -> None:
        """Log ``message`` as an error and refuse further steps until reset/restore."""
        self._failed = True
        self._failure = message
        self.log(f"{self.spec.name} '{self.instance_name}': {message}", self._status.error)

    def _guarded(self, action, *args: Any) -> bool:
        """Run ``action``; convert any problem into an error log.  True on success."""
        try:
            action(*args)
            return True
        except SlaveError as e:
            self._fail(str(e))
        except IntegrationError as e:
            self._fail(f"integration failed: {e}")
        except (ArithmeticError, ValueError) as e:
            self._fail(f"numerical failure ({type(e).__name__}: {e})")
        except Exception as e:  # a bug: still an error with a message, never fatal
            self._fail(f"internal error ({type(e).__name__}: {e})")
        return False

    # ----------------------------------------------------------------- parameters
    def _check_parameters(self) -> None:
        for var in self.spec.of_kind("parameter"):
            value = getattr(self, var.name)
            problem = var.check(value)
            if problem:
                raise SlaveError(
                    f"parameter {var.name} = {value!r} [{var.unit}] {problem} ({var.description})"
                )
        for problem in self.cross_checks():
            raise SlaveError(problem)

    def _ensure_parameters(self) -> None:
        if self._params_dirty:
            self._check_parameters()
            self.prepare()
            self._params_dirty = False

    def _refresh(self) -> None:
        self._ensure_parameters()
        if self._in_init:
            self._set_initial_state()
        self._check_inputs()
        self.compute_outputs()
        self._outputs_dirty = False

    def _check_inputs(self) -> None:
        # Runs at every read after a changed input and every doStep: the inputs' names come
        # from a table built once, not from a scan of the spec (40 variables for the battery).
        for name in self._input_names:
            value = getattr(self, name)
            if not math.isfinite(value):
                unit = self.spec.by_name[name].unit
                raise SlaveError(f"input {name} = {value!r} [{unit}] is not finite")

    def _set_initial_state(self) -> None:
        for name, value in zip(self.states, self.initial_state(), strict=True):
            setattr(self, name, value)

    # ----------------------------------------------------------------- FMI entry points
    def enter_initialization_mode(self) -> None:
        self._in_init = True
        self._outputs_dirty = True

    def exit_initialization_mode(self) -> None:
        if self._guarded(self._refresh):
            self._in_init = False

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._failed:
            self.log(
                f"{self.spec.name} '{self.instance_name}': in error state since an earlier call "
                f"({self._failure}); reset or restore a saved FMU state",
                self._status.error,
            )
            return False
        return self._guarded(self._step, current_time, step_size)

    def _step(self, t: float, h: float) -> None:
        self._ensure_parameters()
        self._check_inputs()
        if self.states:
            x = [getattr(self, name) for name in self.states]
            x_new, self.h_sub, self.n_sub = integrate(
                self.derivatives, x, h, self.h_sub, self.rtol, self.atol, self.max_step
            )
            for name, value in zip(self.states, x_new, strict=True):
                if not math.isfinite(value):  # before any state is overwritten
                    raise SlaveError(
                        f"state {name} diverged to {value!r} in the step [{t:g}, {t + h:g}] s"
                    )
            for name, value in zip(self.states, x_new, strict=True):
                setattr(self, name, value)
            self._budget.add(self.n_sub, h, t + h)
        self.compute_outputs()
        self._outputs_dirty = False
        self.after_step(t + h)

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        super()._set_fmu_state(state)
        # A restored state is a fresh start: forget an error and re-derive everything.
        self._failed = False
        self._budget = SubstepBudget()
        self._params_dirty = True
        self._outputs_dirty = True

    # ----------------------------------------------------------------- physics hooks
    def cross_checks(self) -> Iterator[str]:
        """Yield messages for parameter combinations that are individually fine but invalid."""
        return iter(())

    def prepare(self) -> None:
        """Derive constants from the (validated) parameters; called after each change."""

    def initial_state(self) -> tuple[float, ...]:
        """State values at t = 0 from the parameters (MODEL.md §3.8)."""
        return ()

    def derivatives(self, x: list[float]) -> list[float]:
        """dx/dt for the held inputs (only for slaves with states)."""
        raise NotImplementedError

    def max_step(self, x: list[float]) -> float:
        """Largest admissible internal substep at state ``x``."""
        return self.h_max

    def compute_outputs(self) -> None:
        """Set the output and local attributes from states, inputs and parameters."""
        raise NotImplementedError

    def after_step(self, t: float) -> None:
        """Checks at the end of a communication step (e.g. an empty battery)."""
