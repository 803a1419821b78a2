"""The protective-stop term of a cell's MPC cost.

Three forms, chosen per cell by ``cell_planning.stop_cost``:

* ``expected`` (:mod:`pipeline.planning.cost`): a step costs ``P`` x (the
  shape before + ``stop_price``) + ``(1 - P)`` x the shape after. It prices only the step itself:
  the rollout's later steps assume the cut went through, so a first plane likely to stop is
  under-priced when the steps after it promise large gains. On the virtual robot cell that got
  Proposed stuck on stopped cuts (28.3 of 30 steps stopped, final shape error 23.6 against 0.761);
* ``survival`` (:func:`pipeline.planning.cost.survival_costs`, the simulation's default too):
  the same expected cost weighed over the horizon. Step
  ``tau`` is reached uncut-by-a-stop with the survival probability ``S_tau = prod_{j<tau} (1 -
  P_j)``; a branch that stops at step ``j`` holds the shape it had before that step for the rest
  of the horizon and pays ``stop_price`` once. A plane likely to stop now carries the cost of
  every later step it makes unreachable;
* ``constant``: the paper's cost plus ``stop_penalty`` x ``P(stop)`` per step, the form the robot
  experiment was first run with.
"""

from __future__ import annotations

import dataclasses

from pipeline.models.deviation import DeviationModel
from pipeline.planning.rollout import Rollout, RolloutEvaluator
from pipeline.types import ActionSequences, Cloud

STOP_COSTS = ("constant", "expected", "survival")


class ConstantStopEvaluator(RolloutEvaluator):
    """The rollout evaluator with the paper's cost plus ``stop_penalty`` x ``P(stop)`` per step;
    with the stop term off, the paper's cost."""

    def __init__(self, *args: object, stop_penalty: float, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.stop_penalty = float(stop_penalty)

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
        return dataclasses.replace(paper, costs=paper.costs + self.stop_penalty * paper.stop.mean(axis=1))
