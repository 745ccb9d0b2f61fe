"""All FMI plumbing of the package, written once: registration, sub-stepping, state, checks.

A concrete slave only says *what* its physics is (``derivatives``, ``compute_outputs``,
``initial_state`` ...); this base class does the rest from the variable table in
``fmus.spec``:

* registers every variable with pythonfmu, in table order (value reference = position);
* keeps inputs and tunable parameters "dirty" so that outputs with direct feedthrough are
  recomputed when read after a ``setReal`` (a master can then solve the Model 2 loop at a
  communication point without stepping);
* integrates the states over ``doStep`` with the embedded RK5(4) of ``fmus.integrator``;
* registers every state (and the integrator's next substep) so that get/set/serialize FMU
  state restores a run bit for bit (pythonfmu saves registered variables only);
* never raises into pythonfmu: pythonfmu turns any Python exception into fmi2Fatal, so
  problems are logged with status error and the call returns normally; the status shim in
  the FMU binary (``fmus/shim``) then returns fmi2Error for that call.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

from pythonfmu import Boolean, DefaultExperiment, Fmi2Slave, Integer, Real
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from .. import native
from ..integrator import IntegrationError, integrate
from ..parameters import physical_defaults
from ..spec import FmuSpec, Var

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}

_ENTRY_NAMESPACE_REFS: list[dict[str, Any]] = []
"""One reference to the FMU entry module's namespace per constructed instance.

pythonfmu 0.7.0's loader (``findClass`` in its wrapper binary) releases the entry module's
``__dict__``, a borrowed reference, once per ``fmi2Instantiate``.  Without a compensating
reference the namespace is freed after a few instances and the next instantiate crashes
(segfault inside ``PyEval_EvalCode``, seen with fmpy).  The generated entry script holds one
reference for the first instantiate; each constructor call (exactly once per instantiate, and
once per ``fmi2Reset``, which only adds a harmless extra reference) holds one for the next.
"""


class SlaveError(Exception):
    """A condition the FMU reports as fmi2Error (bad parameter, empty battery, divergence)."""


class CrankSlave(Fmi2Slave):
    """FMI plumbing of the five cranking FMUs; subclasses set ``spec`` and the physics hooks."""

    spec: ClassVar[FmuSpec]
    states: ClassVar[tuple[str, ...]] = ()
    """Names of the integrated states, in the order of ``derivatives``."""
    atol: ClassVar[tuple[float, ...]] = ()
    """Absolute tolerances of the states, same order (units of each state)."""

    author = "crank-cosim developers"
    license = "MIT"
    version = "0.1.0"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._hold_entry_namespace()
        self._report_python_fallback()
        self.description = self.spec.description
        self.default_experiment = DefaultExperiment(
            start_time=0.0, stop_time=self.spec.stop_time, step_size=self.spec.step_size
        )
        defaults = physical_defaults()[self.spec.name]
        self._failed = False
        self._params_dirty = True
        self._outputs_dirty = True
        self._in_init = False
        self._input_names = tuple(v.name for v in self.spec.of_kind("input"))
        self.h_sub = 1e-4
        self.n_sub = 0
        for var in self.spec.variables:
            if var.kind == "parameter":
                setattr(self, var.name, defaults[var.name])
            elif not hasattr(self, var.name):
                setattr(self, var.name, var.start)
            self._register(var)
        reals = [v for v in self.vars.values() if isinstance(v, Real)]
        self._real_names = {v.value_reference: v.name for v in reals}
        # Outputs and locals: read through `_output_getter`, which refreshes them first.
        computed = (Fmi2Causality.output, Fmi2Causality.local)
        self._computed = frozenset(v.value_reference for v in reals if v.causality in computed)

    def get_real(self, vrs: list[int]) -> list[float]:
        """pythonfmu's ``get_real`` with the same effects in the same order, a third of its cost.

        A master reads outputs several times per step (≈ 19 values per Model 2 step), and
        pythonfmu's version looks up each variable object, checks its type and calls its
        getter closure: 1.6 µs for five outputs against 0.75 µs here (measured 18 Dec 2026).
        Outputs and locals are still refreshed first when stale (`_output_getter`); a
        value reference that is not Real goes to pythonfmu, which raises its TypeError.
        """
        names, computed = self._real_names, self._computed
        values = []
        for vr in vrs:
            name = names.get(vr)
            if name is None:
                return super().get_real(vrs)
            if self._outputs_dirty and vr in computed:
                self._guarded(self._refresh)
            values.append(float(getattr(self, name)))
        return values

    def _hold_entry_namespace(self) -> None:
        """Compensate pythonfmu's extra release of the entry module's namespace (see above).

        The entry module is named in ``resources/slavemodule.txt``; outside an FMU (tests,
        the build) there is no such file and nothing needs holding.
        """
        try:
            name = Path(str(self.resources), "slavemodule.txt").read_text().strip()
        except (OSError, TypeError):
            return
        entry = sys.modules.get(name)
        if entry is not None:
            _ENTRY_NAMESPACE_REFS.append(vars(entry))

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
                Fmi2Status.warning,
            )

    # ----------------------------------------------------------------- registration
    def _register(self, var: Var) -> None:
        name = var.name
        kwargs: dict[str, Any] = {"description": var.description}
        if var.kind == "parameter":
            kwargs["causality"] = Fmi2Causality.parameter
            kwargs["variability"] = (
                Fmi2Variability.tunable if var.tunable else Fmi2Variability.fixed
            )
            setter = self._parameter_setter(name)
            getter = self._attribute_getter(name)
        elif var.kind == "input":
            kwargs["causality"] = Fmi2Causality.input
            kwargs["variability"] = Fmi2Variability.continuous
            setter = self._input_setter(name)
            getter = self._attribute_getter(name)
        else:
            kwargs["causality"] = (
                Fmi2Causality.output if var.kind == "output" else Fmi2Causality.local
            )
            # FMI 2.0: only Real variables may be continuous.
            kwargs["variability"] = (
                Fmi2Variability.continuous if var.type == "Real" else Fmi2Variability.discrete
            )
            kwargs["initial"] = Fmi2Initial.calculated
            setter = self._state_setter(name)
            getter = self._output_getter(name)
        self.register_variable(_TYPES[var.type](name, getter=getter, setter=setter, **kwargs))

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
        """Log ``message`` as an fmi2Error and refuse further steps until reset/restore."""
        self._failed = True
        self.log(f"{self.spec.name} '{self.instance_name}': {message}", Fmi2Status.error)

    def _guarded(self, action, *args: Any) -> bool:
        """Run ``action``; convert any problem into an fmi2Error log.  True on success."""
        try:
            action(*args)
            return True
        except SlaveError as e:
            self._fail(str(e))
        except IntegrationError as e:
            self._fail(f"integration failed: {e}")
        except (ArithmeticError, ValueError) as e:
            self._fail(f"numerical failure ({type(e).__name__}: {e})")
        except Exception as e:  # a bug: still an fmi2Error with a message, never fmi2Fatal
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
                f"{self.spec.name} '{self.instance_name}': in error state since an earlier call; "
                "reset or restore a saved FMU state",
                Fmi2Status.error,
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
        self.compute_outputs()
        self._outputs_dirty = False
        self.after_step(t + h)

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        super()._set_fmu_state(state)
        # A restored state is a fresh start: forget an error and re-derive everything.
        self._failed = False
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
