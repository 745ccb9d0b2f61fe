"""Series-wound DC starter motor (MODEL.md §2, thesis §3.2 eqs. 3.11-3.21).

The series winding makes the flux proportional to the current, so back-EMF and torque are
``kappa·omega_em·I`` and ``kappa·I²`` with one constant kappa [H] (S1, S2 = eqs. 3.14, 3.15).

Both models deliver ``T_em`` *at the crankshaft* (MODEL.md §A), so the engine FMUs need no
starter parameters:

* Model 1 folds the pinion/ring gear into a crank-referred ``kappa_em`` and keeps the
  armature inductance as a state (S3 with the missing d/dt restored, erratum 6.1);
* Model 2 drops the inductance (algebraic current) and applies the gear ratio K_g and the
  motor's Coulomb friction inside the starter (S4, eqs. 3.18-3.20).
"""

from __future__ import annotations

import math
from typing import Any


def current_derivative_model1(I: float, U_b: float, omega: float, p: Any) -> float:
    """dI/dt of Model 1: L_em·dI/dt = U_b - R_em·I - kappa_em·omega·I, (S3) = eq. 3.16 corrected.

    ``kappa_em`` is crank-referred here (thesis §3.2.1), so ``omega`` is the engine speed.
    """
    return (U_b - p.R_em * I - p.kappa_em * omega * I) / p.L_em


def torque_model1(I: float, p: Any) -> float:
    """Crank torque of Model 1, T_em = kappa_em·I², (S2) = eq. 3.15 with the gear folded in."""
    return p.kappa_em * I * I


def circuit_resistance_model2(omega: float, p: Any) -> float:
    """Apparent resistance R_em + kappa_em·K_g·omega seen by the battery in Model 2 [Ohm].

    It is the ratio U_b/I of (S3) with L_em -> 0 and omega_em = K_g·omega (S4 = eq. 3.19).
    It turns non-positive only if the engine spins backwards faster than
    R_em/(kappa_em·K_g); the linear machine model is invalid there and the slave stops.
    """
    return p.R_em + p.kappa_em * p.K_g * omega


def current_model2(U_b: float, omega: float, p: Any) -> float:
    """Algebraic starter current of Model 2: I = U_b/(R_em + kappa_em·K_g·omega) (MODEL.md §2.1)."""
    return U_b / circuit_resistance_model2(omega, p)


def torque_model2(I: float, omega: float, p: Any) -> float:
    """Crank torque of Model 2: K_g·(kappa_em·I² - T_fric_em·sgn omega), eqs. 3.18-3.20 / (S5).

    The sign of the Coulomb friction is regularised with tanh(omega/omega_s) as for the engine
    friction (MODEL.md §3.6), so that standstill is a smooth, well-posed state.
    """
    return p.K_g * (p.kappa_em * I * I - p.T_fric_em * math.tanh(omega / p.omega_s))
