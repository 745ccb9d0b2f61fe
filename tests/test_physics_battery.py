"""Battery physics (MODEL.md §1, equations (B1)-(B11)) against hand-computed numbers.

The §1.5 string defaults are typed in below (K_c = 1.2, C_0* = 6.03e5 A·s, I* = 67.5 A,
δ = 0.73, E_m0 = 25.6 V, K_E = 7.2 mV/K, R_00 = 6 mΩ, A_0 = 0.5, R_10 = 10 mΩ, τ_1 = 25 s,
K_t table [-40, -20, -10, 0, 25, 40] °C -> [0, 0.74, 0.88, 1, 1.18, 1.24]).
"""

from __future__ import annotations

import math
import random
from types import SimpleNamespace

import pytest

from fmus.consistency import battery_problems
from fmus.parameters import ParameterSet
from fmus.physics import battery
from fmus.slaves.fmi2 import SLAVES

K_C, C_0, I_STAR, DELTA = 1.2, 603000.0, 67.5, 0.73
E_M0, K_E, R_00, A_0, R_10, TAU_1 = 25.6, 0.0072, 0.006, 0.5, 0.01, 25.0
C_THETA, R_THETA = 1.0e5, 0.1
FULL_25 = K_C * C_0 * 1.18  # C(0, 25 °C) = 853848 A·s


def K(t_celsius: float) -> float:
    return t_celsius + 273.15


@pytest.fixture
def p(defaults: ParameterSet) -> SimpleNamespace:
    return SimpleNamespace(**defaults["Battery"])


def battery_slave(name: str = "b", **params) -> object:
    s = SLAVES["Battery"](instance_name=name)
    for k, v in params.items():
        setattr(s, k, v)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert not s.log_queue, [m.msg for m in s.log_queue]
    return s


def run(s, I: float, duration: float, h: float) -> None:
    s.I = I
    for i in range(round(duration / h)):
        assert s.do_step(i * h, h), [m.msg for m in s.log_queue]


def test_defaults_are_the_numbers_typed_in_here(p: SimpleNamespace) -> None:
    assert (p.K_c, p.C_0, p.I_star, p.delta) == (K_C, C_0, I_STAR, DELTA)
    assert (p.E_m0, p.K_E, p.R_00, p.A_0, p.R_10, p.tau_1) == (E_M0, K_E, R_00, A_0, R_10, TAU_1)
    assert (p.C_theta, p.R_theta) == (C_THETA, R_THETA)


# --------------------------------------------------------------------------------------
# (B2) capacity
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("t_c", "expected"),
    [
        (-40.0, 0.0),  # breakpoints
        (-10.0, 0.88),
        (0.0, 1.0),
        (25.0, 1.18),
        (40.0, 1.24),
        (-15.0, 0.81),  # midway -20..-10
        (-30.0, 0.37),  # midway -40..-20
        (20.0, 1.144),  # 1 + 0.18·20/25
        (30.0, 1.20),  # 1.18 + 0.06·5/15
        (50.0, 1.28),  # extrapolated: 1.24 + 0.004·10
        (-45.0, -0.185),  # extrapolated below freezing: 0.037·(-5)
    ],
)
def test_K_t_interpolation_and_extrapolation(p: SimpleNamespace, t_c: float, expected: float):
    assert battery.K_t(K(t_c), p) == pytest.approx(expected, abs=1e-12)


def test_capacity_at_zero_nominal_and_500A(p: SimpleNamespace) -> None:
    T = K(25.0)
    assert battery.capacity(0.0, T, p) == pytest.approx(853848.0, rel=1e-14)  # K_c·C_0·K_t
    assert battery.capacity(-100.0, T, p) == pytest.approx(853848.0, rel=1e-14)  # charge: full
    assert battery.capacity(I_STAR, T, p) == pytest.approx(C_0 * 1.18, rel=1e-14)  # 711540 A·s
    # 500 A: (500/67.5)^0.73 = 4.3137, denominator 1 + 0.2·4.3137 = 1.86275.
    expected = 853848.0 / (1.0 + 0.2 * (500.0 / 67.5) ** 0.73)
    assert expected == pytest.approx(458380.0, abs=1.0)
    assert battery.capacity(500.0, T, p) == pytest.approx(expected, rel=1e-14)


def test_capacity_C20_is_225Ah(p: SimpleNamespace) -> None:
    """MODEL.md §1.5: C0* was solved from C(I_20, 25 °C) = C_20 = 225 Ah, I_20 = C_20/20 h."""
    I_20 = 225.0 / 20.0
    assert battery.capacity(I_20, K(25.0), p) / 3600.0 == pytest.approx(225.0, rel=1e-4)
    c0_exact = 225.0 * 3600.0 * (1.0 + 0.2 * (I_20 / 67.5) ** 0.73) / (1.2 * 1.18)
    assert c0_exact == pytest.approx(p.C_0, rel=1e-4)  # 6.0297e5 vs 6.03e5
    assert p.I_star == pytest.approx(0.3 * 225.0)


# --------------------------------------------------------------------------------------
# (B1), (B5)-(B10) algebraic quantities
# --------------------------------------------------------------------------------------


def test_soc_and_doc(p: SimpleNamespace) -> None:
    T = K(25.0)
    assert battery.state_of_charge(1e5, T, p) == pytest.approx(1 - 1e5 / 853848.0, rel=1e-15)
    assert battery.depth_of_charge(1e5, I_STAR, T, p) == pytest.approx(
        1 - 1e5 / 711540.0, rel=1e-15
    )
    assert battery.depth_of_charge(1e5, 0.0, T, p) == battery.state_of_charge(1e5, T, p)
    # DOC <= SOC on discharge (the capacity shrinks with I_avg).
    assert battery.depth_of_charge(1e5, 300.0, T, p) < battery.state_of_charge(1e5, T, p)
    assert battery.state_of_charge(0.0, T, p) == 1.0


def test_initial_charge_from_soc0(p: SimpleNamespace) -> None:
    # SOC_0 = 0.9 at T_amb = 20 °C: (1 - 0.9)·1.2·603000·1.144 = 82779.84 A·s.
    assert battery.initial_charge(p) == pytest.approx(82779.84, rel=1e-13)
    s = battery_slave()
    assert (s.Q_e, s.I_avg, s.V_c, s.T_bat) == (pytest.approx(82779.84, rel=1e-13), 0, 0, K(20))
    soc = s.SOC
    assert soc == pytest.approx(0.9, rel=1e-14)


def test_emf_and_resistances(p: SimpleNamespace) -> None:
    # (B1) with T in kelvin: 25.6 - 0.0072·253.15·0.2 = 25.235464 V.
    assert battery.emf(0.8, K(-20.0), p) == pytest.approx(25.235464, rel=1e-14)
    assert battery.emf(1.0, K(-20.0), p) == E_M0
    # (B7): 0.006·(1 + 0.5·0.4) = 7.2 mΩ.
    assert battery.R_0(0.6, p) == pytest.approx(0.0072, rel=1e-14)
    assert battery.R_0(1.0, p) == R_00
    # (B8) natural log.
    assert battery.R_1(0.5, p) == pytest.approx(0.01 * math.log(2.0), rel=1e-14)


def test_R1_mathworks_doc_clamps(p: SimpleNamespace) -> None:
    r_full = 0.01 * -math.log(0.99999)  # 1.0000050e-7 Ω
    assert r_full == pytest.approx(1.000005e-7, rel=1e-6)
    for doc in (0.99999, 0.999995, 1.0, 1.2):  # DOC > 0.99999 uses 0.99999
        assert battery.R_1(doc, p) == pytest.approx(r_full, rel=1e-12)
    ln_min = math.log(1e-6)  # -13.8155
    assert battery.R_1(1e-6, p) == pytest.approx(-0.01 * ln_min, rel=1e-14)  # continuous at DOC_MIN
    # Below DOC_MIN the log is continued by its tangent (slope -R_10/DOC_MIN).
    assert battery.R_1(0.0, p) == pytest.approx(0.01 * (13.815510557964274 + 1.0), rel=1e-14)
    assert battery.R_1(-1e-6, p) == pytest.approx(0.01 * (13.815510557964274 + 2.0), rel=1e-14)
    assert math.isfinite(battery.R_1(-0.5, p))


def test_terminal_voltage_charge_form(p: SimpleNamespace) -> None:
    Q_e, I_avg, I, T = 1e5, 200.0, 400.0, K(25.0)
    s = battery.BatteryState(Q_e, I_avg, 123.0, T, I_avg, I, p)  # V_c state unused here
    soc = 1 - Q_e / 853848.0
    doc = 1 - Q_e / (853848.0 / (1 + 0.2 * (200.0 / 67.5) ** 0.73))
    e_m = 25.6 - 0.0072 * 298.15 * (1 - soc)
    r_0 = 0.006 * (1 + 0.5 * (1 - soc))
    v_c = -0.01 * math.log(doc) * I_avg  # V_c = R_1·I_1, I_1 = I_avg (MathWorks C1.ssc)
    got = (s.SOC, s.DOC, s.E_m, s.R_0)
    assert got == pytest.approx((soc, doc, e_m, r_0), rel=1e-15)
    assert s.V_c == pytest.approx(v_c, rel=1e-13)
    assert s.U_b == pytest.approx(e_m - I * r_0 - v_c, rel=1e-14)
    assert s.U_b == pytest.approx(22.438, abs=1e-3)  # 25.3486 - 2.5405 - 0.3700 V


def test_terminal_voltage_thesis_form(p: SimpleNamespace) -> None:
    p.rc_form = battery.RC_THESIS
    s = battery.BatteryState(1e5, 200.0, 0.5, K(25.0), 77.0, 400.0, p)  # I_1 unused
    assert s.V_c == 0.5
    assert s.U_b == pytest.approx(s.E_m - 400.0 * s.R_0 - 0.5, rel=1e-15)


# --------------------------------------------------------------------------------------
# (B3), (B4), (B11) derivatives
# --------------------------------------------------------------------------------------


def test_derivative_signs_and_values(p: SimpleNamespace) -> None:
    T = p.T_amb
    dQ, dI, dV, dT, dI1 = battery.derivatives(1e5, 100.0, 0.0, T, 100.0, 300.0, p)
    assert dQ == 300.0  # discharge increases the extracted charge
    assert dI == pytest.approx((300.0 - 100.0) / 25.0)
    assert dI1 == dI  # tau_avg = 0: I_avg and I_1 are one lag with tau_1 (B4')
    assert dV == 0.0  # charge form: V_c is algebraic
    assert dT > 0  # Joule heating at T_bat = T_amb
    dQ, dI, _, _, _ = battery.derivatives(1e5, 100.0, 0.0, T, 100.0, -50.0, p)
    assert dQ == -50.0 and dI < 0  # charging
    p.rc_form = battery.RC_THESIS
    _, _, dV, _, _ = battery.derivatives(1e5, 100.0, 0.01, T, 100.0, 300.0, p)
    r_1 = battery.R_1(battery.depth_of_charge(1e5, 100.0, T, p), p)
    assert dV == pytest.approx((r_1 * 300.0 - 0.01) / 25.0, rel=1e-14)


def test_thermal_balance(p: SimpleNamespace) -> None:
    T = p.T_amb + 2.0
    soc = 1 - 1e5 / (K_C * C_0 * battery.K_t(T, p))
    r_0 = 0.006 * (1 + 0.5 * (1 - soc))
    _, _, _, dT, _ = battery.derivatives(1e5, 0.0, 0.0, T, 0.0, 300.0, p)
    # C_θ dT/dt = R_0 I² - (T - T_amb)/R_θ = R_0·9e4 - 20 W.
    assert dT == pytest.approx((r_0 * 9e4 - 2.0 / R_THETA) / C_THETA, rel=1e-13)
    _, _, _, dT0, _ = battery.derivatives(1e5, 0.0, 0.0, T, 0.0, 0.0, p)
    assert dT0 == pytest.approx(-2.0 / R_THETA / C_THETA, rel=1e-13)  # cools towards ambient


def test_slave_heating_over_10s_at_500A() -> None:
    s = battery_slave()
    run(s, 500.0, 10.0, 0.5)
    # ΔT ≈ ∫R_0 I² dt / C_θ with R_0 = R_00(1 + A_0(1 - SOC(t))), SOC falling linearly by
    # I·t/C(0, 20 °C); the loss to ambient (< 8 J of 15.8 kJ) is below the tolerance.
    full_20 = K_C * C_0 * 1.144
    mean_1_minus_soc = 0.1 + 500.0 * 5.0 / full_20
    heat = R_00 * (1 + A_0 * mean_1_minus_soc) * 500.0**2 * 10.0
    assert s.T_bat - K(20.0) == pytest.approx(heat / C_THETA, rel=1e-3)  # ≈ 0.1577 K


# --------------------------------------------------------------------------------------
# the slave: charge conservation and the two RC forms
# --------------------------------------------------------------------------------------


def test_charge_conservation_constant_current() -> None:
    s = battery_slave()
    q0 = s.Q_e
    run(s, 400.0, 10.0, 0.1)
    assert s.Q_e - q0 == pytest.approx(400.0 * 10.0, rel=1e-9)


def test_rc_forms_agree_when_doc_is_constant() -> None:
    """DOC stays above the 0.99999 clamp (huge C_0, full battery), so R_1 is constant.

    Then d(R_1·I_avg)/dt = (R_1·I - R_1·I_avg)/τ_1 is the thesis form's ODE, and both give
    V_c = R_1·I·(1 - exp(-t/τ_1)).
    """
    common = {"C_0": 1e9, "SOC_0": 1.0, "R_10": 100.0, "rtol": 1e-10}
    forms = {}
    for rc in (battery.RC_CHARGE, battery.RC_THESIS):
        s = battery_slave(f"rc{rc}", rc_form=rc, **common)
        run(s, 200.0, 20.0, 0.5)
        assert s.DOC > 0.99999
        forms[rc] = (s.V_c, s.U_b)
    expected = 100.0 * -math.log(0.99999) * 200.0 * (1 - math.exp(-20.0 / 25.0))  # 0.110135 V
    assert forms[battery.RC_CHARGE][0] == pytest.approx(expected, rel=1e-9)
    assert forms[battery.RC_THESIS][0] == pytest.approx(expected, rel=1e-9)
    assert forms[battery.RC_THESIS][1] == pytest.approx(forms[battery.RC_CHARGE][1], rel=1e-12)


def test_rc_forms_differ_while_doc_changes() -> None:
    """With the defaults DOC falls (0.9 -> 0.853 in 10 s at 500 A) and R_1 rises, which the
    charge form follows instantly and the thesis form only with the lag τ_1."""
    v_c = {}
    for rc in (battery.RC_CHARGE, battery.RC_THESIS):
        s = battery_slave(f"rcd{rc}", rc_form=rc)
        run(s, 500.0, 10.0, 0.5)
        v_c[rc] = s.V_c
    assert v_c[battery.RC_CHARGE] - v_c[battery.RC_THESIS] > 0.02  # 0.261 V vs 0.227 V


# --------------------------------------------------------------------------------------
# (B12) charge-transfer overpotential and (B4') the capacity's own lag (docs/battery.md)
# --------------------------------------------------------------------------------------


def test_overpotential_hand_computed(p: SimpleNamespace) -> None:
    p.charge_transfer, p.I_k0, p.A_k = True, 200.0, 0.5
    # b = n_s·2RT/F = 12·2·8.314462618·298.15/96485.33212 V
    assert battery.tafel_slope(K(25.0), p) == pytest.approx(0.6166219, rel=1e-7)
    assert battery.tafel_slope(K(-20.0), p) == pytest.approx(0.5235547, rel=1e-7)
    # I_k(SOC 0.6) = 200·(1 - 0.5·0.4) = 160 A; eta = 0.6166219·asinh(1000/160) = 1.561329 V
    assert battery.exchange_current(0.6, p) == pytest.approx(160.0, rel=1e-15)
    assert battery.overpotential(1000.0, 0.6, K(25.0), p) == pytest.approx(1.561329, rel=1e-6)
    assert battery.overpotential(-1000.0, 0.6, K(25.0), p) == pytest.approx(-1.561329, rel=1e-6)
    assert battery.overpotential(0.0, 0.6, K(25.0), p) == 0.0
    # small-signal resistance b/I_k = 3.854 mOhm at I = 0; the slope is the derivative
    assert battery.overpotential_slope(0.0, 0.6, K(25.0), p) == pytest.approx(3.853887e-3, 1e-6)
    h = 1e-3
    numeric = (
        battery.overpotential(800.0 + h, 0.6, K(25.0), p)
        - battery.overpotential(800.0 - h, 0.6, K(25.0), p)
    ) / (2 * h)
    assert battery.overpotential_slope(800.0, 0.6, K(25.0), p) == pytest.approx(numeric, rel=1e-8)


def test_overpotential_lowers_the_terminal_voltage_only_when_on(p: SimpleNamespace) -> None:
    args = (1e5, 200.0, 0.0, K(25.0), 200.0, 1500.0)
    off = battery.BatteryState(*args, p)
    assert off.eta_ct == 0.0
    p.charge_transfer, p.I_k0 = True, 200.0
    on = battery.BatteryState(*args, p)
    eta = battery.overpotential(1500.0, on.SOC, K(25.0), p)  # 0.61662·asinh(7.5) = 1.67257 V
    assert on.eta_ct == pytest.approx(1.67257, abs=1e-5)
    assert on.eta_ct == eta
    assert on.U_b == pytest.approx(off.U_b - eta, rel=1e-15)
    _, _, _, dT_on, _ = battery.derivatives(*args, p)
    p.charge_transfer = False
    _, _, _, dT_off, _ = battery.derivatives(*args, p)
    assert (dT_on - dT_off) * C_THETA == pytest.approx(eta * 1500.0, rel=1e-9)  # eta·I heat


def test_capacity_lag_separated_from_the_rc_branch() -> None:
    """A fast RC branch (tau_1 = 0.2 s) drains DOC within the crank when I_avg follows it
    (thesis eq. 3.4); with tau_avg = 25 s the capacity sees the slow average (B4')."""
    runs = {}
    for tau_avg in (0.0, 25.0):
        s = battery_slave(f"lag{tau_avg}", tau_1=0.2, tau_avg=tau_avg, rtol=1e-10)
        run(s, 500.0, 2.0, 0.01)
        runs[tau_avg] = s
    tied, own = runs[0.0], runs[25.0]
    assert tied.I_avg == tied.I_1  # one lag: the same ODE, the same bits
    assert tied.I_avg == pytest.approx(500.0 * (1 - math.exp(-2.0 / 0.2)), rel=1e-7)
    assert own.I_avg == pytest.approx(500.0 * (1 - math.exp(-2.0 / 25.0)), rel=1e-7)  # 38.4 A
    branch_own, branch_tied = own.I_1, tied.I_1
    assert branch_own == pytest.approx(branch_tied, rel=1e-12)  # the RC branch: tau_1's in both
    assert own.Q_e == pytest.approx(tied.Q_e, rel=1e-12)
    # C(I_avg): 500 A shrinks the capacity to 35 %, 38 A only to 76 %
    assert own.DOC - tied.DOC > 0.01
    assert own.V_c == pytest.approx(battery.R_1(own.DOC, own) * own.I_1, rel=1e-12)


def test_exchange_current_must_stay_positive(p: SimpleNamespace) -> None:
    """A_k <= 1 (its range) keeps I_k = I_k0·SOC > 0 for any SOC_0 > 0; a campaign checks
    the whole SOC range down to 0, where A_k = 1 leaves no exchange current."""
    p.charge_transfer, p.A_k = True, 1.0
    assert not list(battery_problems(p, SOC=0.05))
    (problem,) = battery_problems(p, SOC=0.0)
    assert "I_k0 = 200 A, A_k = 1 at SOC = 0" in problem and "(B12)" in problem
    p.charge_transfer = False
    assert not list(battery_problems(p, SOC=0.0))


# --------------------------------------------------------------------------------------
# (B1') the EMF's temperature weight and (B8') the RC branch's floor (docs/battery.md)
# --------------------------------------------------------------------------------------


def test_defaults_compute_B1_and_B8_with_the_thesis_operations(p: SimpleNamespace) -> None:
    """w_E = 1, R_1f = 0: the thesis's own expressions, equal to the last bit (not approx),
    on 3000 random operating points (a reordered product, K_E·(1 - SOC)·T, differs in the
    last bit on about 1 % of them)."""
    assert (p.w_E, p.R_1f) == (1.0, 0.0)
    rng = random.Random(20)
    for _ in range(3000):
        T, soc, doc = rng.uniform(230.0, 320.0), rng.uniform(0.02, 1.0), rng.uniform(1e-5, 0.99)
        assert battery.emf(soc, T, p) == p.E_m0 - p.K_E * T * (1.0 - soc)
        assert battery.emf_temperature(T, p) == T
        assert battery.R_1(doc, p) == -p.R_10 * math.log(doc)


def test_emf_temperature_weight_hand_computed(p: SimpleNamespace) -> None:
    """(B1'): E_m = E_m0 - K_E·T_E·(1 - SOC), T_E = 298.15 K + w_E·(T - 298.15 K)."""
    p.w_E = 0.0
    # no temperature: 25.6 - 0.0072·298.15·0.2 = 25.170664 V at every temperature
    for t_c in (-20.0, 0.0, 25.0, 40.0):
        assert battery.emf(0.8, K(t_c), p) == pytest.approx(25.170664, rel=1e-14)
    assert battery.emf(1.0, K(-20.0), p) == E_M0
    p.w_E = 0.5
    # T_E = 298.15 + 0.5·(253.15 - 298.15) = 275.65 K: 25.6 - 0.0072·275.65·0.2 = 25.203064 V
    assert battery.emf_temperature(K(-20.0), p) == pytest.approx(275.65, rel=1e-14)
    assert battery.emf(0.8, K(-20.0), p) == pytest.approx(25.203064, rel=1e-14)
    # at the reference temperature every weight gives (B1)
    assert battery.emf(0.8, K(25.0), p) == pytest.approx(25.170664, rel=1e-14)


def test_rc_branch_floor_hand_computed(p: SimpleNamespace) -> None:
    """(B8'): R_1 = R_1f - R_10·ln(DOC); the floor survives at full charge, where (B8) is
    1e-5·R_10 (the 0.99999 clamp)."""
    p.R_1f = 0.002
    # 0.002 + 0.01·ln(1/0.8) = 0.002 + 0.0022314355131 = 0.0042314355131 Ohm
    assert battery.R_1(0.8, p) == pytest.approx(0.0042314355131, rel=1e-11)
    assert battery.R_1(1.0, p) == pytest.approx(0.002 + 1.0000050e-7, rel=1e-9)
    # below DOC_MIN the tangent continuation gets the same floor
    p.R_1f = 0.0
    tangent = battery.R_1(0.5e-6, p)
    p.R_1f = 0.002
    assert battery.R_1(0.5e-6, p) == pytest.approx(tangent + 0.002, rel=1e-12)


def test_rc_branch_floor_polarises_a_full_battery() -> None:
    """A full battery (DOC above the clamp, R_1 constant): V_c = R_1·I·(1 - exp(-t/τ_1)) in
    both RC forms, now with R_1 = R_1f + 1e-5·R_10 instead of the (B8) residue alone."""
    common = {"C_0": 1e9, "SOC_0": 1.0, "R_1f": 0.003, "tau_1": 2.0, "rtol": 1e-10}
    r_branch = 0.003 + 0.01 * -math.log(0.99999)
    expected = r_branch * 200.0 * (1 - math.exp(-5.0 / 2.0))  # 0.55075 V
    for rc in (battery.RC_CHARGE, battery.RC_THESIS):
        s = battery_slave(f"floor{rc}", rc_form=rc, **common)
        run(s, 200.0, 5.0, 0.1)
        assert s.DOC > 0.99999
        assert pytest.approx(r_branch, rel=1e-12) == s.R_1
        assert s.V_c == pytest.approx(expected, rel=1e-8)
        assert s.U_b == pytest.approx(s.E_m - 200.0 * s.R_0 - expected, rel=1e-10)


def test_temperature_free_emf_in_the_slave() -> None:
    """The Battery slave at rest reads (B1') at its electrolyte temperature: with w_E = 0 the
    rest voltage at -20 °C is the one at +25 °C (PyBaMM's, issue #20), with w_E = 1 it is
    K_E·45 K·(1 - SOC) = 0.1944 V higher at -20 °C (SOC 0.4)."""
    rest = {}
    for w in (0.0, 1.0):
        for t_c in (-20.0, 25.0):
            s = battery_slave(f"w{w}{t_c}", w_E=w, T_amb=K(t_c), SOC_0=0.4)
            run(s, 0.0, 0.1, 0.1)
            rest[w, t_c] = s.U_b
    assert rest[0.0, -20.0] == pytest.approx(rest[0.0, 25.0], rel=1e-14)
    assert rest[0.0, 25.0] == pytest.approx(25.6 - 0.0072 * 298.15 * 0.6, rel=1e-12)
    assert rest[1.0, -20.0] - rest[1.0, 25.0] == pytest.approx(0.0072 * 45.0 * 0.6, rel=1e-9)


# --------------------------------------------------------------------------------------
# (B12') the exchange current's power of the acid concentration (docs/battery.md)
# --------------------------------------------------------------------------------------


def test_default_exponent_computes_B12_with_its_own_operations(p: SimpleNamespace) -> None:
    """gamma_k = 0: (B12)'s I_k = I_k0·(1 - A_k·(1 - SOC)) to the last bit, on 3000 random
    operating points (the power SOC^0 = 1 would still round differently nowhere, but it is
    not even computed)."""
    assert p.gamma_k == 0.0
    rng = random.Random(12)
    for _ in range(3000):
        soc, p.I_k0, p.A_k = rng.uniform(0.02, 1.0), rng.uniform(10, 3000), rng.uniform(-5, 1)
        assert battery.exchange_current(soc, p) == p.I_k0 * (1.0 - p.A_k * (1.0 - soc))


def test_exchange_current_power_hand_computed(p: SimpleNamespace) -> None:
    """(B12'): I_k = I_k0·(1 - A_k·(1 - SOC))·SOC^gamma_k, and the overpotential with it."""
    p.charge_transfer, p.I_k0, p.A_k, p.gamma_k = True, 200.0, 0.5, 1.5
    # 200·(1 - 0.5·0.4)·0.6^1.5 = 160·0.4647580015 = 74.36128025 A
    assert battery.exchange_current(0.6, p) == pytest.approx(74.3612802471824, rel=1e-13)
    # eta = 0.6166219·asinh(1000/74.36128) = 2.0307496 V (without the power: 1.561329 V)
    assert battery.overpotential(1000.0, 0.6, K(25.0), p) == pytest.approx(2.03074965, rel=1e-8)
    assert battery.exchange_current(1.0, p) == 200.0  # full charge: I_k0 whatever gamma_k
    # gamma_k = 1 with A_k = 0 is (B12) with A_k = 1: I_k = I_k0·SOC
    p.A_k, p.gamma_k = 0.0, 1.0
    assert battery.exchange_current(0.37, p) == pytest.approx(74.0, rel=1e-15)
    # past empty the power takes DOC_MIN: 200·(1 - 0.5·1.1)·(1e-6)^1.5 = 9e-8 A, finite and > 0
    p.A_k, p.gamma_k = 0.5, 1.5
    assert battery.exchange_current(-0.1, p) == pytest.approx(9e-8, rel=1e-12)
    assert not list(battery_problems(p, SOC=0.0))


def test_exchange_current_power_in_the_slave() -> None:
    """The Battery slave's eta_ct at SOC_0 0.64, 25 °C, 1000 A: I_k = 200·0.64^1.5 = 102.4 A,
    eta = 0.6166219·asinh(1000/102.4) = 1.8342201 V; full charge is not changed."""
    eta = {}
    for soc_0 in (0.64, 1.0):
        for g in (0.0, 1.5):
            s = battery_slave(
                f"g{g}{soc_0}", charge_transfer=True, I_k0=200.0, gamma_k=g, SOC_0=soc_0,
                T_amb=K(25.0),
            )  # fmt: skip
            s.I = 1000.0
            s.compute_outputs()
            eta[soc_0, g] = s.eta_ct
    assert eta[0.64, 1.5] == pytest.approx(1.834220111478482, rel=1e-12)
    assert eta[0.64, 0.0] == pytest.approx(0.6166218989158494 * math.asinh(5.0), rel=1e-12)
    assert eta[1.0, 1.5] == eta[1.0, 0.0]
