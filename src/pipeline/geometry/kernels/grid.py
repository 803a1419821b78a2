"""Uniform grids over a point set and the exact ring search for a nearest point
(:func:`nearest`, :func:`nearest_all`, :func:`nearest_lifted`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.geometry.kernels.primitives import JIT, REL_MARGIN
from pipeline.types import FloatArray, IntArray


@nb.njit(inline="always", **JIT)
def cell_coord(x: float, origin: float, h: float, n: int) -> int:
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


@nb.njit(**JIT)
def fill_grid(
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
        ix = cell_coord(points[i, 0], origin[0], h, nx)
        iy = cell_coord(points[i, 1], origin[1], h, ny)
        iz = cell_coord(points[i, 2], origin[2], h, nz)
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


@nb.njit(**JIT)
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
    fill_grid(points, origin, h, dims, np.empty(n, dtype=np.int64), counts, order)
    return counts, order


@nb.njit(inline="always", **JIT)
def axis_gap(q: float, lo: float, hi: float) -> float:
    if q < lo:
        return lo - q
    if q > hi:
        return q - hi
    return 0.0


@nb.njit(inline="always", **JIT)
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
    gx = axis_gap(cx, lx, hx)
    gy = axis_gap(cy, ly, hy)
    gz = axis_gap(cz, lz, hz)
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


@nb.njit(**JIT)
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
    ccx = cell_coord(cx, origin[0], h, nx)
    ccy = cell_coord(cy, origin[1], h, ny)
    ccz = cell_coord(cz, origin[2], h, nz)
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


@nb.njit(inline="always", **JIT)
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


@nb.njit(**JIT)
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
