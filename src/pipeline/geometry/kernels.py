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
  searched alone, in a 2-D grid over the plane (:func:`_grid_moved`). Only when the nearest
  point moved away and no moved point is as near as before (which needs the target point above
  the plane, an over-cut) is the whole cut cloud searched, in a grid built for it, around the
  point's foot on the plane (:func:`nearest_lifted`);
* over-cut, and the features of the next commanded plane, with the same block skipping.

Threads claim chunks of candidates from a shared counter (:func:`_claim`), each in its own
scratch copy of the state into which a candidate's changes are scattered and then undone.

Every distance is computed as ``dx*dx + dy*dy + dz*dz`` from the same coordinates the brute
force uses, so the per-point values are identical and only summation order differs;
``fastmath`` stays off for that reason. Every piece of work skipped is skipped by a bound that
holds in exact arithmetic with a margin (:data:`REL_MARGIN`, ``tol``) far larger than float64
round-off, so the skip cannot change a computed minimum; each bound is proved where it is used.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from numba.core import cgutils, types
from numba.extending import intrinsic

from pipeline.types import BoolArray, FloatArray, IntArray

_JIT = {"cache": True, "fastmath": False, "nogil": True}

_NO_RC = {**_JIT, "_nrt": False}
"""For the rollout's inner functions, which allocate nothing: compiled without the runtime's
reference counting. Numba otherwise updates the count of every array handed to an inlined
helper, atomically, on every call; that measured 10 to 20 % of the run time on one thread,
and more on two, where the shared indexes' counts bounce between the cores."""

REL_MARGIN = 1e-9
"""Relative slack on every squared-distance bound. A float64 squared distance carries at most
about 4 eps = 1e-15 relative round-off; 1e-9 is six orders above it and changes no work."""

ABS_MARGIN = 1e-11
"""Absolute slack per mm of coordinate magnitude (``tol = ABS_MARGIN * (1 + scale)``): the
round-off of a height ``n.p - z`` or of a cell index is a few eps times the coordinates' size
(about 1e-15 per mm); 1e-11 is four orders above it and far below any real gap."""


_CHUNK = 16
"""Candidates a thread claims at a time: 16 float64 or int64 fill two cache lines, so threads
never share one, and 1000 candidates still make 63 chunks to balance."""


@intrinsic
def _claim(typingctx, counter):
    """``counter[0] += 1`` atomically, returning the old value (``counter``: (1,) int64).

    Threads claim chunks of candidates from a shared counter, so that a thread the OS holds
    back (the machine is shared) leaves its work to the others instead of stalling the step.
    The results do not depend on which thread computes a candidate."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        zero = context.get_constant(types.intp, 0)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [zero])
        return builder.atomic_rmw("add", ptr, context.get_constant(types.int64, 1), "seq_cst")

    return types.int64(counter), codegen


def workers(k_count: int) -> int:
    """Worker threads for K candidates: numba's thread count, at most K, at least 1."""
    return max(1, min(nb.get_num_threads(), int(k_count)))


def tolerance(scale: float) -> float:
    """Absolute slack ``tol`` for coordinates and plane offsets of magnitude up to ``scale`` mm."""
    return ABS_MARGIN * (1.0 + float(scale))


class TargetIndex(NamedTuple):
    """Everything the rollout knows about the target, built once (:func:`build_target_index`)."""

    points: FloatArray
    """``(Dt, 3)`` target, in block order (all indices below refer to this order)."""
    block_start: IntArray
    """``(Bt + 1,)``: block b is ``points[block_start[b]:block_start[b + 1]]``."""
    block_lo: FloatArray
    """``(Bt, 3)`` lower corner of each block's bounding box."""
    block_hi: FloatArray
    """``(Bt, 3)`` upper corner."""
    block_of: IntArray
    """``(Dt,)`` block of each point."""
    origin: FloatArray
    """``(3,)`` origin of the ring-search grid (shared with the clouds' grids)."""
    h: float
    """Ring-search cell edge, mm."""
    dims: IntArray
    """``(3,)`` ring-search cells per axis."""
    grid_start: IntArray
    """``(G + 1,)`` the target in the ring-search grid (:func:`build_grid`)."""
    grid_order: IntArray
    """``(Dt,)``."""
    list_origin: FloatArray
    """``(3,)`` corner of cell (0, 0, 0) of the certified lists' grid (:func:`build_cell_lists`)."""
    list_h: float
    """Its cell edge, mm."""
    list_dims: IntArray
    """``(3,)`` its cells per axis; cell ``g = (ix * ny + iy) * nz + iz``."""
    list_start: IntArray
    """``(G + 1,)``: the list of cell g is entries ``list_start[g]:list_start[g + 1]``; an empty
    list means "use the ring search" (a certified list is never empty)."""
    list_index: np.ndarray
    """``(E,)`` int32: the target point of each entry."""
    list_bound: np.ndarray
    """``(E,)`` float32: a lower bound of the squared distance from any query in the cell to
    that point, ascending within each list (float32 and int32 keep the lists in cache; the
    bound is rounded down, :func:`_f32_below`, and distances use the target's coordinates)."""
    tol: float
    """Absolute slack of the lists' cell boxes (:func:`tolerance` of the grid's extent)."""


class StateIndex(NamedTuple):
    """The rollout's start state and its exact distances to the target (per call)."""

    points: FloatArray
    """``(D, 3)`` state, in block order."""
    block_start: IntArray
    """``(Bs + 1,)`` blocks of the state, as :attr:`TargetIndex.block_start`."""
    block_lo: FloatArray
    """``(Bs, 3)``."""
    block_hi: FloatArray
    """``(Bs, 3)``."""
    to_target: FloatArray
    """``(D,)`` squared distance of each state point to its nearest target point."""
    from_target: FloatArray
    """``(Dt,)`` squared distance of each target point to its nearest state point."""
    from_index: IntArray
    """``(Dt,)`` index of that state point."""
    from_block_max: FloatArray
    """``(Bt,)`` largest ``from_target`` in each target block."""
    to_sum: float
    """``sum(to_target)``."""
    from_sum: float
    """``sum(from_target)``."""
    moved_h: float
    """Smallest cell edge of the grid of the points one plane moves (:func:`_grid_moved`), mm."""


class RolloutBuffers(NamedTuple):
    """What each candidate changed so far, relative to the :class:`StateIndex` (mutated).

    Candidate k moved the points ``moved_index[k, :n_moved[k]]`` (state indices, each once) to
    ``moved_points[k, :n_moved[k]]``, whose nearest squared distances to the target are
    ``moved_to_target``; target points ``changed_index[k, :n_changed[k]]`` now have nearest
    squared distance ``changed_from`` to state point ``changed_from_index``.
    """

    n_moved: IntArray
    """``(K,)``."""
    moved_index: IntArray
    """``(K, D)``."""
    moved_points: FloatArray
    """``(K, D, 3)``."""
    moved_to_target: FloatArray
    """``(K, D)``."""
    n_changed: IntArray
    """``(K,)``."""
    changed_index: IntArray
    """``(K, Dt)``."""
    changed_from: FloatArray
    """``(K, Dt)``."""
    changed_from_index: IntArray
    """``(K, Dt)``."""


def empty_buffers(k_count: int, d_count: int, t_count: int) -> RolloutBuffers:
    """Buffers for K candidates that changed nothing yet. Only the used prefix of each row is
    ever touched, so the memory actually written grows with the points moved."""
    return RolloutBuffers(
        np.zeros(k_count, dtype=np.int64),
        np.empty((k_count, d_count), dtype=np.int64),
        np.empty((k_count, d_count, 3)),
        np.empty((k_count, d_count)),
        np.zeros(k_count, dtype=np.int64),
        np.empty((k_count, t_count), dtype=np.int64),
        np.empty((k_count, t_count)),
        np.empty((k_count, t_count), dtype=np.int64),
    )


# -- uniform grids and the exact ring search ----------------------------------------------


@nb.njit(inline="always", **_JIT)
def _cell_coord(x: float, origin: float, h: float, n: int) -> int:
    """Cell of coordinate x along an axis of n cells of edge h, clamped (NaN goes to 0).

    Multiplies by ``1 / h`` (hoisted out of loops) rather than dividing: the index may then
    differ from ``floor((x - origin) / h)`` for x within a few ulps of a cell face, which every
    search absorbs in its ``pad`` (:func:`tolerance`)."""
    f = (x - origin) * (1.0 / h)
    if not f >= 0.0:
        return 0
    if f >= n:
        return n - 1
    return int(f)


@nb.njit(**_JIT)
def _fill_grid(
    points: FloatArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    cell: IntArray,
    counts: IntArray,
    order: IntArray,
) -> None:
    """:func:`build_grid` into given buffers ``cell (N,)``, ``counts (G + 1,)``, ``order (N,)``."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    n = points.shape[0]
    counts[:] = 0
    for i in range(n):
        ix = _cell_coord(points[i, 0], origin[0], h, nx)
        iy = _cell_coord(points[i, 1], origin[1], h, ny)
        iz = _cell_coord(points[i, 2], origin[2], h, nz)
        g = (ix * ny + iy) * nz + iz
        cell[i] = g
        counts[g + 1] += 1
    for g in range(nx * ny * nz):
        counts[g + 1] += counts[g]
    # counts[g + 1] is now the end of cell g. Placing the points back to front moves it down
    # to the start of cell g and leaves every cell in ascending index order.
    for i in range(n - 1, -1, -1):
        g = cell[i]
        counts[g + 1] -= 1
        order[counts[g + 1]] = i
    for g in range(nx * ny * nz):
        counts[g] = counts[g + 1]
    counts[nx * ny * nz] = n


@nb.njit(**_JIT)
def build_grid(points: FloatArray, origin: FloatArray, h: float, dims: IntArray) -> tuple[IntArray, IntArray]:
    """Counting sort of points into a uniform grid.

    Parameters
    ----------
    points : (N, 3) float
    origin : (3,) float
        Corner of cell (0, 0, 0).
    h : float
        Cell edge, mm.
    dims : (3,) int
        Cells per axis; points outside are clamped into the boundary cells.

    Returns
    -------
    cell_start : (G + 1,) int
        Points of cell g are ``order[cell_start[g]:cell_start[g + 1]]``, ``g = (ix * ny + iy) * nz + iz``.
    order : (N,) int
        Point indices sorted by cell.
    """
    n = points.shape[0]
    counts = np.empty(dims[0] * dims[1] * dims[2] + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    _fill_grid(points, origin, h, dims, np.empty(n, dtype=np.int64), counts, order)
    return counts, order


@nb.njit(inline="always", **_JIT)
def _axis_gap(q: float, lo: float, hi: float) -> float:
    if q < lo:
        return lo - q
    if q > hi:
        return q - hi
    return 0.0


@nb.njit(inline="always", **_JIT)
def _scan_cell(
    ix: int,
    iy: int,
    iz: int,
    qx: float,
    qy: float,
    qz: float,
    cx: float,
    cy: float,
    cz: float,
    lift: float,
    best: float,
    best_i: int,
    points: FloatArray,
    order: IntArray,
    cell_start: IntArray,
    origin: FloatArray,
    h: float,
    nx: int,
    ny: int,
    nz: int,
    pad: float,
) -> tuple[float, int]:
    g = (ix * ny + iy) * nz + iz
    a, b = cell_start[g], cell_start[g + 1]
    if a == b:
        return best, best_i
    # Skip a cell whose box, padded by ``pad``, lies no nearer than the best so far: every
    # point p in it has |p - c| >= gap, so a computed squared distance to q of at least
    # gap^2 (1 - REL_MARGIN) + lift >= best, and none can replace the best. Boundary cells also
    # hold the clamped points outside the grid: their box extends to infinity outwards.
    lx = -np.inf if ix == 0 else origin[0] + ix * h - pad
    hx = np.inf if ix == nx - 1 else origin[0] + (ix + 1) * h + pad
    ly = -np.inf if iy == 0 else origin[1] + iy * h - pad
    hy = np.inf if iy == ny - 1 else origin[1] + (iy + 1) * h + pad
    lz = -np.inf if iz == 0 else origin[2] + iz * h - pad
    hz = np.inf if iz == nz - 1 else origin[2] + (iz + 1) * h + pad
    gx = _axis_gap(cx, lx, hx)
    gy = _axis_gap(cy, ly, hy)
    gz = _axis_gap(cz, lz, hz)
    if (gx * gx + gy * gy + gz * gz) * (1.0 - REL_MARGIN) + lift >= best:
        return best, best_i
    for s in range(a, b):
        i = order[s]
        dx = points[i, 0] - qx
        dy = points[i, 1] - qy
        dz = points[i, 2] - qz
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best = d
            best_i = i
    return best, best_i


@nb.njit(**_JIT)
def nearest_lifted(
    qx: float,
    qy: float,
    qz: float,
    cx: float,
    cy: float,
    cz: float,
    lift: float,
    points: FloatArray,
    order: IntArray,
    cell_start: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    guess: int,
    pad: float,
) -> tuple[float, int]:
    """Exact nearest neighbour of ``q`` among ``points``, given that every point p satisfies
    ``|p - q|^2 >= |p - c|^2 + lift`` (with c = q and lift = 0 this always holds, see
    :func:`nearest`); returns ``(squared distance, index)``.

    Ring search in the points' grid (:func:`build_grid`): shells of cells at Chebyshev radius
    r = 0, 1, ... around c's cell are scanned; a cell is skipped when that bound, from its
    (padded) box, is no less than the best so far, and the search stops once it is for
    everything outside the scanned cube, or when the cube covers the grid. ``guess``, if not -1,
    is the index of a point likely to be near (its distance starts the search). ``pad``
    (:func:`tolerance`) must exceed the round-off of a point's cell index and of c.

    A point p at or below a plane that lies at height ``s > 0`` under q, with c the foot of q on
    the plane, has ``|p - q|^2 = |p - c|^2 + s^2 + 2 s depth(p) >= |p - c|^2 + s^2``: searching
    around c with lift ``s^2`` prunes far more than searching around q.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    ccx = _cell_coord(cx, origin[0], h, nx)
    ccy = _cell_coord(cy, origin[1], h, ny)
    ccz = _cell_coord(cz, origin[2], h, nz)
    best = np.inf
    best_i = -1
    if guess >= 0:
        dx = points[guess, 0] - qx
        dy = points[guess, 1] - qy
        dz = points[guess, 2] - qz
        best = dx * dx + dy * dy + dz * dz
        best_i = guess
    r = 0
    while True:
        x0, x1 = max(ccx - r, 0), min(ccx + r, nx - 1)
        y0, y1 = max(ccy - r, 0), min(ccy + r, ny - 1)
        z0, z1 = max(ccz - r, 0), min(ccz + r, nz - 1)
        for ix in range(x0, x1 + 1):
            x_face = ix == ccx - r or ix == ccx + r
            for iy in range(y0, y1 + 1):
                if x_face or iy == ccy - r or iy == ccy + r:
                    for iz in range(z0, z1 + 1):
                        best, best_i = _scan_cell(
                            ix, iy, iz, qx, qy, qz, cx, cy, cz, lift, best, best_i,
                            points, order, cell_start, origin, h, nx, ny, nz, pad,
                        )  # fmt: skip
                else:
                    if ccz - r >= 0:
                        best, best_i = _scan_cell(
                            ix, iy, ccz - r, qx, qy, qz, cx, cy, cz, lift, best, best_i,
                            points, order, cell_start, origin, h, nx, ny, nz, pad,
                        )  # fmt: skip
                    if r > 0 and ccz + r <= nz - 1:
                        best, best_i = _scan_cell(
                            ix, iy, ccz + r, qx, qy, qz, cx, cy, cz, lift, best, best_i,
                            points, order, cell_start, origin, h, nx, ny, nz, pad,
                        )  # fmt: skip
        # Distance from c to the nearest cell outside the scanned cube, over the sides that
        # still have cells beyond them.
        bound = np.inf
        if ccx - r > 0:
            bound = min(bound, cx - (origin[0] + (ccx - r) * h))
        if ccx + r < nx - 1:
            bound = min(bound, origin[0] + (ccx + r + 1) * h - cx)
        if ccy - r > 0:
            bound = min(bound, cy - (origin[1] + (ccy - r) * h))
        if ccy + r < ny - 1:
            bound = min(bound, origin[1] + (ccy + r + 1) * h - cy)
        if ccz - r > 0:
            bound = min(bound, cz - (origin[2] + (ccz - r) * h))
        if ccz + r < nz - 1:
            bound = min(bound, origin[2] + (ccz + r + 1) * h - cz)
        if bound == np.inf:
            return best, best_i
        bound -= pad
        if best_i >= 0 and bound > 0.0 and best <= bound * bound * (1.0 - REL_MARGIN) + lift:
            return best, best_i
        r += 1


@nb.njit(inline="always", **_JIT)
def nearest(
    qx: float,
    qy: float,
    qz: float,
    points: FloatArray,
    order: IntArray,
    cell_start: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    guess: int,
    pad: float,
) -> tuple[float, int]:
    """Exact nearest neighbour of ``q`` among ``points`` by ring search in their grid
    (:func:`build_grid`): ``(squared distance, index)``. ``guess``, if not -1, is the index of
    a point likely to be near; ``pad`` (:func:`tolerance`) must exceed the round-off of a
    point's cell index. See :func:`nearest_lifted`."""
    return nearest_lifted(qx, qy, qz, qx, qy, qz, 0.0, points, order, cell_start, origin, h, dims, guess, pad)


@nb.njit(**_JIT)
def nearest_all(
    queries: FloatArray,
    points: FloatArray,
    order: IntArray,
    cell_start: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    pad: float,
) -> tuple[FloatArray, IntArray]:
    """:func:`nearest` for every row of ``queries`` ``(M, 3)``; returns ``(M,)`` and ``(M,)``.

    Serial: it serves one cloud per rollout, and a parallel region costs more than that on a
    busy machine."""
    m = queries.shape[0]
    out_d = np.empty(m)
    out_i = np.empty(m, dtype=np.int64)
    for q in range(m):
        d, i = nearest(
            queries[q, 0], queries[q, 1], queries[q, 2], points, order, cell_start, origin, h, dims, -1, pad
        )
        out_d[q] = d
        out_i[q] = i
    return out_d, out_i


# -- certified candidate lists of the target ----------------------------------------------


@nb.njit(inline="always", **_JIT)
def _box_near2(
    x: float, y: float, z: float, lx: float, ly: float, lz: float, hx: float, hy: float, hz: float
) -> float:
    """Squared distance from a point to a box (0 inside)."""
    gx = _axis_gap(x, lx, hx)
    gy = _axis_gap(y, ly, hy)
    gz = _axis_gap(z, lz, hz)
    return gx * gx + gy * gy + gz * gz


@nb.njit(inline="always", **_JIT)
def _box_far2(
    x: float, y: float, z: float, lx: float, ly: float, lz: float, hx: float, hy: float, hz: float
) -> float:
    """Squared distance from a point to the farthest point of a box (a corner)."""
    fx = max(abs(x - lx), abs(x - hx))
    fy = max(abs(y - ly), abs(y - hy))
    fz = max(abs(z - lz), abs(z - hz))
    return fx * fx + fy * fy + fz * fz


@nb.njit(inline="always", **_JIT)
def _cell_box(g: int, origin: FloatArray, h: float, dims: IntArray, pad: float) -> tuple[float, ...]:
    """Box ``(lx, ly, lz, hx, hy, hz)`` of cell g, padded by ``pad`` on every side."""
    ny, nz = dims[1], dims[2]
    ix, iy, iz = g // (ny * nz), (g // nz) % ny, g % nz
    return (
        origin[0] + ix * h - pad,
        origin[1] + iy * h - pad,
        origin[2] + iz * h - pad,
        origin[0] + (ix + 1) * h + pad,
        origin[1] + (iy + 1) * h + pad,
        origin[2] + (iz + 1) * h + pad,
    )


@nb.njit(inline="always", **_JIT)
def _f32_below(x: float) -> np.float32:
    """A float32 no larger than ``x >= 0``: rounding to nearest is within 2^-24 relative, so
    shrinking by 2^-22 first keeps it below (below float32's normal range, 0 is returned)."""
    if x < 1e-30:
        return np.float32(0.0)
    return np.float32(min(x, 1e38) * (1.0 - 2.0**-22))


@nb.njit(**_JIT)
def _cell_list(
    g: int,
    r2: float,
    target: FloatArray,
    t_start: IntArray,
    t_order: IntArray,
    t_origin: FloatArray,
    t_h: float,
    t_dims: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    pad: float,
    cap: int,
    index: np.ndarray,
    bound: np.ndarray,
    at: int,
    write: bool,
) -> int:
    """Count (up to ``cap + 1``), or with ``write`` store at ``at`` and sort, the target points
    within squared distance ``r2`` of cell g's padded box (:func:`build_cell_lists`)."""
    lx, ly, lz, hx, hy, hz = _cell_box(g, origin, h, dims, pad)
    r = np.sqrt(r2)
    # Every target point within r of the box lies in these ring-grid cells (the cell coordinate
    # is monotone in the position, and clamped points lie beyond their boundary cell).
    x0, x1 = (
        _cell_coord(lx - r, t_origin[0], t_h, t_dims[0]),
        _cell_coord(hx + r, t_origin[0], t_h, t_dims[0]),
    )
    y0, y1 = (
        _cell_coord(ly - r, t_origin[1], t_h, t_dims[1]),
        _cell_coord(hy + r, t_origin[1], t_h, t_dims[1]),
    )
    z0, z1 = (
        _cell_coord(lz - r, t_origin[2], t_h, t_dims[2]),
        _cell_coord(hz + r, t_origin[2], t_h, t_dims[2]),
    )
    count = 0
    for cx in range(x0, x1 + 1):
        for cy in range(y0, y1 + 1):
            for cz in range(z0, z1 + 1):
                c = (cx * t_dims[1] + cy) * t_dims[2] + cz
                for s in range(t_start[c], t_start[c + 1]):
                    j = t_order[s]
                    d2 = _box_near2(target[j, 0], target[j, 1], target[j, 2], lx, ly, lz, hx, hy, hz)
                    if d2 <= r2:
                        if write:
                            index[at + count] = j
                            bound[at + count] = _f32_below(d2 * (1.0 - REL_MARGIN))
                        count += 1
                        if count > cap:
                            return count
    if write:
        # Insertion sort by the bound (lists are short).
        for e in range(at + 1, at + count):
            key, j = bound[e], index[e]
            f = e - 1
            while f >= at and bound[f] > key:
                bound[f + 1], index[f + 1] = bound[f], index[f]
                f -= 1
            bound[f + 1], index[f + 1] = key, j
    return count


@nb.njit(parallel=True, **_JIT)
def build_cell_lists(
    target: FloatArray,
    t_start: IntArray,
    t_order: IntArray,
    t_origin: FloatArray,
    t_h: float,
    t_dims: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    pad: float,
    cap: int,
) -> tuple[IntArray, np.ndarray, np.ndarray]:
    """Certified candidate lists of ``target`` ``(Dt, 3)`` for every cell of a grid.

    ``t_start, t_order, t_origin, t_h, t_dims`` is the target's ring-search grid
    (:func:`build_grid`); ``origin, h, dims`` the grid of the lists; ``pad`` the slack of a
    cell box (:func:`tolerance`). A cell whose list would exceed ``cap`` entries gets an empty
    list (its queries use the ring search). Returns ``start (G + 1,)``, ``index (E,)`` int32
    and ``bound (E,)`` float32 as the ``list_*`` fields of :class:`TargetIndex`.

    Why a list is certified: let B be the cell's box padded by ``pad`` (it contains every
    query assigned to the cell, round-off included) and t0 the target point nearest its centre.
    For any query q in B, ``|q - t0| <= U = max_{b in B} |b - t0|``, so q's nearest target point
    t has ``dist(t, B) <= |q - t| <= U``. The list keeps every t with ``dist(t, B) <= U (1 + REL)``.
    A target point left out is farther than ``U (1 + REL)`` from q, i.e. more than a factor
    ``(1 + REL)^2`` farther in squared distance than t0 is, which float64 round-off (about
    1e-15 relative) cannot reverse: it can never be the computed nearest. Each entry carries
    ``dist(t, B)^2 (1 - REL)`` rounded down, strictly below any computed ``|q - t|^2`` for q in
    the cell.
    """
    n_cells = dims[0] * dims[1] * dims[2]
    r2 = np.empty(n_cells)
    for g in nb.prange(n_cells):
        lx, ly, lz, hx, hy, hz = _cell_box(g, origin, h, dims, pad)
        _, j0 = nearest(
            0.5 * (lx + hx),
            0.5 * (ly + hy),
            0.5 * (lz + hz),
            target,
            t_order,
            t_start,
            t_origin,
            t_h,
            t_dims,
            -1,
            pad,
        )
        far2 = _box_far2(target[j0, 0], target[j0, 1], target[j0, 2], lx, ly, lz, hx, hy, hz)
        r2[g] = far2 * (1.0 + REL_MARGIN) * (1.0 + REL_MARGIN)
    start = np.zeros(n_cells + 1, dtype=np.int64)
    no_index = np.empty(0, dtype=np.int32)
    no_bound = np.empty(0, dtype=np.float32)
    for g in nb.prange(n_cells):
        c = _cell_list(
            g, r2[g], target, t_start, t_order, t_origin, t_h, t_dims, origin, h, dims, pad, cap,
            no_index, no_bound, 0, False,
        )  # fmt: skip
        start[g + 1] = c if c <= cap else 0
    for g in range(n_cells):
        start[g + 1] += start[g]
    index = np.empty(start[n_cells], dtype=np.int32)
    bound = np.empty(start[n_cells], dtype=np.float32)
    for g in nb.prange(n_cells):
        if start[g + 1] > start[g]:
            _cell_list(
                g, r2[g], target, t_start, t_order, t_origin, t_h, t_dims, origin, h, dims, pad, cap,
                index, bound, start[g], True,
            )  # fmt: skip
    return start, index, bound


@nb.njit(inline="always", **_JIT)
def _nearest_listed(
    qx: float,
    qy: float,
    qz: float,
    target: FloatArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
    start: IntArray,
    index: np.ndarray,
    bound: np.ndarray,
) -> tuple[float, int]:
    """Exact nearest point of ``q`` in ``target`` from its certified lists (the ``list_*``
    fields of :class:`TargetIndex`): ``(squared distance, index)``, or ``(inf, -1)`` when q is
    outside the lists' grid or in a cell without a list (then use the ring search,
    :func:`nearest`).

    Scans the list of q's cell (:func:`build_cell_lists`) in ascending order of its lower bound
    and stops at the first bound >= best: every later entry has a computed squared distance
    above its bound, hence above the best.
    """
    inv_h = 1.0 / h  # (as in _cell_coord)
    fx = (qx - origin[0]) * inv_h
    fy = (qy - origin[1]) * inv_h
    fz = (qz - origin[2]) * inv_h
    best = np.inf
    best_j = -1
    # (Written so that NaN coordinates take the ring search.)
    if fx >= 0.0 and fx < dims[0] and fy >= 0.0 and fy < dims[1] and fz >= 0.0 and fz < dims[2]:
        g = (int(fx) * dims[1] + int(fy)) * dims[2] + int(fz)
        for e in range(start[g], start[g + 1]):
            if bound[e] >= best:
                break
            j = index[e]
            dx = target[j, 0] - qx
            dy = target[j, 1] - qy
            dz = target[j, 2] - qz
            d = dx * dx + dy * dy + dz * dz
            if d < best:
                best = d
                best_j = j
    return best, best_j


@nb.njit(**_JIT)
def nearest_target_all(queries: FloatArray, tg: TargetIndex, pad: float) -> tuple[FloatArray, IntArray]:
    """Exact nearest target point of every row of ``queries`` ``(M, 3)``: squared distances
    ``(M,)`` and indices ``(M,)`` (certified lists, else the ring search with ``pad``, at least
    :func:`tolerance` of the queries and ``tg.tol``). Serial, as :func:`nearest_all`."""
    m = queries.shape[0]
    out_d = np.empty(m)
    out_i = np.empty(m, dtype=np.int64)
    l_origin, l_h, l_dims, l_start, l_index, l_bound = (
        tg.list_origin, tg.list_h, tg.list_dims, tg.list_start, tg.list_index, tg.list_bound,
    )  # fmt: skip
    t_pts, g_order, g_start, g_origin, g_h, g_dims = (
        tg.points,
        tg.grid_order,
        tg.grid_start,
        tg.origin,
        tg.h,
        tg.dims,
    )
    for q in range(m):
        qx, qy, qz = queries[q, 0], queries[q, 1], queries[q, 2]
        d, i = _nearest_listed(qx, qy, qz, t_pts, l_origin, l_h, l_dims, l_start, l_index, l_bound)
        if i < 0:
            d, i = nearest(qx, qy, qz, t_pts, g_order, g_start, g_origin, g_h, g_dims, -1, pad)
        out_d[q] = d
        out_i[q] = i
    return out_d, out_i


# -- the rollout ------------------------------------------------------------------------------
#
# The per-candidate work runs in one function per thread (:func:`_rollout_worker`), compiled
# without reference counting (:data:`_NO_RC`); the parallel kernels around it allocate.


@nb.njit(inline="always", **_JIT)
def _support(nx: float, ny: float, nz: float, lo: FloatArray, hi: FloatArray, b: int) -> float:
    """``max n.p`` over box b (rows of ``lo``, ``hi``), exact up to round-off."""
    sx = nx * hi[b, 0] if nx > 0.0 else nx * lo[b, 0]
    sy = ny * hi[b, 1] if ny > 0.0 else ny * lo[b, 1]
    sz = nz * hi[b, 2] if nz > 0.0 else nz * lo[b, 2]
    return sx + sy + sz


_MOVED_DIMS = 32
"""Cells per axis, at most, of the grid of the points one plane moved (see
:func:`_grid_moved`)."""


@nb.njit(**_NO_RC)
def _grid_moved(
    rows: FloatArray,
    moved_rows: IntArray,
    nm: int,
    nx: float,
    ny: float,
    nz: float,
    h: float,
    cell: IntArray,
    start: IntArray,
    order: IntArray,
) -> tuple[int, int, float, float, float, float, int, int]:
    """Counting sort of the points moved now (``rows[moved_rows[:nm]]``) into a 2-D grid over
    the two axes ``au, av`` least aligned with the plane's normal (the points lie on the plane,
    so they spread over those two): cells of edge at least h, at most :data:`_MOVED_DIMS` per
    axis. Fills ``start`` and ``order`` (rows) as :func:`build_grid`; returns
    ``(au, av, u0, v0, hu, hv, nu, nv)``."""
    an = 0
    if abs(ny) > abs(nx) and abs(ny) >= abs(nz):
        an = 1
    elif abs(nz) > abs(nx) and abs(nz) > abs(ny):
        an = 2
    au, av = (an + 1) % 3, (an + 2) % 3
    u0, u1, v0, v1 = np.inf, -np.inf, np.inf, -np.inf
    for r in range(nm):
        p = moved_rows[r]
        u0, u1 = min(u0, rows[p, au]), max(u1, rows[p, au])
        v0, v1 = min(v0, rows[p, av]), max(v1, rows[p, av])
    hu = max(h, (u1 - u0) / _MOVED_DIMS)
    hv = max(h, (v1 - v0) / _MOVED_DIMS)
    nu = min(_MOVED_DIMS, int((u1 - u0) / hu) + 1)
    nv = min(_MOVED_DIMS, int((v1 - v0) / hv) + 1)
    start[: nu * nv + 1] = 0
    for r in range(nm):
        p = moved_rows[r]
        g = _cell_coord(rows[p, au], u0, hu, nu) * nv + _cell_coord(rows[p, av], v0, hv, nv)
        cell[r] = g
        start[g + 1] += 1
    for g in range(nu * nv):
        start[g + 1] += start[g]
    for r in range(nm - 1, -1, -1):
        g = cell[r]
        start[g + 1] -= 1
        order[start[g + 1]] = moved_rows[r]
    for g in range(nu * nv):
        start[g] = start[g + 1]
    start[nu * nv] = nm
    return au, av, u0, v0, hu, hv, nu, nv


@nb.njit(**_NO_RC)
def _nearest_moved(
    tx: float,
    ty: float,
    tz: float,
    best: float,
    best_p: int,
    rows: FloatArray,
    grid: tuple[int, int, float, float, float, float, int, int],
    start: IntArray,
    order: IntArray,
    pad: float,
) -> tuple[float, int]:
    """Nearest to ``t`` of the points moved now, if nearer than ``best``: ``(squared distance,
    row)``, from their grid (:func:`_grid_moved`).

    A point nearer than best differs from t by less than ``sqrt(best)`` along each axis, so it
    lies in the cells scanned (the cell coordinate is monotone). A cell is skipped when its box
    over the two axes, padded by ``pad``, is no nearer than the best: the distance over two
    axes bounds the distance, so each of its points is at a computed squared distance
    >= gap^2 (1 - REL_MARGIN) >= best."""
    au, av, u0, v0, hu, hv, nu, nv = grid
    tu = tx if au == 0 else (ty if au == 1 else tz)
    tv = tx if av == 0 else (ty if av == 1 else tz)
    reach = np.sqrt(best) * (1.0 + REL_MARGIN) + pad
    iu0, iu1 = _cell_coord(tu - reach, u0, hu, nu), _cell_coord(tu + reach, u0, hu, nu)
    iv0, iv1 = _cell_coord(tv - reach, v0, hv, nv), _cell_coord(tv + reach, v0, hv, nv)
    for iu in range(iu0, iu1 + 1):
        gu = _axis_gap(
            tu,
            -np.inf if iu == 0 else u0 + iu * hu - pad,
            np.inf if iu == nu - 1 else u0 + (iu + 1) * hu + pad,
        )
        for iv in range(iv0, iv1 + 1):
            gv = _axis_gap(
                tv,
                -np.inf if iv == 0 else v0 + iv * hv - pad,
                np.inf if iv == nv - 1 else v0 + (iv + 1) * hv + pad,
            )
            if (gu * gu + gv * gv) * (1.0 - REL_MARGIN) >= best:
                continue
            g = iu * nv + iv
            for e in range(start[g], start[g + 1]):
                p = order[e]
                dx = rows[p, 0] - tx
                dy = rows[p, 1] - ty
                dz = rows[p, 2] - tz
                d = dx * dx + dy * dy + dz * dz
                if d < best:
                    best = d
                    best_p = p
    return best, best_p


@nb.njit(**_NO_RC)
def _features_of(
    frame: FloatArray,
    z: float,
    tol: float,
    state: FloatArray,
    slot: IntArray,
    rows: FloatArray,
    m: int,
    block_start: IntArray,
    block_lo: FloatArray,
    block_hi: FloatArray,
    out: FloatArray,
) -> None:
    """Removal features ``[V_geom, w, h, d]`` (:func:`pipeline.geometry.gcm.removal_features`)
    of the plane with rows ``e1, e2, n`` ``frame`` (3, 3) and offset z, into ``out`` (4,), on
    the cloud made of the moved points ``rows[:m]`` and the points of ``state`` whose ``slot``
    is -1. A state block is skipped as in the cut (see :func:`_rollout_worker`)."""
    nx, ny, nz = frame[2, 0], frame[2, 1], frame[2, 2]
    count = 0
    total = 0.0
    depth = 0.0
    ulo, uhi, vlo, vhi = np.inf, -np.inf, np.inf, -np.inf
    for b in range(-1, block_start.shape[0] - 1):
        if b < 0:
            pts, a, e = rows, 0, m
        else:
            if _support(nx, ny, nz, block_lo, block_hi, b) - z <= -tol:
                continue
            pts, a, e = state, block_start[b], block_start[b + 1]
        for i in range(a, e):
            if b >= 0 and slot[i] >= 0:
                continue
            x, y, w = pts[i, 0], pts[i, 1], pts[i, 2]
            s = (nx * x + ny * y + nz * w) - z
            if s > 0.0:
                count += 1
                total += s
                depth = max(depth, s)
                u = frame[0, 0] * x + frame[0, 1] * y + frame[0, 2] * w
                v = frame[1, 0] * x + frame[1, 1] * y + frame[1, 2] * w
                ulo, uhi = min(ulo, u), max(uhi, u)
                vlo, vhi = min(vlo, v), max(vhi, v)
    if count > 0:
        out[0] = total / count
        out[1] = uhi - ulo
        out[2] = vhi - vlo
        out[3] = depth
    else:
        out[:] = 0.0


class _Scratch(NamedTuple):
    """One thread's working arrays for :func:`_rollout_worker`; between candidates they hold
    the state's values (every change is undone)."""

    slot: IntArray
    """``(D,)`` row of each cloud point in the candidate's moved arrays, -1 if never moved."""
    moved_now: BoolArray
    """``(D,)`` moved by the current plane."""
    moved_rows: IntArray
    """``(D,)`` the rows moved by the current plane, first ``nm``."""
    moved_cell: IntArray
    """``(D,)`` buffers of the grid of the points moved now (:func:`_grid_moved`)."""
    moved_start: IntArray
    """``(_MOVED_DIMS^2 + 1,)``."""
    moved_order: IntArray
    """``(D,)``."""
    from_d: FloatArray
    """``(Dt,)`` the candidate's target-to-cloud squared distances."""
    from_i: IntArray
    """``(Dt,)`` and nearest cloud points."""
    changed_slot: IntArray
    """``(Dt,)`` row of each target point in the candidate's changed arrays, -1 if unchanged."""
    bmax: FloatArray
    """``(Bt,)`` an upper bound of ``from_d`` over each target block."""
    pending: IntArray
    """``(Dt,)`` target points left for the full search."""
    pending_guess: IntArray
    """``(Dt,)`` a near cloud point for each."""
    cloud: FloatArray
    """``(D, 3)`` the whole cut cloud, assembled only for the full search."""
    grid_cell: IntArray
    """``(D,)`` buffers of its ring-search grid."""
    grid_start: IntArray
    """``(G + 1,)``."""
    grid_order: IntArray
    """``(D,)``."""


@nb.njit(**_JIT)
def _new_scratch(tg: TargetIndex, st: StateIndex) -> _Scratch:
    d_count, t_count = st.points.shape[0], tg.points.shape[0]
    return _Scratch(
        np.full(d_count, -1, dtype=np.int64),
        np.zeros(d_count, dtype=np.bool_),
        np.empty(d_count, dtype=np.int64),
        np.empty(d_count, dtype=np.int64),
        np.empty(_MOVED_DIMS * _MOVED_DIMS + 1, dtype=np.int64),
        np.empty(d_count, dtype=np.int64),
        st.from_target.copy(),
        st.from_index.copy(),
        np.full(t_count, -1, dtype=np.int64),
        st.from_block_max.copy(),
        np.empty(t_count, dtype=np.int64),
        np.empty(t_count, dtype=np.int64),
        st.points.copy(),
        np.empty(d_count, dtype=np.int64),
        np.empty(tg.dims[0] * tg.dims[1] * tg.dims[2] + 1, dtype=np.int64),
        np.empty(d_count, dtype=np.int64),
    )


@nb.njit(**_NO_RC)
def _rollout_worker(
    next_chunk: IntArray,
    tg: TargetIndex,
    st: StateIndex,
    buf: RolloutBuffers,
    normals: FloatArray,
    offsets: FloatArray,
    next_frames: FloatArray,
    next_offsets: FloatArray,
    tol: float,
    chamfer: FloatArray,
    overcut: FloatArray,
    features: FloatArray,
    sc: _Scratch,
) -> None:
    """Chunks of candidates of :func:`rollout_step`, claimed from ``next_chunk`` until none is
    left, with this thread's scratch ``sc``.

    Candidate k's cloud is the state with the points ``moved_index[k, :m]`` replaced by the
    rows ``moved_points[k, :m]``; a point's ``slot`` is its row, or -1. Its target-to-cloud
    distances are the state's, with those of ``changed_index[k, :nc]`` replaced; they are
    scattered into this thread's scratch copy for the step and gathered back after.
    """
    # The indexes, unpacked.
    t_pts, t_start, t_lo, t_hi, t_block = tg.points, tg.block_start, tg.block_lo, tg.block_hi, tg.block_of
    g_origin, g_h, g_dims = tg.origin, tg.h, tg.dims
    l_origin, l_h, l_dims, l_start, l_index, l_bound = (
        tg.list_origin, tg.list_h, tg.list_dims, tg.list_start, tg.list_index, tg.list_bound,
    )  # fmt: skip
    s_pts, s_start, s_lo, s_hi = st.points, st.block_start, st.block_lo, st.block_hi
    s_to, s_from, s_from_i, s_bmax = st.to_target, st.from_target, st.from_index, st.from_block_max
    n_moved, moved_index, moved_points, moved_to = (
        buf.n_moved,
        buf.moved_index,
        buf.moved_points,
        buf.moved_to_target,
    )
    n_changed, changed_index, changed_from, changed_from_i = (
        buf.n_changed, buf.changed_index, buf.changed_from, buf.changed_from_index,
    )  # fmt: skip
    d_count, t_count = s_pts.shape[0], t_pts.shape[0]
    n_tblocks, n_sblocks = t_start.shape[0] - 1, s_start.shape[0] - 1
    with_next = next_frames.shape[0] > 0

    # This thread's scratch; between candidates it holds the state's values.
    slot, moved_now, moved_rows = sc.slot, sc.moved_now, sc.moved_rows
    moved_cell, moved_start, moved_order = sc.moved_cell, sc.moved_start, sc.moved_order
    from_d, from_i, changed_slot, bmax = sc.from_d, sc.from_i, sc.changed_slot, sc.bmax
    pending, pending_guess = sc.pending, sc.pending_guess
    cloud, grid_cell, grid_start, grid_order = sc.cloud, sc.grid_cell, sc.grid_start, sc.grid_order

    # Candidates are claimed in chunks of _CHUNK, so that no two threads write to the same
    # cache line of the per-candidate arrays.
    k_count = normals.shape[0]
    n_chunks = (k_count + _CHUNK - 1) // _CHUNK
    while True:
        c = _claim(next_chunk)
        if c >= n_chunks:
            break
        for k in range(c * _CHUNK, min((c + 1) * _CHUNK, k_count)):
            nx, ny, nz, z = normals[k, 0], normals[k, 1], normals[k, 2], offsets[k]
            rows, index = moved_points[k], moved_index[k]

            # Scatter candidate k's changes. The state's block maximum bounds every unchanged
            # distance, so the larger of it and the changed ones bounds each target block.
            m_before = n_moved[k]
            for p in range(m_before):
                slot[index[p]] = p
            nc = n_changed[k]
            for q in range(nc):
                j = changed_index[k, q]
                from_d[j], from_i[j] = changed_from[k, q], changed_from_i[k, q]
                changed_slot[j] = q
                bmax[t_block[j]] = max(bmax[t_block[j]], from_d[j])

            # Cut: Psi_s moves the points above the plane onto it (the GCM's formula, bit for
            # bit). The points moved earlier are visited one by one, since they left their
            # blocks. A state block whose box lies below the plane by more than tol is skipped:
            # its other points sit in the box, so their computed heights are at most its
            # support plus round-off far below tol, hence <= 0.
            m = m_before
            nm = 0
            for b in range(-1, n_sblocks):
                if b < 0:
                    pts, a, e = rows, 0, m_before
                else:
                    if _support(nx, ny, nz, s_lo, s_hi, b) - z <= -tol:
                        continue
                    pts, a, e = s_pts, s_start[b], s_start[b + 1]
                for i in range(a, e):
                    if b >= 0 and slot[i] >= 0:
                        continue
                    s = (nx * pts[i, 0] + ny * pts[i, 1] + nz * pts[i, 2]) - z
                    if s > 0.0:
                        if b < 0:
                            p = i
                        else:
                            p = m
                            m += 1
                            slot[i] = p
                            index[p] = i
                        rows[p, 0] = pts[i, 0] - s * nx
                        rows[p, 1] = pts[i, 1] - s * ny
                        rows[p, 2] = pts[i, 2] - s * nz
                        moved_now[index[p]] = True
                        moved_rows[nm] = p
                        nm += 1

            if nm == 0:
                # Nothing moved: the distances stand; only the over-cut is new. A target block
                # below the plane by more than tol holds no point above it (as in the cut).
                oc = 0.0
                for b in range(n_tblocks):
                    if oc > 0.0:
                        break
                    if _support(nx, ny, nz, t_lo, t_hi, b) - z <= -tol:
                        continue
                    for j in range(t_start[b], t_start[b + 1]):
                        if (nx * t_pts[j, 0] + ny * t_pts[j, 1] + nz * t_pts[j, 2]) - z > 0.0:
                            oc = 1.0
                            break
                overcut[k] = oc
            else:
                # Forward term: only the points moved now change; the certified lists answer
                # (almost) all, the ring search the rest.
                for r in range(nm):
                    p = moved_rows[r]
                    qx, qy, qz = rows[p, 0], rows[p, 1], rows[p, 2]
                    d, j = _nearest_listed(
                        qx, qy, qz, t_pts, l_origin, l_h, l_dims, l_start, l_index, l_bound
                    )
                    if j < 0:
                        d, j = nearest(
                            qx, qy, qz, t_pts, tg.grid_order, tg.grid_start, g_origin, g_h, g_dims, -1, tol
                        )
                    moved_to[k, p] = d

                # The moved points in a grid, for _nearest_moved.
                moved_grid = _grid_moved(
                    rows, moved_rows, nm, nx, ny, nz, st.moved_h, moved_cell, moved_start, moved_order
                )

                # Backward term. Target point j (height s above the plane; squared distance d
                # to its nearest cloud point i before the cut) needs work only if
                # * i moved (case 1): the points that did not move are unchanged and were all
                #   at computed squared distance >= d, so if a moved point is now within d,
                #   the nearest moved point is the answer; otherwise (i moved away, which needs
                #   j above the plane) the whole cut cloud is searched, below;
                # * or a moved point can now be nearer than d (case 2): every moved point lies
                #   on the plane (within round-off far below tol), at distance >= |s| - tol
                #   from j; unless that bound squared is >= d (with REL_MARGIN for round-off),
                #   the moved points are searched for one nearer than d, the others being
                #   unchanged.
                # A target block is skipped when its box lies below the plane by more than
                # sqrt(bmax (1 + 4 REL)) + 2 tol: then every point's |s| - tol exceeds
                # sqrt(d (1 + 4 REL)) (no case 2), no cloud point within sqrt(d) of it can be
                # above the plane (no case 1), and no target point is above it (no over-cut).
                oc = 0.0
                n_pending = 0
                for b in range(n_tblocks):
                    below = z - _support(nx, ny, nz, t_lo, t_hi, b) - 2.0 * tol
                    if below > 0.0 and below * below > bmax[b] * (1.0 + 4.0 * REL_MARGIN):
                        continue
                    for j in range(t_start[b], t_start[b + 1]):
                        tx, ty, tz = t_pts[j, 0], t_pts[j, 1], t_pts[j, 2]
                        s = (nx * tx + ny * ty + nz * tz) - z
                        if s > 0.0:
                            oc = 1.0
                        d_old, i_old = from_d[j], from_i[j]
                        if moved_now[i_old]:
                            # Start from where the old nearest point went.
                            p = slot[i_old]
                            dx, dy, dz = rows[p, 0] - tx, rows[p, 1] - ty, rows[p, 2] - tz
                            best, best_p = _nearest_moved(
                                tx,
                                ty,
                                tz,
                                dx * dx + dy * dy + dz * dz,
                                p,
                                rows,
                                moved_grid,
                                moved_start,
                                moved_order,
                                tol,
                            )
                            if best > d_old:
                                pending[n_pending] = j
                                pending_guess[n_pending] = index[best_p]
                                n_pending += 1
                                continue
                        else:
                            lb = abs(s) - tol
                            if lb > 0.0 and lb * lb * (1.0 - REL_MARGIN) >= d_old:
                                continue
                            best, best_p = _nearest_moved(
                                tx, ty, tz, d_old, -1, rows, moved_grid, moved_start, moved_order, tol
                            )
                            if best_p < 0:
                                continue
                        if changed_slot[j] < 0:
                            changed_slot[j] = nc
                            changed_index[k, nc] = j
                            nc += 1
                        from_d[j], from_i[j] = best, index[best_p]
                if n_pending > 0:
                    # Case 1 without a moved point within d: exact search of the whole cut
                    # cloud, in a grid built for it, from the nearest moved point. Every point
                    # of the cut cloud lies at or below the plane (within round-off far below
                    # tol), so for j at height s > 2 tol above it the search runs around j's
                    # foot on the plane, lifted by (s - 2 tol)^2 (:func:`nearest_lifted`; the
                    # 2 tol cover the round-off of the heights and of the foot).
                    for p in range(m):
                        for a in range(3):
                            cloud[index[p], a] = rows[p, a]
                    _fill_grid(cloud, g_origin, g_h, g_dims, grid_cell, grid_start, grid_order)
                    for r in range(n_pending):
                        j = pending[r]
                        tx, ty, tz = t_pts[j, 0], t_pts[j, 1], t_pts[j, 2]
                        s = (nx * tx + ny * ty + nz * tz) - z
                        if s > 2.0 * tol:
                            cx, cy, cz, lift = tx - s * nx, ty - s * ny, tz - s * nz, (s - 2.0 * tol) ** 2
                        else:
                            cx, cy, cz, lift = tx, ty, tz, 0.0
                        best, best_i = nearest_lifted(
                            tx, ty, tz, cx, cy, cz, lift, cloud, grid_order, grid_start,
                            g_origin, g_h, g_dims, pending_guess[r], tol,
                        )  # fmt: skip
                        if changed_slot[j] < 0:
                            changed_slot[j] = nc
                            changed_index[k, nc] = j
                            nc += 1
                        from_d[j], from_i[j] = best, best_i
                    for p in range(m):
                        for a in range(3):
                            cloud[index[p], a] = s_pts[index[p], a]
                overcut[k] = oc

            # (Counts are written once: neighbouring candidates may belong to another thread.)
            n_moved[k] = m
            n_changed[k] = nc

            # Chamfer: the state's sums corrected by the candidate's changes.
            to_change = 0.0
            for p in range(m):
                to_change += moved_to[k, p] - s_to[index[p]]
            from_change = 0.0
            for q in range(nc):
                j = changed_index[k, q]
                from_change += from_d[j] - s_from[j]
            chamfer[k] = (st.to_sum + to_change) / d_count + (st.from_sum + from_change) / t_count

            if with_next:
                frame, z_next, out = next_frames[k], next_offsets[k], features[k]
                _features_of(frame, z_next, tol, s_pts, slot, rows, m, s_start, s_lo, s_hi, out)

            # Gather the changes back and restore the scratch.
            for p in range(m):
                slot[index[p]] = -1
            for r in range(nm):
                moved_now[index[moved_rows[r]]] = False
            for q in range(nc):
                j = changed_index[k, q]
                changed_from[k, q], changed_from_i[k, q] = from_d[j], from_i[j]
                from_d[j], from_i[j] = s_from[j], s_from_i[j]
                changed_slot[j] = -1
                bmax[t_block[j]] = s_bmax[t_block[j]]


@nb.njit(parallel=True, **_JIT)
def rollout_step(
    tg: TargetIndex,
    st: StateIndex,
    buf: RolloutBuffers,
    normals: FloatArray,
    offsets: FloatArray,
    next_frames: FloatArray,
    next_offsets: FloatArray,
    tol: float,
    workers: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One CSAM step of K candidates: cut, score, and the features of the next plane.

    Parameters
    ----------
    tg, st : the target's and the state's indexes
    buf : the candidates' changes so far; updated in place
    normals : (K, 3) float
    offsets : (K,) float
        The planes actually cut, ``n.p = z``.
    next_frames : (K, 3, 3) float, or (0, 3, 3) at the last step
        Rows ``e1, e2, n`` of the next commanded planes.
    next_offsets : (K,) or (0,) float
    tol : float
        :func:`tolerance` of every coordinate and offset involved.
    workers : int
        Threads to use (:func:`workers`); they claim chunks of candidates as they go.

    Returns
    -------
    chamfer : (K,) float
        Chamfer discrepancy after the cut, mm^2.
    overcut : (K,) float
        1.0 where a target point lies strictly on the removed side of the plane, else 0.0.
    features : (K, 4) or (0, 4) float
        Removal features of the next commanded planes on the cut clouds.
    """
    k_count = normals.shape[0]
    chamfer = np.empty(k_count)
    overcut = np.zeros(k_count)
    features = np.zeros((next_frames.shape[0], 4))
    next_chunk = np.zeros(1, dtype=np.int64)
    for _ in nb.prange(workers):
        sc = _new_scratch(tg, st)
        _rollout_worker(
            next_chunk,
            tg,
            st,
            buf,
            normals,
            offsets,
            next_frames,
            next_offsets,
            tol,
            chamfer,
            overcut,
            features,
            sc,
        )
    return chamfer, overcut, features


@nb.njit(**_NO_RC)
def _features_worker(
    next_chunk: IntArray,
    st: StateIndex,
    frames: FloatArray,
    offsets: FloatArray,
    tol: float,
    out: FloatArray,
    slot: IntArray,
    none: FloatArray,
) -> None:
    """Chunks of :func:`state_features`; ``slot`` is all -1 and ``none`` empty (0, 3)."""
    s_pts, s_start, s_lo, s_hi = st.points, st.block_start, st.block_lo, st.block_hi
    k_count = frames.shape[0]
    n_chunks = (k_count + _CHUNK - 1) // _CHUNK
    while True:
        c = _claim(next_chunk)
        if c >= n_chunks:
            break
        for k in range(c * _CHUNK, min((c + 1) * _CHUNK, k_count)):
            _features_of(frames[k], offsets[k], tol, s_pts, slot, none, 0, s_start, s_lo, s_hi, out[k])


@nb.njit(parallel=True, **_JIT)
def state_features(
    st: StateIndex, frames: FloatArray, offsets: FloatArray, tol: float, workers: int
) -> FloatArray:
    """Removal features ``(K, 4)`` of K planes (``frames (K, 3, 3)``, ``offsets (K,)``) on the
    state, on ``workers`` threads (:func:`workers`)."""
    out = np.zeros((frames.shape[0], 4))
    next_chunk = np.zeros(1, dtype=np.int64)
    for _ in nb.prange(workers):
        slot = np.full(st.points.shape[0], -1, dtype=np.int64)
        _features_worker(next_chunk, st, frames, offsets, tol, out, slot, np.empty((0, 3)))
    return out


# -- building the indexes -------------------------------------------------------------------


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
