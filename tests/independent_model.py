"""A second, independent implementation of Models 1 and 2, written from MODEL.md only.

The project's monolithic reference (``cranking.reference``) calls the same ``fmus.physics``
functions as the FMUs, so a bug in the physics cancels out when the two are compared.  This
module imports nothing from the package: every constant is typed from MODEL.md (§1.5, §2.3,
§3.1, §3.6) and every equation is re-derived from its text, vectorised with numpy over a batch
of runs (model x temperature) and integrated with fixed-step classical Runge-Kutta 4.

It is deliberately written differently from ``fmus.physics`` (arrays over cylinders and runs,
per-cylinder gas potential energy, the (B2) capacity via a lookup written with ``np.interp``),
so that the two only agree if both follow MODEL.md.  Used by ``tests/test_independent_*.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

T0 = 273.15  # K at 0 °C
RPM = 60.0 / (2.0 * math.pi)

# --- MODEL.md §1.5: truck battery, 24 V string ---------------------------------------------
E_M0, K_E, R_00, A_0, R_10, TAU_1 = 25.6, 0.0072, 0.006, 0.5, 0.01, 25.0
K_C, DELTA, I_STAR, C_0 = 1.2, 0.73, 67.5, 6.03e5
KT_TEMPS_C = np.array([-40.0, -20.0, -10.0, 0.0, 25.0, 40.0])
KT_VALUES = np.array([0.0, 0.74, 0.88, 1.00, 1.18, 1.24])
C_THETA, R_THETA = 1.0e5, 0.1
DOC_CLAMP = 0.99999  # (B8) MathWorks clamp

# --- docs/battery.md (B12), (B4'): kinetic overpotential and the capacity's own lag -----------
R_GAS, FARADAY_C, N_CELLS = 8.314462618, 96485.33212, 12  # CODATA 2018; 2 x 6 cells

# --- MODEL.md §2.3: starter -----------------------------------------------------------------
K_G = 158.0 / 12.0
KAPPA = 1.5e-4  # Model 2, motor side [H]
KAPPA_1 = K_G * KAPPA  # Model 1, crank side
R_EM, T_FRIC_EM, L_EM = 8e-3, 3.0, 50e-6
J_EM, J_E0 = 0.005, 4.22
J_TOTAL = J_E0 + K_G**2 * J_EM  # eq. 3.21, MODEL.md §A: the same aggregate for both models

# --- MODEL.md §3.1, §3.3, §3.6: engine ------------------------------------------------------
N_CYL, BORE, STROKE, ROD, R_C, M_R, R_B = 5, 0.130, 0.140, 0.255, 17.3, 5.0, 0.045
P_AMB, K_POLY = 101325.0, 1.3
CRANK = STROKE / 2.0
AREA = math.pi * BORE**2 / 4.0
V_CLEAR = AREA * STROKE / (R_C - 1.0)
THETA_IVC = math.pi + math.radians(35.0)
THETA_EVO = 4.0 * math.pi - THETA_IVC
PHASES = np.arange(N_CYL) * 4.0 * math.pi / N_CYL
K1, K2 = 7.5e-3, 3.0e5
C1, C2, C3, C4, C5, C6, C7 = 8770.0, 1.403e-2, 30.23, 11.15, 0.03336, 160.5, 1.892
c1, c2, c3 = 0.10, 0.002, 1.5e-3
OMEGA_S, OMEGA_FLOOR = 0.5, 0.01


def kt(T_K: np.ndarray) -> np.ndarray:
    """K_t by linear interpolation and extrapolation (MathWorks LUT convention, §1.2/§1.5)."""
    T = np.asarray(T_K, dtype=float) - T0
    inside = np.interp(T, KT_TEMPS_C, KT_VALUES)
    lo = KT_VALUES[0] + (T - KT_TEMPS_C[0]) * (KT_VALUES[1] - KT_VALUES[0]) / 20.0
    hi = KT_VALUES[-1] + (T - KT_TEMPS_C[-1]) * (KT_VALUES[-1] - KT_VALUES[-2]) / 15.0
    return np.where(KT_TEMPS_C[0] > T, lo, np.where(KT_TEMPS_C[-1] < T, hi, inside))


def capacity(I: np.ndarray, T_K: np.ndarray) -> np.ndarray:
    """(B2): C(I, T) [A·s]; the Peukert-like divisor only for discharge."""
    full = K_C * C_0 * kt(T_K)
    Ipos = np.maximum(I, 0.0)
    return full / (1.0 + (K_C - 1.0) * (Ipos / I_STAR) ** DELTA)


def viscosity(T_C: np.ndarray) -> np.ndarray:
    """Eq. 3.39 (MODEL.md §3.7), T in °C, μ in Pa·s."""
    return 7.849e-5 * np.exp((-8.670e-3 * T_C**2 - 1.153 * T_C + 1361.0) / (T_C + 133.0))


def slider_crank(theta: np.ndarray) -> dict[str, np.ndarray]:
    """MODEL.md §3.2: y, H = dy/dθ, G1 = d²y/dθ², |G3|-free side-thrust lever, G4, G5."""
    s, c = np.sin(theta), np.cos(theta)
    S = np.sqrt(ROD**2 - CRANK**2 * s**2)
    y = CRANK * (1.0 - c) + ROD - S
    H = CRANK * s + CRANK**2 * np.sin(2.0 * theta) / (2.0 * S)
    G1 = CRANK * c + CRANK**2 * np.cos(2.0 * theta) / S + CRANK**4 * s**2 * c**2 / S**3
    lam = CRANK / ROD
    phi_d = lam * c / np.sqrt(1.0 - lam**2 * s**2)
    return {
        "sin": s,
        "S": S,
        "y": y,
        "H": H,
        "G1": G1,
        "G4": 1.0 + (1.0 + phi_d) ** 2 + phi_d**2,
        "G5": S / ROD,
    }


V_IVC = V_CLEAR + AREA * slider_crank(np.array(THETA_IVC))["y"]


def cycle_angles(theta: np.ndarray) -> np.ndarray:
    """θ_k = mod(θ − φ_k, 4π) for every cylinder; shape (..., N_CYL)."""
    return np.mod(np.asarray(theta)[..., None] - PHASES, 4.0 * math.pi)


def pressure(theta_k: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Eqs. 3.22-3.24: adiabatic compression between IVC and EVO, ambient otherwise."""
    V = V_CLEAR + AREA * y
    closed = (theta_k >= THETA_IVC) & (theta_k <= THETA_EVO)
    return np.where(closed, P_AMB * (V_IVC / V) ** K_POLY, P_AMB)


def gas_torque(theta: np.ndarray) -> np.ndarray:
    """Eq. 3.26: T_p = Σ_k A·(p_k − p_amb)·H_k."""
    th = cycle_angles(theta)
    g = slider_crank(th)
    return np.sum(AREA * (pressure(th, g["y"]) - P_AMB) * g["H"], axis=-1)


def gas_energy(theta: np.ndarray) -> np.ndarray:
    """Energy stored in the closed cylinders, Σ_k ∫_{V_k}^{V_ivc} (p − p_amb) dV [J].

    The potential of the gas torque: dE/dθ = −T_p, so ∫ T_p·ω dt = −ΔE (an energy balance
    needs it).  Zero while a valve is open; with the symmetric EVO of §3.3 it is continuous.
    """
    th = cycle_angles(theta)
    V = V_CLEAR + AREA * slider_crank(th)["y"]
    closed = (th >= THETA_IVC) & (th <= THETA_EVO)
    k = K_POLY
    stored = P_AMB * V_IVC**k * (V ** (1 - k) - V_IVC ** (1 - k)) / (k - 1) - P_AMB * (V_IVC - V)
    return np.sum(np.where(closed, stored, 0.0), axis=-1)


def friction_terms(theta: np.ndarray, omega: np.ndarray, T_oil_C: np.ndarray) -> dict:
    """MODEL.md §3.6 per component, summed over cylinders (magnitudes, before the tanh)."""
    th = cycle_angles(theta)
    w = np.abs(np.asarray(omega, dtype=float))[..., None]
    wf = np.maximum(w, OMEGA_FLOOR)
    mu = viscosity(np.asarray(T_oil_C, dtype=float))[..., None]
    g = slider_crank(th)
    dp = np.abs(pressure(th, g["y"]) - P_AMB)
    absH = np.abs(g["H"])
    z = np.sqrt(mu * wf * absH / (K1 * (K2 + dp)))
    near_tdc = (th >= 1.5 * math.pi) & (th <= 2.5 * math.pi)
    eta = np.where(near_tdc, c1 - (c1 - z) * np.abs(g["sin"]), z)
    F = AREA * dp - M_R * g["G1"] * w**2
    # |F|/(η + |G3|), |G3| = S/(a|sin θ|): multiply through by a|sin θ| (0 at TDC/BDC).
    a_s = CRANK * np.abs(g["sin"])
    side = np.abs(F) * a_s / (eta * a_s + g["S"])
    Tf1 = eta * absH * (C1 + C2 * dp + side)
    Tf2 = C3 * mu * w * g["H"] ** 2
    window = (th >= 1.9 * math.pi) & (th <= 2.4 * math.pi)
    eta_bm = c2 * (mu * wf / np.maximum(dp, 1.0)) ** (-1.0 / 3.0)
    Tf4 = eta_bm * R_B * np.abs(F) / g["G5"] * np.abs(np.cos(4.3 * math.pi - 2.0 * th))
    Tf3 = C4 + C5 * mu * w * g["G4"]
    Tf34 = np.where(window, Tf4, Tf3)
    Tf5 = C6 * np.maximum(0.0, 1.0 - c3 * w) * absH
    w0 = w[..., 0]
    return {
        "T_f1": Tf1.sum(-1),
        "T_f2": Tf2.sum(-1),
        "T_f34": Tf34.sum(-1),
        "T_f5": Tf5.sum(-1),
        "T_f6": C7 * np.sqrt(mu[..., 0] * w0),
        "sum_H2": (g["H"] ** 2).sum(-1),
        "sum_HG1": (g["H"] * g["G1"]).sum(-1),
    }


def friction(theta, omega, T_oil_C, model: np.ndarray | int) -> np.ndarray:
    """T_f of eq. 3.41 (Model 1) or 3.43 (Model 2), magnitude."""
    f = friction_terms(theta, omega, T_oil_C)
    base = f["T_f1"] + f["T_f2"] + f["T_f34"]
    return np.where(np.asarray(model) == 1, base + f["T_f5"] + f["T_f6"], base)


@dataclass
class Batch:
    """Runs integrated side by side: one model and ambient temperature per run.

    ``I_k0`` > 0 switches the kinetic overpotential of docs/battery.md (B12) on (with ``A_k``);
    ``tau_avg`` is the capacity's own averaging time constant (B4'), TAU_1 by default;
    ``w_E`` the weight of the temperature in the EMF slope (B1'), ``R_1f`` the RC branch's
    floor (B8'), ``gamma_k`` the exchange current's power of the SOC (B12').
    """

    models: np.ndarray
    T_amb_C: np.ndarray
    SOC_0: np.ndarray
    I_k0: float = 0.0
    A_k: float = 0.0
    tau_avg: float = TAU_1
    w_E: float = 1.0
    R_1f: float = 0.0
    gamma_k: float = 0.0


def eta_ct(I: np.ndarray, SOC: np.ndarray, T_bat: np.ndarray, b: Batch | None) -> np.ndarray:
    """(B12): per cell the symmetric Butler–Volmer law I = 2·I_0·sinh(F·η/(2RT)) solved for η,
    with I_k = 2·I_0, summed over N_CELLS cells: η = N_CELLS·(2RT/F)·asinh(I/I_k); 0 if off.
    (B12'): I_k = I_k0·(1 - A_k·(1 - SOC))·S^gamma_k, S = max(SOC, 1e-6)."""
    if b is None or b.I_k0 <= 0.0:
        return np.zeros_like(np.asarray(I, dtype=float))
    I_k = b.I_k0 * (1.0 - b.A_k * (1.0 - SOC)) * np.maximum(SOC, 1e-6) ** b.gamma_k
    return N_CELLS * 2.0 * R_GAS * T_bat / FARADAY_C * np.arcsinh(I / I_k)


def battery_algebra(x: np.ndarray, b: Batch | None) -> dict[str, np.ndarray]:
    """(B1), (B5)-(B8): E_m, R_0 and the RC voltage V_c = R_1·I_1 (charge form) from states;
    I_1 (row 6) lags with TAU_1, I_avg (row 1, the capacity's) with ``b.tau_avg`` (B4').
    (B1'): the EMF slope's temperature is 298.15 K + w_E·(T - 298.15 K); (B8'): R_1 + R_1f."""
    Q_e, I_avg, T_bat = x[0], x[1], x[2]
    I_1 = x[6] if len(x) > 6 else I_avg
    w_E, R_1f = (1.0, 0.0) if b is None else (b.w_E, b.R_1f)
    SOC = 1.0 - Q_e / capacity(np.zeros_like(Q_e), T_bat)
    DOC = 1.0 - Q_e / capacity(I_avg, T_bat)
    T_E = 298.15 + w_E * (T_bat - 298.15)
    E_m = E_M0 - K_E * T_E * (1.0 - SOC)
    R0 = R_00 * (1.0 + A_0 * (1.0 - SOC))
    R1 = R_1f - R_10 * np.log(np.minimum(DOC, DOC_CLAMP))
    return {"SOC": SOC, "DOC": DOC, "E_m": E_m, "R_0": R0, "V_c": R1 * I_1}


def model2_current(bat: dict, R_total: np.ndarray, T_bat: np.ndarray, b: Batch) -> np.ndarray:
    """I of R_total·I + η(I) = E_m − V_c, by bisection (60 halvings of [0, linear solution])."""
    drive = bat["E_m"] - bat["V_c"]
    hi = drive / R_total  # η >= 0 for I >= 0: the root lies below the linear current
    if b.I_k0 <= 0.0:
        return hi
    lo = np.zeros_like(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        above = R_total * mid + eta_ct(mid, bat["SOC"], T_bat, b) > drive
        hi, lo = np.where(above, mid, hi), np.where(above, lo, mid)
    return 0.5 * (lo + hi)


def coupling(x: np.ndarray, b: Batch) -> dict[str, np.ndarray]:
    """Current, voltage and crank torque at state x (the coupling solved exactly)."""
    bat = battery_algebra(x, b)
    omega = x[5]
    # Model 2, L_em -> 0 (MODEL.md §2.1): I = (E_m − V_c − η)/(R_0 + R_em + κ·K_g·ω)
    I2 = model2_current(bat, bat["R_0"] + R_EM + KAPPA * K_G * omega, x[2], b)
    I = np.where(b.models == 1, x[3], I2)
    eta = eta_ct(I, bat["SOC"], x[2], b)
    U_b = bat["E_m"] - I * bat["R_0"] - bat["V_c"] - eta  # (B10), (B12)
    T2 = K_G * (KAPPA * I**2 - T_FRIC_EM * np.tanh(omega / OMEGA_S))  # (S4)/(S5)
    T_em = np.where(b.models == 1, KAPPA_1 * I**2, T2)
    return {**bat, "I": I, "U_b": U_b, "T_em": T_em, "eta": eta}


def rhs(x: np.ndarray, b: Batch) -> np.ndarray:
    """x = [Q_e, I_avg, T_bat, I (Model 1 only), θ, ω, I_1] per run."""
    c = coupling(x, b)
    I, omega = c["I"], x[5]
    f = friction_terms(x[4], omega, b.T_amb_C)
    T_f = f["T_f1"] + f["T_f2"] + f["T_f34"] + np.where(b.models == 1, f["T_f5"] + f["T_f6"], 0)
    T_p = gas_torque(x[4])
    # (E1), C_r = 1
    num = c["T_em"] + T_p - T_f * np.tanh(omega / OMEGA_S) - M_R * f["sum_HG1"] * omega**2
    domega = num / (J_TOTAL + M_R * f["sum_H2"])
    T_amb = b.T_amb_C + T0
    # (B11), P_s = R_0·I² + η·I (the heat of (B12))
    dT = (c["R_0"] * I**2 + c["eta"] * I - (x[2] - T_amb) / R_THETA) / C_THETA
    dI1 = (c["U_b"] - R_EM * I - KAPPA_1 * omega * I) / L_EM  # (S3), Model 1
    dI_avg, dI_branch = (I - x[1]) / b.tau_avg, (I - x[6]) / TAU_1
    return np.array([I, dI_avg, dT, np.where(b.models == 1, dI1, 0.0), omega, domega, dI_branch])


def crank(batch: Batch, duration: float = 3.0, h: float = 1e-4, every: int = 10) -> dict:
    """Integrate every run of ``batch`` from standstill (§3.8); samples every ``every`` steps.

    Returns arrays of shape (samples, runs): time, U_b, I, T_em, omega, theta, rpm, SOC.
    """
    T_amb = batch.T_amb_C + T0
    Q0 = (1.0 - batch.SOC_0) * K_C * C_0 * kt(T_amb)
    zero = np.zeros_like(Q0)
    x = np.array([Q0, zero, T_amb, zero, zero, zero, zero])
    n = round(duration / h)
    out: dict[str, list] = {k: [] for k in ("time", "U_b", "I", "T_em", "omega", "theta", "SOC")}

    def sample(k: int) -> None:
        c = coupling(x, batch)
        out["time"].append(np.full_like(Q0, k * h))
        for name in ("U_b", "I", "T_em", "SOC"):
            out[name].append(c[name])
        out["omega"].append(x[5].copy())
        out["theta"].append(x[4].copy())

    sample(0)
    for k in range(1, n + 1):
        k1 = rhs(x, batch)
        k2 = rhs(x + 0.5 * h * k1, batch)
        k3 = rhs(x + 0.5 * h * k2, batch)
        k4 = rhs(x + h * k3, batch)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if k % every == 0:
            sample(k)
    result = {k: np.array(v) for k, v in out.items()}
    result["rpm"] = result["omega"] * RPM
    return result
