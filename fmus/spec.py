"""One table per FMU: every variable with causality, unit, physical range and description.

This table is the single source for (a) the variables the pythonfmu slaves register, (b) the
units, min/max, ``dependencies`` and ``InitialUnknowns`` written into each modelDescription.xml,
(c) the range checks that turn a bad parameter into fmi2Error, and (d) the validation of
parameter files.  Default *values* are not here: they live in ``parameters/physical_defaults.json``
so that there is exactly one parameter-file format (MODEL.md §A).

Units use FMI's ASCII spelling; SI throughout (rad/s, K, A, V, N.m, A.s).  Fit parameters of
thesis Tables 4.2/4.3 are ``tunable``; structural constants and initial conditions are
``fixed`` (changing them mid-run would be meaningless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Var:
    """One FMU variable.

    ``kind`` is the FMI causality (parameter, input, output, local).  ``lo``/``hi`` are the
    physical bounds written as min/max; ``lo_open`` makes the lower bound strict (a resistance
    must be > 0, not >= 0).  ``depends_on`` lists the inputs an output depends on *directly*
    (feedthrough), which is what a master needs to find algebraic loops.
    """

    name: str
    kind: str
    unit: str
    description: str
    tunable: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    type: str = "Real"
    depends_on: tuple[str, ...] = ()
    start: float = 0.0
    is_state: bool = False

    def check(self, value: float) -> str | None:
        """Return why ``value`` is not acceptable for this variable, or None if it is."""
        if isinstance(value, bool) or self.type == "Boolean":
            return None
        if not math.isfinite(value):
            return "must be a finite number"
        if self.type == "Integer" and value != int(value):
            return "must be an integer"
        if self.lo is not None:
            if self.lo_open and value <= self.lo:
                return f"must be > {self.lo:g}"
            if not self.lo_open and value < self.lo:
                return f"must be >= {self.lo:g}"
        if self.hi is not None and value > self.hi:
            return f"must be <= {self.hi:g}"
        return None


@dataclass(frozen=True)
class FmuSpec:
    """The variables and documentation of one FMU (MODEL.md §A)."""

    name: str
    description: str
    variables: tuple[Var, ...]
    step_size: float = 1e-3
    stop_time: float = 3.0
    by_name: dict[str, Var] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_name", {v.name: v for v in self.variables})

    def of_kind(self, kind: str) -> tuple[Var, ...]:
        return tuple(v for v in self.variables if v.kind == kind)


def _par(name, unit, desc, lo=None, hi=None, lo_open=False, tunable=False, type="Real"):
    return Var(name, "parameter", unit, desc, tunable, lo, hi, lo_open, type)


def _fit(name, unit, desc, lo=None, hi=None, lo_open=False):
    return _par(name, unit, desc, lo, hi, lo_open, tunable=True)


def _in(name, unit, desc, lo=None, hi=None):
    return Var(name, "input", unit, desc, lo=lo, hi=hi)


def _out(name, unit, desc, depends_on=(), lo=None, hi=None, state=False):
    return Var(name, "output", unit, desc, lo=lo, hi=hi, depends_on=depends_on, is_state=state)


def _loc(name, unit, desc, lo=None, hi=None, state=False):
    return Var(name, "local", unit, desc, lo=lo, hi=hi, is_state=state)


_NUMERICS = (
    _par("rtol", "1", "Relative tolerance of the embedded RK5(4) substeps in doStep", 0, 0.1, True),
    _par("h_max", "s", "Largest substep of the internal integrator", 0, 10, True),
    _loc("h_sub", "s", "Next internal substep (integrator state; kept so restores are exact)"),
    Var(
        "n_sub",
        "local",
        "1",
        "Internal substeps taken (incl. rejected) in the last doStep",
        type="Integer",
    ),
)

_T_AMB = "Ambient temperature; also the initial electrolyte/oil temperature (thesis §3.4)"

BATTERY = FmuSpec(
    "Battery",
    "Lead-acid 24 V starter battery string (2 x 12 V), Jackey/MathWorks circuit with R_0, "
    "R_1||C_1 and a thermal node; thesis §3.1, MODEL.md §1.",
    (
        _in("I", "A", "Current drawn from the battery, discharge positive", -1e5, 1e5),
        _out("U_b", "V", "Terminal voltage U_b = E_m - I·R_0 - V_c (B10)", depends_on=("I",)),
        _out("SOC", "1", "State of charge 1 - Q_e/C(0,T) (B5 = eq. 3.5)", hi=1.0),
        _out("DOC", "1", "Depth of charge 1 - Q_e/C(I_avg,T) (B6 = eq. 3.6)", hi=1.0),
        _out("T_bat", "K", "Electrolyte temperature (B11 = eq. 3.10)", lo=0.0, state=True),
        _loc("Q_e", "A.s", "Extracted charge (B3, eq. 3.3 with discharge-positive I)", state=True),
        _loc("I_avg", "A", "Averaged current, first-order lag of I (B4 = eq. 3.4)", state=True),
        _loc("V_c", "V", "Voltage over the R_1||C_1 branch (state in the thesis form)", state=True),
        _loc(
            "I_1",
            "A",
            "Current q_1/tau_1 of the R_1||C_1 branch, lag of I with tau_1 (charge form)",
            state=True,
        ),
        _loc("eta_ct", "V", "Charge-transfer overpotential (B12, docs/battery.md); 0 when off"),
        _loc("E_m", "V", "Electromotive force E_m (B1 = eq. 3.1; B1' with w_E)"),
        _loc("R_0", "Ohm", "Terminal resistance R_0 (B7 = eq. 3.7)"),
        _loc("R_1", "Ohm", "RC-branch resistance R_1 (B8 = eq. 3.8; B8' with R_1f)"),
        _fit("K_E", "V/K", "EMF temperature/charge coefficient (Table 4.2 K_e)", 0, 1),
        _fit(
            "w_E",
            "1",
            "Weight of the temperature in the EMF slope K_E·T_E, T_E = 298.15 K + "
            "w_E·(T - 298.15 K) (B1', docs/battery.md); 1 = thesis eq. 3.1, 0 = no temperature",
            0,
            1,
        ),
        _fit(
            "A_0", "1", "Charge dependence of R_0 (Table 4.2 Ao); > -1 keeps R_0 > 0", -1, 100, True
        ),
        _fit(
            "tau_1",
            "s",
            "Time constant of C_1 = tau_1/R_1 (Table 4.2); also of I_avg when tau_avg = 0",
            0,
            1e5,
            True,
        ),
        _fit(
            "tau_avg",
            "s",
            "Time constant of I_avg, the current the capacity C(I_avg) of DOC sees (B4', "
            "docs/battery.md); 0 = tau_1 as in thesis eq. 3.4",
            0,
            1e5,
        ),
        _fit("R_10", "Ohm", "RC-branch resistance constant (Table 4.2 R_10)", 0, 100, True),
        _fit(
            "R_1f",
            "Ohm",
            "Floor of the RC-branch resistance R_1 = R_1f - R_10·ln(DOC) (B8', "
            "docs/battery.md): the polarisation at full charge; 0 = thesis eq. 3.8",
            0,
            100,
        ),
        _fit("R_00", "Ohm", "Terminal resistance at full charge (Table 4.2 R_00)", 0, 100, True),
        _par("E_m0", "V", "Open-circuit EMF of the full string, E_m0 (B1)", 0, 100, True),
        _par(
            "charge_transfer",
            "1",
            "Charge-transfer overpotential (B12, docs/battery.md) on; off = thesis structure",
            type="Boolean",
        ),
        _fit(
            "I_k0",
            "A",
            "Exchange-current scale of (B12) at full charge: eta_ct = b·asinh(I/I_k)",
            0,
            1e6,
            True,
        ),
        _fit(
            "A_k",
            "1",
            "Charge dependence of I_k = I_k0·(1 - A_k·(1 - SOC)) in (B12); < 1 keeps I_k > 0",
            -100,
            1,
        ),
        _fit(
            "gamma_k",
            "1",
            "Acid-concentration exponent of the exchange current I_k = I_k0·(1 - A_k·(1 - "
            "SOC))·SOC^gamma_k (B12', docs/battery.md); 0 = (B12)",
            0,
            10,
        ),
        _par(
            "n_s",
            "1",
            "Cells in series (12 for 2 x 12 V): Tafel slope b = n_s·2RT/F of (B12)",
            1,
            1000,
            type="Integer",
        ),
        _par("K_c", "1", "Capacity coefficient K_c of (B2)", 1, 10),
        _par("C_0", "A.s", "No-load capacity constant C_0* of (B2)", 0, 1e9, True),
        _par("I_star", "A", "Nominal current I* of (B2)", 0, 1e5, True),
        _par("delta", "1", "Capacity exponent delta of (B2)", 0, 10, True),
        *(
            _par(
                f"T_Kt_{i}",
                "K",
                f"Temperature breakpoint {i} of the K_t table (ascending)",
                150,
                450,
            )
            for i in range(1, 7)
        ),
        *(
            _par(f"K_t_{i}", "1", f"Relative capacity K_t at breakpoint {i}", 0, 10)
            for i in range(1, 7)
        ),
        _par("C_theta", "J/K", "Thermal capacity of the battery (B11)", 0, 1e9, True),
        _par("R_theta", "K/W", "Thermal resistance to ambient (B11)", 0, 1e6, True),
        _par("SOC_0", "1", "State of charge at t = 0", 0, 1, True),
        _par("T_amb", "K", _T_AMB, 200, 400),
        _par(
            "rc_form",
            "1",
            "RC branch: 0 = MathWorks charge form, 1 = thesis V_c-state form",
            0,
            1,
            type="Integer",
        ),
        *_NUMERICS,
    ),
    step_size=1e-3,
)

STARTER_MOTOR1 = FmuSpec(
    "StarterMotor1",
    "Series-wound DC starter of Model 1: armature inductance as state, gear folded into a "
    "crank-referred kappa_em, T_em = kappa_em·I² at the crankshaft; thesis §3.2-3.2.1.",
    (
        _in("U_b", "V", "Voltage applied to the starter circuit (battery terminal)", -1e3, 1e3),
        _in("omega", "rad/s", "Engine crankshaft speed (= starter speed in Model 1)", -1e4, 1e4),
        _out("I", "A", "Starter current, a state of (S3) = eq. 3.16 with d/dt", state=True),
        _out("T_em", "N.m", "Torque delivered to the crankshaft, kappa_em·I² (S2 = eq. 3.15)"),
        _fit(
            "kappa_em", "H", "Crank-referred series-motor constant K·K_F (Table 4.4)", 0, 10, True
        ),
        _fit("R_em", "Ohm", "Starter circuit resistance (Table 4.4)", 0, 10, True),
        _fit(
            "L_em", "H", "Starter circuit inductance; > 0 (Table 4.4's 0 is singular)", 0, 1, True
        ),
        _par("I_0", "A", "Starter current at t = 0", -1e5, 1e5),
        *_NUMERICS,
    ),
)

STARTER_MOTOR2 = FmuSpec(
    "StarterMotor2",
    "Series-wound DC starter of Model 2: algebraic current I = U_b/(R_em + kappa_em·K_g·omega), "
    "pinion/ring gear K_g and motor friction inside, T_em at the crankshaft; thesis §3.2.1.",
    (
        _in("U_b", "V", "Voltage applied to the starter circuit (battery terminal)", -1e3, 1e3),
        _in("omega", "rad/s", "Engine crankshaft speed; the motor turns at K_g·omega", -1e4, 1e4),
        _out("I", "A", "Starter current (algebraic, L_em -> 0)", depends_on=("U_b", "omega")),
        _out(
            "T_em",
            "N.m",
            "Crank torque K_g·(kappa_em·I² - T_fric_em·sgn omega) (eqs. 3.18-3.20)",
            depends_on=("U_b", "omega"),
        ),
        _fit(
            "kappa_em", "H", "Motor-referred series-motor constant K·K_F (Table 4.4)", 0, 10, True
        ),
        _fit("R_em", "Ohm", "Starter circuit resistance (Table 4.4)", 0, 10, True),
        _fit("T_fric_em", "N.m", "Coulomb friction of the motor, motor shaft (Table 4.4)", 0, 1e3),
        _par("K_g", "1", "Ring gear / pinion ratio K_g = 158/12 (eqs. 3.18-3.19)", 0, 100, True),
        _par("omega_s", "rad/s", "Speed scale of the tanh friction regularisation", 0, 100, True),
    ),
)


def _engine(model: int) -> FmuSpec:
    J_name = "J_e" if model == 1 else "J"
    J_desc = (
        "Inertia of crank train incl. the starter armature, J_e (eq. 3.40, Table 4.4)"
        if model == 1
        else "Aggregated inertia J = J_e + K_g²·J_em (eq. 3.21, Table 4.4)"
    )
    n_fric = 7 if model == 1 else 5
    fric_units = ("N", "m2", "m", "N.m", "m3", "N", "N.m/Pa0.5")
    fric_desc = (
        "ring radial load (3.28)",
        "gas-loaded ring area (3.28)",
        "skirt area over film thickness (3.32)",
        "constant bearing torque (3.33)",
        "Petroff bearing constant (3.33)",
        "valve-train load (3.37)",
        "auxiliaries (3.38)",
    )
    variables = [
        _in("T_em", "N.m", "Starter torque delivered to the crankshaft", -1e5, 1e5),
        _out("omega", "rad/s", "Crankshaft speed, a state", state=True),
        _out(
            "theta",
            "rad",
            "Accumulated crank angle; 0 = gas-exchange TDC of cylinder 1",
            state=True,
        ),
        _out("rpm", "rpm", "Crankshaft speed in revolutions per minute (data edge)"),
        _out("T_p", "N.m", "Gas (compression) torque on the crank (eq. 3.26)"),
        _out("T_f", "N.m", "Friction torque opposing the motion, T_f·tanh(omega/omega_s)"),
        _loc("mu", "Pa.s", "Oil viscosity at T_oil = T_amb (eq. 3.39)"),
        _fit(J_name, "kg.m2", J_desc, 0, 1e3, True),
        _fit("C_r", "1", "Scaling of the reciprocating inertia (eq. 3.27, Table 4.4)", -10, 10),
        _fit("K_1", "m", "Effective ring face width in L_r (eq. 3.30)", 0, 10, True),
        _fit("K_2", "Pa", "Ring elastic pressure in L_r (eq. 3.30)", 0, 1e9, True),
        *(
            _fit(
                f"C_{i}",
                fric_units[i - 1],
                f"Friction constant C_{i},fric: {fric_desc[i - 1]}",
                0,
                1e7,
            )
            for i in range(1, n_fric + 1)
        ),
        _par("c_1", "1", "Boundary ring friction coefficient at TDC (eq. 3.31)", 0, 1),
        _par("c_2", "1", "Mixed-lubrication bearing constant (eq. 3.34)", 0, 1),
        _par("B", "m", "Cylinder bore", 0, 1, True),
        _par("S", "m", "Stroke (crank radius a = S/2)", 0, 1, True),
        _par("l", "m", "Connecting-rod length (eq. 3.25); must exceed S/2", 0, 5, True),
        _par("r_c", "1", "Compression ratio", 1, 100, True),
        _par("n_cyl", "1", "Number of cylinders, evenly phased over 4π", 1, 16, type="Integer"),
        _par("M_r", "kg", "Reciprocating mass per cylinder (eq. 3.27)", 0, 1e3),
        _par("r_b", "m", "Bearing radius (eq. 3.35)", 0, 1, True),
        _par("p_amb", "Pa", "Ambient pressure (eq. 3.24)", 0, 1e7, True),
        _par("k_c", "1", "Polytropic exponent of compression (eqs. 3.22-3.23)", 1, 2, True),
        _par("theta_ivc", "rad", "Inlet valve closing in the 4π cycle (35° ABDC)", 0, 4 * math.pi),
        _par("theta_evo", "rad", "Exhaust valve opening in the 4π cycle", 0, 4 * math.pi),
        _par("omega_s", "rad/s", "Speed scale of the tanh friction regularisation", 0, 100, True),
        _par(
            "omega_floor", "rad/s", "Speed floor inside z and eta_bm (eqs. 3.29, 3.34)", 0, 10, True
        ),
        _par("T_amb", "K", _T_AMB, 200, 400),
        _par("thesis_literal", "1", "Use eq. 3.42/3.44 as printed instead of (E1)", type="Boolean"),
        _par("theta_0", "rad", "Crank angle at t = 0", -1e3, 1e3),
        _par("omega_0", "rad/s", "Crank speed at t = 0", -1e4, 1e4),
        _par(
            "dtheta_max", "rad", "Largest crank-angle advance of one internal substep", 0, 1, True
        ),
        *_NUMERICS,
    ]
    if model == 1:
        variables.append(
            _par("c_3", "s/rad", "Speed coefficient of valve friction (eq. 3.37)", 0, 1)
        )
    label = "3.40-3.42 with friction set 3.41" if model == 1 else "3.44 with friction set 3.43"
    return FmuSpec(
        f"Engine{model}",
        f"Five-cylinder diesel during cranking, Model {model}: gas torque, reciprocating inertia "
        f"and Taraza/Rezeka-Henein friction; thesis eqs. {label}, MODEL.md §3.",
        tuple(variables),
    )


ENGINE1 = _engine(1)
ENGINE2 = _engine(2)

SPECS: dict[str, FmuSpec] = {
    s.name: s for s in (BATTERY, STARTER_MOTOR1, STARTER_MOTOR2, ENGINE1, ENGINE2)
}
"""All FMUs of the package by name (= modelIdentifier = key in parameter files)."""
