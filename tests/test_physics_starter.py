"""Series-wound DC starter (MODEL.md §2.1, eqs. 3.14-3.20) on the two slaves.

§2.3 defaults typed in: R_em = 8 mΩ, L_em = 50 µH, κ₁ = K_g·κ = 1.975e-3 H (Model 1,
crank-referred), κ = 1.5e-4 H, K_g = 158/12, T_fric,em = 3 N·m, ω_s = 0.5 rad/s (Model 2).
"""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import pytest

from fmus.parameters import ParameterSet
from fmus.physics import starter
from fmus.slaves.fmi2 import SLAVES

R_EM, L_EM, KAPPA1 = 0.008, 5e-5, 1.975e-3
KAPPA2, K_G, T_FRIC, OMEGA_S = 1.5e-4, 158.0 / 12.0, 3.0, 0.5


def slave(name: str, **params):
    s = SLAVES[name](instance_name=name)
    for k, v in params.items():
        setattr(s, k, v)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert not s.log_queue, [m.msg for m in s.log_queue]
    return s


def step_response(U_b: float, omega: float, t_end: float, h: float) -> list[tuple[float, float]]:
    """(t, I) of StarterMotor1 after U_b is switched on at t = 0 with I(0) = 0."""
    s = slave("StarterMotor1")
    s.U_b, s.omega = U_b, omega
    out = [(0.0, s.I)]
    for i in range(round(t_end / h)):
        assert s.do_step(i * h, h), [m.msg for m in s.log_queue]
        out.append(((i + 1) * h, s.I))
    return out


def test_defaults_are_the_numbers_typed_in_here(defaults: ParameterSet) -> None:
    m1, m2 = defaults["StarterMotor1"], defaults["StarterMotor2"]
    assert (m1["R_em"], m1["L_em"]) == (R_EM, L_EM)
    assert m1["kappa_em"] == pytest.approx(KAPPA1, rel=1e-15)
    assert m1["kappa_em"] == pytest.approx(K_G * m2["kappa_em"], rel=1e-15)  # κ₁ = K_g·κ
    assert (m2["R_em"], m2["kappa_em"], m2["T_fric_em"], m2["omega_s"]) == (
        R_EM,
        KAPPA2,
        T_FRIC,
        OMEGA_S,
    )
    assert m2["K_g"] == pytest.approx(K_G, rel=1e-15)


@pytest.mark.parametrize(("U_b", "omega"), [(24.0, 10.0), (20.0, 17.8), (15.0, 0.0)])
def test_model1_steady_state_equals_model2_current(U_b: float, omega: float) -> None:
    i_ss = U_b / (R_EM + KAPPA1 * omega)  # e.g. 24/(0.008 + 0.01975) = 864.86 A
    tau = L_EM / (R_EM + KAPPA1 * omega)
    _, i_end = step_response(U_b, omega, 60 * tau, 60 * tau / 20)[-1]
    assert i_end == pytest.approx(i_ss, rel=1e-6)
    m1 = slave("StarterMotor1", I_0=i_end)
    m1.U_b, m1.omega = U_b, omega
    assert m1.T_em == pytest.approx(KAPPA1 * i_end**2, rel=1e-15)  # κ₁ I² at the crank
    # Model 2 with κ = κ₁/K_g sees the same apparent resistance R_em + κ K_g ω.
    m2 = slave("StarterMotor2", kappa_em=KAPPA1 / K_G)
    m2.U_b, m2.omega = U_b, omega
    assert m2.do_step(0.0, 1e-3)
    i_m2 = m2.I
    assert i_m2 == pytest.approx(i_ss, rel=1e-14)
    assert i_m2 == pytest.approx(i_end, rel=1e-6)


def test_model2_current_and_torque_by_hand() -> None:
    m2 = slave("StarterMotor2")
    m2.U_b, m2.omega = 22.0, 15.0
    assert m2.do_step(0.0, 1e-3)
    i = 22.0 / (R_EM + KAPPA2 * K_G * 15.0)  # 22/0.037625 = 584.72 A
    i_m2 = m2.I
    assert i_m2 == pytest.approx(i, rel=1e-14)
    torque = K_G * (KAPPA2 * i * i - T_FRIC * math.tanh(15.0 / OMEGA_S))
    assert m2.T_em == pytest.approx(torque, rel=1e-14)  # 635.74 N·m
    assert m2.T_em == pytest.approx(635.74, abs=0.01)


def test_lock_current_and_torque() -> None:
    U = 24.0
    m2 = slave("StarterMotor2")
    m2.U_b, m2.omega = U, 0.0
    assert m2.do_step(0.0, 1e-3)
    i_lock = m2.I
    assert i_lock == pytest.approx(U / R_EM, rel=1e-15)  # 3000 A
    assert m2.T_em == pytest.approx(K_G * KAPPA2 * (U / R_EM) ** 2, rel=1e-14)  # friction 0
    t, i_end = step_response(U, 0.0, 0.05, 1e-3)[-1]  # 50 ms = 8 L/R
    tau = L_EM / R_EM  # 6.25 ms
    assert i_end == pytest.approx(U / R_EM * (1 - math.exp(-t / tau)), rel=1e-6)


@pytest.mark.parametrize("omega", [0.0, 10.0, 20.0])
def test_model1_time_constant(omega: float) -> None:
    """Step response I(t) = I_ss·(1 - exp(-t/τ)), τ = L/(R + κ₁ω): find the 63.2 % time."""
    R = R_EM + KAPPA1 * omega
    tau = L_EM / R
    i_ss = 24.0 / R
    h = tau / 50
    trace = step_response(24.0, omega, 3 * tau, h)
    level = (1 - math.exp(-1.0)) * i_ss
    for (t0, i0), (t1, i1) in itertools.pairwise(trace):
        if i0 < level <= i1:
            t63 = t0 + (level - i0) / (i1 - i0) * (t1 - t0)
            break
    else:
        pytest.fail("the current never reached 63.2 % of its steady state")
    assert t63 == pytest.approx(tau, rel=0.01)
    # The whole trace follows the analytic response closely.
    worst = max(abs(i - i_ss * (1 - math.exp(-t / tau))) for t, i in trace)
    assert worst < 1e-8 * i_ss  # measured 3.4e-13


def test_physics_functions_directly() -> None:
    p1 = SimpleNamespace(R_em=R_EM, L_em=L_EM, kappa_em=KAPPA1)
    assert starter.current_derivative_model1(0.0, 24.0, 10.0, p1) == 24.0 / L_EM
    assert starter.current_derivative_model1(24.0 / (R_EM + KAPPA1 * 10), 24.0, 10.0, p1) == (
        pytest.approx(0.0, abs=1e-9)
    )
    assert starter.torque_model1(500.0, p1) == pytest.approx(KAPPA1 * 2.5e5, rel=1e-15)
    p2 = SimpleNamespace(R_em=R_EM, kappa_em=KAPPA2, K_g=K_G, T_fric_em=T_FRIC, omega_s=OMEGA_S)
    assert starter.circuit_resistance_model2(15.0, p2) == pytest.approx(0.037625, rel=1e-14)
    # Coulomb friction regularised: zero at rest, odd in ω, ≈ full beyond a few ω_s.
    assert starter.torque_model2(0.0, 0.0, p2) == 0.0
    assert starter.torque_model2(0.0, 2.0, p2) == -starter.torque_model2(0.0, -2.0, p2)
    assert starter.torque_model2(0.0, 5.0, p2) == pytest.approx(-K_G * T_FRIC, rel=1e-8)


def test_a_run_too_stiff_to_simulate_is_stopped_by_its_substep_count() -> None:
    """fmus.slaves.base.SubstepBudget: Model 1 at L_em = 1e-7 H with kappa_em·omega = 9.3 Ω
    has a current time constant of 11 ns, so the explicit RK5(4) needs about 2.9e4 substeps
    per 1 ms step; the run is stopped in its first step (more than 20 000 + 1e6/s beyond one
    per step), with the reason, and the verdict is the same every time (a count, not a
    clock).  At L_em = 1e-5 H (1.1 µs, 3e2 substeps per step) all 1200 steps run."""
    from fmus.slaves.base import SUBSTEPS_FLOOR, SUBSTEPS_PER_S, TOO_STIFF

    def run(L_em: float) -> tuple[int, int, list[str]]:
        s = slave("StarterMotor1", L_em=L_em, kappa_em=0.0933, R_em=0.00105)
        s.U_b, s.omega = 24.0, 100.0
        total = 0
        for k in range(1200):
            ok = s.do_step(k * 1e-3, 1e-3)
            total += s.n_sub
            if not ok:
                return k + 1, total, [m.msg for m in s.log_queue]
        return 1200, total, [m.msg for m in s.log_queue]

    steps, total, log = run(1e-7)
    assert steps == 1 and total > SUBSTEPS_FLOOR + SUBSTEPS_PER_S * 1e-3 + 1
    assert len(log) == 1 and f"StarterMotor1': {TOO_STIFF}: {total} internal substeps" in log[0]
    assert run(1e-7) == (steps, total, log)  # deterministic
    steps, total, log = run(1e-5)
    assert steps == 1200 and not log
    assert 1200 * 100 < total < SUBSTEPS_FLOOR + SUBSTEPS_PER_S * 1.2  # stiff, yet within it
