"""The estimation core's closing simulations (``estimation.optimiser.fit``): the Fit at the
space's start is optional (``start_fit``), and a diagnosis leaves it out (issue 24: two of a
diagnosis's simulations per least squares that nothing reported)."""

from __future__ import annotations

import numpy as np
from curve_problem import CurveProblem

from estimation.optimiser import fit
from estimation.space import FreeParameter, ParameterSpace


class _Decay(CurveProblem):
    """y = A_0·exp(−t/tau_1) with noise; counts its simulations."""

    arguments = ("A_0", "tau_1")

    def __init__(self) -> None:
        free = [
            FreeParameter("Battery", "A_0", 0.1, 5.0, False),
            FreeParameter("Battery", "tau_1", 0.1, 5.0, False),
        ]
        self.space = ParameterSpace(free, {"Battery": {"A_0": 1.0, "tau_1": 1.0}})
        self.t = np.linspace(0.0, 3.0, 200)
        rng = np.random.default_rng(4)
        self.y = self.model(2.0, 0.7) + 0.01 * rng.standard_normal(self.t.size)
        self.simulations = 0

    def model(self, a: float, tau: float) -> np.ndarray:
        return a * np.exp(-self.t / tau)

    def simulate(self, u):
        self.simulations += 1
        return super().simulate(u)


def test_fit_without_the_fit_at_the_start_saves_two_simulations() -> None:
    """As a diagnosis's fit, started elsewhere than the space's start (a grid point)."""
    full, lean = _Decay(), _Decay()
    u0 = full.space.scale([1.5, 1.0])
    a = fit(full, x0=u0, fd_scheme="central")
    b = fit(lean, x0=u0, fd_scheme="central", start_fit=False)
    assert full.simulations - lean.simulations == 2  # residuals and Fit at the start
    assert a.start_fit and b.start_fit == {}
    assert np.array_equal(a.u, b.u) and a.fit == b.fit and a.nfev == b.nfev + 1
    assert abs(b.x[0] - 2.0) < 0.02 and abs(b.x[1] - 0.7) < 0.01
