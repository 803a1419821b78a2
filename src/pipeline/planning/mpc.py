"""Model predictive control of the cutting-surface sequence (paper, section III-B).

Each step: roll K candidate sequences of H planes through the CSAM, score them with the
cost of :mod:`pipeline.planning.rollout`, let the optimizer pick the best, execute its first
plane, re-plan at the next step. The variance weight follows the paper's eq. 7,
``eta = alpha (d_CD(s_t, target) / d_CD(s_L_init, s_L_target)) ** beta``, where ``s_L`` is
the shape the CSDM was trained on.

Past the paper, all optional: candidates may be drawn as depths below the shape's surface
(``depth_sampling="surface"``, every plane touches material), protective stops priced by
their expected cost (``price_stops``), and a part called finished when no evaluated candidate
is predicted to lower the shape error by more than ``finish_improvement``: nothing is cut then.
With ``first_cut``, a best sequence that opens with planes touching nothing is executed from its
first plane that cuts: a plane that removes nothing leaves the state as it was, so the rest of
the sequence is predicted the same whether the idle planes are spent or not, and spending them
wastes steps (random shooting under fixed sampling chose such sequences in 20 % of the first 10
steps on objects B and C). The planner keeps no state between calls; an optimizer that does
(iCEM's kept elites) is reset by :meth:`MPC.reset` at the start of an episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import chamfer
from pipeline.models.deviation import DeviationModel
from pipeline.planning.optimizers import Optimizer
from pipeline.planning.rollout import Rollout, RolloutEvaluator
from pipeline.types import Cloud, FloatArray

DEPTH_SAMPLINGS = ("fixed", "surface")
MIN_FRACTION = 0.01
"""Surface sampling's smallest fraction of the way down: at least 0.03 mm below the top with the
3 mm margin, so that a candidate an optimizer clips to its bound still cuts."""


@dataclass(frozen=True)
class Plan:
    """The outcome of one planning step."""

    action: FloatArray
    """``(3,)`` the plane to command now, ``[roll, pitch, z]`` (z resolved from the depth)."""
    sequence: FloatArray
    """``(H, 3)`` the best sequence as the optimizer saw it (depths with ``surface``)."""
    cost: float
    eta: float
    n_invalid: int
    """Candidates whose cost was NaN or infinite (never chosen)."""
    predicted: Rollout
    """The best sequence's rollout (K = 1): predicted shape errors, deviations, variances."""
    shape_error: float
    """``d_CD(s_t, target)`` of the state planned from."""
    idle_candidates: float
    """Share of the evaluated candidates whose first plane touches nothing."""
    best_improvement: float
    """Largest predicted decrease of the shape error over every candidate's steps up to its
    first over-cut, mm^2."""
    finished: bool
    """``best_improvement`` is at most the finishing threshold, or the best plan's cost is not
    below the error minus it (leaving the part as it is costs the error): nothing is cut."""


@dataclass
class _Tally:
    """What the cost function saw across an optimizer's populations."""

    candidates: int = 0
    idle: int = 0
    lowest: float = np.inf

    def add(self, rollout: Rollout) -> None:
        self.candidates += rollout.features.shape[0]
        self.idle += int((rollout.features[:, 0, 0] <= 0.0).sum())
        # Steps up to (not including) a candidate's first over-cut count: an over-cut ruins the part.
        clean = np.cumsum(rollout.overcut, axis=1) == 0
        reached = np.where(clean, rollout.chamfer, np.inf)
        if reached.size:
            low = np.nanmin(np.where(np.isfinite(rollout.costs)[:, None], reached, np.inf))
            self.lowest = min(self.lowest, float(low))


class MPC:
    """Cutting-surface MPC.

    Parameters
    ----------
    evaluator : rolls out and scores sequences towards the target
    optimizer : random shooting, CEM, ...
    lower, upper : (3,) float action bounds ``[roll, pitch, z]``
    horizon : H
    alpha, beta : variance-cost schedule (paper, eq. 7)
    reference_error : ``d_CD(s_L_init, s_L_target)`` of the shape the CSDM learned on
    depth_sampling : ``fixed`` (z within the bounds, the paper) or ``surface``: the third
        component a fraction in [0, 1] of the way from the shape's top along the normal down to
        ``depth_margin`` mm below the target's (:mod:`pipeline.planning.rollout`)
    price_stops : price protective stops by their expected cost (False: the paper's cost)
    finish_improvement : mm^2, or None never to call a part finished (the paper)
    first_cut : execute the best sequence from its first plane that cuts (False: its first plane,
        the paper)
    """

    def __init__(
        self,
        evaluator: RolloutEvaluator,
        optimizer: Optimizer,
        lower: FloatArray,
        upper: FloatArray,
        horizon: int,
        alpha: float,
        beta: float,
        reference_error: float,
        *,
        depth_sampling: str = "fixed",
        depth_margin: float = 3.0,
        price_stops: bool = True,
        finish_improvement: float | None = None,
        first_cut: bool = False,
    ) -> None:
        if reference_error <= 0.0:
            raise ValueError(f"reference_error must be positive, got {reference_error}")
        if depth_sampling not in DEPTH_SAMPLINGS:
            raise ValueError(f"depth_sampling must be fixed or surface, got {depth_sampling!r}")
        if not depth_margin >= 0.0:
            raise ValueError(f"depth_margin must be >= 0, got {depth_margin}")
        self.evaluator = evaluator
        self.optimizer = optimizer
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.horizon = int(horizon)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.reference_error = float(reference_error)
        self.surface = depth_sampling == "surface"
        self.depth_margin = float(depth_margin)
        self.price_stops = bool(price_stops)
        self.finish_improvement = finish_improvement
        self.first_cut = bool(first_cut)

    @property
    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """The optimizer's box: the action bounds, with ``[MIN_FRACTION, 1]`` (the fraction of the way
        down) as third component under ``surface`` sampling."""
        if not self.surface:
            return self.lower, self.upper
        lo, hi = self.lower.copy(), self.upper.copy()
        lo[2], hi[2] = MIN_FRACTION, 1.0
        return lo, hi

    def eta(self, shape_error: float) -> float:
        """The variance weight at a state of the given shape error."""
        return self.alpha * (shape_error / self.reference_error) ** self.beta

    def reset(self) -> None:
        """Forget what the optimizer kept from the last plan (call at the start of an episode)."""
        reset = getattr(self.optimizer, "reset", None)
        if reset is not None:
            reset()

    def rollout(self, state: Cloud, sequences: FloatArray, deviation: DeviationModel, eta: float) -> Rollout:
        """Score sequences as this MPC does (its sampling and its cost)."""
        return self.evaluator.evaluate(
            state, sequences, deviation, eta, surface=self.surface, margin=self.depth_margin,
            stops=self.price_stops,
        )  # fmt: skip

    def plan(self, state: Cloud, deviation: DeviationModel, rng: np.random.Generator) -> Plan:
        """Choose the next plane from ``state`` ``(D, 3)``."""
        tally = _Tally()
        error = float(chamfer(state, self.evaluator.target))
        eta = self.eta(error)

        def cost_fn(sequences: FloatArray) -> FloatArray:
            rollout = self.rollout(state, sequences, deviation, eta)
            tally.add(rollout)
            return rollout.costs

        lower, upper = self.bounds
        result = self.optimizer.optimize(cost_fn, lower, upper, self.horizon, rng)
        sequence = result.sequence
        predicted = self.rollout(state, sequence[None], deviation, eta)
        improvement = error - tally.lowest
        # Finished (or holding): nothing is predicted to lower the error by more than the threshold,
        # or no plan's expected cost beats leaving the part as it is (whose cost is the error).
        finished = self.finish_improvement is not None and (
            improvement <= self.finish_improvement or result.cost >= error - self.finish_improvement
        )
        if self.first_cut and not finished:
            sequence, predicted = self._from_first_cut(state, sequence, predicted, deviation, eta)
        action = sequence[0].copy()
        action[2] = predicted.commanded_z[0, 0]
        return Plan(
            action=action,
            sequence=sequence,
            cost=result.cost,
            eta=eta,
            n_invalid=result.n_invalid,
            predicted=predicted,
            shape_error=error,
            idle_candidates=tally.idle / tally.candidates if tally.candidates else float("nan"),
            best_improvement=float(improvement),
            finished=bool(finished),
        )

    def _from_first_cut(
        self, state: Cloud, sequence: FloatArray, predicted: Rollout, deviation: DeviationModel, eta: float
    ) -> tuple[FloatArray, Rollout]:
        """The sequence from its first plane that removes material (the idle planes before it moved
        to its end) and that sequence's rollout; the sequence as it was when its first plane cuts
        or none does."""
        cuts = np.nonzero(predicted.features[0, :, 0] > 0.0)[0]
        if not len(cuts) or cuts[0] == 0:
            return sequence, predicted
        tau = int(cuts[0])
        shifted = np.concatenate([sequence[tau:], sequence[:tau]])
        return shifted, self.rollout(state, shifted[None], deviation, eta)
