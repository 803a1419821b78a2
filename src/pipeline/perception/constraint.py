"""How well a point-to-plane registration constrains the pose, and a fallback where it does not.

Late in a session the untouched surface a scan is registered on (:mod:`pipeline.perception.
registration`) can shrink to a few faces: two parallel faces leave the translation along them
free, one face and a second across it the translation along their common edge. The fit then
slides along them with its fitness and rmse unchanged, so neither tells. The normal equations
do: a rigid motion ``x`` (a rotation ``w`` about the correspondences' centroid ``c`` and a
translation ``t``) moves a correspondence ``(p, n)`` off its tangent plane by
``a.x = ((p - c) x n).w + n.t``, and ``H = mean(a a^T)`` (Gauss-Newton's ``J^T J`` per
correspondence) has an eigenvalue near zero in every direction the surface does not hold
(:func:`scan_constraint` takes ``n`` from the scan itself).
With the rotation scaled by the correspondences' rms radius ``L`` (``x = [L w, t]``), every
direction is in millimetres: a motion of 1 mm along an eigenvector moves the points
``sqrt(lambda)`` mm rms off their surfaces, whatever the part's size. Where some are too small
(``REGISTRATION_MIN_EIGENVALUE``), :func:`refit_strong` fits the pose along the others only,
from an earlier pose that stands for the free ones.

Pure: arrays in, arrays out; nothing here reads files or logs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pipeline.constants import REGISTRATION_MIN_EIGENVALUE
from pipeline.perception.surface_change import scan_statistics
from pipeline.types import BoolArray, Cloud, FloatArray


@dataclasses.dataclass(frozen=True)
class PoseConstraint:
    """The normal equations of a point-to-plane fit at its solution.

    Attributes
    ----------
    eigenvalues : (6,) float
        Of ``H = mean(a a^T)``, ascending (dimensionless: mm^2 off the surfaces per mm^2 of
        motion).
    eigenvectors : (6, 6) float
        Unit eigenvectors as columns, in ``x = [L w, t]`` (rotation vector scaled by
        ``scale_mm``, then translation, mm).
    pivot_mm : (3,) float
        Centroid ``c`` of the correspondences the rotation is about.
    scale_mm : float
        Their rms distance ``L`` from it.
    n_points : int
        Correspondences.
    """

    eigenvalues: FloatArray
    eigenvectors: FloatArray
    pivot_mm: FloatArray
    scale_mm: float
    n_points: int

    @property
    def min_eigenvalue(self) -> float:
        """The weakest direction's eigenvalue."""
        return float(self.eigenvalues[0])

    @property
    def n_weak(self) -> int:
        """Directions under ``REGISTRATION_MIN_EIGENVALUE``."""
        return int(np.count_nonzero(self.eigenvalues < REGISTRATION_MIN_EIGENVALUE))

    @property
    def degenerate(self) -> bool:
        """Some direction is not held by the surface (``REGISTRATION_MIN_EIGENVALUE``)."""
        return self.n_weak > 0

    def describe(self) -> str:
        """One line: the smallest eigenvalue against the threshold, and its direction."""
        return (
            f"smallest eigenvalue {self.min_eigenvalue:.4f} < {REGISTRATION_MIN_EIGENVALUE}, "
            f"{self.weakest_direction()}"
        )

    def weakest_direction(self) -> str:
        """The weakest eigenvector in words: its larger part, rotation axis or translation."""
        v = self.eigenvectors[:, 0]
        rot, shift = v[:3], v[3:]
        kind, part = (
            ("rotation about", rot) if np.linalg.norm(rot) > np.linalg.norm(shift) else ("along", shift)
        )
        axis = part / np.linalg.norm(part)
        return f"{kind} ({axis[0]:+.2f}, {axis[1]:+.2f}, {axis[2]:+.2f})"


def pose_constraint(points: Cloud, normals: FloatArray, weights: FloatArray | None = None) -> PoseConstraint:
    """The normal equations of a point-to-plane fit at registered correspondences.

    Parameters
    ----------
    points : (n, 3) float
        Registered scan points, mm.
    normals : (n, 3) float
        Unit normals of the reference surface at their correspondences.
    weights : (n,) float, optional
        Robust-kernel weights of the correspondences (default all 1).

    Returns
    -------
    PoseConstraint
        Eigenvalues all 0 for fewer than one correspondence of positive weight.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.sum() <= 0.0:
        return PoseConstraint(np.zeros(6), np.eye(6), np.zeros(3), 1.0, 0)
    w = w / w.sum()
    pivot = w @ pts
    scale = max(float(np.sqrt(w @ np.sum((pts - pivot) ** 2, axis=1))), 1e-9)
    a = np.hstack([np.cross(pts - pivot, nrm) / scale, nrm])
    values, vectors = np.linalg.eigh((a * w[:, None]).T @ a)
    return PoseConstraint(np.maximum(values, 0.0), vectors, pivot, scale, int(np.count_nonzero(w > 0.0)))


def scan_constraint(
    points: Cloud,
    target: Cloud,
    normals: FloatArray,
    tree: cKDTree,
    usable: BoolArray,
    reach_mm: float,
    kernel_mm: float,
) -> PoseConstraint:
    """The normal equations of registered scan points ``(n, 3)``, each with its own local normal
    in the scan (:func:`pipeline.perception.surface_change.scan_statistics`), not that of the
    reference sample it meets: whether a surface holds the pose is the scan's geometry, and a
    fit that slid along a free direction can meet the CAD's rim, whose few normals of the faces
    beyond would make the equations look held. Only the points with a usable sample of
    ``target`` (normals ``normals``, KD-tree ``tree``) within ``reach_mm`` count, weighed by
    Tukey's biweight of constant ``kernel_mm`` on their residual, as the fit weighed them."""
    dist, idx = tree.query(points, k=1, distance_upper_bound=reach_mm, workers=-1)
    found = np.isfinite(dist)
    found[found] &= usable[idx[found]]
    q = idx[found]
    residual = np.full(len(points), np.inf)
    residual[found] = np.einsum("ij,ij->i", points[found] - target[q], normals[q])
    weights = np.clip(1.0 - (residual / kernel_mm) ** 2, 0.0, None) ** 2
    return pose_constraint(points, scan_statistics(points).normals, weights)


def refit_strong(
    points: Cloud,
    target: Cloud,
    normals: FloatArray,
    tree: cKDTree,
    usable: BoolArray,
    start: FloatArray,
    constraint: PoseConstraint,
    stages: tuple[tuple[float, float], ...],
    iterations: int,
) -> FloatArray:
    """Point-to-plane Gauss-Newton from ``start``, moving only along the directions the surface
    holds: the pose along the weak ones (``REGISTRATION_MIN_EIGENVALUE``) stays ``start``'s.

    Parameters
    ----------
    points : (n, 3) float
        Scan points, in the scan's frame.
    target, normals : (R, 3) float
        Reference samples and their unit normals; ``tree`` a KD-tree over ``target``.
    usable : (R,) bool
        Samples a correspondence may use.
    start : (4, 4) float
        The transform to start from (an earlier scan's), scan frame to workpiece frame.
    constraint : PoseConstraint
        The normal equations whose eigenvectors say which directions are held.
    stages : tuple of (float, float)
        ``(correspondence distance, Tukey constant)`` per stage, mm, coarse to fine.
    iterations : int
        Gauss-Newton steps per stage at most.

    Returns
    -------
    (4, 4) float
    """
    strong = constraint.eigenvectors[:, constraint.eigenvalues >= REGISTRATION_MIN_EIGENVALUE]
    c, scale = constraint.pivot_mm, constraint.scale_mm
    transform = np.array(start, dtype=np.float64)
    for reach_mm, kernel_mm in stages:
        for _ in range(iterations):
            moved = points @ transform[:3, :3].T + transform[:3, 3]
            dist, idx = tree.query(moved, k=1, distance_upper_bound=reach_mm, workers=-1)
            found = np.isfinite(dist)
            found[found] &= usable[idx[found]]
            if strong.shape[1] == 0 or not found.any():
                return transform
            q, n = idx[found], normals[idx[found]]
            residual = np.einsum("ij,ij->i", moved[found] - target[q], n)
            weights = np.clip(1.0 - (residual / kernel_mm) ** 2, 0.0, None) ** 2
            a = np.hstack([np.cross(moved[found] - c, n) / scale, n]) @ strong
            normal_matrix, gradient = (a * weights[:, None]).T @ a, a.T @ (weights * residual)
            x = strong @ np.linalg.lstsq(normal_matrix, -gradient, rcond=None)[0]
            step = np.eye(4)
            step[:3, :3] = Rotation.from_rotvec(x[:3] / scale).as_matrix()
            step[:3, 3] = x[3:] + c - step[:3, :3] @ c
            transform = step @ transform
            if np.linalg.norm(x) < 1e-7:
                break
    return transform
