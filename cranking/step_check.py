"""Is the communication step fit for the crank it simulated?  And can the run finish at all?

A co-simulation with a step far too large still runs and exits 0 with nonsense (Model 1 at
50 ms and +20 °C: 790 rpm against 298 rpm).  `check_step` judges a finished co-simulation by
three stated, dimensionless criteria, all evaluated on the quasi-steady crank (second half of
the run, where ``crank_summary`` takes its means):

* **compression** ``n_c = T_c / h``: communication steps per compression period
  ``T_c = 4π / (n_cyl·ω)`` (one compression every 720°/n_cyl of crank angle).  The starter
  sees the engine speed only at communication points: below 2 steps per period (Nyquist) the
  speed ripple aliases and the result is meaningless (refused); below 10 it is distorted
  (warning).
* **mechanical coupling** ``ε_m = h·k / J``: the torque T_em is held over a step while the speed
  it depends on moves; ``k = -∂T_em/∂ω = 2·κ²·K_g²·I² / R`` (differentiating S2/S4 with
  I = E/(R_0 + R_em + κ·K_g·ω)) is the feedback gain, its largest over the run (the inrush
  at standstill, not only the late crank), ``J`` the engine inertia.  The explicit
  coupling of a first-order lag is unstable beyond ε_m = 2 (refused) and inaccurate beyond
  0.5 (warning); a tiny inertia shows here.
* **electrical coupling** (Model 1) ``ε_e = h·R_0 / L_em``: the battery's voltage drop R_0·I is
  held over a step while the starter current rises with time constant L_em/(R_0 + R_em); the
  product of the delayed share R_0/(R_0 + R_em) and h over that time constant is ε_e.  Above 0.3
  the inrush peak is wrong by more than a few per cent (warning; measured: 0.25 → 0.4 %,
  0.63 → 32 % at −20 °C).

Beyond the step, the run itself must stay physical (`physics_departures`): the engine never
turns backwards with the starter engaged (below −1 rad/s; the pinion's one-way clutch and the
starter's forward torque forbid it), and the starter torque T_em does not chatter (changes
sign in more than 5 % of the steps).  A large Coulomb friction (``T_fric_em`` near its
declared 1000 N·m) makes ``sgn ω`` switch every step at standstill, a stiff coupling no step
criterion above sees: the run is refused (it chattered at ±1e4 N·m, mean 14.9 rpm against
2.3 rpm from the reference, with the step check "ok").

The verdict and the three numbers go into ``summary.json`` (``step_check``).
`refuse_step_before` refuses, before any work, a step too long for any cranking speed;
`check_budget` refuses, before any work, a run whose arrays cannot fit in memory and says
how long a long one will take.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from fmus.physics import battery
from fmus.physics.units import RPM_PER_RAD_S
from orchestrator.results import memory_refusal

from .systems import system

MIN_STEPS_PER_COMPRESSION = 2.0
GOOD_STEPS_PER_COMPRESSION = 10.0
MAX_MECHANICAL = 2.0
GOOD_MECHANICAL = 0.5
GOOD_ELECTRICAL = 0.3

BYTES_PER_SAMPLE = 1000
"""Peak memory per communication point of ``crank simulate`` [B]: recorder, result columns,
CSV text and the plot's paths, rounded up (measured ≈ 600 B)."""
SECONDS_PER_STEP = {"gauss-seidel": 1e-3, "jacobi": 1e-3, "reference": 2e-4}
"""Wall time per communication step on a slow machine [s] (benchmarks/cosim.py: 0.2-0.4 ms)."""


class StepError(ValueError):
    """The step makes the result meaningless, or the run cannot finish; message says why."""


@dataclass
class StepCheck:
    step_s: float
    steps_per_compression: float
    mechanical_coupling: float
    electrical_coupling: float | None
    speed_rpm: float
    verdict: str = "ok"
    """``ok``, ``warning`` or ``refused``."""
    reasons: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"criterion": "cranking.step_check (docs/errors.md, class 3)", **asdict(self)}


def check_step(model: int, parameters: dict, columns: dict[str, np.ndarray], step: float):
    """Judge ``step`` on the second half of a finished run (see the module docstring)."""
    s = system(model)
    b, st, e = (parameters[name] for name in s.components)
    t = columns["time"]
    late = t >= 0.5 * t[-1]
    omega = float(np.mean(np.abs(columns["omega"][late])))
    current = float(np.mean(np.abs(columns["I"][late])))
    soc = float(np.mean(columns["SOC"][late]))
    K_g = st.get("K_g", 1.0)  # Model 1's kappa_em is crank-referred (gear folded in)
    kappa = st["kappa_em"]
    R_0 = battery.R_0(soc, _Params(b))
    R = R_0 + st["R_em"] + kappa * K_g * omega
    k = 2.0 * (kappa * K_g * current) ** 2 / R
    # The gain is largest at the inrush (standstill, peak current): a motor constant at its
    # declared maximum (Model 1, kappa_em = 10 H) is stable on the late crank and unstable
    # there: 448 rpm against the reference's 3.9 with the late-crank check "ok".
    omega_t, current_t = np.abs(columns["omega"]), np.abs(columns["I"])
    k_t = 2.0 * (kappa * K_g * current_t) ** 2 / (R_0 + st["R_em"] + kappa * K_g * omega_t)
    k = max(k, float(np.max(k_t)) if k_t.size else 0.0)
    J = e["J"] if model == 2 else e["J_e"]
    period = 4.0 * math.pi / (e["n_cyl"] * omega) if omega > 1e-9 else math.inf
    check = StepCheck(
        step_s=step,
        steps_per_compression=period / step,
        mechanical_coupling=step * k / J,
        electrical_coupling=(step * battery.R_0(b["SOC_0"], _Params(b)) / st["L_em"])
        if model == 1
        else None,
        speed_rpm=omega * RPM_PER_RAD_S,
    )
    check.reasons.extend(physics_departures(columns))
    good = min(period / GOOD_STEPS_PER_COMPRESSION, GOOD_MECHANICAL * J / k if k else math.inf)
    advice = f"use --step <= {_round_down(good):g} s"
    n_c, e_m = check.steps_per_compression, check.mechanical_coupling
    e_e = check.electrical_coupling
    at = f"at {check.speed_rpm:.0f} rpm"
    if n_c < MIN_STEPS_PER_COMPRESSION:
        check.reasons.append(
            f"--step {step:g} s gives {n_c:.2g} steps per compression period {at} "
            f"(needs >= {MIN_STEPS_PER_COMPRESSION:g}): the result is meaningless; {advice}"
        )
    if e_m > MAX_MECHANICAL:
        check.reasons.append(
            f"--step {step:g} s: mechanical coupling h·k/J = {e_m:.3g} > {MAX_MECHANICAL:g} "
            f"(k = {k:.3g} N.m.s/rad, J = {J:.3g} kg.m2): the coupling is unstable; {advice}"
        )
    if check.reasons:
        check.verdict = "refused"
        return check
    if n_c < GOOD_STEPS_PER_COMPRESSION:
        check.reasons.append(
            f"only {n_c:.3g} steps per compression period {at} (10 resolve it); {advice}"
        )
    if e_m > GOOD_MECHANICAL:
        check.reasons.append(
            f"stiff mechanical coupling h·k/J = {e_m:.3g} (> {GOOD_MECHANICAL:g}; "
            f"J = {J:.3g} kg.m2); {advice}"
        )
    if e_e is not None and e_e > GOOD_ELECTRICAL:
        check.reasons.append(
            f"electrical coupling h·R_0/L_em = {e_e:.3g} (> {GOOD_ELECTRICAL:g}): the inrush "
            f"peak is not resolved; use --step <= {_round_down(GOOD_ELECTRICAL * step / e_e):g} s"
        )
    if check.reasons:
        check.verdict = "warning"
    return check


REVERSE_RAD_S = 1.0
"""Backward engine speed [rad/s] (9.5 rpm) beyond which a crank is unphysical."""
CHATTER_SHARE = 0.05
"""Share of steps in which T_em changes sign beyond which the starter torque chatters."""


def physics_departures(columns: dict[str, np.ndarray]) -> list[str]:
    """Why a finished run departs from physics (engine reversing, torque chattering): the
    reasons for a refusal, empty if none (see the module docstring)."""
    reasons = []
    omega = np.asarray(columns["omega"])
    T_em = np.asarray(columns.get("T_em", ()))  # a campaign's trace has no torque
    flips = int(np.count_nonzero(np.diff(np.sign(T_em)) != 0))
    if T_em.size and flips > max(10, CHATTER_SHARE * len(T_em)):
        reasons.append(
            f"the starter torque T_em chatters: it changes sign in {flips} of {len(T_em)} steps "
            f"({T_em.min():.3g} … {T_em.max():.3g} N.m); the co-simulation is unstable (a "
            "stiff coupling such as a large Coulomb friction T_fric_em at standstill): check "
            "the parameters or use --master reference"
        )
    k = int(np.argmin(omega))
    if omega[k] < -REVERSE_RAD_S:
        reasons.append(
            f"the engine turns backwards ({omega[k] * RPM_PER_RAD_S:.1f} rpm at t = "
            f"{columns['time'][k]:.3g} s) with the starter engaged: not physical; check the "
            "parameters or use --master reference"
        )
    return reasons


SLOWEST_CRANK_RPM = 50.0
"""Below this an engine is not cranking (the thesis's slowest crankings run at ~100 rpm)."""
FAST_CRANK_RPM = 300.0
"""A fast crank (+20 °C, full battery: MODEL.md §A), for the step a refusal suggests."""


def refuse_step_before(model: int, parameters: dict, step: float) -> None:
    """Refuse, before any work, a step too large even for the slowest crank (StepError):
    fewer than 2 steps per compression period at SLOWEST_CRANK_RPM is meaningless at any
    speed a cranking reaches (`check_step` judges the actual speed afterwards)."""
    n_cyl = parameters[system(model).engine]["n_cyl"]

    def period(rpm: float) -> float:
        return 4.0 * math.pi / (n_cyl * rpm / RPM_PER_RAD_S)

    slow = period(SLOWEST_CRANK_RPM)
    if step > slow / MIN_STEPS_PER_COMPRESSION:
        good = _round_down(period(FAST_CRANK_RPM) / GOOD_STEPS_PER_COMPRESSION)
        raise StepError(
            f"--step {step:g} s is longer than half a compression period even at "
            f"{SLOWEST_CRANK_RPM:g} rpm ({slow:.3g} s): the result would be meaningless at any "
            f"cranking speed; use --step <= {good:g} s"
        )


class _Params:
    """Attribute access to one FMU's parameter dict, as the physics functions expect."""

    def __init__(self, values: dict) -> None:
        self.__dict__.update(values)


def _round_down(x: float) -> float:
    """``x`` rounded down to 1, 2 or 5 times a power of ten (a step a person would type)."""
    if not math.isfinite(x) or x <= 0:
        return x
    scale = 10.0 ** math.floor(math.log10(x))
    return max(m for m in (1.0, 2.0, 5.0) if m * scale <= x * (1 + 1e-9)) * scale


def check_budget(duration: float, step: float, master: str) -> str | None:
    """Refuse (StepError) a run whose results cannot fit in memory; a note for a long one."""
    samples = duration / step + 1
    refusal = memory_refusal(samples, BYTES_PER_SAMPLE)
    if refusal:
        raise StepError(
            f"--duration {duration:g} s at --step {step:g} s is {refusal}: shorten --duration "
            "or enlarge --step"
        )
    seconds = samples * SECONDS_PER_STEP.get(master, 1e-3)
    if seconds > 60:
        return f"note: {samples:.3g} steps, estimated {seconds / 60:.0f} min (Ctrl-C stops)"
    return None
