"""Running a policy on the simulator for T steps, and the per-step record it leaves."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.algorithms.policies import Policy
from pipeline.sim.simulator import GrindingSimulator, StepResult
from pipeline.types import Cloud

STEP_COLUMNS = (
    "t", "roll", "pitch", "z", "z_actual", "dz", "dz_pred", "V_geom", "w", "h", "d",
    "normal_force_n", "tangential_force_n", "protective_stop", "overcut", "overcut_depth_mm",
    "shape_error", "predicted_shape_error", "n_invalid", "finished", "idle_candidates",
)  # fmt: skip
"""Columns of an episode table: one row per step ``t = 1..T``. ``shape_error`` is after the
step; ``V_geom, w, h, d`` are the removal features of the commanded plane on the state before
it (the CSDM's inputs), ``dz`` the deviation the cell made, ``overcut_depth_mm`` how far the
plane actually cut went into the target (0 without an over-cut). A ``finished`` step cut
nothing because the planner found nothing worth cutting (its plane is NaN, its features 0);
``idle_candidates`` is the share of the planner's candidates whose first plane touched nothing
(NaN for a method without a planner)."""


def step_record(
    t: int,
    result: StepResult,
    dz_pred: float,
    predicted_shape_error: float,
    n_invalid: int,
    idle_candidates: float = float("nan"),
) -> dict[str, object]:
    """One row of :data:`STEP_COLUMNS` for an executed step."""
    return {
        "t": t,
        "roll": result.commanded[0],
        "pitch": result.commanded[1],
        "z": result.commanded[2],
        "z_actual": result.actual[2],
        "dz": result.deviation_mm,
        "dz_pred": dz_pred,
        "V_geom": result.features[0],
        "w": result.features[1],
        "h": result.features[2],
        "d": result.features[3],
        "normal_force_n": result.normal_force_n,
        "tangential_force_n": result.tangential_force_n,
        "protective_stop": result.protective_stop,
        "overcut": result.overcut,
        "overcut_depth_mm": result.overcut_depth_mm,
        "shape_error": result.shape_error,
        "predicted_shape_error": predicted_shape_error,
        "n_invalid": n_invalid,
        "finished": False,
        "idle_candidates": idle_candidates,
    }


def finished_record(t: int, shape_error: float, n_invalid: int, idle_candidates: float) -> dict[str, object]:
    """One row of :data:`STEP_COLUMNS` for a step the planner declared finished (nothing cut)."""
    nan = float("nan")
    row: dict[str, object] = dict.fromkeys(STEP_COLUMNS, 0.0)
    row.update(
        t=t, roll=nan, pitch=nan, z=nan, z_actual=nan, dz_pred=nan, protective_stop=False,
        overcut=False, shape_error=shape_error, predicted_shape_error=shape_error,
        n_invalid=n_invalid, finished=True, idle_candidates=idle_candidates,
    )  # fmt: skip
    return row


@dataclass(frozen=True)
class Episode:
    """One episode: its steps and the shape error before the first and after every step."""

    steps: pd.DataFrame
    errors: np.ndarray
    """``(T + 1,)`` shape error at t = 0..T."""
    final_cloud: Cloud


def run_episode(
    sim: GrindingSimulator,
    policy: Policy,
    steps: int,
    rng: np.random.Generator,
    on_step: Callable[[int], None] | None = None,
) -> Episode:
    """Reset the simulator to a fresh workpiece and the policy, and let it grind ``steps`` planes
    (a step it calls finished cuts nothing).

    ``rng`` drives the policy's own sampling; the simulator's noise comes from its own
    generator, so two methods given the same simulator seed meet the same noise sequence.
    """
    state = sim.reset()
    policy.reset()
    errors = [sim.shape_error()]
    rows = []
    for t in range(1, steps + 1):
        decision = policy.act(state, rng)
        if decision.finished:
            errors.append(errors[-1])
            rows.append(finished_record(t, errors[-1], decision.n_invalid, decision.idle_candidates))
        else:
            result = sim.step(decision.action)
            state = sim.observe()
            errors.append(result.shape_error)
            predicted = (decision.predicted_deviation, decision.predicted_shape_error)
            rows.append(step_record(t, result, *predicted, decision.n_invalid, decision.idle_candidates))
        if on_step is not None:
            on_step(t)
    return Episode(pd.DataFrame(rows, columns=list(STEP_COLUMNS)), np.asarray(errors), sim.cloud.copy())
