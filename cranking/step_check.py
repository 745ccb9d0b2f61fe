"""Is the communication step fit for the crank it simulated?  And can the run finish at all?

A co-simulation with a step far too large still runs and exits 0 with nonsense (Model 1 at
50 ms and +20 °C: 790 rpm against 298 rpm).  Four stated, dimensionless criteria judge the
step (docs/step-check.md gives the equations C1-C3 and the table that validates them against
`cranking.reference`):

* **compression** ``n_c = T_c / h`` on the finished run (`check_step`): communication steps
  per compression period ``T_c = 4π / (n_cyl·ω)`` at the mean speed of the second half.  The
  starter sees the engine speed only at communication points: below 2 steps per period
  (Nyquist) the speed ripple aliases and the result is meaningless (refused); below 10 it is
  distorted (warning).
* **sustained mechanical coupling** ``ε_s = h·k(ω_c)/J`` from the parameters before the run
  (`coupling_before`): the gain k = -∂T_em/∂ω of the series motor at the quasi-steady crank
  speed ω_c, where its torque meets the engine's cycle-mean load.  Model 2's engine is
  stepped on the extrapolated torque of the last two points, an explicit coupling that is
  unstable beyond ε_s = 1 at a constant gain (refused beyond 0.9; warning beyond 0.25).
  Model 1's starter is stepped first and integrates its current over the step, so its
  engine takes the step-mean torque: no limit applies (J_e = 1e-3 kg·m², ε_s = 41, agrees
  with the reference).  The gain at the standstill inrush, larger by orders of magnitude,
  lasts one step and is not a criterion: it refused runs that agree (R_em = 1e-5 Ω,
  K_g = 100, the thesis preset's Model 2).
* **first-step overshoot** ``ρ = ω_1/ω_c`` before the run (`coupling_before`): the first step
  is taken on the starter torque at standstill, which throws the engine to ω_1.  A crank
  recovers from ρ up to 10, a crawl (ω_c below 50 rpm) only up to 1 (refused beyond; Model 1
  with kappa_em = 10 H: ρ = 641, 448 rpm against the reference's 3.9).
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

The verdict and the numbers go into ``summary.json`` (``step_check``).
`refuse_step_before` refuses, before any work, a step too long for any cranking speed and a
coupling the step makes meaningless;
`check_budget` refuses, before any work, a run whose arrays cannot fit in memory and says
how long a long one will take.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from fmus.physics import battery, engine
from fmus.physics.units import RPM_PER_RAD_S
from orchestrator.results import memory_refusal

from .reference import ReferenceModel
from .systems import system

MIN_STEPS_PER_COMPRESSION = 2.0
GOOD_STEPS_PER_COMPRESSION = 10.0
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
    """ε_s, the sustained gain h·k/J at the quasi-steady crank (`coupling_before`)."""
    overshoot: float
    """ρ, the first step's speed over the quasi-steady crank speed (`coupling_before`)."""
    electrical_coupling: float | None
    speed_rpm: float
    verdict: str = "ok"
    """``ok``, ``warning`` or ``refused``."""
    reasons: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"criterion": "cranking.step_check (docs/errors.md, class 3)", **asdict(self)}


def check_step(model: int, parameters: dict, columns: dict[str, np.ndarray], step: float):
    """Judge ``step`` on a finished run (see the module docstring): the coupling from the
    parameters (`coupling_before`), the compression and the physics on the run."""
    s = system(model)
    b, st, e = (parameters[name] for name in s.components)
    t = columns["time"]
    late = t >= 0.5 * t[-1]
    omega = float(np.mean(np.abs(columns["omega"][late])))
    coupling = coupling_before(model, parameters, step)
    period = 4.0 * math.pi / (e["n_cyl"] * omega) if omega > 1e-9 else math.inf
    check = StepCheck(
        step_s=step,
        steps_per_compression=period / step,
        mechanical_coupling=coupling.sustained,
        overshoot=coupling.overshoot,
        electrical_coupling=(step * battery.R_0(b["SOC_0"], _Params(b)) / st["L_em"])
        if model == 1
        else None,
        speed_rpm=omega * RPM_PER_RAD_S,
    )
    refusals, warnings = coupling_reasons(model, coupling, step)
    check.reasons.extend(physics_departures(columns))
    advice = f"use --step <= {_round_down(period / GOOD_STEPS_PER_COMPRESSION):g} s"
    n_c, e_e = check.steps_per_compression, check.electrical_coupling
    at = f"at {check.speed_rpm:.0f} rpm"
    if n_c < MIN_STEPS_PER_COMPRESSION:
        check.reasons.append(
            f"--step {step:g} s gives {n_c:.2g} steps per compression period {at} "
            f"(needs >= {MIN_STEPS_PER_COMPRESSION:g}): the result is meaningless; {advice}"
        )
    check.reasons.extend(refusals)
    if check.reasons:
        check.verdict = "refused"
        return check
    if n_c < GOOD_STEPS_PER_COMPRESSION:
        check.reasons.append(
            f"only {n_c:.3g} steps per compression period {at} (10 resolve it); {advice}"
        )
    check.reasons.extend(warnings)
    if e_e is not None and e_e > GOOD_ELECTRICAL:
        check.reasons.append(
            f"electrical coupling h·R_0/L_em = {e_e:.3g} (> {GOOD_ELECTRICAL:g}): the inrush "
            f"peak is not resolved; use --step <= {_round_down(GOOD_ELECTRICAL * step / e_e):g} s"
        )
    if check.reasons:
        check.verdict = "warning"
    return check


MAX_SUSTAINED = 0.9
"""ε_s beyond which Model 2's explicit coupling is unstable (docs/step-check.md, C2: 1 for a
constant gain; the gain is higher on the slower part of each cycle; measured between 0.78,
which agrees, and 0.975, which does not)."""
GOOD_SUSTAINED = 0.25
"""ε_s beyond which the speed ripple is visibly off (warning; C2)."""
MAX_OVERSHOOT = 10.0
"""ρ beyond which a crank does not recover from its first step (C3)."""
MAX_CRAWL_OVERSHOOT = 1.0
"""ρ beyond which a crawl (ω_c below SLOWEST_CRANK_RPM) does not recover: its first step
alone throws it past its own speed (C3)."""
CYCLE_POINTS = 180
"""Crank angles per 4π cycle at which the quasi-steady load is averaged (every 4°)."""


@dataclass
class Coupling:
    """Starter-engine coupling at one step, from the parameters before the run
    (docs/step-check.md, eqs. C1-C3)."""

    crank_speed_rad_s: float
    """ω_c: the quasi-steady crank speed, T_em(ω_c) = L(ω_c) (C1)."""
    gain: float
    """k(ω_c) = 2·κ₁²·I_c²/R_c at the quasi-steady crank [N·m·s/rad] (C2)."""
    sustained: float
    """ε_s = h·k(ω_c)/J (C2)."""
    first_step_rad_s: float
    """ω_1: the speed after the first step, taken on the starter torque at standstill (C3)."""
    overshoot: float
    """ρ = ω_1/ω_c (C3)."""
    overshoot_limit: float
    """MAX_OVERSHOOT, or MAX_CRAWL_OVERSHOOT for a crawl."""
    good_step_s: float
    """The largest step (1, 2 or 5 × 10^n s) with ρ and, for Model 2, ε_s within their
    limits (ε_s within GOOD_SUSTAINED)."""


def coupling_before(model: int, parameters: dict, step: float) -> Coupling:
    """The sustained coupling gain and the first step's overshoot of a run (docs/step-check.md),
    from its parameters alone: about 15 000 evaluations of the engine's crank-angle terms
    (~0.02 s), so a run the coupling makes meaningless is refused before it starts.
    ValueError for parameters the FMUs refuse (`cranking.reference.ReferenceModel`)."""
    m = ReferenceModel(model, parameters)
    x = m.initial_state()
    cell = battery.BatteryState(x[0], x[1], x[2], x[3], m.battery_current(x), 0.0, m.pb)
    E = cell.E_m - cell.V_c  # the source behind R_0 at the start (B10 with I = 0)
    R_s = cell.R_0 + m.ps.R_em
    kappa = m.ps.kappa_em * (m.ps.K_g if model == 2 else 1.0)  # crank-referred κ₁ (S4)
    # Model 2's motor friction at the crank, K_g·T_fric_em·tanh(ω/ω_s) (eq. 3.20, S5)
    T_fric, omega_fric = (m.ps.K_g * m.ps.T_fric_em, m.ps.omega_s) if model == 2 else (0.0, 1.0)
    thetas = np.linspace(0.0, 4.0 * math.pi, CYCLE_POINTS, endpoint=False).tolist()
    pe = m.pe

    def load(w: float) -> float:  # L(ω) of (C1): the cycle mean of what (E1) subtracts
        total = 0.0
        for th in thetas:
            t = engine.EngineTerms(th, w, m.const)
            total += t.T_f * math.tanh(w / pe.omega_s) + pe.C_r * pe.M_r * t.sum_HG1 * w * w
            total -= t.T_p
        return total / CYCLE_POINTS

    def torque(w: float) -> float:  # T_em(ω) of (C1): the current quasi-steady (L_em -> 0)
        return kappa * (E / (R_s + kappa * w)) ** 2 - T_fric * math.tanh(w / omega_fric)

    def first_torque(h: float) -> float:  # T_1 of (C3)
        if model == 2:  # the engine is stepped first, on the torque at standstill
            return kappa * (E / R_s) ** 2
        # The starter first, at ω = 0: I rises with L_em/R_s to I_1.  The engine takes the
        # step mean, κ₁·I_1²/2, and the next step starts from I_1, which decays only within
        # it: in all about one step at κ₁·I_1².
        return kappa * (E / R_s * (1.0 - math.exp(-h * R_s / m.ps.L_em))) ** 2

    omega_c = _crossing(lambda w: torque(w) - load(w))
    R_c = R_s + kappa * omega_c
    k = 2.0 * kappa**2 * (E / R_c) ** 2 / R_c
    T_1 = first_torque(step)
    # The engine integrates its own load: it cannot pass the speed at which the load takes T_1.
    omega_1 = min(step * T_1 / m.J, _crossing(lambda w: T_1 - load(w)))
    crawl = omega_c * RPM_PER_RAD_S < SLOWEST_CRANK_RPM
    limit = MAX_CRAWL_OVERSHOOT if crawl else MAX_OVERSHOOT
    # The step advised: h·T_1(h)/J = limit·ω_c (the load's cap ignored: on the safe side) ...
    h_lo, h_hi = 0.0, 1.0
    for _ in range(60):
        h = 0.5 * (h_lo + h_hi)
        h_lo, h_hi = (h, h_hi) if h * first_torque(h) / m.J <= limit * omega_c else (h_lo, h)
    good = h_lo
    if model == 2:  # ... and ε_s = GOOD_SUSTAINED (ε_s is proportional to h)
        good = min(good, GOOD_SUSTAINED * m.J / k)
    return Coupling(
        omega_c, k, step * k / m.J, omega_1, omega_1 / omega_c, limit, _round_down(good)
    )


def _crossing(f, lo: float = 1e-4, hi: float = 3000.0) -> float:
    """The speed in [lo, hi] rad/s at which the decreasing ``f`` changes sign (bisection in
    log ω to 1e-6 relative); ``hi`` if it never does, ``lo`` if it is negative throughout."""
    if f(hi) > 0.0:
        return hi
    if f(lo) <= 0.0:
        return lo
    while hi / lo > 1.0 + 1e-6:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if f(mid) > 0.0 else (lo, mid)
    return math.sqrt(lo * hi)


def coupling_reasons(model: int, c: Coupling, step: float) -> tuple[list[str], list[str]]:
    """(refusals, warnings) of the coupling ``c`` at ``step`` (docs/step-check.md)."""
    refusals: list[str] = []
    warnings: list[str] = []
    rpm_c = c.crank_speed_rad_s * RPM_PER_RAD_S
    advice = f"use --step <= {c.good_step_s:g} s"
    if model == 2 and c.sustained > MAX_SUSTAINED:
        refusals.append(
            f"--step {step:g} s: sustained mechanical coupling h·k/J = {c.sustained:.3g} > "
            f"{MAX_SUSTAINED:g} at the quasi-steady crank of {rpm_c:.3g} rpm (k = {c.gain:.3g} "
            f"N.m.s/rad): the coupling is unstable; {advice}"
        )
    if c.overshoot > c.overshoot_limit:
        what = "crawl" if c.overshoot_limit == MAX_CRAWL_OVERSHOOT else "crank"
        refusals.append(
            f"--step {step:g} s: the first step, taken on the starter torque at standstill, "
            f"throws the engine to {c.first_step_rad_s * RPM_PER_RAD_S:.3g} rpm, "
            f"{c.overshoot:.3g} times its quasi-steady {what} of {rpm_c:.3g} rpm (more than "
            f"{c.overshoot_limit:g}: the run does not recover from it); {advice}"
        )
    if model == 2 and GOOD_SUSTAINED < c.sustained <= MAX_SUSTAINED:
        warnings.append(
            f"stiff mechanical coupling h·k/J = {c.sustained:.3g} (> {GOOD_SUSTAINED:g}) at "
            f"{rpm_c:.3g} rpm: the speed ripple can be off by a quarter; {advice}"
        )
    return refusals, warnings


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
    """Refuse, before any work (StepError), a step too large even for the slowest crank
    (fewer than 2 steps per compression period at SLOWEST_CRANK_RPM is meaningless at any
    speed a cranking reaches; `check_step` judges the actual speed afterwards), and a step at
    which the coupling (`coupling_before`) is unstable or the first step overshoots."""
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
    try:
        coupling = coupling_before(model, parameters, step)
    except ValueError:  # parameters the FMUs refuse: they say why, in their own words
        return
    refusals, _ = coupling_reasons(model, coupling, step)
    if refusals:
        raise StepError(refusals[0])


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
