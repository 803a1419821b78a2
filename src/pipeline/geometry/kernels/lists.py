"""The target's certified candidate lists (:func:`build_cell_lists`): per small cell, every
target point that can be the nearest of a query in it, with a lower bound of its distance, so
that a query scans a few entries (:func:`nearest_target_all`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.geometry.kernels.grid import axis_gap, cell_coord, nearest
from pipeline.geometry.kernels.primitives import JIT, REL_MARGIN, TargetIndex
from pipeline.types import FloatArray, IntArray


@nb.njit(inline="always", **JIT)
def _box_near2(
    x: float, y: float, z: float, lx: float, ly: float, lz: float, hx: float, hy: float, hz: float
) -> float:
    """Squared distance from a point to a box (0 inside)."""
    gx = axis_gap(x, lx, hx)
    gy = axis_gap(y, ly, hy)
    gz = axis_gap(z, lz, hz)
    return gx * gx + gy * gy + gz * gz


@nb.njit(inline="always", **JIT)
def _box_far2(
    x: float, y: float, z: float, lx: float, ly: float, lz: float, hx: float, hy: float, hz: float
) -> float:
    """Squared distance from a point to the farthest point of a box (a corner)."""
    fx = max(abs(x - lx), abs(x - hx))
    fy = max(abs(y - ly), abs(y - hy))
    fz = max(abs(z - lz), abs(z - hz))
    return fx * fx + fy * fy + fz * fz


@nb.njit(inline="always", **JIT)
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


@nb.njit(inline="always", **JIT)
def _f32_below(x: float) -> np.float32:
    """A float32 no larger than ``x >= 0``: rounding to nearest is within 2^-24 relative, so
    shrinking by 2^-22 first keeps it below (below float32's normal range, 0 is returned)."""
    if x < 1e-30:
        return np.float32(0.0)
    return np.float32(min(x, 1e38) * (1.0 - 2.0**-22))


@nb.njit(**JIT)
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
        cell_coord(lx - r, t_origin[0], t_h, t_dims[0]),
        cell_coord(hx + r, t_origin[0], t_h, t_dims[0]),
    )
    y0, y1 = (
        cell_coord(ly - r, t_origin[1], t_h, t_dims[1]),
        cell_coord(hy + r, t_origin[1], t_h, t_dims[1]),
    )
    z0, z1 = (
        cell_coord(lz - r, t_origin[2], t_h, t_dims[2]),
        cell_coord(hz + r, t_origin[2], t_h, t_dims[2]),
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


@nb.njit(parallel=True, **JIT)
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


@nb.njit(inline="always", **JIT)
def nearest_listed(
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
    inv_h = 1.0 / h  # (as in cell_coord)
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


@nb.njit(**JIT)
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
        d, i = nearest_listed(qx, qy, qz, t_pts, l_origin, l_h, l_dims, l_start, l_index, l_bound)
        if i < 0:
            d, i = nearest(qx, qy, qz, t_pts, g_order, g_start, g_origin, g_h, g_dims, -1, pad)
        out_d[q] = d
        out_i[q] = i
    return out_d, out_i
