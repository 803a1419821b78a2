"""Colouring a surface point cloud by what each point is, for :mod:`pipeline.viz.render`.

Each point is labelled **material** still above the target, the **target** surface or the
**base** (:func:`classify_points`) and coloured by its label (:func:`label_colours`, the
paper's renders, Fig. 5 to 7). A point is on the target when it lies within
:data:`MATERIAL_TOL_MM` of the target's surface, estimated from the target cloud by small
flat patches (:func:`surface_distance`); it is on the base when it lies below the base's top
face. The cloud helpers (:func:`estimate_normals`, :func:`mean_spacing_mm`) also size and
shade the rendered spheres. The functions take arrays; they read no files.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.types import Cloud, FloatArray, IntArray

MATERIAL_TOL_MM = 0.3
"""A point farther than this from the target surface is material still to grind. A cut
flush with the target leaves points on it (distance about 0); the thinnest material over
any target is 2.5 mm; and the flat-patch estimate of a sampled target errs by the
curvature sag s^2 / 2R = 0.04 mm (s = 1.6 mm spacing of 2048 points, R = 32.5 mm dome).
0.3 mm is three 3D-printer layers: between those, with margin on both sides."""

NORMAL_NEIGHBOURS = 10
"""Target points in each local plane fit: enough for a stable normal on a 2048-point cloud,
few enough to stay on one facet near an edge."""

PLANE_NEIGHBOURS = 8
"""Nearby target patches a point is measured against; the smallest distance wins, so a point
near a target edge is measured against the facet it lies on."""

PATCH_RADIUS_FACTOR = 0.65
"""Each target point stands for a flat disc of this many mean spacings in radius, in its
tangent plane. Measured on A, B and C (2048 evenly sampled target points as ``grind
prepare`` draws them, 2048 independent uniform query points, 3 seeds): 0.4 % of points on
the target come out as material (near the target's sharp edges), 0.5 % of points 1 mm out
along the normal come out as target, 13 % of points 0.5 mm out. Larger discs bridge over
edges (material next to a target edge turns blue), smaller ones leave gaps (target turns
white)."""

BASE_TOL_MM = 0.05
"""A point with ``z <= base_top_mm + BASE_TOL_MM`` is base. The base's top face is flat to
float round-off in CAD and moves only when a cut goes into the base; 0.05 mm keeps the
blue of a target that meets the top face at a slope (A's dome rim) from turning grey."""

LABEL_BASE, LABEL_TARGET, LABEL_MATERIAL = 0, 1, 2
"""Point labels from :func:`classify_points`."""

COLOURS: dict[str, tuple[float, float, float]] = {
    "base": (0.50, 0.50, 0.52),
    "target": (0.16, 0.40, 0.74),
    "material": (0.96, 0.93, 0.80),
}
"""RGB in [0, 1]: the paper's grey base, blue target and white material (cream, so that it
stays distinct from a white background and from grey in every shade)."""


# --- colouring ------------------------------------------------------------------------------


def _as_cloud(points: Cloud, what: str) -> FloatArray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{what} must be a non-empty (D, 3) array, got shape {pts.shape}")
    return pts


def estimate_normals(points: Cloud, k: int = NORMAL_NEIGHBOURS) -> FloatArray:
    """Unoriented unit normals by a local plane fit (PCA of each point's k neighbours).

    Parameters
    ----------
    points : (D, 3) float
    k : int
        Neighbours per fit, the point itself included.

    Returns
    -------
    normals : (D, 3) float
        Unit vectors, sign arbitrary.
    """
    pts = _as_cloud(points, "points")
    k = min(k, len(pts))
    if k < 3:
        return np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    _, idx = cKDTree(pts).query(pts, k=k)
    nbrs = pts[idx] - pts[idx].mean(axis=1, keepdims=True)  # (D, k, 3)
    cov = np.einsum("dki,dkj->dij", nbrs, nbrs)
    _, vecs = np.linalg.eigh(cov)  # eigenvalues ascending
    return vecs[:, :, 0]


def mean_spacing_mm(points: Cloud) -> float:
    """Typical distance between neighbouring samples, about ``sqrt(area / D)``, in mm.

    It is the mean distance to the third-nearest neighbour: for independent uniform samples
    of a surface that is 0.98 ``sqrt(area / D)``, and for evenly thinned samples (``grind
    prepare``'s farthest-point clouds, neighbours on a rough hexagonal grid) 1.0 to 1.1, so
    the estimate holds for both; the nearest neighbour alone would differ by a factor two.
    """
    pts = _as_cloud(points, "points")
    if len(pts) < 2:
        return 1.0
    k = min(4, len(pts))
    d, _ = cKDTree(pts).query(pts, k=k)
    spacing = float(np.mean(d[:, k - 1]))
    return spacing if spacing > 0 else 1.0


def surface_distance(cloud: Cloud, target: Cloud) -> FloatArray:
    """Distance of each point to the surface the target cloud samples.

    The target surface is approximated by one flat disc per target point (radius
    :data:`PATCH_RADIUS_FACTOR` spacings, in the point's tangent plane); a point's distance
    is the smallest to the discs of its :data:`PLANE_NEIGHBOURS` nearest target points. Two
    independent samplings of one surface then lie about 0 apart, where the plain
    nearest-point distance would be up to a spacing (about 1.6 mm at 2048 points).

    Parameters
    ----------
    cloud : (D, 3) float
    target : (Dt, 3) float

    Returns
    -------
    dist : (D,) float, mm
    """
    pts = _as_cloud(cloud, "cloud")
    tgt = _as_cloud(target, "target")
    normals = estimate_normals(tgt)
    radius = PATCH_RADIUS_FACTOR * mean_spacing_mm(tgt)
    k = min(PLANE_NEIGHBOURS, len(tgt))
    d, idx = cKDTree(tgt).query(pts, k=k)
    d, idx = d.reshape(len(pts), k), idx.reshape(len(pts), k)
    offsets = pts[:, None, :] - tgt[idx]  # (D, k, 3)
    height = np.abs(np.einsum("dki,dki->dk", offsets, normals[idx]))
    lateral = np.sqrt(np.maximum(d * d - height * height, 0.0))
    beyond = np.maximum(lateral - radius, 0.0)
    return np.sqrt(height * height + beyond * beyond).min(axis=1)


def classify_points(
    cloud: Cloud,
    target: Cloud | None,
    base_top_mm: float | None,
    tol_mm: float = MATERIAL_TOL_MM,
) -> IntArray:
    """Label each point base, target or material.

    Parameters
    ----------
    cloud : (D, 3) float
        Surface samples of the shape to draw, mm.
    target : (Dt, 3) float or None
        Surface samples of the target; without one every point above the base is material.
    base_top_mm : float or None
        Points with ``z <= base_top_mm + BASE_TOL_MM`` are base; without it, no point is.
    tol_mm : float
        Distance to the target surface beyond which a point is material.

    Returns
    -------
    labels : (D,) int
        :data:`LABEL_BASE`, :data:`LABEL_TARGET` or :data:`LABEL_MATERIAL`.
    """
    pts = _as_cloud(cloud, "cloud")
    labels = np.full(len(pts), LABEL_MATERIAL, dtype=np.int64)
    if target is not None:
        labels[surface_distance(pts, target) <= tol_mm] = LABEL_TARGET
    if base_top_mm is not None:
        labels[pts[:, 2] <= base_top_mm + BASE_TOL_MM] = LABEL_BASE
    return labels


def label_colours(labels: IntArray) -> FloatArray:
    """RGB of each label from :data:`COLOURS`.

    Parameters
    ----------
    labels : (D,) int

    Returns
    -------
    colours : (D, 3) float in [0, 1]
    """
    table = np.array([COLOURS["base"], COLOURS["target"], COLOURS["material"]], dtype=np.float64)
    return table[np.asarray(labels, dtype=np.int64)]
