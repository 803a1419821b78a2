"""Optimizers over action sequences. They see only a cost function (mbrl-lib's rule).

``optimize(cost_fn, lower, upper, horizon, rng)`` minimises ``cost_fn((K, H, 3)) -> (K,)``
within box bounds and returns the best sequence found. A NaN or infinite cost never wins:
it is ranked +inf, counted and reported (mbrl-lib's CEM ranks NaN near the top instead).

Every optimizer evaluates at most ``n_samples`` candidates per ``optimize`` call in all, over
all its iterations, and returns a sequence whose cost it evaluated (the returned cost is that
sequence's). All randomness comes from ``rng``. The components of an action mean nothing to
an optimizer: ``[roll, pitch, z]`` or ``[roll, pitch, depth]`` are just a box.

Random shooting and CEM hold no state. iCEM and MPPI warm-start each plan from the previous
one (shifted by one step), so they remember between calls within an episode; ``reset()``
forgets that, and whoever runs episodes calls it at the start of each (a no-op for the others).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pipeline.types import ActionSequences, FloatArray

CostFn = Callable[[ActionSequences], FloatArray]

MIN_STD_FRAC = 0.02
"""Floor of CEM's and iCEM's sampling std as a fraction of the bounds' width: without it the
elites of a few iterations collapse to a point and the later populations stop exploring."""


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

    def reset(self) -> None:
        """Forget everything carried from earlier calls (call it at the start of an episode)."""
        ...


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


def powerlaw_noise(beta: float, shape: tuple[int, ...], rng: np.random.Generator) -> FloatArray:
    """Gaussian noise whose power spectrum along the last axis goes as ``1 / f**beta``.

    ``beta = 0`` is white noise, 1 pink, 2 red (Brownian-like: neighbouring entries move
    together). The algorithm of Timmer & Koenig (1995) as in the ``colorednoise`` package that
    iCEM (Pinneri et al. 2020) uses: scale the Fourier coefficients of white noise by
    ``f ** (-beta / 2)`` and transform back; the zero frequency takes the lowest non-zero one's
    scale. Every entry has exactly unit variance (colorednoise's normalisation leaves the zero
    frequency out, which matters on short axes). The noise is periodic along the axis, so the
    first and last entries correlate as neighbours do. With the MPC's short horizon (H = 5: the
    frequencies 0, 0.2, 0.4) the colour only shifts power from step-to-step changes to a common
    offset of the whole sequence (beta = 2: neighbours correlate by 0.35); with H = 1 every
    beta gives white noise.

    Parameters
    ----------
    beta : spectral exponent, >= 0
    shape : (..., n) shape of the result; the colour runs along the last axis
    """
    n = int(shape[-1])
    if n < 2 or beta == 0.0:
        return rng.standard_normal(shape)
    f = np.fft.rfftfreq(n)
    scale = f.copy()
    scale[0] = f[1]  # f_min = 1 / n
    scale = scale ** (-beta / 2.0)
    coeff_shape = (*shape[:-1], len(f))
    real = rng.standard_normal(coeff_shape) * scale
    imag = rng.standard_normal(coeff_shape) * scale
    nyquist = n % 2 == 0
    if nyquist:  # the Nyquist coefficient of an even n is real
        imag[..., -1] = 0.0
        real[..., -1] *= np.sqrt(2.0)
    imag[..., 0] = 0.0
    real[..., 0] *= np.sqrt(2.0)
    # Exact variance of every entry of the inverse transform, the zero frequency included
    # (colorednoise leaves it out, which overstates the std by 18 % at n = 5, beta = 2).
    inner = scale[1:-1] if nyquist else scale[1:]
    var = 2.0 * scale[0] ** 2 + 4.0 * np.sum(inner**2) + (2.0 * scale[-1] ** 2 if nyquist else 0.0)
    return np.fft.irfft(real + 1j * imag, n=n, axis=-1) * (n / np.sqrt(var))


def _shift(sequences: FloatArray, last: FloatArray) -> FloatArray:
    """``(n, H, 3)`` sequences moved one step earlier, ``last`` ``(n, 3)`` or ``(3,)`` the freed last step."""
    out = np.empty_like(sequences)
    out[:, :-1] = sequences[:, 1:]
    out[:, -1] = last
    return out


def _start(memory: FloatArray | None, shape: tuple[int, int], lo: FloatArray, hi: FloatArray) -> FloatArray:
    """The mean a plan starts from: the remembered one (clipped to this call's box) if it has
    ``shape``, else the box centre."""
    if memory is not None and memory.shape == shape:
        return np.clip(memory, lo, hi)
    return np.broadcast_to((lo + hi) / 2.0, shape).copy()


def _split_budget(n_samples: int, iterations: int, decay: float, smallest: int) -> list[int]:
    """Population sizes ``N_i ~ N_0 decay**-i`` that sum to exactly ``n_samples``, each at
    least ``smallest``; fewer iterations where the budget cannot feed them all."""
    iterations = max(1, min(iterations, n_samples // smallest))
    weights = float(decay) ** -np.arange(iterations, dtype=np.float64)
    sizes = np.maximum(np.floor(n_samples * weights / weights.sum()).astype(int), smallest)
    while sizes.sum() > n_samples:  # the floor of `smallest` overshot: take from the largest
        sizes[int(np.argmax(sizes))] -= 1
    sizes[0] += n_samples - int(sizes.sum())
    return [int(s) for s in sizes]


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

    def reset(self) -> None:
        """Nothing to forget: random shooting holds no state."""


@dataclass(frozen=True)
class CEM:
    """Cross-entropy method at the same budget: ``n_samples`` split over ``iterations`` (fewer
    where K < 2 x iterations, so that it never evaluates more than K).

    The first population is uniform (as random shooting); each next one is Gaussian around
    the elites' mean and standard deviation, clipped to the bounds, with the best sequence so
    far carried over so that the result is never worse than the first population's best.
    """

    n_samples: int = 1000
    iterations: int = 4
    elite_frac: float = 0.1
    min_std_frac: float = MIN_STD_FRAC
    """Floor of the sampling std as a fraction of the bounds' width (keeps exploring)."""

    def optimize(
        self, cost_fn: CostFn, lower: FloatArray, upper: FloatArray, horizon: int, rng: np.random.Generator
    ) -> OptimizerResult:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        iterations = max(1, min(self.iterations, self.n_samples // 2))  # at most K in all
        per_iter = max(2, self.n_samples // iterations)
        n_elite = max(1, round(self.elite_frac * per_iter))
        candidates = uniform_sequences(lo, hi, per_iter, horizon, rng)
        mean = np.zeros_like(candidates[0])
        std = np.ones_like(candidates[0])
        best_seq, best_cost = candidates[0].copy(), np.inf
        n_eval = n_bad = 0
        for it in range(iterations):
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

    def reset(self) -> None:
        """Nothing to forget: CEM holds no state."""


@dataclass
class ICEM:
    """Improved CEM (Pinneri et al. 2020, as mbrl-lib's ``ICEMOptimizer``) at the same budget.

    Per plan: ``iterations`` Gaussian populations around a mean (the box centre, or the
    previous plan's final mean shifted by one step with the box centre appended), their noise
    coloured along the horizon (:func:`powerlaw_noise` with ``noise_beta``) and clipped to the
    bounds. The population shrinks by ``decay`` each iteration, the sizes summing to exactly
    ``n_samples``. Elites are the best ``elite_frac`` of the first population's size; each
    next iteration ranks its new candidates together with the best ``keep_elites_frac`` of the
    previous elites (their costs known, not evaluated again); the last one evaluates the mean
    itself. The first population of a plan holds the previous plan's kept elites shifted by
    one step (the freed last step drawn uniformly), evaluated afresh since the state moved on.
    Mean and std move with ``momentum``. The result is the best sequence evaluated.

    State between calls (the shifted mean and elites) lives in this object until
    :meth:`reset`; a state of another horizon is ignored.
    """

    n_samples: int = 1000
    iterations: int = 4
    elite_frac: float = 0.1
    keep_elites_frac: float = 0.3
    noise_beta: float = 2.0
    decay: float = 1.25
    """Population decay gamma: ``N_i`` proportional to ``gamma ** -i`` (Pinneri: 1.25)."""
    init_std_frac: float = 0.5
    """Initial std of every component, as a fraction of the bounds' width."""
    momentum: float = 0.1
    """New mean = (1 - momentum) elites' mean + momentum old mean (Pinneri: 0.1), the same for the std."""
    min_std_frac: float = MIN_STD_FRAC
    _mean: FloatArray | None = field(default=None, init=False, repr=False, compare=False)
    _elites: FloatArray | None = field(default=None, init=False, repr=False, compare=False)

    def reset(self) -> None:
        """Forget the previous plan's mean and elites: the next plan starts from the box centre."""
        self._mean = None
        self._elites = None

    def optimize(
        self, cost_fn: CostFn, lower: FloatArray, upper: FloatArray, horizon: int, rng: np.random.Generator
    ) -> OptimizerResult:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        width, shape = hi - lo, (horizon, lo.shape[0])
        sizes = _split_budget(self.n_samples, self.iterations, self.decay, 2)
        n_elite = max(1, min(round(self.elite_frac * sizes[0]), sizes[-1]))
        n_keep = round(self.keep_elites_frac * n_elite)
        mean = _start(self._mean, shape, lo, hi)
        warm = self._mean is not None and self._mean.shape == shape
        carried = self._elites if warm and self._elites is not None else np.empty((0, *shape))
        std = np.broadcast_to(self.init_std_frac * width, shape).copy()
        kept, kept_costs = np.empty((0, *shape)), np.empty(0)
        best_seq: FloatArray | None = None
        best_cost, n_eval, n_bad = np.inf, 0, 0
        for it, size in enumerate(sizes):
            noise = powerlaw_noise(self.noise_beta, (size, shape[1], horizon), rng).transpose(0, 2, 1)
            candidates = np.clip(mean + std * noise, lo, hi)
            if it == 0 and len(carried):
                m = min(len(carried), n_keep, size)
                fresh = lo + width * rng.random((m, shape[1]))
                candidates[:m] = np.clip(_shift(carried[:m], fresh), lo, hi)
            if it == len(sizes) - 1:
                candidates[-1] = mean
            costs, bad = _sanitize(cost_fn(candidates))
            n_eval, n_bad = n_eval + size, n_bad + bad
            pool = np.concatenate([kept, candidates])
            pool_costs = np.concatenate([kept_costs, costs])
            order = np.argsort(pool_costs, kind="stable")
            if best_seq is None or pool_costs[order[0]] < best_cost:
                best_cost, best_seq = float(pool_costs[order[0]]), pool[order[0]].copy()
            elites = pool[order[:n_elite]]
            mean = (1.0 - self.momentum) * elites.mean(axis=0) + self.momentum * mean
            std = (1.0 - self.momentum) * elites.std(axis=0) + self.momentum * std
            std = np.maximum(std, self.min_std_frac * width)
            kept, kept_costs = pool[order[:n_keep]], pool_costs[order[:n_keep]]
        assert best_seq is not None  # sizes is never empty
        remember = horizon > 1  # with H = 1 nothing of a plan is left for the next step
        self._mean = _shift(mean[None], (lo + hi) / 2.0)[0] if remember else None
        self._elites = kept.copy() if remember else None
        return OptimizerResult(best_seq, best_cost, n_eval, n_bad)


@dataclass
class MPPI:
    """Model predictive path integral control (Williams et al. 2017) at the same budget.

    Per plan, ``iterations`` populations of Gaussian perturbations (std ``noise_std_frac`` of
    the bounds' width) around a mean sequence: the box centre, or the previous plan's result
    shifted by one step with the box centre appended. Each population's first candidate is
    the mean itself; the next mean is the average of the population weighted by
    ``exp(-(c - c_min) / lambda)`` (:func:`mppi_weights`). The cost scale changes by orders
    over an episode (mm^2 of shape error, 1000s of penalties), so ``lambda = temperature x
    (the population's 10th-percentile cost - c_min)``: a candidate at that percentile weighs
    ``exp(-1 / temperature)`` of the best. One evaluation is kept for the final mean; the
    result is the best sequence evaluated, the final mean included. NaN or infinite costs
    weigh 0. The shifted result stays in this object until :meth:`reset`.
    """

    n_samples: int = 1000
    iterations: int = 2
    temperature: float = 1.0
    noise_std_frac: float = 0.25
    _mean: FloatArray | None = field(default=None, init=False, repr=False, compare=False)

    def reset(self) -> None:
        """Forget the previous plan: the next one starts from the box centre."""
        self._mean = None

    def optimize(
        self, cost_fn: CostFn, lower: FloatArray, upper: FloatArray, horizon: int, rng: np.random.Generator
    ) -> OptimizerResult:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        shape = (horizon, lo.shape[0])
        mean = _start(self._mean, shape, lo, hi)
        std = self.noise_std_frac * (hi - lo)
        best_seq: FloatArray | None = None
        best_cost, n_eval, n_bad = np.inf, 0, 0

        def evaluate(candidates: FloatArray) -> FloatArray:
            nonlocal best_seq, best_cost, n_eval, n_bad
            costs, bad = _sanitize(cost_fn(candidates))
            n_eval, n_bad = n_eval + len(candidates), n_bad + bad
            i = int(np.argmin(costs))
            if best_seq is None or costs[i] < best_cost:
                best_cost, best_seq = float(costs[i]), candidates[i].copy()
            return costs

        for size in _split_budget(self.n_samples - 1, self.iterations, 1.0, 2):
            candidates = np.clip(mean + std * rng.standard_normal((size, *shape)), lo, hi)
            candidates[0] = mean
            costs = evaluate(candidates)
            if np.isfinite(costs).any():
                mean = np.tensordot(mppi_weights(costs, self.temperature), candidates, axes=1)
        evaluate(mean[None].copy())
        assert best_seq is not None
        self._mean = _shift(best_seq[None], (lo + hi) / 2.0)[0] if horizon > 1 else None
        return OptimizerResult(best_seq, best_cost, n_eval, n_bad)


def mppi_weights(costs: FloatArray, temperature: float) -> FloatArray:
    """``(K,)`` MPPI weights summing to 1 of ``(K,)`` costs with at least one finite.

    ``exp(-(c - c_min) / lambda)`` with ``lambda = temperature x (10th percentile - c_min)``
    of the finite costs; NaN or infinite costs weigh 0; where the lowest tenth ties, the
    tied minima share the weight.
    """
    finite = np.isfinite(costs)
    c = np.where(finite, costs, np.inf)
    c_min = c[finite].min()
    lam = temperature * (np.percentile(c[finite], 10.0) - c_min)
    if lam > 0.0:
        w = np.exp(-(c - c_min) / lam)
    else:
        w = (c == c_min).astype(np.float64)
    return w / w.sum()


OPTIMIZERS = ("random_shooting", "cem", "icem", "mppi")
"""Names :func:`make_optimizer` knows."""


def make_optimizer(
    name: str,
    n_samples: int,
    iterations: int = 4,
    elite_frac: float = 0.1,
    *,
    icem_iterations: int = 4,
    icem_elite_frac: float = 0.1,
    icem_keep_elites_frac: float = 0.3,
    icem_noise_beta: float = 2.0,
    icem_decay: float = 1.25,
    mppi_iterations: int = 2,
    mppi_temperature: float = 1.0,
    mppi_noise_std_frac: float = 0.25,
) -> Optimizer:
    """One of :data:`OPTIMIZERS` at a budget of ``n_samples`` candidates per plan.

    ``iterations`` and ``elite_frac`` are CEM's; the keyword-only settings iCEM's and MPPI's.
    Each call builds a fresh optimizer (no state from any earlier one).
    """
    if name == "random_shooting":
        return RandomShooting(n_samples)
    if name == "cem":
        return CEM(n_samples, iterations, elite_frac)
    if name == "icem":
        return ICEM(
            n_samples, icem_iterations, icem_elite_frac, icem_keep_elites_frac, icem_noise_beta, icem_decay
        )
    if name == "mppi":
        return MPPI(n_samples, mppi_iterations, mppi_temperature, mppi_noise_std_frac)
    raise ValueError(f"unknown optimizer {name!r} ({', '.join(OPTIMIZERS)})")
