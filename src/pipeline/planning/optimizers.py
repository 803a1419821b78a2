"""Optimizers over action sequences. They see only a cost function (mbrl-lib's rule).

``optimize(cost_fn, lower, upper, horizon, rng)`` minimises ``cost_fn((K, H, 3)) -> (K,)``
within box bounds and returns the best sequence found. A NaN or infinite cost never wins:
it is ranked +inf, counted and reported (mbrl-lib's CEM ranks NaN near the top instead).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pipeline.types import ActionSequences, FloatArray

CostFn = Callable[[ActionSequences], FloatArray]


@dataclass(frozen=True)
class OptimizerResult:
    """The best sequence an optimizer found."""

    sequence: FloatArray
    """``(H, 3)`` best action sequence."""
    cost: float
    """Its cost (+inf when no candidate had a finite cost)."""
    n_evaluated: int
    """Candidates evaluated in all."""
    n_invalid: int
    """Candidates whose cost was NaN or infinite."""


class Optimizer(Protocol):
    def optimize(
        self, cost_fn: CostFn, lower: FloatArray, upper: FloatArray, horizon: int, rng: np.random.Generator
    ) -> OptimizerResult: ...


def _sanitize(costs: FloatArray) -> tuple[FloatArray, int]:
    c = np.asarray(costs, dtype=np.float64)
    bad = ~np.isfinite(c)
    return np.where(bad, np.inf, c), int(bad.sum())


def uniform_sequences(
    lower: FloatArray, upper: FloatArray, n: int, horizon: int, rng: np.random.Generator
) -> FloatArray:
    """``(n, H, 3)`` sequences drawn uniformly within ``[lower, upper]`` ``(3,)``."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    return lo + (hi - lo) * rng.random((n, horizon, lo.shape[0]))


@dataclass(frozen=True)
class RandomShooting:
    """Random shooting (the paper's planner): K uniform sequences, keep the best."""

    n_samples: int = 1000

    def optimize(
        self, cost_fn: CostFn, lower: FloatArray, upper: FloatArray, horizon: int, rng: np.random.Generator
    ) -> OptimizerResult:
        candidates = uniform_sequences(lower, upper, self.n_samples, horizon, rng)
        costs, n_bad = _sanitize(cost_fn(candidates))
        best = int(np.argmin(costs))
        return OptimizerResult(candidates[best].copy(), float(costs[best]), self.n_samples, n_bad)


@dataclass(frozen=True)
class CEM:
    """Cross-entropy method at the same budget: ``n_samples`` split over ``iterations``.

    The first population is uniform (as random shooting); each next one is Gaussian around
    the elites' mean and standard deviation, clipped to the bounds, with the best sequence so
    far carried over so that the result is never worse than the first population's best.
    """

    n_samples: int = 1000
    iterations: int = 4
    elite_frac: float = 0.1
    min_std_frac: float = 0.02
    """Floor of the sampling std as a fraction of the bounds' width (keeps exploring)."""

    def optimize(
        self, cost_fn: CostFn, lower: FloatArray, upper: FloatArray, horizon: int, rng: np.random.Generator
    ) -> OptimizerResult:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        per_iter = max(2, self.n_samples // self.iterations)
        n_elite = max(1, round(self.elite_frac * per_iter))
        candidates = uniform_sequences(lo, hi, per_iter, horizon, rng)
        mean = np.zeros_like(candidates[0])
        std = np.ones_like(candidates[0])
        best_seq, best_cost = candidates[0].copy(), np.inf
        n_eval = n_bad = 0
        for it in range(self.iterations):
            if it > 0:
                candidates = np.clip(mean + std * rng.standard_normal((per_iter, *mean.shape)), lo, hi)
                candidates[0] = best_seq
            costs, bad = _sanitize(cost_fn(candidates))
            n_eval += len(candidates)
            n_bad += bad
            order = np.argsort(costs, kind="stable")
            if costs[order[0]] < best_cost:
                best_cost, best_seq = float(costs[order[0]]), candidates[order[0]].copy()
            elites = candidates[order[:n_elite]]
            mean = elites.mean(axis=0)
            std = np.maximum(elites.std(axis=0), self.min_std_frac * (hi - lo))
        return OptimizerResult(best_seq, best_cost, n_eval, n_bad)


def make_optimizer(name: str, n_samples: int, iterations: int = 4, elite_frac: float = 0.1) -> Optimizer:
    """``random_shooting`` or ``cem`` at a budget of ``n_samples`` candidates per plan."""
    if name == "random_shooting":
        return RandomShooting(n_samples)
    if name == "cem":
        return CEM(n_samples, iterations, elite_frac)
    raise ValueError(f"unknown optimizer {name!r} (random_shooting or cem)")
