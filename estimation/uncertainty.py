"""Constant sensor offsets propagated into the parameter covariance (GUM type B).

The least-squares covariance s²(JᵀJ)⁻¹ (``estimation.optimiser.covariance``) describes white
measurement noise.  A constant offset δ_c of a sensor c (``estimation.sensors``) changes every
residual of a record together, r → r + δ_c·∂r/∂δ_c, and the fit follows it to first order:

    Δu = −(JᵀJ)⁻¹Jᵀ (∂r/∂δ_c) δ_c = −g_c δ_c,      g_c = J⁺ ∂r/∂δ_c          (Gauss-Newton)

so offsets with 1σ uncertainties σ_c, independent of each other and of the noise, add

    Cov(u) = s²(JᵀJ)⁻¹ + Σ_c σ_c² g_c g_cᵀ.

The sensitivity ∂r/∂δ_c is, for an *output* offset (U_b measured by the probe the residual
compares with), the output's column of its residual weights — ones for a residual in volts,
1/(σ_y√N_s) for a normalised one; for an *input* offset (the measured current that drives
Battery.fmu) it is −∂ŷ/∂δ, one extra simulation with the input shifted.  ``offset_covariance``
takes them as columns, so it serves the estimation stages and the diagnosis alike.
"""

from __future__ import annotations

import numpy as np

RCOND = 1e-9
"""Singular values below RCOND·s_max are left out of J⁺ (the same floor as the noise part:
such directions already carry an infinite variance there)."""


def offset_covariance(jac: np.ndarray, sensitivities: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Σ_c σ_c² g_c g_cᵀ with g_c = (JᵀJ)⁻¹Jᵀ s_c: the offsets' share of Cov(u), p × p.

    ``jac`` is the residuals' Jacobian in the scaled space (N × p), ``sensitivities`` the
    columns s_c = ∂r/∂δ_c (N × m, or N for one offset), ``sigma`` the offsets' 1σ (m).  Add
    the result to the noise part s²(JᵀJ)⁻¹ of the same scaled space.
    """
    J = np.asarray(jac, float)
    S = np.asarray(sensitivities, float).reshape(J.shape[0], -1)
    sig = np.asarray(sigma, float).reshape(-1)
    if S.shape[1] != sig.size:
        raise ValueError(f"{S.shape[1]} sensitivity columns but {sig.size} sigmas")
    u, s, vt = np.linalg.svd(J, full_matrices=False)
    keep = s > RCOND * (s[0] if s.size and s[0] > 0 else 1.0)
    G = (vt[keep].T / s[keep]) @ (u[:, keep].T @ S)  # p × m, column c = g_c
    Gs = G * sig
    return Gs @ Gs.T
