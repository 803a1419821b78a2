"""Even, reproducible surface point clouds from meshes (the state ``s`` of the paper).

Area-weighted uniform samples cluster by chance; thinning many of them by farthest-point
sampling keeps D points that cover the surface evenly (no two close together, no holes),
which is what the Chamfer discrepancy and the GCM see. All randomness comes from the
generator passed in: the same seed gives the same cloud, bit for bit.
"""

from __future__ import annotations

import numpy as np
import trimesh

from pipeline.types import Cloud, IntArray


def farthest_point_indices(points: Cloud, n_points: int, start: int) -> IntArray:
    """Greedy farthest-point sampling: each pick is the point farthest from those picked.

    Deterministic (ties go to the lowest index, as ``np.argmax``). O(N n_points) time,
    O(N) memory. A plain numpy loop rather than Open3D's ``farthest_point_down_sample``:
    that one returns points, not indices, in index order, and its determinism across
    thread counts is not documented.

    Parameters
    ----------
    points : (N, 3) float
    n_points : int
        How many to keep, ``1 <= n_points <= N``.
    start : int
        Index of the first pick.

    Returns
    -------
    indices : (n_points,) int
        Distinct indices into ``points`` in the order picked; any prefix is itself an even
        subset.
    """
    pts = np.asarray(points, dtype=np.float64)
    n_total = len(pts)
    if not 1 <= n_points <= n_total:
        raise ValueError(f"n_points must be in [1, {n_total}], got {n_points}")
    if not 0 <= start < n_total:
        raise ValueError(f"start must be in [0, {n_total}), got {start}")
    x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    nearest = np.full(n_total, np.inf)
    dist = np.empty(n_total)
    tmp = np.empty(n_total)
    picked = np.empty(n_points, dtype=np.int64)
    current = start
    for i in range(n_points):
        picked[i] = current
        # Squared distance to the new pick, coordinate by coordinate, without temporaries.
        np.subtract(x, x[current], out=tmp)
        np.multiply(tmp, tmp, out=dist)
        for coord in (y, z):
            np.subtract(coord, coord[current], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            np.add(dist, tmp, out=dist)
        np.minimum(nearest, dist, out=nearest)
        current = int(np.argmax(nearest))
    return picked


def sample_surface_even(
    mesh: trimesh.Trimesh, n_points: int, rng: np.random.Generator, oversample: int
) -> Cloud:
    """Sample D points evenly over a mesh's surface.

    ``n_points * oversample`` area-weighted uniform samples (``trimesh.sample.sample_surface``
    drawing from ``rng``), thinned to ``n_points`` by farthest-point sampling from a start
    point chosen by ``rng``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Surface to sample, mm.
    n_points : int
        D, at least 1.
    rng : numpy.random.Generator
        The only source of randomness.
    oversample : int
        Uniform samples per kept point, at least 1 (1: uniform samples, no thinning).

    Returns
    -------
    cloud : (D, 3) float
        Points on the surface, in farthest-point order.
    """
    if n_points < 1:
        raise ValueError(f"n_points must be at least 1, got {n_points}")
    if oversample < 1:
        raise ValueError(f"oversample must be at least 1, got {oversample}")
    candidates, _ = trimesh.sample.sample_surface(mesh, n_points * oversample, seed=rng)
    candidates = np.asarray(candidates, dtype=np.float64)
    start = int(rng.integers(len(candidates)))
    return candidates[farthest_point_indices(candidates, n_points, start)]


def thin_evenly(points: Cloud, n_points: int) -> Cloud:
    """Farthest-point thinning of a measured cloud ``(N, 3)`` to ``(n_points, 3)``.

    Starts from the point nearest the centroid (deterministic: the same cloud gives the same
    points) and uses Open3D's compiled ``farthest_point_down_sample``, which picks the same
    points as :func:`farthest_point_indices` (in index order) three times faster. A cloud of at
    most ``n_points`` points is returned whole.
    """
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) <= n_points:
        return pts.copy()
    start = int(np.argmin(((pts - pts.mean(axis=0)) ** 2).sum(axis=1)))
    order = np.r_[start, np.delete(np.arange(len(pts)), start)]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[order]))
    return np.asarray(cloud.farthest_point_down_sample(n_points).points, dtype=np.float64)
