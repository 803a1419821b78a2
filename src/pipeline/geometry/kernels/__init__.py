"""Compiled kernels for the planner's hot path: the GCM and Chamfer, incremental and exact.

One MPC step rolls K candidate sequences of H planes through the CSAM and needs the Chamfer
discrepancy of every predicted cloud: K H clouds of D points against a target of Dt points.
Computing all pairs is O(K H D Dt) (about 2e10 distances at K = 1000, H = 5, D = 2048); this
module gets the same numbers with far less work, exactly.

The target never changes, so it is indexed once per evaluator (:func:`build_target_index`):

* a grid of small cells, each holding a *certified candidate list*: every target point that
  can be the nearest target point of some query in the cell, in ascending order of a lower
  bound of its distance to the cell (:func:`build_cell_lists`). A query scans its cell's list
  and stops at the first bound above the best distance so far, after a few entries. Queries
  outside the grid, or in a cell whose list would be too long, use an exact ring search in a
  coarser grid (:func:`nearest`);
* blocks of nearby target points with their bounding boxes, which a plane skips whole when
  they lie far enough below it.

A candidate's cloud is the state plus the points its planes moved so far: a plane moves only
the points on its removed side, onto the plane. Per candidate the rollout keeps only those
points and the target points whose nearest cloud point changed (:class:`RolloutBuffers`);
the state is indexed once per call (:func:`build_state_index`). Each step
(:func:`rollout_step`, one Python call per step since the deviation model runs in between):

* cut: the points above the plane are found among the moved points and in the state's blocks
  whose bounding box reaches above the plane;
* forward term (cloud to target): only the points moved now change; each asks the lists;
* backward term (target to cloud): a target point's nearest squared distance d can change only
  if its nearest cloud point moved, or if the plane passes within ``sqrt(d)`` of it (every
  moved point lies on the plane). Then only the points moved now can be nearer, and they are
  searched alone, in a 2-D grid over the plane (:func:`grid_moved`). Only when the nearest
  point moved away and no moved point is as near as before (which needs the target point above
  the plane, an over-cut) is the whole cut cloud searched, in a grid built for it, around the
  point's foot on the plane (:func:`nearest_lifted`);
* over-cut, and the features of the next commanded plane, with the same block skipping.

Threads claim chunks of candidates from a shared counter (:func:`claim_chunk`), each in its own
scratch copy of the state into which a candidate's changes are scattered and then undone.

Every distance is computed as ``dx*dx + dy*dy + dz*dz`` from the same coordinates the brute
force uses, so the per-point values are identical and only summation order differs;
``fastmath`` stays off for that reason. Every piece of work skipped is skipped by a bound that
holds in exact arithmetic with a margin (:data:`REL_MARGIN`, ``tol``) far larger than float64
round-off, so the skip cannot change a computed minimum; each bound is proved where it is used.

Modules: :mod:`.primitives` (compile options, margins, the index and buffer types), :mod:`.grid`
(uniform grids, the ring search), :mod:`.lists` (the certified lists), :mod:`.moved` (one
plane's helpers: block support, the grid of moved points, removal features),
:mod:`.rollout` (the per-step kernel), :mod:`.scratch` (its threads' scratch arrays),
:mod:`.features` (the state's features of the first planes) and :mod:`.index` (building the indexes).
"""

from __future__ import annotations

from pipeline.geometry.kernels.features import state_features
from pipeline.geometry.kernels.grid import build_grid, nearest, nearest_all, nearest_lifted
from pipeline.geometry.kernels.index import build_state_index, build_target_index
from pipeline.geometry.kernels.lists import build_cell_lists, nearest_target_all
from pipeline.geometry.kernels.primitives import (
    ABS_MARGIN,
    REL_MARGIN,
    RolloutBuffers,
    StateIndex,
    TargetIndex,
    empty_buffers,
    tolerance,
    workers,
)
from pipeline.geometry.kernels.rollout import rollout_step

__all__ = [
    "ABS_MARGIN",
    "REL_MARGIN",
    "RolloutBuffers",
    "StateIndex",
    "TargetIndex",
    "build_cell_lists",
    "build_grid",
    "build_state_index",
    "build_target_index",
    "empty_buffers",
    "nearest",
    "nearest_all",
    "nearest_lifted",
    "nearest_target_all",
    "rollout_step",
    "state_features",
    "tolerance",
    "workers",
]
