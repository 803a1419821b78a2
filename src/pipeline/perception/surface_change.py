"""What changed between two registered scans of one workpiece: the surface the scan after has new.

The plane fit (:mod:`pipeline.perception.planefit`) looks for the new cut face among the points
of the scan after a step. Two questions about each such point are asked of the scan before:

- Is it new (:func:`new_surface_mask`): farther from the surface before than the depth noise
  allows? This is what finds a face at all, among points that a cut did not touch.
- Where was the surface before, at that point, relative to a plane (:func:`height_before`)?
  A point on the plane actually cut lies where the material was at or above the plane; an old
  point of the kept surface lies where it was below. This is what tells the shallow part of a
  face (a corner cut's rim, less deep than the noise allows :func:`new_surface_mask` to see)
  from the old surface the plane meets.

Both compare along the local surface before (its best-fit plane of ``NORMAL_NEIGHBOURS``
points), not point to point: the points of two scans of one surface lie up to half a spacing
apart sideways, but only the noise apart along the normal.

Pure: arrays in, arrays out; nothing here reads files or logs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from pipeline.types import BoolArray, Cloud, FloatArray

NORMAL_NEIGHBOURS = 12
"""Neighbours (the point included) of each point of the scan before whose best-fit plane gives
its local normal and roughness: enough for the plane to average the depth noise, few
enough to stay within about 0.6 mm on a 0.3 mm scan, on one face."""

NEW_SURFACE_SIGMAS = 6.0
"""A point of the scan after is new when it lies farther than this many noise sigmas from
the surface before, along that surface's local normal. An old point's distance is the
difference of two noisy samples, sigma times sqrt 2, so 6 sigma is 4.2 of its sigmas:
about 3 old points in 100 000 are flagged (under one a scan), and a cut deeper than
0.3 mm (at 0.05 mm noise; 0.18 mm at 0.03 mm) is seen."""

NEW_SURFACE_MIN_TOL_MM = 0.1
"""Smallest normal tolerance, for nearly noise-free scans: the CAD tessellation's chord sag
and the registration's error stay under it."""

EDGE_ROUGHNESS = 3.0
"""A point before whose local roughness exceeds this many times the scan's noise sits on an edge
or a corner: its best-fit plane spans two faces and passes below a convex edge (above a concave
one) by up to a few tenths of a millimetre, so :func:`height_before` takes the point's own
height there. Measured on corner cuts off object A's top (virtual sensor, 0.03 mm noise), the
faces found hold 93 to 104 % of their visible points on 3 x 4 and 5.2 x 2.8 mm faces (45 to 65
points; 67 to 95 % on faces of 17 to 21), about the same at 2 times the noise, 85 to 92 % at 5
times, and 75 to 90 % without the rule."""

FAR_SPACINGS = 3.0
"""A point of the scan after is also new when no point before lies within this many median
point spacings of it: there was no surface near it to compare along a normal (a region the
material hid before)."""


@dataclasses.dataclass(frozen=True)
class ScanStatistics:
    """Point spacing, depth noise and local planes of a scan, measured on the scan itself.

    Attributes
    ----------
    spacing_mm : float
        Median distance from a point to its nearest neighbour.
    noise_mm : float
        Median local roughness: the rms distance of a point's neighbours from their
        best-fit plane.
    normals : (M, 3) float
        Unit local normal of every point (sign arbitrary).
    centroids : (M, 3) float
        Centroid of every point's neighbours: a point of its local plane, with the noise
        averaged down.
    roughness : (M,) float
        Rms distance of every point's neighbours from their plane (``noise_mm`` is the
        median's, rescaled).
    """

    spacing_mm: float
    noise_mm: float
    normals: FloatArray
    centroids: FloatArray
    roughness: FloatArray


def scan_statistics(scan: Cloud, neighbours: int = NORMAL_NEIGHBOURS) -> ScanStatistics:
    """Point spacing, depth noise and local planes of a scan.

    Parameters
    ----------
    scan : (M, 3) float
        At least ``neighbours`` points.
    neighbours : int
        Points (the point itself included) in each local plane fit.

    Returns
    -------
    ScanStatistics
    """
    pts = cloud_array(scan, "scan")
    if len(pts) < neighbours:
        raise ValueError(f"need at least {neighbours} points, got {len(pts)}")
    dist, idx = cKDTree(pts).query(pts, k=neighbours, workers=-1)
    centroids = pts[idx].mean(axis=1)
    local = pts[idx] - centroids[:, None, :]
    values, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local) / neighbours)
    roughness = np.sqrt(np.maximum(values[:, 0], 0.0))
    # Rescale: the plane fit absorbs 3 of the k degrees of freedom of the residuals.
    noise = float(np.median(roughness)) * np.sqrt(neighbours / (neighbours - 3))
    return ScanStatistics(float(np.median(dist[:, 1])), noise, vectors[:, :, 0], centroids, roughness)


def new_surface_mask(
    after: Cloud,
    before: Cloud,
    tol_mm: float | None = None,
    far_mm: float | None = None,
    stats: ScanStatistics | None = None,
) -> BoolArray:
    """Points of the scan after that were not on the surface before.

    A point is new when its distance from the surface before, along the local normal of
    its nearest point before, exceeds ``tol_mm``, or when no point before lies within
    ``far_mm``. Comparing along the normal rather than point to point is what lets a cut
    shallower than the scans' spacing be seen.

    Parameters
    ----------
    after : (N, 3) float
        The scan after the step, registered.
    before : (M, 3) float
        The scan before the step, registered.
    tol_mm : float, optional
        Normal tolerance; default ``max(NEW_SURFACE_SIGMAS * noise, NEW_SURFACE_MIN_TOL_MM)``
        with the noise measured on ``before``.
    far_mm : float, optional
        Distance tolerance; default ``FAR_SPACINGS`` times the median spacing of ``before``.
    stats : ScanStatistics, optional
        ``scan_statistics(before)``, where the caller has it already.

    Returns
    -------
    mask : (N,) bool
    """
    post = cloud_array(after, "after")
    pre = cloud_array(before, "before")
    stats = scan_statistics(pre) if stats is None else stats
    tol = max(NEW_SURFACE_SIGMAS * stats.noise_mm, NEW_SURFACE_MIN_TOL_MM) if tol_mm is None else tol_mm
    far = FAR_SPACINGS * stats.spacing_mm if far_mm is None else far_mm
    dist, idx = cKDTree(pre).query(post, k=1, workers=-1)
    along = np.abs(np.einsum("ij,ij->i", post - pre[idx], stats.normals[idx]))
    return np.asarray((along > tol) | (dist > far))


def height_before(
    after: Cloud, before: Cloud, stats: ScanStatistics, normal: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Height ``normal.q`` of the surface before at each point after (the plane fit's ``n.p``).

    Each point after is projected onto the local plane (centroid and normal) of its nearest
    point before; ``q`` is that projection, or the nearest point itself where that sits on an
    edge (``EDGE_ROUGHNESS``). The height depends on the scan before alone, so a selection by
    it does not select the depth noise of the points after, and away from edges its own noise
    is that of a mean of ``NORMAL_NEIGHBOURS`` points. Against a plane ``normal.p = z``,
    ``height - z`` is positive where the surface before lay above the plane.

    Parameters
    ----------
    after : (N, 3) float
        Points of the scan after, registered.
    before : (M, 3) float
        The scan before, registered.
    stats : ScanStatistics
        ``scan_statistics(before)``.
    normal : (3,) float
        Unit normal the height is measured along.

    Returns
    -------
    height : (N,) float
        mm.
    far : (N,) bool
        No point before within ``FAR_SPACINGS`` spacings: there was no surface before to
        compare with (``height`` is then that of the nearest point before, far away).
    """
    post, pre = cloud_array(after, "after"), cloud_array(before, "before")
    nrm = np.asarray(normal, dtype=np.float64)
    dist, idx = cKDTree(pre).query(post, k=1, workers=-1)
    nu, centre = stats.normals[idx], stats.centroids[idx]
    onto = post + nu * np.einsum("ij,ij->i", centre - post, nu)[:, None]
    edge = stats.roughness[idx] > EDGE_ROUGHNESS * stats.noise_mm
    height = np.where(edge, pre[idx] @ nrm, onto @ nrm)
    return height, np.asarray(dist > FAR_SPACINGS * stats.spacing_mm)


def cloud_array(points: Cloud, name: str) -> Cloud:
    """``points`` as a float64 ``(N, 3)`` array; ValueError naming ``name`` otherwise."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{name} has non-finite coordinates")
    return pts
