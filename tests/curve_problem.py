"""A fake record for the estimation tests: a closed-form curve in place of the co-simulation.

The optimiser, the joint fit and the identifiability checks only ask a problem for its
residuals (``evaluate``), its simulated and measured signals and its Fit figures; a curve
y = model(Battery parameters)(t) on the ``U_b`` output answers all of them in microseconds,
so the tests can pose problems whose answer is known in closed form.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from estimation.residuals import Evaluation, fit_figures
from estimation.space import ParameterSpace


class CurveProblem(ABC):
    """Subclasses set ``arguments`` (Battery parameter names, in the order ``model`` takes
    them), ``self.t`` and ``self.y``, and define ``model``."""

    outputs = ("U_b",)
    arguments: tuple[str, ...] = ()
    space: ParameterSpace
    t: np.ndarray
    y: np.ndarray

    @abstractmethod
    def model(self, *values: float) -> np.ndarray:
        """The noise-free curve at these parameter values, on ``self.t``."""

    def simulate(self, u):
        p = self.space.to_parameters(u)["Battery"]
        return {"time": self.t, "U_b": self.model(*(p[name] for name in self.arguments))}

    def measured(self):
        return {"time": self.t, "U_b": self.y}

    def evaluate(self, u):
        return Evaluation(self.y - self.simulate(u)["U_b"])

    def fit(self, u):
        return {"U_b": fit_figures(self.y, self.simulate(u)["U_b"])}
