"""Model predictive control of the cutting-surface sequence (paper, section III-B).

Each step: roll K candidate sequences of H planes through the CSAM, score them with the
cost of :mod:`pipeline.planning.rollout`, let the optimizer pick the best, execute its first
plane, re-plan at the next step. The variance weight follows the paper's eq. 7,
``eta = alpha (d_CD(s_t, target) / d_CD(s_L_init, s_L_target)) ** beta``, where ``s_L`` is
the shape the CSDM was trained on. The planner keeps no state between calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import chamfer
from pipeline.models.deviation import DeviationModel
from pipeline.planning.optimizers import Optimizer
from pipeline.planning.rollout import Rollout, RolloutEvaluator
from pipeline.types import Cloud, FloatArray


@dataclass(frozen=True)
class Plan:
    """The outcome of one planning step."""

    action: FloatArray
    """``(3,)`` the plane to command now."""
    sequence: FloatArray
    """``(H, 3)`` the best sequence (its first entry is ``action``)."""
    cost: float
    eta: float
    n_invalid: int
    """Candidates whose cost was NaN or infinite (never chosen)."""
    predicted: Rollout
    """The best sequence's rollout (K = 1): predicted shape errors, deviations, variances."""
    shape_error: float
    """``d_CD(s_t, target)`` of the state planned from."""


class MPC:
    """Cutting-surface MPC.

    Parameters
    ----------
    evaluator : rolls out and scores sequences towards the target
    optimizer : random shooting, CEM, ...
    lower, upper : (3,) float action bounds
    horizon : H
    alpha, beta : variance-cost schedule (paper, eq. 7)
    reference_error : ``d_CD(s_L_init, s_L_target)`` of the shape the CSDM learned on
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
    ) -> None:
        if reference_error <= 0.0:
            raise ValueError(f"reference_error must be positive, got {reference_error}")
        self.evaluator = evaluator
        self.optimizer = optimizer
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.horizon = int(horizon)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.reference_error = float(reference_error)

    def eta(self, shape_error: float) -> float:
        """The variance weight at a state of the given shape error."""
        return self.alpha * (shape_error / self.reference_error) ** self.beta

    def plan(self, state: Cloud, deviation: DeviationModel, rng: np.random.Generator) -> Plan:
        """Choose the next plane from ``state`` ``(D, 3)``."""
        error = float(chamfer(state, self.evaluator.target))
        eta = self.eta(error)

        def cost_fn(sequences: FloatArray) -> FloatArray:
            return self.evaluator.evaluate(state, sequences, deviation, eta).costs

        result = self.optimizer.optimize(cost_fn, self.lower, self.upper, self.horizon, rng)
        predicted = self.evaluator.evaluate(state, result.sequence[None], deviation, eta)
        return Plan(
            action=result.sequence[0].copy(),
            sequence=result.sequence,
            cost=result.cost,
            eta=eta,
            n_invalid=result.n_invalid,
            predicted=predicted,
            shape_error=error,
        )
