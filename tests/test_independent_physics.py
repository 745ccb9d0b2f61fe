"""The coupled physics against figures computed without the package's physics (issue #13).

``independent_model.py`` re-implements Models 1 and 2 from MODEL.md in numpy (its own
constants, its own integrator); MODEL.md §A's reference crank checks it.  The FMUs through the
master, the monolithic reference and the physics functions are then held to it with
tolerances that a 1-2 % change of any physics term violates (``tests/mutation/`` shows it).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import independent_model as im
import numpy as np
import pytest

from cranking.systems import full_parameters, operating_point
from fmus.physics import battery, engine, starter
from orchestrator import Master, MasterOptions, read_ssp

TEMPERATURES = (-20, 0, 20)

# MODEL.md §A (Model 2, friction set 3.43, SOC_0 = 0.9, 3 s, means over t >= 1.5 s):
# °C -> (mean rpm, mean current [A]); peak 1777 A and minimum U_b 14.2 V at -20 °C.
MODEL_MD_REFERENCE = {-20: (174, 507), 0: (264, 369), 20: (299, 333)}

# The same crank for Model 1 (friction set 3.41, L_em = 50 µH), from the independent model;
# MODEL.md does not print these.  °C -> (mean rpm, mean current [A], peak current [A]).
MODEL1_INDEPENDENT = {
    -20: (168.70, 518.87, 1324.3),
    0: (258.25, 375.03, 1321.6),
    20: (297.92, 334.15, 1320.4),
}


@pytest.fixture(scope="module")
def independent() -> dict:
    """(model, °C) -> independent 3 s crank on the 1 ms grid (all six runs in one batch)."""
    keys = [(m, T) for m in (1, 2) for T in TEMPERATURES]
    batch = im.Batch(
        np.array([m for m, _ in keys]),
        np.array([float(T) for _, T in keys], dtype=float),
        np.full(len(keys), 0.9),
    )
    r = im.crank(batch, 3.0, h=1e-3, every=1)  # RK4: within 6e-5 of h = 1e-4
    return {key: {k: v[:, j] for k, v in r.items()} for j, key in enumerate(keys)}


def figures(t: np.ndarray, signals) -> dict[str, float]:
    late = t >= 1.5
    return {
        "rpm": float(np.mean(signals["rpm"][late])),
        "I_mean": float(np.mean(signals["I"][late])),
        "I_peak": float(np.max(signals["I"])),
        "U_min": float(np.min(signals["U_b"])),
    }


@pytest.mark.parametrize("T", TEMPERATURES)
def test_independent_model_reproduces_model_md_reference_crank(independent: dict, T: int) -> None:
    f = figures(independent[2, T]["time"], independent[2, T])
    rpm, current = MODEL_MD_REFERENCE[T]
    assert abs(f["rpm"] - rpm) <= 0.5, f  # MODEL.md rounds to whole rpm and A
    assert abs(f["I_mean"] - current) <= 0.5, f
    assert abs(f["I_peak"] - 1777) <= 2.0, f
    assert abs(f["U_min"] - 14.2) <= 0.05, f
    m1 = figures(independent[1, T]["time"], independent[1, T])
    assert (m1["rpm"], m1["I_mean"], m1["I_peak"]) == pytest.approx(MODEL1_INDEPENDENT[T], rel=2e-4)


def assert_close_to_independent(
    run_time, run, ind: dict, label: str, inrush: float, rms_rpm: float, rms_I: float
) -> None:
    """Means within 2e-4 (measured <= 2e-5), inrush figures within ``inrush``, traces in RMS.

    The co-simulation's coupling error shows at Model 1's inrush (a 3.5 ms current rise sampled
    at 1 ms: peak -0.17 %, minimum U_b +0.085 %) and in the traces (rpm <= 0.043 %, current
    <= 0.17 % RMS); the monolithic reference agrees to <= 1.2e-4 everywhere.
    """
    np.testing.assert_allclose(run_time, ind["time"], atol=1e-9)
    got, want = figures(run_time, run), figures(ind["time"], ind)
    for name, rel in (("rpm", 2e-4), ("I_mean", 2e-4), ("I_peak", inrush), ("U_min", inrush)):
        assert got[name] == pytest.approx(want[name], rel=rel), (label, name, got, want)
    rms = np.sqrt(np.mean((run["rpm"] - ind["rpm"]) ** 2)) / np.mean(ind["rpm"])
    assert rms < rms_rpm, f"{label}: rpm trace differs by {rms:.3%} RMS from the independent model"
    rmsI = np.sqrt(np.mean((run["I"] - ind["I"]) ** 2)) / np.sqrt(np.mean(ind["I"] ** 2))
    assert rmsI < rms_I, f"{label}: current differs by {rmsI:.3%} RMS from the independent model"


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("T", TEMPERATURES)
def test_cosimulation_matches_independent_model(
    crank_runs, independent: dict, model: int, T: int
) -> None:
    run = crank_runs.cosim(model, T)
    inrush = 3e-3 if model == 1 else 1e-4
    c = run.columns
    assert_close_to_independent(c["time"], c, independent[model, T], "co-sim", inrush, 1e-3, 2.5e-3)


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("T", [-20, 20])
def test_monolithic_reference_matches_independent_model(
    crank_runs, independent: dict, model: int, T: int
) -> None:
    ref = crank_runs.reference(model, T)
    assert_close_to_independent(ref.time, ref, independent[model, T], "reference", 1e-4, 3e-4, 3e-4)


# (B12) kinetic overpotential, (B12') its exchange current's power of the SOC, (B4') the
# capacity's own lag, (B1') the EMF's temperature weight and (B8') the RC branch's floor
# (docs/battery.md), switched on
KINETIC = {
    "charge_transfer": True,
    "I_k0": 200.0,
    "A_k": 0.4,
    "gamma_k": 1.2,
    "tau_avg": 5.0,
    "w_E": 0.3,
    "R_1f": 0.002,
}
KINETIC_SOC = 0.6
KINETIC_DROP = {1: 0.03, 2: 0.03}
"""Least relative drop of the inrush peak the term causes (measured: see the test)."""


@pytest.fixture(scope="module")
def independent_kinetic() -> dict:
    """(model, °C) -> independent 2 s crank with (B12) and tau_avg = 5 s, SOC_0 0.6."""
    keys = [(m, T) for m in (1, 2) for T in (-20, 20)]
    batch = im.Batch(
        np.array([m for m, _ in keys]),
        np.array([float(T) for _, T in keys], dtype=float),
        np.full(len(keys), KINETIC_SOC),
        I_k0=KINETIC["I_k0"],
        A_k=KINETIC["A_k"],
        tau_avg=KINETIC["tau_avg"],
        w_E=KINETIC["w_E"],
        R_1f=KINETIC["R_1f"],
        gamma_k=KINETIC["gamma_k"],
    )
    r = im.crank(batch, 2.0, h=1e-3, every=1)
    return {key: {k: v[:, j] for k, v in r.items()} for j, key in enumerate(keys)}


@pytest.mark.parametrize("model", [1, 2])
@pytest.mark.parametrize("T", [-20, 20])
def test_kinetic_term_cosimulation_and_reference_match_independent_model(
    systems_dir, independent_kinetic: dict, model: int, T: int
) -> None:
    """The FMUs through the master (the Model 2 loop now nonlinear in I) and the monolithic
    reference (its own Newton on the loop) against the independent model's bisection."""
    from cranking.reference import simulate_reference
    from cranking.simulate import simulate

    p = full_parameters(model, operating_point(model, T, KINETIC_SOC), {"Battery": KINETIC})
    ind = independent_kinetic[model, T]
    # the term matters: the same crank without it has a higher inrush
    plain = im.Batch(np.array([model]), np.array([float(T)]), np.array([KINETIC_SOC]))
    plain_peak = float(np.max(im.crank(plain, 0.05, h=1e-3, every=1)["I"]))
    assert np.max(ind["I"]) < (1.0 - KINETIC_DROP[model]) * plain_peak
    ref = simulate_reference(model, p, 2.0)
    assert_close_to_independent(ref.time, ref, ind, "reference (B12)", 1e-4, 3e-4, 3e-4)
    run = simulate(model, p, 2.0, ssp=systems_dir / f"Model{model}.ssp")
    inrush = 3e-3 if model == 1 else 1e-4
    c = run.columns
    # Model 1's coupling error in the current trace: 0.26 % RMS at +20 °C (0.17 % without (B12))
    assert_close_to_independent(c["time"], c, ind, "co-sim (B12)", inrush, 1e-3, 3e-3)


# --------------------------------------------------------------------------------------
# the physics functions point by point against the independent equations
# --------------------------------------------------------------------------------------


def engine_parameters(model: int, T_C: float) -> SimpleNamespace:
    p = full_parameters(model, operating_point(model, T_C, 0.9))
    return SimpleNamespace(**p[f"Engine{model}"])


@pytest.mark.parametrize("model", [1, 2])
def test_engine_terms_match_independent_equations(model: int) -> None:
    rng = np.random.default_rng(13)
    for T_C in (-25.0, -20.0, 0.0, 35.0):
        p = engine_parameters(model, T_C)
        c = engine.EngineConstants(p, model)
        theta = rng.uniform(0.0, 4 * math.pi, 400)
        omega = np.concatenate([rng.uniform(-5.0, 60.0, 396), [0.0, 1e-3, -1e-3, 0.5]])
        ind = im.friction_terms(theta, omega, np.full(theta.shape, T_C))
        T_f_ind = im.friction(theta, omega, T_C, model)
        T_p_ind = im.gas_torque(theta)
        for k in range(theta.size):
            terms = engine.EngineTerms(float(theta[k]), float(omega[k]), c)
            for name in ("T_f1", "T_f2", "T_f34", "T_f5", "T_f6", "sum_H2", "sum_HG1"):
                want = ind[name][k] if (model == 1 or name not in ("T_f5", "T_f6")) else 0.0
                assert getattr(terms, name) == pytest.approx(want, rel=1e-9, abs=1e-9), (
                    name,
                    theta[k],
                    omega[k],
                    T_C,
                )
            assert terms.T_f == pytest.approx(T_f_ind[k], rel=1e-9, abs=1e-9)
            assert terms.T_p == pytest.approx(T_p_ind[k], rel=1e-9, abs=1e-6)
            # (E1) with C_r = 1 and the tanh regularisation of MODEL.md §3.6
            T_em = 400.0
            J = im.J_TOTAL
            num = (
                T_em
                + T_p_ind[k]
                - T_f_ind[k] * math.tanh(omega[k] / im.OMEGA_S)
                - im.M_R * ind["sum_HG1"][k] * omega[k] ** 2
            )
            want = num / (J + im.M_R * ind["sum_H2"][k])
            got = engine.acceleration(terms, float(omega[k]), T_em, J, p)
            assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_battery_and_starter_functions_match_independent_equations() -> None:
    rng = np.random.default_rng(7)
    for T_C in (-25.0, -20.0, 0.0, 25.0, 45.0):
        p = SimpleNamespace(**full_parameters(2, operating_point(2, T_C, 0.9))["Battery"])
        p.Kt_table = battery.kt_table(p)
        T = T_C + im.T0
        assert battery.K_t(T, p) == pytest.approx(float(im.kt(T)), rel=1e-12, abs=1e-12)
        for _ in range(50):
            I_avg = rng.uniform(0.0, 1500.0)
            # a DOC in (0.02, 1], where (B8) is the plain logarithm
            Q_e = rng.uniform(0.0, 0.98) * float(im.capacity(np.array(I_avg), np.array(T)))
            I = rng.uniform(-100.0, 2000.0)
            s = battery.BatteryState(Q_e, I_avg, 0.0, T, I_avg, I, p)
            x = np.array([[Q_e], [I_avg], [T], [I], [0.0], [0.0]])
            ind = im.battery_algebra(x, None)
            for name in ("SOC", "DOC", "E_m", "R_0", "V_c"):
                assert getattr(s, name) == pytest.approx(ind[name][0], rel=1e-12), name
            U_b = ind["E_m"][0] - I * ind["R_0"][0] - ind["V_c"][0]
            assert s.U_b == pytest.approx(U_b, rel=1e-12)
            assert battery.capacity(I, T, p) == pytest.approx(
                float(im.capacity(np.array(I), np.array(T))), rel=1e-12
            )
            d = battery.derivatives(Q_e, I_avg, 0.0, T, I_avg, I, p)
            dT = (ind["R_0"][0] * I * I - (T - p.T_amb) / im.R_THETA) / im.C_THETA
            lag = (I - I_avg) / im.TAU_1
            assert d == pytest.approx((I, lag, 0.0, dT, lag), rel=1e-12)
    s2 = SimpleNamespace(**full_parameters(2)["StarterMotor2"])
    s1 = SimpleNamespace(**full_parameters(1)["StarterMotor1"])
    for U_b, omega, I in ((24.0, 0.0, 1700.0), (22.5, 20.0, 500.0), (21.0, 31.0, -3.0)):
        R = im.R_EM + im.KAPPA * im.K_G * omega
        assert starter.current_model2(U_b, omega, s2) == pytest.approx(U_b / R, rel=1e-12)
        T2 = im.K_G * (im.KAPPA * I * I - im.T_FRIC_EM * math.tanh(omega / im.OMEGA_S))
        assert starter.torque_model2(I, omega, s2) == pytest.approx(T2, rel=1e-12)
        dI = (U_b - im.R_EM * I - im.KAPPA_1 * omega * I) / im.L_EM
        assert starter.current_derivative_model1(I, U_b, omega, s1) == pytest.approx(dI, rel=1e-12)
        assert starter.torque_model1(I, s1) == pytest.approx(im.KAPPA_1 * I * I, rel=1e-12)


def test_overpotential_with_the_soc_power_matches_independent_equation() -> None:
    """(B12) with (B12')'s SOC^gamma_k in I_k, point by point against independent_model."""
    p = SimpleNamespace(**full_parameters(2, operating_point(2, 0.0, 0.9))["Battery"])
    p.charge_transfer, p.I_k0, p.A_k, p.gamma_k = True, 180.0, 0.3, 1.35
    b = im.Batch(np.array([2]), np.array([0.0]), np.array([0.9]), I_k0=180.0, A_k=0.3, gamma_k=1.35)
    rng = np.random.default_rng(12)
    for _ in range(200):
        soc, T, I = rng.uniform(0.02, 1.0), rng.uniform(240.0, 320.0), rng.uniform(-500.0, 2500.0)
        ind = float(im.eta_ct(np.array(I), np.array(soc), np.array(T), b))
        assert battery.overpotential(I, soc, T, p) == pytest.approx(ind, rel=1e-12, abs=1e-15)


def test_physical_defaults_are_the_model_md_constants() -> None:
    """The parameter file against the constants typed from MODEL.md into independent_model."""
    d = full_parameters(2)
    b, s, e = d["Battery"], d["StarterMotor2"], d["Engine2"]
    expected_battery = {
        "E_m0": im.E_M0, "K_E": im.K_E, "R_00": im.R_00, "A_0": im.A_0, "R_10": im.R_10,
        "tau_1": im.TAU_1, "K_c": im.K_C, "delta": im.DELTA, "I_star": im.I_STAR,
        "C_0": im.C_0, "C_theta": im.C_THETA, "R_theta": im.R_THETA,
    }  # fmt: skip
    for name, value in expected_battery.items():
        assert b[name] == pytest.approx(value, rel=1e-12), name
    assert [b[f"T_Kt_{i}"] - im.T0 for i in range(1, 7)] == pytest.approx(list(im.KT_TEMPS_C))
    assert [b[f"K_t_{i}"] for i in range(1, 7)] == pytest.approx(list(im.KT_VALUES))
    assert (s["kappa_em"], s["R_em"], s["T_fric_em"], s["K_g"]) == pytest.approx(
        (im.KAPPA, im.R_EM, im.T_FRIC_EM, im.K_G), rel=1e-12
    )
    s1 = d1 = full_parameters(1)
    s1 = d1["StarterMotor1"]
    assert (s1["kappa_em"], s1["R_em"], s1["L_em"]) == pytest.approx(
        (im.KAPPA_1, im.R_EM, im.L_EM), rel=1e-12
    )
    for engine_params in (e, d1["Engine1"]):
        got = [engine_params[k] for k in ("B", "S", "l", "r_c", "M_r", "r_b", "p_amb", "k_c")]
        want = [im.BORE, im.STROKE, im.ROD, im.R_C, im.M_R, im.R_B, im.P_AMB, im.K_POLY]
        assert got == pytest.approx(want, rel=1e-12)
        assert engine_params["theta_ivc"] == pytest.approx(im.THETA_IVC, rel=1e-12)
        assert engine_params["theta_evo"] == pytest.approx(im.THETA_EVO, rel=1e-12)
        consts = ("K_1", "K_2", "C_1", "C_2", "C_3", "C_4", "C_5", "c_1", "c_2")
        assert [engine_params[k] for k in consts] == pytest.approx(
            [im.K1, im.K2, im.C1, im.C2, im.C3, im.C4, im.C5, im.c1, im.c2], rel=1e-12
        )
    assert e["J"] == pytest.approx(im.J_TOTAL, rel=1e-12)
    assert d1["Engine1"]["J_e"] == pytest.approx(im.J_TOTAL, rel=1e-12)
    assert (d1["Engine1"]["C_6"], d1["Engine1"]["C_7"], d1["Engine1"]["c_3"]) == pytest.approx(
        (im.C6, im.C7, im.c3), rel=1e-12
    )


# --------------------------------------------------------------------------------------
# gas torque: sign and phase around each cylinder's firing TDC
# --------------------------------------------------------------------------------------


def test_gas_torque_changes_sign_at_each_firing_tdc_from_compression_to_expansion() -> None:
    """Firing TDCs at 360°, 504°, 648°, 72°, 216° (cylinder k at 2π + k·144°, MODEL.md §3.1).

    Hand-derived: the gas torque is negative (compression) just before each and positive
    (expansion) just after, odd about it, and crosses zero nowhere else while a cylinder is
    pressurised.  The peaks, ±760.1 N·m, lie where the independent model puts them.
    """
    p = engine_parameters(2, 20.0)
    c = engine.EngineConstants(p, 2)
    deg = np.arange(0.0, 720.0, 0.05)
    T_p = np.array([engine.EngineTerms(math.radians(d), 0.0, c).T_p for d in deg])
    rising = deg[1:][(T_p[:-1] < -1.0) & (T_p[1:] >= -1.0)]
    tdcs = sorted((360.0 + k * 144.0) % 720.0 for k in range(5))
    assert rising == pytest.approx(tdcs, abs=0.1), rising
    for tdc in tdcs:
        for offset in (2.0, 10.0, 30.0, 60.0):
            before = engine.EngineTerms(math.radians(tdc - offset), 0.0, c).T_p
            after = engine.EngineTerms(math.radians(tdc + offset), 0.0, c).T_p
            assert before < -50.0 < 50.0 < after, (tdc, offset, before, after)
            assert after == pytest.approx(-before, rel=1e-9), (tdc, offset)
    peak = deg[np.argmax(T_p)]
    ind = im.gas_torque(np.radians(deg))
    assert peak == deg[np.argmax(ind)]
    assert T_p.max() == pytest.approx(760.1, abs=0.1)
    assert T_p.min() == pytest.approx(-760.1, abs=0.1)


def test_gas_torque_of_the_engine_fmu_at_firing_tdc(fmu_dir) -> None:
    """The FMU's T_p output, read at θ_0 = firing TDC of cylinder 1 ± 10° (no stepping)."""
    from fmpy import simulate_fmu

    values = []
    for d in (350.0, 370.0):
        r = simulate_fmu(
            str(fmu_dir / "Engine2.fmu"),
            start_values={"theta_0": math.radians(d)},
            stop_time=1e-3,
            step_size=1e-3,
            output=["T_p"],
        )
        values.append(float(r["T_p"][0]))
    want = im.gas_torque(np.radians([350.0, 370.0]))
    assert values == pytest.approx(list(want), rel=1e-9)
    assert values[0] < -200.0 and values[1] > 200.0


# --------------------------------------------------------------------------------------
# energy balance of a crank
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", [1, 2])
def test_energy_balance_of_a_crank(systems_dir, model: int) -> None:
    """Battery terminal energy = starter copper + motor friction + engine friction losses
    + kinetic energy (crank + reciprocating masses) + energy stored in the closed cylinders
    (+ ½·L·I² for Model 1), each term computed here from the recorded signals (MODEL.md §2.1,
    (E1), eq. 3.26), over 1 s from standstill at -20 °C.  Measured residuals at h = 1 ms:
    <= 1.0e-4 (trapezoidal rule on the 1 ms grid), so 5e-4 leaves room but not for a wrong term.
    """
    b, s, e = "Battery", f"StarterMotor{model}", f"Engine{model}"
    record = (f"{b}.U_b", f"{s}.I", f"{s}.T_em", f"{e}.omega", f"{e}.theta", f"{e}.T_f")
    options = MasterOptions(step=1e-3, extrapolation=1, record=record)
    p = full_parameters(model, operating_point(model, -20, 0.9))
    with Master(read_ssp(systems_dir / f"Model{model}.ssp"), options) as m:
        r = m.run(1.0, parameters=p)
    t = r.time
    U_b, I, T_em = r[f"{b}.U_b"], r[f"{s}.I"], r[f"{s}.T_em"]
    omega, theta, T_f = r[f"{e}.omega"], r[f"{e}.theta"], r[f"{e}.T_f"]

    def integral(y: np.ndarray) -> float:
        return float(np.trapezoid(y, t))

    E_in = integral(U_b * I)
    copper = integral(im.R_EM * I**2)
    if model == 2:
        motor_friction = integral(im.K_G * im.T_FRIC_EM * np.tanh(omega / im.OMEGA_S) * omega)
        magnetic = 0.0
        kappa_mech = integral(im.K_G * im.KAPPA * I**2 * omega)
    else:
        motor_friction = 0.0
        magnetic = 0.5 * im.L_EM * I[-1] ** 2
        kappa_mech = integral(im.KAPPA_1 * I**2 * omega)
    # starter: U_b·I = R_em·I² + κ·ω_em·I² (+ L·I·dI/dt)
    assert E_in == pytest.approx(copper + kappa_mech + magnetic, rel=5e-4)
    W_em = integral(T_em * omega)
    assert W_em == pytest.approx(kappa_mech - motor_friction, rel=5e-4)
    # engine: ∫T_em·ω = Δ½(J + M_r ΣH²)ω² + ΔE_gas + ∫T_f·ω (T_f already carries the tanh)
    sum_H2 = np.sum(im.slider_crank(im.cycle_angles(theta))["H"] ** 2, axis=-1)
    E_kin = 0.5 * (im.J_TOTAL + im.M_R * sum_H2) * omega**2
    E_gas = im.gas_energy(theta)
    losses = integral(T_f * omega)
    engine_side = (E_kin[-1] - E_kin[0]) + (E_gas[-1] - E_gas[0]) + losses
    assert W_em == pytest.approx(engine_side, rel=5e-4), (W_em, E_kin[-1], E_gas[-1], losses)
    assert E_in == pytest.approx(copper + motor_friction + magnetic + engine_side, rel=5e-4)
    assert losses > 0.3 * E_in and copper > 0.1 * E_in  # every term matters
