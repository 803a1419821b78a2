"""The protective-stop term of a cell's MPC cost.

Three forms, chosen per cell by ``cell_planning.stop_cost``:

* ``expected`` (the simulation's, :mod:`pipeline.planning.rollout`): a step costs ``P`` x (the
  shape before + ``stop_price``) + ``(1 - P)`` x the shape after. It prices only the step itself:
  the rollout's later steps assume the cut went through, so a first plane likely to stop is
  under-priced when the steps after it promise large gains. On the virtual robot cell that got
  Proposed stuck on stopped cuts (28.3 of 30 steps stopped, final shape error 23.6 against 0.761);
* ``survival`` (:func:`survival_costs`): the same expected cost weighed over the horizon. Step
  ``tau`` is reached uncut-by-a-stop with the survival probability ``S_tau = prod_{j<tau} (1 -
  P_j)``; a branch that stops at step ``j`` holds the shape it had before that step for the rest
  of the horizon and pays ``stop_price`` once. A plane likely to stop now carries the cost of
  every later step it makes unreachable;
* ``constant``: the paper's cost plus ``stop_penalty`` x ``P(stop)`` per step, the form the robot
  experiment was first run with.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.models.deviation import DeviationModel
from pipeline.planning.rollout import Rollout, RolloutEvaluator
from pipeline.types import ActionSequences, Cloud, FloatArray

STOP_COSTS = ("constant", "expected", "survival")


class _StopTermEvaluator(RolloutEvaluator):
    """The rollout evaluator whose stop term is :meth:`priced` from the paper's rollout (the
    outcomes without a stop term); with the stop term off, the paper's cost."""

    def evaluate(
        self,
        state: Cloud,
        sequences: ActionSequences,
        deviation: DeviationModel,
        eta: float,
        *,
        surface: bool = False,
        margin: float = 0.0,
        stops: bool = True,
    ) -> Rollout:
        paper = super().evaluate(
            state, sequences, deviation, eta, surface=surface, margin=margin, stops=False
        )
        if not stops:
            return paper
        costs = self.priced(paper, eta)
        return dataclasses.replace(paper, costs=np.where(np.isfinite(paper.costs), costs, np.nan))

    def priced(self, paper: Rollout, eta: float) -> FloatArray:
        raise NotImplementedError


class ConstantStopEvaluator(_StopTermEvaluator):
    """The rollout evaluator with the paper's cost plus ``stop_penalty`` x ``P(stop)`` per step."""

    def __init__(self, *args: object, stop_penalty: float, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.stop_penalty = float(stop_penalty)

    def priced(self, paper: Rollout, eta: float) -> FloatArray:
        return np.asarray(paper.costs + self.stop_penalty * paper.stop.mean(axis=1))


def survival_costs(
    chamfer: FloatArray,
    stop: FloatArray,
    start_error: float,
    stop_price: float,
    extra: FloatArray,
) -> FloatArray:
    """``(K,)`` expected cost of K sequences of H steps, the horizon weighed by survival.

    ``chamfer`` ``(K, H)``: the shape error after each step if every cut goes through; ``stop``
    ``(K, H)``: each step's stop probability ``P``; ``extra`` ``(K, H)``: the terms added per step
    as they are (over-cut penalty, eta x variance). With ``S_0 = 1``, ``S_tau = prod_{j<tau}
    (1 - P_j)`` and ``b_tau`` the shape before step ``tau`` (``b_0 = start_error``), the expected
    shape after step ``tau`` is ``S_{tau+1} chamfer_tau + sum_{j<=tau} S_j P_j b_j`` (a stopped
    branch holds the shape it had), and the step costs that plus ``stop_price S_tau P_tau`` (the
    chance that its stop is the one that happens). The cost is the mean over the H steps. With
    H = 1 it is the step-level expected form.
    """
    c = np.asarray(chamfer, dtype=np.float64)
    p = np.clip(np.asarray(stop, dtype=np.float64), 0.0, 1.0)
    k_count = c.shape[0]
    before = np.concatenate([np.full((k_count, 1), float(start_error)), c[:, :-1]], axis=1)
    alive = np.cumprod(np.concatenate([np.ones((k_count, 1)), 1.0 - p], axis=1), axis=1)  # S_0..S_H
    stops_now = alive[:, :-1] * p  # probability that the stop happens at step tau
    expected = alive[:, 1:] * c + np.cumsum(stops_now * before, axis=1)
    per_step = expected + stop_price * stops_now + np.asarray(extra, dtype=np.float64)
    return np.asarray(per_step.mean(axis=1))


class SurvivalStopEvaluator(_StopTermEvaluator):
    """The rollout evaluator with the stop term of :func:`survival_costs` (``stop_price`` per stop)."""

    def __init__(self, *args: object, stop_price: float, **kwargs: object) -> None:
        super().__init__(*args, stop_price=stop_price, **kwargs)  # type: ignore[arg-type, misc]
        self.survival_price = float(stop_price)

    def priced(self, paper: Rollout, eta: float) -> FloatArray:
        extra = self.penalties.overcut * paper.overcut + eta * paper.variance
        return survival_costs(paper.chamfer, paper.stop, paper.start_error, self.survival_price, extra)
