"""Building the target's and the state's indexes (:func:`build_target_index`,
:func:`build_state_index`).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.kernels.grid import build_grid, nearest_all
from pipeline.geometry.kernels.lists import build_cell_lists, nearest_target_all
from pipeline.geometry.kernels.primitives import StateIndex, TargetIndex, tolerance
from pipeline.types import FloatArray, IntArray


def _blocks(points: FloatArray, h: float) -> tuple[IntArray, IntArray]:
    """Group points ``(N, 3)`` by cell of a grid of edge h over their box: ``order (N,)`` and
    ``start (B + 1,)``, block b being ``points[order[start[b]:start[b + 1]]]``."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    dims = np.maximum(np.ceil((hi - lo) / h).astype(np.int64), 1)
    cell_start, order = build_grid(points, lo, h, dims)
    return order, np.unique(cell_start)


def _block_boxes(points: FloatArray, start: IntArray) -> tuple[FloatArray, FloatArray]:
    lo = np.ascontiguousarray(np.minimum.reduceat(points, start[:-1], axis=0))
    hi = np.ascontiguousarray(np.maximum.reduceat(points, start[:-1], axis=0))
    return lo, hi


def build_target_index(
    target: FloatArray,
    ring_box: tuple[FloatArray, FloatArray],
    ring_h: float,
    list_box: tuple[FloatArray, FloatArray],
    list_h: float,
    block_h: float,
    list_cap: int,
) -> TargetIndex:
    """Index ``target`` ``(Dt, 3)`` for :func:`rollout_step`.

    ``ring_box`` ``(lo (3,), hi (3,))`` is the box of the ring-search grid of edge ``ring_h``
    (the clouds' grids share it; points outside are still exact, only slower), ``list_box``
    the box of the certified lists of edge ``list_h`` (at most ``list_cap`` entries each),
    ``block_h`` the edge of the blocks.
    """
    order, block_start = _blocks(target, block_h)
    pts = np.ascontiguousarray(target[order], dtype=np.float64)
    block_lo, block_hi = _block_boxes(pts, block_start)
    block_of = np.repeat(np.arange(block_start.shape[0] - 1), np.diff(block_start)).astype(np.int64)
    scale = max(np.abs(pts).max(), np.abs(ring_box[0]).max(), np.abs(ring_box[1]).max())
    scale = max(scale, np.abs(list_box[0]).max(), np.abs(list_box[1]).max())
    tol = tolerance(scale)
    origin = np.asarray(ring_box[0], dtype=np.float64)
    dims = np.maximum(np.ceil((ring_box[1] - ring_box[0]) / ring_h).astype(np.int64), 1)
    grid_start, grid_order = build_grid(pts, origin, ring_h, dims)
    l_origin = np.asarray(list_box[0], dtype=np.float64)
    l_dims = np.maximum(np.ceil((list_box[1] - list_box[0]) / list_h).astype(np.int64), 1)
    l_start, l_index, l_bound = build_cell_lists(
        pts, grid_start, grid_order, origin, ring_h, dims, l_origin, list_h, l_dims, tol, list_cap
    )
    return TargetIndex(
        pts,
        block_start,
        block_lo,
        block_hi,
        block_of,
        origin,
        float(ring_h),
        dims,
        grid_start,
        grid_order,
        l_origin,
        float(list_h),
        l_dims,
        l_start,
        l_index,
        l_bound,
        tol,
    )


def build_state_index(state: FloatArray, tg: TargetIndex, block_h: float, moved_h: float) -> StateIndex:
    """Index the rollout's start ``state`` ``(D, 3)`` and its exact distances to the target;
    ``block_h`` is the edge of its blocks, ``moved_h`` see :attr:`StateIndex.moved_h`."""
    order, block_start = _blocks(state, block_h)
    pts = np.ascontiguousarray(state[order], dtype=np.float64)
    block_lo, block_hi = _block_boxes(pts, block_start)
    tol = max(tg.tol, tolerance(np.abs(pts).max()))
    to_target, _ = nearest_target_all(pts, tg, tol)
    s_start, s_order = build_grid(pts, tg.origin, tg.h, tg.dims)
    from_target, from_index = nearest_all(tg.points, pts, s_order, s_start, tg.origin, tg.h, tg.dims, tol)
    from_block_max = np.maximum.reduceat(from_target, tg.block_start[:-1])
    return StateIndex(
        pts,
        block_start,
        block_lo,
        block_hi,
        to_target,
        from_target,
        from_index,
        np.ascontiguousarray(from_block_max),
        float(to_target.sum()),
        float(from_target.sum()),
        float(moved_h),
    )
