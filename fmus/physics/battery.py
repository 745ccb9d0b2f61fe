"""Lead-acid starter battery: Jackey / MathWorks equivalent circuit (MODEL.md §1, thesis §3.1).

The truck string is 2 x 12 V in series (n_s = 12 cells); all parameters are *string* values
(MODEL.md §1.4-1.5).  Sign convention: ``I >= 0`` is the discharge current, which is also the
starter current (MODEL.md §0; the thesis's eq. 3.3 uses the opposite sign, erratum 6.5).

States: extracted charge ``Q_e`` [A·s], averaged current ``I_avg`` [A], RC-branch voltage
``V_c`` [V] (only in the thesis form) and electrolyte temperature ``T_bat`` [K].

Two forms of the R1||C1 branch are offered (MODEL.md §1.1):

* ``RC_CHARGE`` (MathWorks ``C1.ssc``, default): the capacitor charge obeys the same lag as
  ``I_avg``, so ``V_c = R1(DOC)·I_avg`` exactly and no extra state is needed;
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

KT_POINTS = 6
"""Number of breakpoints of the K_t(T) table (MODEL.md §1.5)."""


_KT_NAMES = tuple((f"T_Kt_{i}", f"K_t_{i}") for i in range(1, KT_POINTS + 1))

KtTable = tuple[tuple[float, ...], tuple[float, ...]]
"""Breakpoints ``(T [K], K_t [-])`` of the K_t(T) table."""


def kt_table(p: Any) -> KtTable:
    """The K_t breakpoints ``(T [K], K_t [-])`` of ``p`` as two tuples."""
    return (
        tuple(getattr(p, t) for t, _ in _KT_NAMES),
        tuple(getattr(p, k) for _, k in _KT_NAMES),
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


def emf(SOC: float, T_bat: float, p: Any) -> float:
    """E_m = E_m0 - K_E·T·(1 - SOC) with T in kelvin, (B1) = thesis eq. 3.1 (erratum 6.6)."""
    return p.E_m0 - p.K_E * T_bat * (1.0 - SOC)


def R_0(SOC: float, p: Any) -> float:
    """Terminal resistance R_0 = R_00·[1 + A_0·(1 - SOC)], (B7) = thesis eq. 3.7."""
    return p.R_00 * (1.0 + p.A_0 * (1.0 - SOC))


def R_1(DOC: float, p: Any) -> float:
    """RC-branch resistance R_1 = -R_10·ln(DOC), (B8) = thesis eq. 3.8 (natural log, erratum 6.7).

    Clamped as MathWorks ``R1.ssc`` does: DOC above 0.99999 uses 0.99999 (R_1 stays > 0 for a
    full battery) and below DOC_MIN the logarithm is continued by its tangent, so the value is
    finite while the slave reports the empty battery.
    """
    if DOC > DOC_MAX:
        DOC = DOC_MAX
    if DOC > DOC_MIN:
        return -p.R_10 * math.log(DOC)
    return -p.R_10 * (math.log(DOC_MIN) + (DOC - DOC_MIN) / DOC_MIN)


class BatteryState:
    """Algebraic quantities of the battery at one instant (all derived from states and I)."""

    __slots__ = ("DOC", "E_m", "R_0", "R_1", "SOC", "U_b", "V_c")

    def __init__(
        self, Q_e: float, I_avg: float, V_c_state: float, T_bat: float, I: float, p: Any
    ) -> None:
        self.SOC = state_of_charge(Q_e, T_bat, p)
        self.DOC = depth_of_charge(Q_e, I_avg, T_bat, p)
        self.E_m = emf(self.SOC, T_bat, p)
        self.R_0 = R_0(self.SOC, p)
        self.R_1 = R_1(self.DOC, p)
        if int(p.rc_form) == RC_CHARGE:
            # MathWorks C1.ssc: q1 obeys the I_avg lag, hence V_c = R_1·I_avg exactly.
            self.V_c = self.R_1 * I_avg
        else:
            self.V_c = V_c_state
        # (B10) = thesis Fig. 2.4: terminal voltage.
        self.U_b = self.E_m - I * self.R_0 - self.V_c


def derivatives(
    Q_e: float, I_avg: float, V_c: float, T_bat: float, I: float, p: Any
) -> tuple[float, float, float, float]:
    """Time derivatives (dQ_e, dI_avg, dV_c, dT_bat) for a held discharge current ``I``.

    (B3) dQ_e/dt = I (erratum 6.5); (B4) = eq. 3.4 first-order lag of I with tau_1;
    thesis-form RC branch dV_c/dt = (R_1·I - V_c)/tau_1 (zero in the charge form, where V_c is
    algebraic); (B11) = eq. 3.10 thermal balance with P_s = R_0·I².
    """
    s = BatteryState(Q_e, I_avg, V_c, T_bat, I, p)
    dQ_e = I
    dI_avg = (I - I_avg) / p.tau_1
    dV_c = (s.R_1 * I - V_c) / p.tau_1 if int(p.rc_form) == RC_THESIS else 0.0
    P_s = s.R_0 * I * I
    dT_bat = (P_s - (T_bat - p.T_amb) / p.R_theta) / p.C_theta
    return dQ_e, dI_avg, dV_c, dT_bat
