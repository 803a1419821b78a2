"""Compiled kernels for the planner's hot path: the GCM and Chamfer, incremental and exact.

One MPC step rolls K candidate sequences of H planes through the CSAM and needs the Chamfer
discrepancy of every predicted cloud: K H clouds of D points against a target of Dt points.
Computing all pairs is O(K H D Dt) (about 2e10 distances at K = 1000, H = 5, D = 2048); this
module gets the same numbers with far less work, exactly:

* nearest neighbours come from uniform grids with an exact ring search (a ring is only
  skipped when its distance bound proves it cannot hold a nearer point);
* a plane moves only the points on its removed side, so the cloud-to-target distances are
  recomputed only for those points, and a target point's nearest distance only when its
  nearest cloud point moved or the plane passes closer to it than that distance (every moved
  point lies on the plane, so otherwise none can be nearer).

Every distance is computed as ``dx*dx + dy*dy + dz*dz`` from the same coordinates the
brute force uses, so the per-point values are identical and only summation order differs.
``fastmath`` stays off for that reason.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.types import FloatArray, IntArray

_JIT = {"cache": True, "fastmath": False, "nogil": True}


@nb.njit(inline="always", **_JIT)
def _cell_coord(x: float, origin: float, h: float, n: int) -> int:
    c = int(np.floor((x - origin) / h))
    if c < 0:
        return 0
    if c >= n:
        return n - 1
    return c


@nb.njit(**_JIT)
def build_grid(
    points: FloatArray, origin: FloatArray, h: float, dims: IntArray
) -> tuple[IntArray, IntArray]:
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
    nx, ny, nz = dims[0], dims[1], dims[2]
    n = points.shape[0]
    cell = np.empty(n, dtype=np.int64)
    counts = np.zeros(nx * ny * nz + 1, dtype=np.int64)
    for i in range(n):
        ix = _cell_coord(points[i, 0], origin[0], h, nx)
        iy = _cell_coord(points[i, 1], origin[1], h, ny)
        iz = _cell_coord(points[i, 2], origin[2], h, nz)
        g = (ix * ny + iy) * nz + iz
        cell[i] = g
        counts[g + 1] += 1
    for g in range(nx * ny * nz):
        counts[g + 1] += counts[g]
    fill = counts[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        g = cell[i]
        order[fill[g]] = i
        fill[g] += 1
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
) -> tuple[float, int]:
    g = (ix * ny + iy) * nz + iz
    a, b = cell_start[g], cell_start[g + 1]
    if a == b:
        return best, best_i
    # Skip a cell whose box lies no nearer than the best so far. Boundary cells also hold
    # the clamped points outside the grid, so their box extends to infinity outwards.
    gx = _axis_gap(qx, -np.inf if ix == 0 else origin[0] + ix * h, np.inf if ix == nx - 1 else origin[0] + (ix + 1) * h)
    gy = _axis_gap(qy, -np.inf if iy == 0 else origin[1] + iy * h, np.inf if iy == ny - 1 else origin[1] + (iy + 1) * h)
    gz = _axis_gap(qz, -np.inf if iz == 0 else origin[2] + iz * h, np.inf if iz == nz - 1 else origin[2] + (iz + 1) * h)
    if gx * gx + gy * gy + gz * gz >= best:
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
    guess: int = -1,
) -> tuple[float, int]:
    """Exact nearest neighbour of ``q`` among ``points`` by ring search in their grid.

    Returns ``(squared distance, index)``. ``guess``, if given, is the index of a point
    likely to be near (its distance starts the search as an upper bound). Shells of cells at
    Chebyshev radius r = 0, 1, ... around q's cell are scanned; a cell whose box is no nearer
    than the best so far is skipped, and the search stops once the best squared distance is
    at most the squared distance from q to the outside of the scanned cube (no unscanned
    cell can hold a nearer point), or when the cube covers the grid.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    cx = _cell_coord(qx, origin[0], h, nx)
    cy = _cell_coord(qy, origin[1], h, ny)
    cz = _cell_coord(qz, origin[2], h, nz)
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
        x0, x1 = max(cx - r, 0), min(cx + r, nx - 1)
        y0, y1 = max(cy - r, 0), min(cy + r, ny - 1)
        z0, z1 = max(cz - r, 0), min(cz + r, nz - 1)
        for ix in range(x0, x1 + 1):
            x_face = ix == cx - r or ix == cx + r
            for iy in range(y0, y1 + 1):
                if x_face or iy == cy - r or iy == cy + r:
                    for iz in range(z0, z1 + 1):
                        best, best_i = _scan_cell(
                            ix, iy, iz, qx, qy, qz, best, best_i,
                            points, order, cell_start, origin, h, nx, ny, nz,
                        )  # fmt: skip
                else:
                    if cz - r >= 0:
                        best, best_i = _scan_cell(
                            ix, iy, cz - r, qx, qy, qz, best, best_i,
                            points, order, cell_start, origin, h, nx, ny, nz,
                        )  # fmt: skip
                    if r > 0 and cz + r <= nz - 1:
                        best, best_i = _scan_cell(
                            ix, iy, cz + r, qx, qy, qz, best, best_i,
                            points, order, cell_start, origin, h, nx, ny, nz,
                        )  # fmt: skip
        # Distance from q to the nearest cell outside the scanned cube, over the sides that
        # still have cells beyond them.
        bound = np.inf
        if cx - r > 0:
            bound = min(bound, qx - (origin[0] + (cx - r) * h))
        if cx + r < nx - 1:
            bound = min(bound, origin[0] + (cx + r + 1) * h - qx)
        if cy - r > 0:
            bound = min(bound, qy - (origin[1] + (cy - r) * h))
        if cy + r < ny - 1:
            bound = min(bound, origin[1] + (cy + r + 1) * h - qy)
        if cz - r > 0:
            bound = min(bound, qz - (origin[2] + (cz - r) * h))
        if cz + r < nz - 1:
            bound = min(bound, origin[2] + (cz + r + 1) * h - qz)
        if bound == np.inf:
            return best, best_i
        if best_i >= 0 and bound > 0.0 and best <= bound * bound:
            return best, best_i
        r += 1


@nb.njit(parallel=True, **_JIT)
def nearest_all(
    queries: FloatArray,
    points: FloatArray,
    order: IntArray,
    cell_start: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
) -> tuple[FloatArray, IntArray]:
    """:func:`nearest` for every row of ``queries`` ``(M, 3)``; returns ``(M,)`` and ``(M,)``."""
    m = queries.shape[0]
    out_d = np.empty(m)
    out_i = np.empty(m, dtype=np.int64)
    for q in nb.prange(m):
        d, i = nearest(
            queries[q, 0], queries[q, 1], queries[q, 2], points, order, cell_start, origin, h, dims
        )
        out_d[q] = d
        out_i[q] = i
    return out_d, out_i


@nb.njit(parallel=True, **_JIT)
def removal_features_batch(clouds: FloatArray, frames: FloatArray, offsets: FloatArray) -> FloatArray:
    """Removal features ``[V_geom, w, h, d]`` of K planes on K clouds.

    Parameters
    ----------
    clouds : (K, D, 3) float
    frames : (K, 3, 3) float
        Rows ``e1, e2, n`` of each plane (:func:`pipeline.geometry.planes.plane_frames`).
    offsets : (K,) float

    Returns
    -------
    features : (K, 4) float
        As :func:`pipeline.geometry.gcm.removal_features`.
    """
    k_count, d_count = clouds.shape[0], clouds.shape[1]
    out = np.zeros((k_count, 4))
    for k in nb.prange(k_count):
        nx, ny, nz = frames[k, 2, 0], frames[k, 2, 1], frames[k, 2, 2]
        z = offsets[k]
        count = 0
        total = 0.0
        depth = 0.0
        ulo, uhi, vlo, vhi = np.inf, -np.inf, np.inf, -np.inf
        for i in range(d_count):
            x, y, w = clouds[k, i, 0], clouds[k, i, 1], clouds[k, i, 2]
            s = (nx * x + ny * y + nz * w) - z
            if s > 0.0:
                count += 1
                total += s
                depth = max(depth, s)
                u = frames[k, 0, 0] * x + frames[k, 0, 1] * y + frames[k, 0, 2] * w
                v = frames[k, 1, 0] * x + frames[k, 1, 1] * y + frames[k, 1, 2] * w
                ulo, uhi = min(ulo, u), max(uhi, u)
                vlo, vhi = min(vlo, v), max(vhi, v)
        if count > 0:
            out[k, 0] = total / count
            out[k, 1] = uhi - ulo
            out[k, 2] = vhi - vlo
            out[k, 3] = depth
    return out


@nb.njit(parallel=True, **_JIT)
def cut_and_score(
    clouds: FloatArray,
    to_target: FloatArray,
    to_target_idx: IntArray,
    from_target: FloatArray,
    from_target_idx: IntArray,
    normals: FloatArray,
    offsets: FloatArray,
    target: FloatArray,
    t_order: IntArray,
    t_start: IntArray,
    origin: FloatArray,
    h: float,
    dims: IntArray,
) -> tuple[FloatArray, FloatArray]:
    """Cut K clouds by K planes in place and return their Chamfer discrepancy and over-cut.

    Parameters
    ----------
    clouds : (K, D, 3) float
        Updated in place: ``Psi_s`` with each plane.
    to_target : (K, D) float
        Squared distance of each cloud point to its nearest target point; updated in place.
    to_target_idx : (K, D) int
        Index of that nearest target point; updated in place.
    from_target : (K, Dt) float
        Squared distance of each target point to its nearest cloud point; updated in place.
    from_target_idx : (K, Dt) int
        Index of that nearest cloud point; updated in place.
    normals : (K, 3) float
    offsets : (K,) float
        The planes actually cut.
    target : (Dt, 3) float
    t_order, t_start : the target's grid (:func:`build_grid`)
    origin, h, dims : the grid shared by target and clouds

    Returns
    -------
    chamfer : (K,) float
        Chamfer discrepancy after the cut, mm^2.
    overcut : (K,) float
        1.0 where a target point lies strictly on the removed side of the plane, else 0.0.
    """
    k_count, d_count = clouds.shape[0], clouds.shape[1]
    t_count = target.shape[0]
    chamfer = np.empty(k_count)
    overcut = np.zeros(k_count)
    for k in nb.prange(k_count):
        nx, ny, nz = normals[k, 0], normals[k, 1], normals[k, 2]
        z = offsets[k]
        moved = np.zeros(d_count, dtype=np.bool_)
        n_moved = 0
        for i in range(d_count):
            s = (nx * clouds[k, i, 0] + ny * clouds[k, i, 1] + nz * clouds[k, i, 2]) - z
            if s > 0.0:
                clouds[k, i, 0] = clouds[k, i, 0] - s * nx
                clouds[k, i, 1] = clouds[k, i, 1] - s * ny
                clouds[k, i, 2] = clouds[k, i, 2] - s * nz
                moved[i] = True
                n_moved += 1
        for j in range(t_count):
            if (nx * target[j, 0] + ny * target[j, 1] + nz * target[j, 2]) - z > 0.0:
                overcut[k] = 1.0
                break
        if n_moved > 0:
            for i in range(d_count):
                if moved[i]:
                    d, j = nearest(
                        clouds[k, i, 0], clouds[k, i, 1], clouds[k, i, 2],
                        target, t_order, t_start, origin, h, dims, to_target_idx[k, i],
                    )  # fmt: skip
                    to_target[k, i] = d
                    to_target_idx[k, i] = j
            c_start, c_order = build_grid(clouds[k], origin, h, dims)
            for j in range(t_count):
                s = (nx * target[j, 0] + ny * target[j, 1] + nz * target[j, 2]) - z
                if moved[from_target_idx[k, j]] or s * s < from_target[k, j]:
                    d, i = nearest(
                        target[j, 0], target[j, 1], target[j, 2],
                        clouds[k], c_order, c_start, origin, h, dims, from_target_idx[k, j],
                    )  # fmt: skip
                    from_target[k, j] = d
                    from_target_idx[k, j] = i
        total_a = 0.0
        for i in range(d_count):
            total_a += to_target[k, i]
        total_b = 0.0
        for j in range(t_count):
            total_b += from_target[k, j]
        chamfer[k] = total_a / d_count + total_b / t_count
    return chamfer, overcut
