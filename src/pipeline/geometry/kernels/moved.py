"""The rollout's helpers for one plane: the box support that lets a plane skip blocks, the
2-D grid of the points a plane moved and the search among them, and the removal features.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.geometry.kernels.grid import axis_gap, cell_coord
from pipeline.geometry.kernels.primitives import JIT, NO_RC, REL_MARGIN
from pipeline.types import FloatArray, IntArray

#
# The per-candidate work runs in one function per thread (:func:`_rollout_worker`), compiled
# without reference counting (:data:`NO_RC`); the parallel kernels around it allocate.


@nb.njit(inline="always", **JIT)
def box_support(nx: float, ny: float, nz: float, lo: FloatArray, hi: FloatArray, b: int) -> float:
    """``max n.p`` over box b (rows of ``lo``, ``hi``), exact up to round-off."""
    sx = nx * hi[b, 0] if nx > 0.0 else nx * lo[b, 0]
    sy = ny * hi[b, 1] if ny > 0.0 else ny * lo[b, 1]
    sz = nz * hi[b, 2] if nz > 0.0 else nz * lo[b, 2]
    return sx + sy + sz


@nb.njit(**NO_RC)
def cloud_support(
    nx: float,
    ny: float,
    nz: float,
    state: FloatArray,
    slot: IntArray,
    rows: FloatArray,
    m: int,
    block_start: IntArray,
    block_lo: FloatArray,
    block_hi: FloatArray,
) -> float:
    """``max n.p`` over the cloud made of the moved points ``rows[:m]`` and the points of
    ``state`` whose ``slot`` is -1 (the highest point along ``n``). A state block whose box
    support is at most the best so far holds no higher point and is skipped."""
    best = -np.inf
    for p in range(m):
        best = max(best, nx * rows[p, 0] + ny * rows[p, 1] + nz * rows[p, 2])
    for b in range(block_start.shape[0] - 1):
        if box_support(nx, ny, nz, block_lo, block_hi, b) <= best:
            continue
        for i in range(block_start[b], block_start[b + 1]):
            if slot[i] < 0:
                best = max(best, nx * state[i, 0] + ny * state[i, 1] + nz * state[i, 2])
    return best


MOVED_DIMS = 32
"""Cells per axis, at most, of the grid of the points one plane moved (see
:func:`grid_moved`)."""


@nb.njit(**NO_RC)
def grid_moved(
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
    so they spread over those two): cells of edge at least h, at most :data:`MOVED_DIMS` per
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
    hu = max(h, (u1 - u0) / MOVED_DIMS)
    hv = max(h, (v1 - v0) / MOVED_DIMS)
    nu = min(MOVED_DIMS, int((u1 - u0) / hu) + 1)
    nv = min(MOVED_DIMS, int((v1 - v0) / hv) + 1)
    start[: nu * nv + 1] = 0
    for r in range(nm):
        p = moved_rows[r]
        g = cell_coord(rows[p, au], u0, hu, nu) * nv + cell_coord(rows[p, av], v0, hv, nv)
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


@nb.njit(**NO_RC)
def nearest_moved(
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
    row)``, from their grid (:func:`grid_moved`).

    A point nearer than best differs from t by less than ``sqrt(best)`` along each axis, so it
    lies in the cells scanned (the cell coordinate is monotone). A cell is skipped when its box
    over the two axes, padded by ``pad``, is no nearer than the best: the distance over two
    axes bounds the distance, so each of its points is at a computed squared distance
    >= gap^2 (1 - REL_MARGIN) >= best."""
    au, av, u0, v0, hu, hv, nu, nv = grid
    tu = tx if au == 0 else (ty if au == 1 else tz)
    tv = tx if av == 0 else (ty if av == 1 else tz)
    reach = np.sqrt(best) * (1.0 + REL_MARGIN) + pad
    iu0, iu1 = cell_coord(tu - reach, u0, hu, nu), cell_coord(tu + reach, u0, hu, nu)
    iv0, iv1 = cell_coord(tv - reach, v0, hv, nv), cell_coord(tv + reach, v0, hv, nv)
    for iu in range(iu0, iu1 + 1):
        gu = axis_gap(
            tu,
            -np.inf if iu == 0 else u0 + iu * hu - pad,
            np.inf if iu == nu - 1 else u0 + (iu + 1) * hu + pad,
        )
        for iv in range(iv0, iv1 + 1):
            gv = axis_gap(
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


@nb.njit(**NO_RC)
def features_of(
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
            if box_support(nx, ny, nz, block_lo, block_hi, b) - z <= -tol:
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
