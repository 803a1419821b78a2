"""Cutting-surface-aware MBRL (paper, Algorithm 1).

1. On a fresh workpiece, execute ``N_init`` random cutting surfaces whose removal volume
   ``V_geom`` (under the GCM) lies in a range, and train the CSDM on them.
2. For ``N_episode`` episodes: from a fresh workpiece, run T steps of MPC with the CSAM,
   append every executed step to the data set, and re-train the CSDM after the episode.

Steps interrupted by the protective stop are kept in the data set (they are part of what
happened) but excluded from the GP's training, as in the paper; the stop model beside it
(:mod:`pipeline.models.stop`, ours) learns from all steps where the stop lies. This module
knows no files and no MLflow: progress and logging reach the caller through callbacks.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.algorithms.episode import STEP_COLUMNS, Episode, run_episode, step_record
from pipeline.algorithms.policies import MPCPolicy
from pipeline.geometry import overcuts, removal_features
from pipeline.models.csdm import CSDM
from pipeline.models.stop import DEFAULT_C, StopModel
from pipeline.planning.mpc import MPC
from pipeline.sim.simulator import GrindingSimulator
from pipeline.types import FloatArray

DATA_COLUMNS = ("episode", *STEP_COLUMNS)
"""Columns of a CSDM data set: episode 0 is the initial random data."""


def training_arrays(data: pd.DataFrame, inputs: Sequence[str]) -> tuple[FloatArray, FloatArray]:
    """CSDM inputs ``(N, len(inputs))`` and targets ``(N,)`` from the non-stopped steps."""
    usable = data[~data["protective_stop"].astype(bool)]
    return usable[list(inputs)].to_numpy(dtype=np.float64), usable["dz"].to_numpy(dtype=np.float64)


def train_csdm(
    data: pd.DataFrame,
    inputs: Sequence[str],
    n_restarts: int,
    rng: np.random.Generator,
    stop_c: float | None = DEFAULT_C,
) -> CSDM:
    """Fit a CSDM on a data set: the GP on the steps the protective stop did not interrupt,
    the stop model (inverse L2 strength ``stop_c``; None: no stop model) on all of them."""
    x, y = training_arrays(data, inputs)
    stop = None
    if stop_c is not None:
        stopped = data["protective_stop"].astype(bool).to_numpy()
        stop = StopModel.fit(data[list(inputs)].to_numpy(dtype=np.float64), stopped, inputs, stop_c)
    return CSDM(inputs, n_restarts, stop).fit(x, y, rng)


def collect_initial(
    sim: GrindingSimulator,
    n_init: int,
    volume_range: tuple[float, float],
    lower: FloatArray,
    upper: FloatArray,
    rng: np.random.Generator,
    max_draws: int = 200_000,
    on_step: Callable[[int], None] | None = None,
) -> pd.DataFrame:
    """Execute ``n_init`` random planes on one fresh workpiece (Algorithm 1, lines 4-11).

    A plane is drawn uniformly within the bounds until it removes something, its ``V_geom``
    on the current shape lies in ``volume_range`` and it does not over-cut the target.
    Returns a data set with ``episode = 0``.
    """
    lo_v, hi_v = volume_range
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    sim.reset()
    rows: list[dict[str, object]] = []
    drawn = 0
    batch = 256
    while len(rows) < n_init:
        if drawn >= max_draws:
            raise RuntimeError(
                f"only {len(rows)} of {n_init} random planes with V_geom in [{lo_v}, {hi_v}] found "
                f"in {max_draws} draws; widen the volume range or the action bounds"
            )
        draws = lo + (hi - lo) * rng.random((batch, 3))
        drawn += batch
        feats = removal_features(sim.cloud, draws)
        ok = (
            (feats[:, 0] > 0.0) & (feats[:, 0] >= lo_v) & (feats[:, 0] <= hi_v) & ~overcuts(sim.target, draws)
        )
        pick = np.flatnonzero(ok)
        if pick.size == 0:
            continue
        result = sim.step(draws[pick[0]])
        rows.append({"episode": 0, **step_record(len(rows) + 1, result, np.nan, np.nan, 0)})
        if on_step is not None:
            on_step(len(rows))
    return pd.DataFrame(rows, columns=list(DATA_COLUMNS))


@dataclass(frozen=True)
class EpisodeOutcome:
    """What one MBRL episode produced."""

    episode: int
    result: Episode
    csdm: CSDM
    """The CSDM re-trained after this episode, on all data so far."""
    data: pd.DataFrame
    """All data so far (initial and episodes 1..episode)."""


def run_mbrl(
    initial_data: pd.DataFrame,
    sim: GrindingSimulator,
    mpc: MPC,
    inputs: Sequence[str],
    n_episodes: int,
    steps: int,
    n_restarts: int,
    rng: np.random.Generator,
    on_episode: Callable[[EpisodeOutcome], None] | None = None,
    on_step: Callable[[int, int], None] | None = None,
    stop_c: float | None = DEFAULT_C,
) -> list[EpisodeOutcome]:
    """Algorithm 1, lines 12-24: episodes of MPC with the CSAM, re-training after each
    (``stop_c``: the stop model's regularisation, as in :func:`train_csdm`).

    ``rng`` is split into one generator for training and one for planning, so that
    the sequence of planning draws does not depend on how many the GP optimiser used.
    """
    train_rng, plan_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(int(rng.integers(2**63))).spawn(2)
    )
    data = initial_data.copy()
    csdm = train_csdm(data, inputs, n_restarts, train_rng, stop_c)
    outcomes = []
    for episode in range(1, n_episodes + 1):
        policy = MPCPolicy("Proposed", mpc, csdm)
        step_cb: Callable[[int], None] | None = None
        if on_step is not None:
            step_cb = functools.partial(on_step, episode)
        result = run_episode(sim, policy, steps, plan_rng, step_cb)
        steps_df = result.steps.loc[~result.steps["finished"].astype(bool)].copy()  # finished: no cut
        steps_df.insert(0, "episode", episode)
        data = pd.concat([data, steps_df], ignore_index=True)
        csdm = train_csdm(data, inputs, n_restarts, train_rng, stop_c)
        outcome = EpisodeOutcome(episode, result, csdm, data)
        outcomes.append(outcome)
        if on_episode is not None:
            on_episode(outcome)
    return outcomes
