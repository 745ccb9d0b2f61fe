"""Engine physics against hand-checked numbers of MODEL.md §3 (eqs. 3.22-3.44).

Expected values come from MODEL.md's tables or from closed forms written out here
(slider-crank geometry, adiabatic compression, mean |H| = 2a/π), never from a second call of
the function under test.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import independent_model
import numpy as np
import pytest

from fmus.parameters import ParameterSet
from fmus.physics import engine, geometry
from fmus.slaves.fmi2 import SLAVES

# §3.1 defaults, typed in by hand (the tests below check the parameter file agrees).
A = 0.07  # crank radius S/2 [m]
L = 0.255  # con-rod length [m]
BORE = 0.13
R_C = 17.3
N_CYL = 5
TWO_PI = 2.0 * math.pi
FOUR_PI = 4.0 * math.pi


def engine_params(defaults: ParameterSet, fmu: str = "Engine1", **overrides) -> SimpleNamespace:
    p = SimpleNamespace(**defaults[fmu])
    for k, v in overrides.items():
        setattr(p, k, v)
    return p


def y_hand(th: float) -> float:
    """Piston travel from TDC, MODEL.md §3.2, with the §3.1 geometry."""
    return A * (1.0 - math.cos(th)) + L - math.sqrt(L * L - A * A * math.sin(th) ** 2)


def H_hand(th: float) -> float:
    """Eq. 3.25: a sin θ + a² sin 2θ / (2 S)."""
    S = math.sqrt(L * L - A * A * math.sin(th) ** 2)
    return A * math.sin(th) + A * A * math.sin(2.0 * th) / (2.0 * S)


def G1_hand(th: float) -> float:
    """MODEL.md §3.2: a cos θ + a² cos 2θ / S + a⁴ sin²θ cos²θ / S³."""
    s, c = math.sin(th), math.cos(th)
    S = math.sqrt(L * L - A * A * s * s)
    return A * c + A * A * math.cos(2.0 * th) / S + A**4 * s * s * c * c / S**3


def cycle_means(p: SimpleNamespace, omega: float, friction_set: int, n: int = 14400) -> dict:
    """Cycle means (midpoint rule over 4π) of T_p and the friction components."""
    c = engine.EngineConstants(p, friction_set)
    keys = ("T_p", "T_f1", "T_f2", "T_f34", "T_f5", "T_f6")
    acc = dict.fromkeys(keys, 0.0)
    for i in range(n):
        terms = engine.EngineTerms(FOUR_PI * (i + 0.5) / n, omega, c)
        for k in keys:
            acc[k] += getattr(terms, k)
    return {k: v / n for k, v in acc.items()}


def rpm(n: float) -> float:
    return n * TWO_PI / 60.0


def celsius(t: float) -> float:
    return t + 273.15


# --------------------------------------------------------------------------------------
# §3.7 oil viscosity
# --------------------------------------------------------------------------------------

VISCOSITY_TABLE = [  # MODEL.md §3.7, μ [Pa·s] at T [°C], 4 significant digits
    (-25.0, "28.96"),
    (-20.0, "15.88"),
    (-10.0, "5.47"),  # 5.4695 -> 5.470
    (0.0, "2.183"),
    (20.0, "0.4817"),
    (35.0, "0.1911"),
    (90.0, "0.01609"),
]


@pytest.mark.parametrize(("T_C", "table"), VISCOSITY_TABLE)
def test_oil_viscosity_table(T_C: float, table: str) -> None:
    mu = engine.oil_viscosity(celsius(T_C))  # the function takes kelvin
    assert f"{mu:.4g}" == table


# --------------------------------------------------------------------------------------
# §3.2 geometry
# --------------------------------------------------------------------------------------


def test_parameter_file_has_the_geometry_typed_in_here(defaults: ParameterSet) -> None:
    for fmu in ("Engine1", "Engine2"):
        e = defaults[fmu]
        assert (e["S"] / 2, e["l"], e["B"], e["r_c"], e["n_cyl"]) == (A, L, BORE, R_C, N_CYL)


def test_y_H_G1_closed_forms_and_numerical_derivatives(defaults: ParameterSet) -> None:
    g = geometry.CrankGeometry(engine_params(defaults))
    # Landmarks: TDC, 90°, BDC.
    assert geometry.y(0.0, g) == 0.0
    assert geometry.y(math.pi, g) == pytest.approx(2 * A, abs=1e-15)
    assert geometry.y(math.pi / 2, g) == pytest.approx(A + L - math.sqrt(L * L - A * A), abs=1e-15)
    assert geometry.H(math.pi / 2, g) == pytest.approx(A, abs=1e-15)
    assert geometry.G1(0.0, g) == pytest.approx(A + A * A / L, abs=1e-15)  # 0.089216 m
    worst_h = worst_g1 = 0.0
    for i in range(721):  # 0.5° grid over one period (2π) of the kinematics
        th = math.radians(0.5 * i)
        assert geometry.y(th, g) == pytest.approx(y_hand(th), abs=1e-15)
        assert geometry.H(th, g) == pytest.approx(H_hand(th), abs=1e-15)
        assert geometry.G1(th, g) == pytest.approx(G1_hand(th), abs=1e-14)
        h = 1e-4
        dy = (y_hand(th + h) - y_hand(th - h)) / (2 * h)
        worst_h = max(worst_h, abs(geometry.H(th, g) - dy))
        h2 = 1e-3
        d2y = (y_hand(th + h2) - 2 * y_hand(th) + y_hand(th - h2)) / (h2 * h2)
        worst_g1 = max(worst_g1, abs(geometry.G1(th, g) - d2y))
    assert worst_h < 1e-9  # m
    assert worst_g1 < 1e-6  # m


def test_max_H(defaults: ParameterSet) -> None:
    g = geometry.CrankGeometry(engine_params(defaults))
    h_max, deg = max((geometry.H(math.radians(d / 100), g), d / 100) for d in range(18001))
    assert h_max == pytest.approx(72.6e-3, abs=0.05e-3)  # MODEL.md §3.2: 72.6 mm
    assert deg == pytest.approx(75.6, abs=0.1)  # ... at 75.6°


@pytest.mark.parametrize("deg", [10.0, 45.0, 75.6, 120.0, 200.0, 300.0])
def test_G3_G4_G5_definitions(defaults: ParameterSet, deg: float) -> None:
    g = geometry.CrankGeometry(engine_params(defaults))
    th = math.radians(deg)
    lam = A / L
    phi = math.asin(lam * math.sin(th))  # rod angle, sin φ = λ sin θ
    assert geometry.G3_abs(th, g) == pytest.approx(abs(1.0 / math.tan(phi)), rel=1e-12)  # |cot φ|
    assert geometry.G5(th, g) == pytest.approx(math.cos(phi), rel=1e-14)  # cos φ
    h = 1e-6
    phi_dot = (math.asin(lam * math.sin(th + h)) - math.asin(lam * math.sin(th - h))) / (2 * h)
    assert geometry.G4(th, g) == pytest.approx(1 + (1 + phi_dot) ** 2 + phi_dot**2, rel=1e-9)


def test_G_functions_at_dead_centres(defaults: ParameterSet) -> None:
    g = geometry.CrankGeometry(engine_params(defaults))
    lam = A / L
    assert geometry.G3_abs(0.0, g) == math.inf  # side thrust vanishes at TDC
    assert geometry.G5(0.0, g) == 1.0
    assert geometry.G4(0.0, g) == pytest.approx(1 + (1 + lam) ** 2 + lam**2, rel=1e-14)  # 2.69977
    assert geometry.G4(math.pi, g) == pytest.approx(1 + (1 - lam) ** 2 + lam**2, rel=1e-14)
    assert geometry.volume(0.0, g) == pytest.approx(g.V_cl, rel=1e-15)
    assert geometry.volume(math.pi, g) - geometry.volume(0.0, g) == pytest.approx(
        math.pi / 4 * BORE**2 * 2 * A
    )


# --------------------------------------------------------------------------------------
# §3.3-3.4 pressure and gas torque
# --------------------------------------------------------------------------------------


def test_compression_ratio_and_tdc_pressure(defaults: ParameterSet) -> None:
    p = engine_params(defaults)
    assert math.degrees(p.theta_ivc) == pytest.approx(215.0)  # 35° ABDC
    assert math.degrees(p.theta_evo) == pytest.approx(720.0 - 215.0)  # symmetric EVO
    V_d = math.pi / 4 * BORE**2 * 2 * A
    V_cl = V_d / (R_C - 1)
    V_ivc = V_cl + math.pi / 4 * BORE**2 * y_hand(math.radians(215.0))
    assert V_ivc / V_cl == pytest.approx(16.2, abs=0.01)  # 16.196
    p_tdc = 101325.0 * (V_ivc / V_cl) ** 1.3
    assert p_tdc == pytest.approx(37.8e5, abs=0.05e5)  # 37.84 bar
    c = engine.EngineConstants(p, engine.FRICTION_MODEL1)
    assert c.V_ivc / c.g.V_cl == pytest.approx(V_ivc / V_cl, rel=1e-13)
    # Firing TDC of cylinder 1 is at θ = 2π (MODEL.md convention).
    assert engine.cylinder_pressure(TWO_PI, 0.0, c) == pytest.approx(p_tdc, rel=1e-13)
    assert engine.cylinder_pressure(0.0, 0.0, c) == p.p_amb  # gas-exchange TDC: open


def test_gas_torque_peaks_and_zero_cycle_mean(defaults: ParameterSet) -> None:
    p = engine_params(defaults)
    c = engine.EngineConstants(p, engine.FRICTION_MODEL1)
    n = 14400
    tp = [engine.EngineTerms(FOUR_PI * i / n, 10.0, c).T_p for i in range(n)]
    peak = max(tp)
    assert peak == pytest.approx(760.0, rel=0.01)  # MODEL.md §3.4: ±760 N·m
    assert min(tp) == pytest.approx(-760.0, rel=0.01)
    assert abs(sum(tp) / n) < 1e-6 * peak


def test_gas_torque_single_cylinder_by_hand(defaults: ParameterSet) -> None:
    p = engine_params(defaults, n_cyl=1)
    c = engine.EngineConstants(p, engine.FRICTION_MODEL1)
    th = TWO_PI + math.radians(30.0)  # 30° after firing TDC: expansion
    V = c.g.V_cl + c.g.A_p * y_hand(th)
    expected = c.g.A_p * (101325.0 * (c.V_ivc / V) ** 1.3 - 101325.0) * H_hand(th)
    got = engine.EngineTerms(th, 10.0, c).T_p
    assert got == pytest.approx(expected, rel=1e-12)
    assert got > 0  # expansion drives the crank


# --------------------------------------------------------------------------------------
# §3.6 friction
# --------------------------------------------------------------------------------------

FRICTION_TABLE = [  # MODEL.md §3.6: (rpm, °C) -> T_f1, T_f2, T_f34, T_f5, T_f6, total [N·m]
    (100.0, -20.0, (161, 63, 116, 35, 24, 400), 5.4),
    (150.0, 0.0, (95, 13, 91, 35, 11, 245), 3.3),
    (180.0, 20.0, (69, 3, 101, 35, 6, 213), 2.9),
]


@pytest.mark.parametrize(("n_rpm", "T_C", "table", "fmep_bar"), FRICTION_TABLE)
def test_friction_breakdown_model1(
    defaults: ParameterSet, n_rpm: float, T_C: float, table: tuple, fmep_bar: float
) -> None:
    p = engine_params(defaults, T_amb=celsius(T_C))
    w = rpm(n_rpm)
    m = cycle_means(p, w, engine.FRICTION_MODEL1)
    got = (m["T_f1"], m["T_f2"], m["T_f34"], m["T_f5"], m["T_f6"])
    total = sum(got)
    names = ("f1", "f2", "f34", "f5", "f6", "total")
    for name, value, expected in zip(names, (*got, total), table, strict=True):
        # 1 %, or half a unit: the table is printed in whole N·m (T_f2 = 3.4 at 180 rpm).
        assert abs(value - expected) <= max(0.01 * expected, 0.5), (name, value, expected)
    # and to 1e-9 against the independent numpy implementation of MODEL.md §3.6
    theta = FOUR_PI * (np.arange(14400) + 0.5) / 14400
    ind = independent_model.friction_terms(theta, np.full(theta.size, w), np.full(theta.size, T_C))
    for name, value in zip(("T_f1", "T_f2", "T_f34", "T_f5", "T_f6"), got, strict=True):
        assert value == pytest.approx(np.mean(ind[name]), rel=1e-9), name
    # FMEP = 4π·T_f / V_d,total (four-stroke).
    V_total = N_CYL * math.pi / 4 * BORE**2 * 2 * A
    assert FOUR_PI * total / V_total / 1e5 == pytest.approx(fmep_bar, abs=0.05)
    # Closed forms: valve train C6·(1 - c3 ω)·Σ mean|H| with mean|H| = 4a/2π per cylinder,
    # auxiliaries C7·sqrt(μ ω) at engine level.
    mu = engine.oil_viscosity(celsius(T_C))
    assert m["T_f5"] == pytest.approx(160.5 * (1 - 1.5e-3 * w) * N_CYL * 2 * A / math.pi, rel=1e-4)
    assert m["T_f6"] == pytest.approx(1.892 * math.sqrt(mu * w), rel=1e-12)


def test_friction_set_model2_drops_valve_train_and_auxiliaries(defaults: ParameterSet) -> None:
    p1 = engine_params(defaults, "Engine1", T_amb=celsius(0.0))
    p2 = engine_params(defaults, "Engine2", T_amb=celsius(0.0))  # has no C_6, C_7, c_3
    c1 = engine.EngineConstants(p1, engine.FRICTION_MODEL1)
    c2 = engine.EngineConstants(p2, engine.FRICTION_MODEL2)
    for th in (0.3, 2.0, TWO_PI + 0.2, 10.0):
        t1 = engine.EngineTerms(th, rpm(150), c1)
        t2 = engine.EngineTerms(th, rpm(150), c2)
        assert (t2.T_f5, t2.T_f6) == (0.0, 0.0)
        assert t1.T_f5 > 0 and t1.T_f6 > 0
        assert (t2.T_f1, t2.T_f2, t2.T_f34) == (t1.T_f1, t1.T_f2, t1.T_f34)
        assert t2.T_f == t2.T_f1 + t2.T_f2 + t2.T_f34
        assert t1.T_f == pytest.approx(t1.T_f1 + t1.T_f2 + t1.T_f34 + t1.T_f5 + t1.T_f6)


# --------------------------------------------------------------------------------------
# §3.5-3.6 regularisation and the reciprocating term
# --------------------------------------------------------------------------------------


def test_friction_regularisation_physics(defaults: ParameterSet) -> None:
    p = engine_params(defaults, "Engine2")
    c = engine.EngineConstants(p, engine.FRICTION_MODEL2)
    th, J = 1.0, p.J
    t0 = engine.EngineTerms(th, 0.0, c)
    assert t0.T_f > 0  # the magnitude (C_4, ...) is not zero at standstill ...
    D = J + p.C_r * p.M_r * t0.sum_H2
    # ... but the applied friction is: θ̈(ω = 0) has no friction and no θ̇² term.
    assert engine.acceleration(t0, 0.0, 1000.0, J, p) == (1000.0 + t0.T_p) / D
    for w in (0.2, 0.5, 3.0, 20.0):
        plus = engine.EngineTerms(th, w, c)
        minus = engine.EngineTerms(th, -w, c)
        assert plus.T_f == minus.T_f  # magnitude even in ω, so T_f·tanh(ω/ω_s) is odd
    t = engine.EngineTerms(th, 0.5, c)
    recip = p.C_r * p.M_r * t.sum_HG1 * 0.25
    expected = (t.T_p - t.T_f * math.tanh(1.0) - recip) / (J + p.C_r * p.M_r * t.sum_H2)
    assert engine.acceleration(t, 0.5, 0.0, J, p) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("name", ["Engine1", "Engine2"])
def test_friction_output_of_slave_vanishes_at_rest_and_is_odd(name: str) -> None:
    def friction_at(omega_0: float) -> float:
        s = SLAVES[name](instance_name=f"{name}_{omega_0}")
        s.theta_0 = 1.0
        s.omega_0 = omega_0
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert not s.log_queue, [m.msg for m in s.log_queue]
        return s.T_f

    assert friction_at(0.0) == 0.0
    for w in (0.1, 3.0, 15.0):
        f = friction_at(w)
        assert f > 0  # opposes forward motion
        assert friction_at(-w) == -f


def test_thesis_literal_acceleration_by_hand(defaults: ParameterSet) -> None:
    th, w, T_em = 1.0, 15.0, 1000.0
    p = engine_params(defaults, "Engine2")
    c = engine.EngineConstants(p, engine.FRICTION_MODEL2)
    terms = engine.EngineTerms(th, w, c)
    phases = [k * FOUR_PI / N_CYL for k in range(N_CYL)]
    sum_H = sum(H_hand(th - ph) for ph in phases)
    sum_H2 = sum(H_hand(th - ph) ** 2 for ph in phases)
    sum_HG1 = sum(H_hand(th - ph) * G1_hand(th - ph) for ph in phases)
    assert terms.sum_H == pytest.approx(sum_H, abs=1e-15)
    assert terms.sum_H2 == pytest.approx(sum_H2, rel=1e-13)
    assert terms.sum_HG1 == pytest.approx(sum_HG1, rel=1e-12)
    J, CrMr = 5.086805555555555, 1.0 * 5.0
    friction = terms.T_f * math.tanh(w / 0.5)
    # (E1), MODEL.md §3.5: reciprocating term subtracted, H² in the denominator.
    fixed = (T_em + terms.T_p - friction - CrMr * sum_HG1 * w * w) / (J + CrMr * sum_H2)
    # Eqs. 3.42/3.44 as printed: +C_r M_r H G1 θ̇² and J - C_r M_r G2 (G2 = H).
    literal = (T_em + terms.T_p - friction + CrMr * sum_HG1 * w * w) / (J - CrMr * sum_H)
    p.thesis_literal = False
    assert engine.acceleration(terms, w, T_em, p.J, p) == pytest.approx(fixed, rel=1e-13)
    p.thesis_literal = True
    assert engine.acceleration(terms, w, T_em, p.J, p) == pytest.approx(literal, rel=1e-13)
    assert abs(literal - fixed) > 1e-3 * abs(fixed)  # the flag matters at this point


@pytest.mark.parametrize("name", ["Engine1", "Engine2"])
def test_too_little_torque_stalls_at_compression_and_rocks_back(name: str) -> None:
    """MODEL.md §3.6: with the tanh regularisation standstill and rock-back are well posed.

    300 N·m cannot push the crank over the first compression (gas torque peaks ≈ 760 N·m; with
    φ_k = k·144° the first firing TDC after θ = 0 is cylinder k = 3's at 72°): the crank turns,
    stops short of that TDC, swings back (ω < 0) and settles where the starter torque balances
    the compression torque, with bounded, decaying motion.
    """
    s = SLAVES[name](instance_name="stall")
    s.T_amb = 273.15
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    s.T_em = 300.0
    omegas, thetas = [], []
    t, h = 0.0, 1e-3
    for _ in range(3000):
        assert s.do_step(t, h), [m.msg for m in s.log_queue]
        t += h
        omegas.append(s.omega)
        thetas.append(s.theta)
    assert min(omegas) < -0.1  # it swings back
    assert max(thetas) < math.radians(72)  # never reaches the first firing TDC
    assert abs(omegas[-1]) < 0.05 and abs(s.T_p + s.T_em) < 5.0  # at rest, torques balance
    assert all(math.isfinite(w) for w in omegas)
