"""Lead-acid starter battery: Jackey / MathWorks equivalent circuit (MODEL.md §1, thesis §3.1).

The truck string is 2 x 12 V in series (n_s = 12 cells); all parameters are *string* values
(MODEL.md §1.4-1.5).  Sign convention: ``I >= 0`` is the discharge current, which is also the
starter current (MODEL.md §0; the thesis's eq. 3.3 uses the opposite sign, erratum 6.5).

States: extracted charge ``Q_e`` [A·s], averaged current ``I_avg`` [A] (the current the
capacity of (B6) sees), RC-branch voltage ``V_c`` [V] (only in the thesis form), electrolyte
temperature ``T_bat`` [K] and the RC-branch current ``I_1`` [A] (only in the charge form).

Additions beyond MODEL.md §1, numbered in docs/battery.md (all off by default, so that
the thesis structure is exact):

* (B12) a charge-transfer (Butler–Volmer) overpotential ``eta_ct = n_s·(2RT/F)·asinh(I/I_k)``,
  ``I_k = I_k0·(1 − A_k·(1 − SOC))``, subtracted from the terminal voltage when
  ``charge_transfer`` is set; (B12′) its exchange current also ∝ ``SOC^gamma_k`` (the acid
  concentration's power in the exchange-current density; ``gamma_k = 0``, default: (B12));
* (B4′) the averaging time constant ``tau_avg`` of ``I_avg`` separated from the RC branch's
  ``tau_1``: ``tau_avg = 0`` (default) is thesis eq. 3.4 (``I_avg`` lags with ``tau_1``), so a
  fitted fast RC branch can no longer shrink the capacity within a crank;
* (B1′) the EMF's temperature law weighted by ``w_E``: ``E_m = E_m0 − K_E·T_E·(1 − SOC)``,
  ``T_E = T_E_REF + w_E·(T − T_E_REF)``; ``w_E = 1`` (default) is (B1) itself, ``w_E = 0``
  a slope without temperature (PyBaMM's open-circuit voltage depends on the acid only);
* (B8′) a constant floor ``R_1f`` of the RC-branch resistance, ``R_1 = R_1f − R_10·ln(DOC)``,
  so that the branch's polarisation survives at full charge (``R_1f = 0``, default: (B8)).

Two forms of the R1||C1 branch are offered (MODEL.md §1.1):

* ``RC_CHARGE`` (MathWorks ``C1.ssc``, default): the capacitor charge ``q_1 = tau_1·I_1``
  obeys a first-order lag of I with tau_1, so ``V_c = R1(DOC)·I_1`` exactly; with the default
  ``tau_avg = 0`` the branch current ``I_1`` equals ``I_avg`` (MODEL.md §1.1);
* ``RC_THESIS``: ``dV_c/dt = (R1·I - V_c)/tau_1`` with C1 frozen over a time step.
"""

from __future__ import annotations

import math
from typing import Any

RC_CHARGE = 0
RC_THESIS = 1

DOC_MAX = 0.99999
"""Upper clamp of DOC inside the logarithm of (B8) (MathWorks ``R1.ssc``)."""
DOC_MIN = 1e-6
"""Below this DOC the battery counts as empty; (B8) is extrapolated linearly (``R1.ssc``)."""

GAS_CONSTANT = 8.314462618
"""R [J/(mol·K)] (CODATA 2018, exact in the 2019 SI to the digits given)."""
FARADAY = 96485.33212
"""F [C/mol] (CODATA 2018)."""

EMPTY = "battery empty"
"""How the Battery FMU's error message for an exhausted battery (DOC or SOC <= 0, or E_m <= 0)
begins: the battery stage recognises it (``estimation.residuals``)."""

T_E_REF = 298.15
"""[K] Reference temperature of (B1′): with ``w_E = 0`` the EMF slope is K_E·T_E_REF (25 °C,
the temperature of MODEL.md §1.5's K_E), independent of the battery's temperature."""

KT_POINTS = 6
"""Number of breakpoints of the K_t(T) table (MODEL.md §1.5)."""


# Lists, not generator expressions (here and in kt_table): a generator makes Cython add its
# coroutine machinery to the compiled twin.
_KT_NAMES = tuple([(f"T_Kt_{i}", f"K_t_{i}") for i in range(1, KT_POINTS + 1)])

KtTable = tuple[tuple[float, ...], tuple[float, ...]]
"""Breakpoints ``(T [K], K_t [-])`` of the K_t(T) table."""


def kt_table(p: Any) -> KtTable:
    """The K_t breakpoints ``(T [K], K_t [-])`` of ``p`` as two tuples."""
    return (
        tuple([getattr(p, t) for t, _ in _KT_NAMES]),
        tuple([getattr(p, k) for _, k in _KT_NAMES]),
    )


def interpolate_kt(T_bat: float, table: KtTable) -> float:
    """K_t at ``T_bat`` from a ``kt_table``: linear interpolation *and* extrapolation.

    MathWorks extrapolates linearly, so cold temperatures below the first breakpoint give
    K_t < 0, which the slave rejects (electrolyte frozen) rather than silently clamping.
    """
    xs, ys = table
    if T_bat <= xs[0]:
        j = 0
    elif T_bat >= xs[-1]:
        j = KT_POINTS - 2
    else:
        j = 0
        while T_bat > xs[j + 1]:
            j += 1
    x_a, x_b, y_a, y_b = xs[j], xs[j + 1], ys[j], ys[j + 1]  # C doubles where compiled
    return y_a + (y_b - y_a) * (T_bat - x_a) / (x_b - x_a)


def K_t(T_bat: float, p: Any) -> float:
    """Relative capacity K_t(T) of (B2) from ``p.T_Kt_1..6`` [K] (ascending), ``p.K_t_1..6``.

    A parameter object may carry ``Kt_table = kt_table(p)``, computed when its parameters
    change: reading twelve attributes by name on every call was 40 % of the battery's
    right-hand side.
    """
    return interpolate_kt(T_bat, getattr(p, "Kt_table", None) or kt_table(p))


def capacity(I: float, T_bat: float, p: Any) -> float:
    """Battery capacity C(I, T) [A·s], (B2) = thesis eq. 3.2.

    Only a discharge current reduces the capacity (Peukert-like term); for ``I <= 0`` the
    full capacity ``K_c·C_0·K_t`` applies (MathWorks convention).
    """
    K_c, C_0, I_star, delta = p.K_c, p.C_0, p.I_star, p.delta  # C doubles where compiled
    full = K_c * C_0 * K_t(T_bat, p)
    if I <= 0.0:
        return full
    return full / (1.0 + (K_c - 1.0) * (I / I_star) ** delta)


def initial_charge(p: Any) -> float:
    """Extracted charge at t = 0 from ``SOC_0`` (MODEL.md §3.8): (1 - SOC_0)·K_c·C_0·K_t(T_amb)."""
    return (1.0 - p.SOC_0) * p.K_c * p.C_0 * K_t(p.T_amb, p)


def state_of_charge(Q_e: float, T_bat: float, p: Any) -> float:
    """SOC = 1 - Q_e / C(0, T), (B5) = thesis eq. 3.5."""
    return 1.0 - Q_e / capacity(0.0, T_bat, p)


def depth_of_charge(Q_e: float, I_avg: float, T_bat: float, p: Any) -> float:
    """DOC = 1 - Q_e / C(I_avg, T), (B6) = thesis eq. 3.6 (always <= SOC on discharge)."""
    return 1.0 - Q_e / capacity(I_avg, T_bat, p)


def emf_temperature(T_bat: float, p: Any) -> float:
    """T_E [K] of (B1′): ``T_E_REF + w_E·(T_bat − T_E_REF)``, and ``T_bat`` itself for
    ``w_E = 1`` (not the formula, whose rounding would change the thesis structure's bits)."""
    if p.w_E == 1.0:
        return T_bat
    return T_E_REF + p.w_E * (T_bat - T_E_REF)


def emf(SOC: float, T_bat: float, p: Any) -> float:
    """E_m = E_m0 - K_E·T_E·(1 - SOC) [V], (B1′); with the default ``w_E = 1``, T_E = T in
    kelvin and this is (B1) = thesis eq. 3.1 (erratum 6.6) with its own operations."""
    return p.E_m0 - p.K_E * emf_temperature(T_bat, p) * (1.0 - SOC)


def R_0(SOC: float, p: Any) -> float:
    """Terminal resistance R_0 = R_00·[1 + A_0·(1 - SOC)], (B7) = thesis eq. 3.7."""
    return p.R_00 * (1.0 + p.A_0 * (1.0 - SOC))


def R_1(DOC: float, p: Any) -> float:
    """RC-branch resistance R_1 = R_1f - R_10·ln(DOC), (B8′); with the default ``R_1f = 0``
    this is (B8) = thesis eq. 3.8 (natural log, erratum 6.7) with its own operations.

    Clamped as MathWorks ``R1.ssc`` does: DOC above 0.99999 uses 0.99999 (R_1 stays > 0 for a
    full battery) and below DOC_MIN the logarithm is continued by its tangent, so the value is
    finite while the slave reports the empty battery.  (B8) alone leaves a full battery
    almost no branch (-R_10·ln 0.99999 = 1e-5·R_10): ``R_1f`` is the polarisation a real
    cell shows at full charge too.
    """
    if DOC > DOC_MAX:
        DOC = DOC_MAX
    if DOC > DOC_MIN:
        r = -p.R_10 * math.log(DOC)
    else:
        r = -p.R_10 * (math.log(DOC_MIN) + (DOC - DOC_MIN) / DOC_MIN)
    if p.R_1f != 0.0:
        r += p.R_1f
    return r


def lag_time_constant(p: Any) -> float:
    """Time constant of I_avg [s], (B4′): ``tau_avg``, or ``tau_1`` when it is 0 (eq. 3.4)."""
    return p.tau_avg if p.tau_avg > 0.0 else p.tau_1


def exchange_current(SOC: float, p: Any) -> float:
    """I_k = I_k0·(1 − A_k·(1 − SOC))·SOC^gamma_k [A] of (B12′): the string's
    exchange-current scale.

    The power is the exchange-current density's dependence on the acid concentration, which
    falls in proportion to the charge drawn (docs/battery.md (B12′)).  With the default
    ``gamma_k = 0`` it is not computed: (B12)'s I_k with its own operations.  Below DOC_MIN
    (the battery counts as empty, the slave stops) the power takes DOC_MIN, so that a trial
    state of the integrator past empty still gives a finite I_k > 0.
    """
    I_k = p.I_k0 * (1.0 - p.A_k * (1.0 - SOC))
    if p.gamma_k != 0.0:
        I_k *= math.pow(SOC if SOC > DOC_MIN else DOC_MIN, p.gamma_k)
    return I_k


def overpotential(I: float, SOC: float, T_bat: float, p: Any) -> float:
    """Charge-transfer overpotential (B12) [V]: n_s·(2RT/F)·asinh(I/I_k), odd in I.

    Butler–Volmer with symmetric transfer (alpha = 1/2) per cell, I = 2·I_0·sinh(F·eta/(2RT)),
    solved for eta, with I_k = 2·I_0; n_s identical cells in series add their overpotentials.
    Discharge (I > 0) lowers the terminal voltage, charge raises it.
    """
    return tafel_slope(T_bat, p) * math.asinh(I / exchange_current(SOC, p))


def tafel_slope(T_bat: float, p: Any) -> float:
    """b = n_s·2RT/F [V] of (B12): 0.616 V for the 12-cell string at 25 °C."""
    return p.n_s * 2.0 * GAS_CONSTANT * T_bat / FARADAY


def overpotential_slope(I: float, SOC: float, T_bat: float, p: Any) -> float:
    """d eta_ct/dI [Ohm] of (B12), b/sqrt(I_k² + I²): its small-signal resistance."""
    I_k = exchange_current(SOC, p)
    return tafel_slope(T_bat, p) / math.sqrt(I_k * I_k + I * I)


class BatteryState:
    """Algebraic quantities of the battery at one instant (all derived from states and I)."""

    __slots__ = ("DOC", "E_m", "R_0", "R_1", "SOC", "U_b", "V_c", "eta_ct")

    def __init__(
        self,
        Q_e: float,
        I_avg: float,
        V_c_state: float,
        T_bat: float,
        I_1: float,
        I: float,
        p: Any,
    ) -> None:
        self.SOC = state_of_charge(Q_e, T_bat, p)
        self.DOC = depth_of_charge(Q_e, I_avg, T_bat, p)
        self.E_m = emf(self.SOC, T_bat, p)
        self.R_0 = R_0(self.SOC, p)
        self.R_1 = R_1(self.DOC, p)
        if int(p.rc_form) == RC_CHARGE:
            # MathWorks C1.ssc: q1/tau_1 = I_1 obeys a lag with tau_1, hence V_c = R_1·I_1
            # exactly (= R_1·I_avg when tau_avg is tau_1: I_1 and I_avg are then equal).
            self.V_c = self.R_1 * I_1
        else:
            self.V_c = V_c_state
        # (B10) = thesis Fig. 2.4: terminal voltage; (B12) only when switched on, so that the
        # thesis structure is computed with exactly its own operations.
        self.U_b = self.E_m - I * self.R_0 - self.V_c
        self.eta_ct = 0.0
        if p.charge_transfer:
            self.eta_ct = overpotential(I, self.SOC, T_bat, p)
            self.U_b -= self.eta_ct


def derivatives(
    Q_e: float, I_avg: float, V_c: float, T_bat: float, I_1: float, I: float, p: Any
) -> tuple[float, float, float, float, float]:
    """Time derivatives (dQ_e, dI_avg, dV_c, dT_bat, dI_1) for a held discharge current ``I``.

    (B3) dQ_e/dt = I (erratum 6.5); (B4′) first-order lag of I with ``lag_time_constant``
    (= eq. 3.4 with tau_1 by default); thesis-form RC branch dV_c/dt = (R_1·I - V_c)/tau_1
    (zero in the charge form, where V_c is algebraic); the charge form's branch current
    dI_1/dt = (I - I_1)/tau_1 (MathWorks C1.ssc, q_1 = tau_1·I_1); (B11) = eq. 3.10 thermal
    balance with P_s = R_0·I² (+ eta_ct·I, the heat of (B12), when it is on).
    """
    s = BatteryState(Q_e, I_avg, V_c, T_bat, I_1, I, p)
    dQ_e = I
    dI_avg = (I - I_avg) / lag_time_constant(p)
    dV_c = (s.R_1 * I - V_c) / p.tau_1 if int(p.rc_form) == RC_THESIS else 0.0
    dI_1 = (I - I_1) / p.tau_1
    P_s = s.R_0 * I * I
    if p.charge_transfer:
        P_s += s.eta_ct * I
    dT_bat = (P_s - (T_bat - p.T_amb) / p.R_theta) / p.C_theta
    return dQ_e, dI_avg, dV_c, dT_bat, dI_1
