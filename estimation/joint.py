"""Combining records with shared parameters: their joint residuals, the joint fit's start and
the GLS combination.

The thesis combined per-record estimates by (4.1), one parameter at a time.  On the cranking
stage that fails: the friction constants of (3.43) trade off against each other and against
the inertia J differently at each temperature, so the per-parameter weighted mixture of
records' estimates fits no record (held-out rpm Fit 37–93 % on a Model 2 campaign, against
96–98 % per record).  Two remedies that use each record's *whole* information:

* the **joint fit** (``JointResiduals``, driven by ``joint_fit``): one least-squares fit of
  all estimation records with shared parameters, each record at its own operating point
  (T_amb, SOC_0).  It starts from the best of the per-record estimates, the (4.1) set and
  the start values, judged by the joint cost (``choose_start``): the per-record fits have
  run their global phase already, and one of them usually lies in the joint basin;
* the **GLS combination** (``information_combination``): the full-covariance generalisation
  of (4.1), θ̂ = (Σ Fᵢ)⁺ Σ Fᵢ θ̂ᵢ with Fᵢ = JᵢᵀJᵢ/sᵢ² the Fisher information of record i in
  the scaled space — one Gauss–Newton step of the joint fit linearised at each record's own
  estimate, at no simulation cost.  It is exact when the records' residuals are linear in the
  parameters, and it is what (4.1) becomes when the correlations are kept.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from .optimiser import RANK_RCOND, EvaluationCache, Evaluator
from .residuals import Evaluation, fit_figures
from .space import ParameterSpace


def choose_start(
    residuals: Any,
    candidates: dict[str, np.ndarray],
    executor: Executor | None,
    checkpoint: Path,
) -> tuple[str, np.ndarray, dict[str, float]]:
    """The candidate with the lowest joint cost ½‖r‖²: (its label, point, cost per label).

    The evaluations go into the joint fit's own checkpoint file, so the fit that follows
    finds its start point computed and a resumed run recomputes nothing.
    """
    cache = EvaluationCache(checkpoint)
    try:
        evaluations = Evaluator(residuals, executor, cache).many(list(candidates.values()))
    finally:
        cache.close()
    costs = {
        label: (0.5 * float(ev.r @ ev.r) if ev.error is None else float("inf"))
        for label, ev in zip(candidates, evaluations, strict=True)
    }
    best = min(costs, key=lambda k: costs[k])
    return best, candidates[best], costs


def information_combination(
    space: ParameterSpace, fits: Sequence[Any]
) -> tuple[dict[str, float], dict[str, float | None]]:
    """GLS combination of per-record fits (``FitResult``s over ``space`` or a subset of it):
    (value per parameter, std per parameter — None where the records together do not see it).

    u = u₀ + (Σ Fᵢ)⁺ Σ Fᵢ (uᵢ − u₀) in the scaled space, Fᵢ = JᵢᵀJᵢ/sᵢ², sᵢ² = SSRᵢ/(Nᵢ − p);
    a parameter a record kept fixed (``--fix-undetermined``) carries no information from it.
    Directions no record sees (singular values of Σ Fᵢ below RANK_RCOND of the largest) keep
    the start value u₀, instead of the pseudo-inverse's zero (which in log10 scaling is 1).
    """
    names = space.names
    u0 = space.x0()
    p = len(names)
    info = np.zeros((p, p))
    moment = np.zeros(p)
    for res in fits:
        idx = [names.index(n) for n in res.names]
        s2 = res.ssr / max(res.N - res.p, 1)
        F = np.zeros((p, p))
        F[np.ix_(idx, idx)] = res.jac.T @ res.jac / s2
        du = np.zeros(p)
        du[idx] = res.u - u0[idx]
        info += F
        moment += F @ du
    w, v = np.linalg.eigh(info)
    seen = w > RANK_RCOND * max(float(w.max()), 1e-300)
    inv = (v[:, seen] / w[seen]) @ v[:, seen].T
    u = u0 + inv @ moment
    lower, upper = space.bounds
    u = np.clip(u, lower, upper)
    blind = np.abs(v[:, ~seen]).max(axis=1) > 1e-3 if (~seen).any() else np.zeros(p, bool)
    d = space.dvalue_du(u)
    std = np.sqrt(np.clip(np.diag(inv), 0.0, None)) * np.abs(d)
    values = dict(zip(names, space.unscale(u).tolist(), strict=True))
    stds = {n: (None if blind[i] else float(std[i])) for i, n in enumerate(names)}
    return values, stds


class JointResiduals:
    """Several records with shared free parameters: their residual vectors concatenated
    (each record keeps its own operating point, e.g. SOC_0, in its base)."""

    def __init__(self, parts: list[Any], space: ParameterSpace) -> None:
        self.parts = parts
        self.space = space
        self.outputs = parts[0].outputs
        self.label = "joint"

    def evaluate(self, u: np.ndarray):
        return self.combine([p.evaluate(u) for p in self.parts])

    def split(self, method: str) -> tuple[str, Callable[[list[Any]], Any]]:
        """How ``method(u)`` of the whole comes from its parts: (the method each part runs at
        u, the join of their results in ``parts`` order).  ``optimiser.Evaluator`` sends the
        parts to the workers one by one and joins them here."""
        return {
            "evaluate": ("evaluate", self.combine),
            "fit": ("simulate", self.figures),
            "offset_sensitivities": ("offset_sensitivities", self.join_offsets),
        }[method]

    @staticmethod
    def combine(evs: list[Any]):
        """The joint evaluation from its parts' evaluations at one point."""
        errors = [e.error for e in evs if e.error is not None]
        return Evaluation(np.concatenate([e.r for e in evs]), errors[0] if errors else None)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        return self.evaluate(u).r

    def offset_sensitivities(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """Each record's sensor offsets are its own (independent between records): its
        columns, zero outside its block of the concatenated residuals.  Described per channel
        with the largest σ and the number of records."""
        if not all(hasattr(p, "offset_sensitivities") for p in self.parts):
            return np.zeros((0, 0)), np.zeros(0), {}
        return self.join_offsets([p.offset_sensitivities(u) for p in self.parts])

    @staticmethod
    def join_offsets(blocks: list[tuple[np.ndarray, np.ndarray, dict]]):
        """The joint offset sensitivities from the parts' (columns, σ, described)."""
        rows = sum(S.shape[0] for S, _, _ in blocks)
        columns, sigma, described = [], [], {}
        start = 0
        for S, sig, desc in blocks:
            for k in range(S.shape[1]):
                col = np.zeros(rows)
                col[start : start + S.shape[0]] = S[:, k]
                columns.append(col)
            sigma.extend(sig.tolist())
            for channel, d in desc.items():
                seen = described.setdefault(channel, {**d, "records": 0})
                seen["sigma"] = max(seen["sigma"], d["sigma"])
                seen["records"] += 1
            start += S.shape[0]
        if not columns:
            return np.zeros((rows, 0)), np.zeros(0), {}
        return np.column_stack(columns), np.array(sigma), described

    def fit(self, u: np.ndarray) -> dict[str, dict[str, float]]:
        return self.figures([p.simulate(u) for p in self.parts])

    def figures(self, sims: list[dict[str, np.ndarray]]) -> dict[str, dict[str, float]]:
        """Fit %, NRMSE, MSE of the concatenated records from the parts' simulations."""
        measured: dict[str, list[np.ndarray]] = {}
        simulated: dict[str, list[np.ndarray]] = {}
        for p, s in zip(self.parts, sims, strict=True):
            m = p.measured()
            for k in self.outputs:
                measured.setdefault(k, []).append(m[k])
                simulated.setdefault(k, []).append(s[k])
        return {
            k: fit_figures(np.concatenate(measured[k]), np.concatenate(simulated[k]))
            for k in self.outputs
        }
