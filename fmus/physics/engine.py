"""Five-cylinder four-stroke diesel during cranking (MODEL.md §3, thesis §3.3-3.4).

Crank angle θ [rad] runs over the 4π cycle; **θ = 0 is the gas-exchange TDC of cylinder 1, so
its firing TDC is at 2π** (MODEL.md convention; eqs. 3.31, 3.33, 3.36 need it).  Cylinder k
sees θ_k = mod(θ - φ_k, 4π) with φ_k = k·4π/n_cyl (firing order 1-2-4-5-3 for five cylinders).

Torques (positive when they accelerate the crank):

* gas torque T_p, eq. 3.26, from the adiabatic closed-valve pressure of eqs. 3.22-3.24;
* reciprocating inertia, eq. 3.27 with the sign and denominator fixed (erratum 6.4, MODEL.md
  (E1)), or the thesis's printed form (3.42/3.44) with ``thesis_literal``;
* friction magnitude T_f = Σ_k (T_f1 + T_f2 + T_f34 [+ T_f5]) [+ T_f6], eqs. 3.28-3.38, with
  the Model 1 set (3.41) or Model 2 set (3.43), applied against the motion as
  T_f·tanh(θ̇/ω_s) (MODEL.md §3.6 low-speed regularisation).
"""

from __future__ import annotations

import math
from typing import Any

from .geometry import CrankGeometry, kinematics, phi_dot
from .units import T_ZERO_CELSIUS

FOUR_PI = 4.0 * math.pi
FRICTION_MODEL1 = 1
"""Eq. 3.41: rings, skirt, bearings, valve train and auxiliaries."""
FRICTION_MODEL2 = 2
"""Eq. 3.43: rings, skirt and bearings only (valve train and auxiliaries dropped)."""
FRICTION_SET = {1: FRICTION_MODEL1, 2: FRICTION_MODEL2}
"""Friction set of each model."""
INERTIA = {1: "J_e", 2: "J"}
"""Name of the inertia parameter of each model: J_e (eq. 3.40) or the aggregate J (eq. 3.21)."""


def oil_viscosity(T_oil: float) -> float:
    """Dynamic oil viscosity μ [Pa·s] at T_oil [K], eq. 3.39 (correlation in °C, MODEL.md §3.7)."""
    T = T_oil - T_ZERO_CELSIUS
    return 7.849e-5 * math.exp((-8.670e-3 * T * T - 1.153 * T + 1361.0) / (T + 133.0))


class EngineConstants:
    """Everything the right-hand side needs that depends on parameters only.

    Computed once per parameter change (not per evaluation): geometry, phase offsets, the
    volume at inlet-valve closing, the oil viscosity at T_oil = T_amb (thesis §3.4), and a
    copy of every parameter the crank-angle terms use, so that `EngineTerms` reads plain
    numbers from one object (typed C fields where the module is compiled, see
    ``engine.pxd``). The valve-train and auxiliary constants (C_6, c_3, C_7) exist in the
    Model 1 friction set only and are 0 otherwise.

    ``compression`` (optional, one value per cylinder) is the relative deviation δ_k of each
    cylinder's compression ratio, r_c,k = r_c·(1 + δ_k) (E2 of docs/compression-spread.md):
    a test-cell truth with cylinder-to-cylinder spread. The FMUs have no such parameter and
    always run the uniform engine (``spread`` false, the same operations as without it).
    """

    def __init__(self, p: Any, friction_set: int, compression: tuple[float, ...] = ()) -> None:
        self.g = CrankGeometry(p)
        n = int(p.n_cyl)
        # Lists, not generator expressions, here and below: a generator makes Cython add its
        # coroutine machinery to the compiled twin (10 kB of each FMU's four twins).
        self.phases = tuple([k * FOUR_PI / n for k in range(n)])
        self.p_amb = p.p_amb
        self.k_c = p.k_c
        self.theta_ivc = p.theta_ivc
        self.theta_evo = p.theta_evo
        _, _, _, y_ivc, _, _ = kinematics(p.theta_ivc, self.g)
        self.V_ivc = self.g.V_cl + self.g.A_p * y_ivc
        if compression and len(compression) != n:
            raise ValueError(f"compression spread: {len(compression)} values for {n} cylinders")
        self.spread = any([d != 0.0 for d in compression])
        # (E2): V_cl,k = V_d/(r_c,k − 1), V_ivc,k = V_cl,k + A_p·y(θ_ivc)
        self.V_cl_k = tuple([self.g.V_d / (p.r_c * (1.0 + d) - 1.0) for d in compression])
        self.V_ivc_k = tuple([v + self.g.A_p * y_ivc for v in self.V_cl_k])
        self.mu = oil_viscosity(p.T_amb)
        self.omega_floor = p.omega_floor
        self.K_1, self.K_2, self.M_r, self.r_b = p.K_1, p.K_2, p.M_r, p.r_b
        self.c_1, self.c_2 = p.c_1, p.c_2
        self.C_1, self.C_2, self.C_3, self.C_4, self.C_5 = p.C_1, p.C_2, p.C_3, p.C_4, p.C_5
        self.model1 = friction_set == FRICTION_MODEL1
        self.C_6 = p.C_6 if self.model1 else 0.0
        self.c_3 = p.c_3 if self.model1 else 0.0
        self.C_7 = p.C_7 if self.model1 else 0.0


def chamber_pressure(theta_k: float, V: float, V_ivc: float, c: EngineConstants) -> float:
    """Pressure [Pa] of a cylinder of volume V [m³] at cycle angle θ_k, eqs. 3.22-3.24.

    Closed valves (θ_ivc <= θ_k <= θ_evo): adiabatic p_amb·(V_ivc/V)^k_c; otherwise the
    cylinder is open to ambient (p_ivc = p_amb, eq. 3.24).
    """
    if c.theta_ivc <= theta_k <= c.theta_evo:
        return c.p_amb * (V_ivc / V) ** c.k_c
    return c.p_amb


def cylinder_pressure(theta_k: float, y_k: float, c: EngineConstants) -> float:
    """Cylinder pressure [Pa] at cycle angle θ_k and piston position y_k [m] (uniform engine)."""
    return chamber_pressure(theta_k, c.g.V_cl + c.g.A_p * y_k, c.V_ivc, c)


class EngineTerms:
    """Crank-angle dependent sums over the cylinders at one (θ, θ̇).

    Attributes: ``T_p`` gas torque (eq. 3.26); friction components summed over cylinders
    ``T_f1`` rings (3.28-3.31), ``T_f2`` skirt (3.32), ``T_f34`` bearings (3.33-3.36), ``T_f5``
    valve train (3.37), engine-level ``T_f6`` auxiliaries (3.38), all magnitudes >= 0 (T_f5 and
    T_f6 are zero for the Model 2 set);
    ``sum_HG1`` = Σ H·G1 and ``sum_H2`` = Σ H² for the reciprocating term (E1); ``sum_H`` = Σ H
    for the thesis-literal denominator.

    Where the module is compiled (Cython, typed by ``engine.pxd``) the arguments and locals
    are C doubles and the loop runs without Python objects.
    """

    def __init__(self, theta: float, omega: float, c: EngineConstants) -> None:
        g = c.g
        mu = c.mu
        w = abs(omega)
        # z and eta_bm divide by the speed: evaluate them at a floored |θ̇| (MODEL.md §3.6).
        w_floor = w if w > c.omega_floor else c.omega_floor
        T_p = T_f1 = T_f2 = T_f34 = T_f5 = 0.0
        sum_HG1 = sum_H2 = sum_H = 0.0
        # (1 - c3·θ̇)+ of 3.37; Model 2 has no valve-train or auxiliary terms (C_6 = 0).
        valve = c.C_6 * (1.0 - c.c_3 * w) if c.c_3 * w < 1.0 else 0.0
        # Typed for the compiled module (plain Python ignores bare annotations):
        phase: float
        th: float
        s: float
        cs: float
        root: float
        y_k: float
        H_k: float
        G1_k: float
        k: int
        for k, phase in enumerate(c.phases):
            th = (theta - phase) % FOUR_PI
            s, cs, root, y_k, H_k, G1_k = kinematics(th, g)
            if c.spread:  # (E2): this cylinder's own clearance volume
                V_k = c.V_cl_k[k] + g.A_p * y_k
                dp = chamber_pressure(th, V_k, c.V_ivc_k[k], c) - c.p_amb
            else:
                dp = cylinder_pressure(th, y_k, c) - c.p_amb
            Dp = abs(dp)
            absH = abs(H_k)
            T_p += g.A_p * dp * H_k  # (3.26)
            sum_HG1 += H_k * G1_k
            sum_H2 += H_k * H_k
            sum_H += H_k
            # Ring friction (3.28)-(3.31): Stribeck-type coefficient z, mixed lubrication
            # +-90° about firing TDC (θ_k = 2π).
            L_r = c.K_1 * (c.K_2 + Dp)  # (3.30)
            z = math.sqrt(mu * w_floor * absH / L_r)  # (3.29)
            eta = c.c_1 - (c.c_1 - z) * abs(s) if 1.5 * math.pi <= th <= 2.5 * math.pi else z
            F = g.A_p * Dp - c.M_r * G1_k * omega * omega  # piston force on the pin
            # |F|/(eta + |G3|) with |G3| = S/(a|sin θ|), written without the division by sin θ
            # so the side-thrust term is exactly 0 at TDC/BDC.
            a_s = g.a * abs(s)
            side = abs(F) * a_s / (eta * a_s + root)
            T_f1 += eta * absH * (c.C_1 + c.C_2 * Dp + side)
            T_f2 += c.C_3 * mu * w * H_k * H_k  # (3.32)
            if 1.9 * math.pi <= th <= 2.4 * math.pi:
                # Mixed-lubrication bearing friction near firing TDC, (3.34)-(3.35).
                eta_bm = c.c_2 * (mu * w_floor / (Dp if Dp > 1.0 else 1.0)) ** (-1.0 / 3.0)
                G5_k = root / g.l
                T_f34 += eta_bm * c.r_b * abs(F) / G5_k * abs(math.cos(4.3 * math.pi - 2.0 * th))
            else:
                pd = phi_dot(cs, root, g)  # hydrodynamic bearings, (3.33) with G4
                T_f34 += c.C_4 + c.C_5 * mu * w * (1.0 + (1.0 + pd) ** 2 + pd * pd)
            T_f5 += valve * absH  # (3.37)
        self.T_p = T_p
        self.T_f1 = T_f1
        self.T_f2 = T_f2
        self.T_f34 = T_f34
        self.T_f5 = T_f5
        self.T_f6 = c.C_7 * math.sqrt(mu * w)  # (3.38), engine level (C_7 = 0 in Model 2)
        self.sum_HG1 = sum_HG1
        self.sum_H2 = sum_H2
        self.sum_H = sum_H

    @property
    def T_f(self) -> float:
        """Friction magnitude T_f of eq. 3.41 (Model 1) or eq. 3.43 (Model 2), >= 0."""
        return self.T_f1 + self.T_f2 + self.T_f34 + self.T_f5 + self.T_f6


def acceleration(terms: EngineTerms, omega: float, T_em: float, J: float, p: Any) -> float:
    """Crank angular acceleration θ̈ [rad/s²].

    Corrected form (E1) of MODEL.md §3.5 (eqs. 3.40/3.42 for Model 1, 3.44 for Model 2)::

        θ̈ = [T_em + T_p - T_f·tanh(θ̇/ω_s) - C_r·M_r·Σ H·G1·θ̇²] / [J + C_r·M_r·Σ H²]

    With ``p.thesis_literal`` the printed form is used instead:
    ``[... + C_r·M_r·Σ H·G1·θ̇²] / [J - C_r·M_r·Σ G2]`` (G2 = H), kept for thesis fidelity.
    ``J`` is J_e for Model 1 and the aggregate J = J_e + K_g²·J_em for Model 2 (eq. 3.21).
    """
    T_f = terms.T_f * math.tanh(omega / p.omega_s)
    recip = p.C_r * p.M_r * terms.sum_HG1 * omega * omega
    if p.thesis_literal:
        return (T_em + terms.T_p - T_f + recip) / (J - p.C_r * p.M_r * terms.sum_H)
    return (T_em + terms.T_p - T_f - recip) / (J + p.C_r * p.M_r * terms.sum_H2)
