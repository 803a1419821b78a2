"""The Geometric Cutting Model (paper, section III-A-1) and what it measures.

``Psi_s(s, a)`` moves every point on the removed side of the plane onto the plane (it
becomes part of the new cut face) and keeps the rest, so D stays the same. ``Psi_c(s, a)``
is the removal shape: the points that were on the removed side, returned as a mask over
``s`` because its size differs between candidates. Everything is batched over K planes,
on one shared ``(D, 3)`` cloud or on ``(K, D, 3)`` clouds (one per plane, for rollouts),
and costs O(K D).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.planes import action_to_plane, plane_frames
from pipeline.types import Actions, BoolArray, Cloud, Clouds, FloatArray


def _batch(actions: Actions) -> tuple[FloatArray, bool]:
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] != 3 or a.ndim not in (1, 2):
        raise ValueError(f"actions must be (3,) or (K, 3), got {a.shape}")
    return np.atleast_2d(a), a.ndim == 1


def _dots(clouds: Cloud | Clouds, vectors: FloatArray) -> FloatArray:
    """``(K, D)`` dot products of each candidate's vector with its (or the shared) cloud."""
    c = np.asarray(clouds, dtype=np.float64)
    if c.ndim == 2:
        return vectors @ c.T
    if c.ndim == 3 and c.shape[0] == vectors.shape[0]:
        return np.einsum("kdj,kj->kd", c, vectors)
    raise ValueError(f"clouds must be (D, 3) or (K, D, 3) with K = {vectors.shape[0]}, got {c.shape}")


def cut_heights(clouds: Cloud | Clouds, actions: Actions) -> FloatArray:
    """Signed height of every point above every cutting plane.

    Parameters
    ----------
    clouds : (D, 3) or (K, D, 3) float
        One cloud shared by all planes, or one cloud per plane.
    actions : (K, 3) or (3,) float
        ``[roll_deg, pitch_deg, z_mm]``.

    Returns
    -------
    heights : (K, D) or (D,) float
        ``n.p - z`` in mm; positive on the removed side.
    """
    a, single = _batch(actions)
    normals, offsets = action_to_plane(a)
    h = _dots(clouds, normals) - offsets[:, None]
    return h[0] if single else h


def psi_s(clouds: Cloud | Clouds, actions: Actions) -> Cloud | Clouds:
    """Next shape under the GCM: removed-side points projected onto the plane.

    Parameters
    ----------
    clouds : (D, 3) or (K, D, 3) float
    actions : (K, 3) or (3,) float

    Returns
    -------
    next_clouds : (K, D, 3) or (D, 3) float
        ``p - max(n.p - z, 0) n`` for every point; points on or below the plane are
        returned unchanged (bit for bit).
    """
    a, single = _batch(actions)
    normals, offsets = action_to_plane(a)
    c = np.asarray(clouds, dtype=np.float64)
    h = _dots(c, normals) - offsets[:, None]
    lift = np.maximum(h, 0.0)
    base = c if c.ndim == 3 else np.broadcast_to(c, (a.shape[0], *c.shape))
    out = base - lift[:, :, None] * normals[:, None, :]
    out = np.where((h > 0.0)[:, :, None], out, base)
    return out[0] if single else out


def psi_c(clouds: Cloud | Clouds, actions: Actions) -> BoolArray:
    """Removal shape under the GCM, as a mask.

    Parameters
    ----------
    clouds : (D, 3) or (K, D, 3) float
    actions : (K, 3) or (3,) float

    Returns
    -------
    removed : (K, D) or (D,) bool
        True where ``n.p > z``: ``clouds[k][removed[k]]`` (or ``clouds[removed[k]]`` for a
        shared cloud) is the removal shape of plane k.
    """
    return cut_heights(clouds, actions) > 0.0


FEATURE_NAMES = ("V_geom", "w", "h", "d")
"""Columns of :func:`removal_features`."""


def removal_features(clouds: Cloud | Clouds, actions: Actions) -> FloatArray:
    """Removal features ``e = h(Psi_c(s, a))`` (SPEC.md, The model).

    Parameters
    ----------
    clouds : (D, 3) or (K, D, 3) float
    actions : (K, 3) or (3,) float

    Returns
    -------
    features : (K, 4) or (4,) float
        ``[V_geom, w, h, d]`` in mm. ``V_geom`` is the mean distance of the removed points to
        the plane (the paper's "removal volume"). ``w, h, d`` is the bounding box of the
        removal solid in the plane's frame ``(e1, e2, n)`` of :func:`plane_frames`: its extent
        along ``e1`` and ``e2``, and its depth along ``n`` measured from the plane (the solid
        is bounded by the cut face, so ``d`` is the largest height of a removed point). All
        four are 0 when nothing is removed.
    """
    a, single = _batch(actions)
    frames = plane_frames(a)
    c = np.asarray(clouds, dtype=np.float64)
    height = _dots(c, frames[:, 2]) - a[:, 2][:, None]
    removed = height > 0.0
    count = removed.sum(axis=1)
    any_removed = count > 0
    safe_count = np.maximum(count, 1)
    v_geom = np.where(removed, height, 0.0).sum(axis=1) / safe_count
    extents = []
    for axis in (0, 1):
        u = _dots(c, frames[:, axis])
        hi = np.where(removed, u, -np.inf).max(axis=1)
        lo = np.where(removed, u, np.inf).min(axis=1)
        extents.append(np.where(any_removed, hi - lo, 0.0))
    depth = np.where(removed, height, 0.0).max(axis=1)
    out = np.stack([v_geom, extents[0], extents[1], depth], axis=1)
    return out[0] if single else out


def overcuts(target: Cloud, actions: Actions) -> BoolArray:
    """Whether each plane over-cuts: any target point lies strictly on its removed side.

    Parameters
    ----------
    target : (Dt, 3) float
        Target cloud.
    actions : (K, 3) or (3,) float
        The planes actually cut (commanded plus deviation, where one is modelled).

    Returns
    -------
    overcut : (K,) bool or bool
        True where ``max_j n.t_j > z``; a target point exactly on the plane is not cut.
    """
    a, single = _batch(actions)
    normals, offsets = action_to_plane(a)
    support = (normals @ np.asarray(target, dtype=np.float64).T).max(axis=1)
    out = support > offsets
    return out[0] if single else out
