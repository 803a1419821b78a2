"""Chamfer discrepancy (paper, eq. 4): squared distances, mean over each cloud, both ways.

``d_CD(s1, s2) = mean_p min_q |p - q|^2 + mean_q min_p |p - q|^2``.

:func:`chamfer` is exact and uses k-d trees (scipy); :func:`chamfer_bruteforce` computes
every pair and is kept as the reference the tests compare against.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.types import Cloud, Clouds, FloatArray


def nearest_sq_dists(queries: Cloud, points: Cloud | cKDTree) -> FloatArray:
    """Squared distance from each query to its nearest point (exact).

    Parameters
    ----------
    queries : (M, 3) float
    points : (N, 3) float, or a ``cKDTree`` built on them

    Returns
    -------
    sq_dists : (M,) float
    """
    tree = points if isinstance(points, cKDTree) else cKDTree(np.asarray(points, dtype=np.float64))
    q = np.asarray(queries, dtype=np.float64)
    _, idx = tree.query(q, k=1)
    # Recompute from coordinates so the value is the same float the brute force gives.
    diff = q - tree.data[idx]
    return np.einsum("ij,ij->i", diff, diff)


def chamfer(clouds: Cloud | Clouds, target: Cloud) -> FloatArray:
    """Chamfer discrepancy of one or K clouds against one target.

    Parameters
    ----------
    clouds : (D, 3) or (K, D, 3) float
    target : (Dt, 3) float

    Returns
    -------
    d_cd : (K,) float, or a 0-d array for a single cloud, in mm^2.
    """
    c = np.asarray(clouds, dtype=np.float64)
    single = c.ndim == 2
    batch = c[None] if single else c
    target_tree = cKDTree(np.asarray(target, dtype=np.float64))
    out = np.empty(batch.shape[0])
    for k, cloud in enumerate(batch):
        forward = nearest_sq_dists(cloud, target_tree).mean()
        backward = nearest_sq_dists(target_tree.data, cloud).mean()
        out[k] = forward + backward
    return out[0] if single else out


def chamfer_bruteforce(clouds: Cloud | Clouds, target: Cloud) -> FloatArray:
    """Reference Chamfer discrepancy from all pairwise squared distances.

    Same contract as :func:`chamfer`; O(K D Dt) time, O(D Dt) memory per cloud.
    """
    c = np.asarray(clouds, dtype=np.float64)
    single = c.ndim == 2
    batch = c[None] if single else c
    t = np.asarray(target, dtype=np.float64)
    out = np.empty(batch.shape[0])
    for k, cloud in enumerate(batch):
        diff = cloud[:, None, :] - t[None, :, :]
        sq = np.einsum("ijk,ijk->ij", diff, diff)
        out[k] = sq.min(axis=1).mean() + sq.min(axis=0).mean()
    return out[0] if single else out
