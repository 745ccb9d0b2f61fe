"""Run an SSP system in third-party FMI importers (ecospy, libcosimpy) for tests/test_interop.py.

Each runner returns a `ToolRun`: the signals of `SIGNALS` on the grid t_k = k·h, k = 0..n,
as the tool reports them. What the two tools do (read from their sources; `plain_jacobi`
below redoes it on fmpy and matches ecospy bit for bit, libcosim to 5e-15):

* Both step every FMU from t_k with the inputs held at the values *transferred* after the
  previous step, i.e. the outputs read right after each FMU's own fmi2DoStep. An output with
  direct feedthrough (Battery.U_b, StarterMotor2.I/T_em) is therefore passed on as computed
  with the *old* inputs: every connection out of a feedthrough output adds one step of delay.
  Neither tool re-evaluates outputs at the communication point or iterates a loop.
* Initialization is a fixed number of Jacobi sweeps (set inputs, get outputs, transfer), one
  per FMU: libcosim (fixed_step_algorithm::initialize) does one more than ecos (simulation::init),
  so with an algebraic loop they start the first step from different inputs.
* Recording: libcosim's time-series observer stores what was read right after fmi2DoStep.
  ecos reads all outputs once more after the transfer (apply_sets + apply_gets), so its value
  of a feedthrough output at t_k is computed with the inputs transferred at t_k. For an output
  without state (StarterMotor2.I) that is exactly what libcosim stores at t_{k+1};
  `ToolRun.aligned` shifts such signals by one step so that both mean "evaluated with the
  inputs of t_k", as the project's master records them. Battery.U_b also depends on the
  battery's state, so libcosim's value of it is simply the one at the end of the step.
* Parameters: libcosim applies the SSP's ParameterBindings. ecos groups bindings into
  parameter sets by ParameterSet name and applies none unless `init(parameter_set=name)`
  names one; `write_ssp` names every component's set after the system, so
  `init(parameter_set="Model1")` applies them all. `run_ecospy` sets every SSP parameter
  through `set_real`/`set_integer`/`set_bool` before `init` instead (they are written in
  initialization mode, as ecos does for sets), which does not depend on the set names.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract

from orchestrator import read_ssp
from orchestrator.slave import Slave

SIGNALS = {  # column -> (component, variable); {n} is the model number
    "rpm": ("Engine{n}", "rpm"),
    "omega": ("Engine{n}", "omega"),
    "I": ("StarterMotor{n}", "I"),
    "U_b": ("Battery", "U_b"),
}
STATELESS_FEEDTHROUGH = {1: (), 2: ("I",)}  # outputs that are a function of the inputs only
NS_PER_S = 1_000_000_000


@dataclass
class ToolRun:
    """One run: `signals` on `time` (t_0..t_n) as recorded, wall time, how it was set up."""

    tool: str
    model: int
    time: np.ndarray
    signals: dict[str, np.ndarray]
    wall: float
    raw_feedthrough: bool  # feedthrough outputs recorded as read right after fmi2DoStep
    notes: list[str] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.time if name == "time" else self.signals[name]

    def aligned(self, name: str) -> np.ndarray:
        """Signal on t_0..t_{n-1}, feedthrough outputs evaluated with that point's inputs."""
        values = self.signals[name]
        if self.raw_feedthrough and name in STATELESS_FEEDTHROUGH[self.model]:
            return values[1:]
        return values[:-1]


def signal_names(model: int) -> dict[str, tuple[str, str]]:
    return {k: (c.format(n=model), v) for k, (c, v) in SIGNALS.items()}


def missing_tools() -> dict[str, str]:
    """Tool -> reason it cannot be used here (empty when both import)."""
    reasons = {}
    try:
        import ecospy  # noqa: F401
    except Exception as e:  # OSError when libtbb.so.12 is missing, ImportError when not installed
        reasons["ecospy"] = f"ecospy unusable ({type(e).__name__}: {e}); pip install ecospy==0.7.2"
        if "tbb" in str(e):
            reasons["ecospy"] += " and apt-get install -y libtbb12"
    try:
        import libcosimpy.CosimExecution  # noqa: F401
    except Exception as e:
        reasons["libcosim"] = (
            f"libcosimpy unusable ({type(e).__name__}: {e}); pip install libcosimpy==0.0.6 "
            "(wheels for CPython >= 3.11 only)"
        )
        if "atomic" in str(e):
            reasons["libcosim"] += " and apt-get install -y libatomic1"
    return reasons


def ssp_parameters(ssp: Path) -> dict[str, dict[str, float | int | bool | str]]:
    """The SSP's parameter bindings, {component: {name: typed value}} (via orchestrator)."""
    with tempfile.TemporaryDirectory(prefix="interop-ssp-") as cache:
        system = read_ssp(ssp, cache_dir=cache)
    return {c.name: dict(c.parameters) for c in system.components}


@contextmanager
def _tmpdir(scratch: Path | None) -> Iterator[None]:
    """Point TMPDIR (read by the C++ engines) at `scratch` for the duration of the block.

    ecos extracts every SSP to $TMPDIR/ecos_ssp_<uuid> and never deletes it. Python's own
    temporary directory is fixed first, so that it is not moved along.
    """
    if scratch is None:
        yield
        return
    tempfile.gettempdir()
    old = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(scratch)
    try:
        yield
    finally:
        if old is None:
            del os.environ["TMPDIR"]
        else:
            os.environ["TMPDIR"] = old


def run_ecospy(
    ssp: Path,
    model: int,
    duration: float,
    step: float,
    api_parameters: bool = True,
    scratch: Path | None = None,
) -> ToolRun:
    """Run `ssp` in ecospy with fixed step `step`.

    With `api_parameters` every SSP parameter binding is set through ecospy's setters before
    `init` (ecos itself ignores them, see the module docstring); without, the FMUs run on
    their own start values.
    """
    from ecospy import EcosSimulation

    n = round(duration / step)
    names = signal_names(model)
    ids = {k: f"{c}::{v}" for k, (c, v) in names.items()}
    out = {k: np.empty(n + 1) for k in names}
    t = np.empty(n + 1)
    parameters = ssp_parameters(ssp) if api_parameters else {}
    start = time.perf_counter()
    with _tmpdir(scratch), EcosSimulation(ssp_path=str(ssp), step_size=step) as sim:
        for component, values in parameters.items():
            for name, value in values.items():
                identifier = f"{component}::{name}"
                if isinstance(value, bool):
                    sim.set_bool(identifier, value)
                elif isinstance(value, int):
                    sim.set_integer(identifier, value)
                elif isinstance(value, float):
                    sim.set_real(identifier, value)
                else:
                    sim.set_string(identifier, value)
        sim.init()
        for k in range(n + 1):
            if k:
                sim.step()  # counted steps: step_until(t) may stop a step short (float sums)
            t[k] = sim.get_time()
            for key, identifier in ids.items():
                out[key][k] = sim.get_real(identifier)
        sim.terminate()
    note = (
        "SSP parameter bindings ignored by ecos; all set through set_real/set_integer/set_bool"
        if api_parameters
        else "SSP parameter bindings ignored by ecos; FMU start values"
    )
    return ToolRun("ecospy", model, t, out, time.perf_counter() - start, False, [note])


def ecospy_values_after_init(
    ssp: Path, identifiers: list[str], scratch: Path | None = None, parameter_set: str = ""
) -> dict[str, float]:
    """Values ecos reads after `init()` of `ssp`: plain, or naming one `parameter_set`."""
    from ecospy import EcosSimulation

    with _tmpdir(scratch), EcosSimulation(ssp_path=str(ssp), step_size=1e-3) as sim:
        if parameter_set:
            sim.init(parameter_set=parameter_set)
        else:
            sim.init()
        values = {i: sim.get_real(i) for i in identifiers}
        sim.terminate()
    return values


def run_libcosim(ssp: Path, model: int, duration: float, step: float) -> ToolRun:
    """Run `ssp` in libcosimpy (fixed step, nanoseconds); SSP parameter bindings honoured."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)  # the default level prints every FMI call
    n = round(duration / step)
    step_ns = round(step * NS_PER_S)
    start = time.perf_counter()
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=step_ns)
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs = {
        (c, v.name.decode()): v.reference
        for c, i in index.items()
        for v in execution.slave_variables(i)
    }
    names = signal_names(model)
    observer = CosimObserver.create_time_series(buffer_size=n + 10)
    execution.add_observer(observer)
    for c, v in names.values():
        observer.start_time_series(index[c], refs[c, v], CosimVariableType.REAL)
    if not execution.simulate_until(n * step_ns):
        raise RuntimeError(f"libcosim: simulate_until failed: {execution.status()}")
    out = {}
    t = np.empty(0)
    for key, (c, v) in names.items():
        # libcosimpy 0.0.6 trims results by counting step numbers equal to 0, which drops a
        # sample whenever step 0 is among them: read step 0 alone (asking for two) and the rest.
        t0, _, v0 = observer.time_series_real_samples(index[c], refs[c, v], 0, 2)
        ts, steps, vs = observer.time_series_real_samples(index[c], refs[c, v], 1, n)
        if len(v0) != 1 or list(steps) != list(range(1, n + 1)):
            raise RuntimeError(f"libcosim: expected steps 0..{n} of {c}.{v}")
        t = np.array([*t0, *ts], dtype=float) / NS_PER_S
        out[key] = np.array([*v0, *vs])
    wall = time.perf_counter() - start
    del observer, execution
    return ToolRun("libcosim", model, t, out, wall, True, ["SSP parameter bindings applied"])


def plain_jacobi(
    ssp: Path,
    model: int,
    duration: float,
    step: float,
    tool: str,
    evaluate_at_points: bool = False,
) -> ToolRun:
    """The tools' algorithm re-implemented on fmpy (orchestrator.Slave), call for call.

    `tool` "libcosim" or "ecospy" selects the initialization sweeps and what is recorded (see
    the module docstring). Used to show that a tool does exactly this, so that differences
    against the project's master are differences of algorithm, not of the FMUs in the host.

    `evaluate_at_points` adds what neither tool does: after each step the transferred values
    are set and every output is read once more (one Jacobi sweep at the communication point)
    before they are transferred for the next step.
    """
    n = round(duration / step)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="interop-jacobi-") as work:
        system = read_ssp(ssp, cache_dir=Path(work) / "ssp")
        slaves: dict[str, Slave] = {}
        try:
            for i, c in enumerate(system.components):
                unzipped = extract(str(c.fmu), unzipdir=str(Path(work) / f"{i}_{c.name}"))
                slaves[c.name] = Slave(c.name, Path(unzipped), logging_on=False)
                slaves[c.name].set_start_values(c.parameters)
            wires = [
                (
                    slaves[c.src],
                    (slaves[c.src].real_vr(c.src_var),),
                    slaves[c.dst],
                    (slaves[c.dst].real_vr(c.dst_var),),
                )
                for c in system.connections
            ]
            names = signal_names(model)
            probes = {k: (slaves[c], (slaves[c].real_vr(v),)) for k, (c, v) in names.items()}
            transferred: list[float] | None = None  # None: nothing set yet (start values)

            def get() -> list[float]:
                return [float(src.get_real(vr)[0]) for src, vr, _, _ in wires]

            def put(values: list[float] | None) -> None:
                if values is not None:
                    for (_, _, dst, vr), value in zip(wires, values, strict=True):
                        dst.set_real(vr, [value])

            def record() -> dict[str, float]:
                return {k: float(s.get_real(vr)[0]) for k, (s, vr) in probes.items()}

            for s in slaves.values():
                s.setup_experiment(0.0)
                s.enter_initialization_mode()
            for _ in slaves:  # one sweep per FMU in initialization mode
                put(transferred)
                transferred = get()
            if tool == "libcosim":  # start_simulation: set, exit, get, then transfer
                put(transferred)
                for s in slaves.values():
                    s.exit_initialization_mode()
                transferred = get()
            else:  # ecos: exit, get, transfer, then set and get once more
                for s in slaves.values():
                    s.exit_initialization_mode()
                transferred = get()
                put(transferred)
            rows = [record()]
            for k in range(n):
                put(transferred)
                for s in slaves.values():
                    s.do_step(k * step, step)
                values = get()
                if evaluate_at_points:
                    put(values)
                    values = get()
                if tool == "libcosim":
                    rows.append(record())
                    transferred = values
                else:
                    transferred = values
                    put(transferred)
                    rows.append(record())
        finally:
            for s in slaves.values():
                s.close()
    signals = {k: np.array([r[k] for r in rows]) for k in names}
    wall = time.perf_counter() - start
    t = np.arange(n + 1) * step
    label = f"{tool} algorithm{' + point evaluation' if evaluate_at_points else ''} on fmpy"
    return ToolRun(label, model, t, signals, wall, tool == "libcosim" and not evaluate_at_points)
