"""Slider-crank kinematics and the geometric functions H, G1...G5 (MODEL.md §3.2, eq. 3.25).

The thesis names H, G1...G5 but never defines G1 and G3-G5; MODEL.md §3.2 derives them:

* ``y(θ)  = a(1 - cos θ) + l - S(θ)``, ``S(θ) = sqrt(l² - a² sin² θ)``: piston travel from TDC,
  positive downwards;
* ``H  = dy/dθ`` (= eq. 3.25), ``G2 = H``, ``G1 = d²y/dθ²`` (so that ÿ = G1·θ̇² + G2·θ̈);
* ``G3 = cot φ = S/(a sin θ)`` (side-thrust lever), ``G4 = 1 + (1 + φ')² + φ'²`` (Petroff sum of
  main, big-end and small-end bearings), ``G5 = cos φ = S/l`` (rod force), with
  ``sin φ = λ sin θ`` and ``λ = a/l``.

All functions have period 2π in θ; the 4π cycle only matters for the valves (engine.py).
"""

from __future__ import annotations

import math
from typing import Any


class CrankGeometry:
    """Constants derived once from bore ``B``, stroke ``S``, rod ``l``, compression ``r_c``.

    Derived per MODEL.md §3.1: ``a = S/2``, ``A_p = πB²/4``, ``V_d = A_p·S``,
    ``V_cl = V_d/(r_c - 1)`` (clearance volume; the thesis's V_c, renamed so that it does not
    clash with the battery's RC voltage).
    """

    def __init__(self, p: Any) -> None:
        self.a = 0.5 * p.S
        self.l = p.l
        self.a2 = self.a * self.a
        self.a4 = self.a2 * self.a2
        self.l2 = self.l * self.l
        self.lam = self.a / self.l
        self.A_p = 0.25 * math.pi * p.B * p.B
        self.V_d = self.A_p * p.S
        self.V_cl = self.V_d / (p.r_c - 1.0)


def kinematics(theta: float, g: CrankGeometry) -> tuple[float, float, float, float, float, float]:
    """Return ``(sin θ, cos θ, S(θ), y, H, G1)`` in one pass (the engine's hot path).

    G1 is the exact second derivative of y (MODEL.md §3.2), not the approximation
    ``a(cos θ + λ cos 2θ)`` that the thesis uses inside eq. 3.35.
    """
    s = math.sin(theta)
    c = math.cos(theta)
    root = math.sqrt(g.l2 - g.a2 * s * s)
    y = g.a * (1.0 - c) + g.l - root
    H = g.a * s + g.a2 * s * c / root
    G1 = g.a * c + g.a2 * (c * c - s * s) / root + g.a4 * s * s * c * c / (root * root * root)
    return s, c, root, y, H, G1


def y(theta: float, g: CrankGeometry) -> float:
    """Piston travel from TDC [m], positive towards the crank (MODEL.md §3.2)."""
    return kinematics(theta, g)[3]


def H(theta: float, g: CrankGeometry) -> float:
    """Torque lever H(θ) = dy/dθ [m], eq. 3.25 (= G2)."""
    return kinematics(theta, g)[4]


def G1(theta: float, g: CrankGeometry) -> float:
    """G1(θ) = d²y/dθ² [m] (MODEL.md §3.2)."""
    return kinematics(theta, g)[5]


def G3_abs(theta: float, g: CrankGeometry) -> float:
    """|G3(θ)| = |cot φ| = S(θ)/(a |sin θ|); infinite at TDC/BDC (side thrust vanishes there)."""
    s, _, root, _, _, _ = kinematics(theta, g)
    return math.inf if s == 0.0 else root / (g.a * abs(s))


def phi_dot(cos_theta: float, root: float, g: CrankGeometry) -> float:
    """Rod angular rate per crank angle φ' = λ cos θ / sqrt(1 - λ² sin² θ) = λ l cos θ / S(θ)."""
    return g.lam * g.l * cos_theta / root


def G4(theta: float, g: CrankGeometry) -> float:
    """Petroff bearing sum G4(θ) = 1 + (1 + φ')² + φ'² (MODEL.md §3.2, DERIVED)."""
    _, c, root, _, _, _ = kinematics(theta, g)
    pd = phi_dot(c, root, g)
    return 1.0 + (1.0 + pd) ** 2 + pd * pd


def G5(theta: float, g: CrankGeometry) -> float:
    """G5(θ) = cos φ = S(θ)/l: dividing the piston force by it gives the rod force (eq. 3.35)."""
    return kinematics(theta, g)[2] / g.l


def volume(theta: float, g: CrankGeometry) -> float:
    """Cylinder volume V(θ) = V_cl + A_p·y(θ) [m³], eq. 3.22's V."""
    return g.V_cl + g.A_p * y(theta, g)
