"""The comparison methods of the paper (section VI-B) as policies with one face.

* Random: uniform actions, re-drawn while the commanded plane would over-cut the target.
* Geometric: MPC with the GCM alone (:class:`~pipeline.models.deviation.ZeroDeviation`).
* Proposed: MPC with the CSAM whose CSDM was learned by MBRL, with our additions to the
  planner (stops priced by their expected cost, finished parts; ``mpc.depth_sampling``).
* Proposed-surface: Proposed with depths sampled from the surface, whatever ``mpc`` says.
* Proposed-paper: the same CSDMs, the paper's planner and cost exactly (z from the fixed
  range, no stop term, never finished).
* Proposed-GT: MPC with the simulator's true, noise-free deviation (the upper bound).

A policy's :meth:`~Policy.reset` is called at the start of every episode: no planner state
crosses episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pipeline.geometry import overcuts
from pipeline.models.deviation import DeviationModel
from pipeline.planning.mpc import MPC
from pipeline.types import Cloud, FloatArray

METHODS = ("Random", "Geometric", "Proposed", "Proposed-surface", "Proposed-paper", "Proposed-GT")


@dataclass(frozen=True)
class Decision:
    """A chosen action and what the method expected of it."""

    action: FloatArray
    """``(3,)`` commanded plane."""
    predicted_shape_error: float
    """Predicted ``d_CD(s_{t+1}, target)`` (NaN for a method without a model)."""
    predicted_deviation: float
    """Predicted ``dz`` in mm (NaN for a method without a model)."""
    cost: float
    n_invalid: int
    idle_candidates: float = float("nan")
    """Share of the planner's candidates whose first plane touches nothing (NaN: no planner)."""
    finished: bool = False
    """The planner found nothing worth cutting: the step is recorded as finished, not cut."""


class Policy(Protocol):
    name: str

    def act(self, state: Cloud, rng: np.random.Generator) -> Decision: ...

    def reset(self) -> None:
        """Forget any state kept from the last episode."""
        ...


class RandomPolicy:
    """Uniform actions within the bounds, re-drawn while they would over-cut."""

    name = "Random"

    def __init__(self, lower: FloatArray, upper: FloatArray, target: Cloud, max_draws: int = 10_000) -> None:
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.target = np.asarray(target, dtype=np.float64)
        self.max_draws = int(max_draws)

    def act(self, state: Cloud, rng: np.random.Generator) -> Decision:
        batch = 64
        for _ in range(0, self.max_draws, batch):
            draws = self.lower + (self.upper - self.lower) * rng.random((batch, 3))
            safe = np.flatnonzero(~overcuts(self.target, draws))
            if safe.size:
                return Decision(draws[safe[0]], np.nan, np.nan, np.nan, 0)
        raise RuntimeError(f"no non-over-cutting action in {self.max_draws} uniform draws")

    def reset(self) -> None:
        """Random keeps nothing."""


class MPCPolicy:
    """MPC with a given deviation model (Geometric, Proposed, Proposed-paper, Proposed-GT)."""

    def __init__(self, name: str, mpc: MPC, deviation: DeviationModel) -> None:
        self.name = name
        self.mpc = mpc
        self.deviation = deviation

    def act(self, state: Cloud, rng: np.random.Generator) -> Decision:
        plan = self.mpc.plan(state, self.deviation, rng)
        return Decision(
            action=plan.action,
            predicted_shape_error=float(plan.predicted.chamfer[0, 0]),
            predicted_deviation=float(plan.predicted.deviation[0, 0]),
            cost=plan.cost,
            n_invalid=plan.n_invalid,
            idle_candidates=plan.idle_candidates,
            finished=plan.finished,
        )

    def reset(self) -> None:
        self.mpc.reset()
