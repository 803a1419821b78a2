"""The plane actually cut, fitted to the new cut face (RECORDING.md, What a reader derives per step).

The plane cut lies parallel to the commanded one, ``n.p = z_cmd + dz`` (SPEC.md, the
deviation is one axis, along the normal), so the fit is one-dimensional: the offset
``z_actual`` of the new cut face along ``n``.

1. The new cut face's candidates: points of the scan after that lie near the commanded
   plane, ``n.p`` in ``[z_cmd - BELOW_BAND_MM, z_cmd + ABOVE_BAND_MM]``, and were not on the
   surface before (``new_surface_mask``).
2. The face is a sharp peak in the distribution of ``n.p`` over the candidates (its width is
   the depth noise); outliers, newly uncovered old surface and stray points spread over the
   band. The peak of a Gaussian kernel density (a fine histogram, smoothed) locates it.
3. Around the peak, a clipped mean: the inliers within ``INLIER_SIGMAS`` robust sigmas (the
   MAD) of the median, iterated until the set stops changing. A partial view leaves fewer
   inliers but moves none of them, so it does not bias the offset.

Pure: arrays in, arrays out; nothing here reads files or logs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from pipeline.geometry.planes import plane_frames
from pipeline.types import BoolArray, Cloud, FloatArray

BELOW_BAND_MM = 1.0
"""How far below the commanded plane a cut face is looked for: the deepest deviation
(-0.5 mm), the registration's error (under 0.05 mm) and 5 sigma of the depth noise
(0.25 mm), rounded up."""

ABOVE_BAND_MM = 9.0
"""How far above the commanded plane a cut face is looked for: the shallowest deviation of a
completed step (+8 mm) and 1 mm of margin. A protective stop leaves nearly the whole
commanded removal in place, so its face, if any, lies above this and the fit returns None."""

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

FAR_SPACINGS = 3.0
"""A point of the scan after is also new when no point before lies within this many median
point spacings of it: there was no surface near it to compare along a normal (a region the
material hid before)."""

HISTOGRAM_BIN_MM = 0.01
"""Bin of the histogram of ``n.p``: a fifth of the smallest noise sigma (0.02 mm), so the
peak's position is not limited by binning."""

PEAK_BANDWIDTH_MM = 0.05
"""Gaussian smoothing of that histogram (the kernel density's bandwidth): the depth noise
(0.02 to 0.05 mm), the width that best separates a face's sharp peak from spread points."""

INLIER_SIGMAS = 3.0
"""Inliers lie within this many robust sigmas of the face's location: all but 0.3 % of the
face's points under Gaussian noise; an outlier must fall into a 6-sigma slab to count."""

MIN_INLIER_HALF_WIDTH_MM = 0.03
"""Narrowest inlier window, so that a noise-free face (all ``n.p`` equal, MAD 0) keeps its
float round-off and registration scatter."""

MAX_INLIER_HALF_WIDTH_MM = 0.3
"""Widest inlier window: 3 sigma of twice the worst depth noise. Without a cap the clipped
mean of points spread evenly would widen its window every round until it held them all."""

MAX_FACE_SPREAD_MM = 0.15
"""Largest robust spread of a face's inliers: three times the worst depth noise. Points
spread evenly through the widest window have 1.4826 x 0.15 = 0.22 mm."""

MIN_CUT_FACE_POINTS = 30
"""Fewest inliers that make a cut face: about 3 mm^2 at a 10K-point scan's 0.3 mm spacing
on object A, a corner grazed off. Fewer is noise, a sliver or newly uncovered old surface:
no face. Measured on six simulated 30-step sessions on A (0.05 mm noise, pose errors,
10 % protective stops): 70 faces fitted, all within 0.012 mm of the plane cut, none where
nothing was cut; the 13 cuts missed removed 2.3 mm^3 or less each."""

PEAK_CONTRAST = 5.0
"""The peak's window must hold this many times the candidates that a uniform spread of the
other candidates over the band would put into it: a face is a peak, not a crowded band."""

AREA_CELL_MM = 1.0
"""Side of the square cells the face's visible area is counted in: two to three scan
spacings, so that a face's interior fills every cell."""

AREA_CELL_POINTS = 2
"""Inliers a cell needs to count: an outlier that happens to fall into the inlier slab sits
alone in its cell."""


@dataclasses.dataclass(frozen=True)
class PlaneFit:
    """The plane actually cut, parallel to the commanded one.

    Attributes
    ----------
    z_actual_mm : float
        Offset of the fitted plane along the commanded normal: ``n.p = z_actual``.
    deviation_mm : float
        ``z_actual - z_cmd`` (SPEC.md: positive is a shallower cut).
    n_inliers : int
        Points of the new cut face the offset was fitted to.
    residual_mm : float
        Robust spread (1.4826 MAD) of the inliers' ``n.p`` about ``z_actual``.
    area_mm2 : float
        Visible area of the face: the area of the ``AREA_CELL_MM`` cells of the plane that
        hold at least ``AREA_CELL_POINTS`` inliers.
    inlier_fraction : float
        Inliers over all candidates (new points in the band).
    """

    z_actual_mm: float
    deviation_mm: float
    n_inliers: int
    residual_mm: float
    area_mm2: float
    inlier_fraction: float


@dataclasses.dataclass(frozen=True)
class ScanStatistics:
    """Point spacing and depth noise of a scan, measured on the scan itself.

    Attributes
    ----------
    spacing_mm : float
        Median distance from a point to its nearest neighbour.
    noise_mm : float
        Median local roughness: the rms distance of a point's neighbours from their
        best-fit plane.
    normals : (M, 3) float
        Unit local normal of every point (sign arbitrary).
    """

    spacing_mm: float
    noise_mm: float
    normals: FloatArray


def scan_statistics(scan: Cloud, neighbours: int = NORMAL_NEIGHBOURS) -> ScanStatistics:
    """Point spacing, depth noise and local normals of a scan.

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
    pts = _cloud(scan, "scan")
    if len(pts) < neighbours:
        raise ValueError(f"need at least {neighbours} points, got {len(pts)}")
    dist, idx = cKDTree(pts).query(pts, k=neighbours, workers=-1)
    local = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    values, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local) / neighbours)
    roughness = np.sqrt(np.maximum(values[:, 0], 0.0))
    # Rescale: the plane fit absorbs 3 of the k degrees of freedom of the residuals.
    noise = float(np.median(roughness)) * np.sqrt(neighbours / (neighbours - 3))
    return ScanStatistics(float(np.median(dist[:, 1])), noise, vectors[:, :, 0])


def new_surface_mask(
    after: Cloud, before: Cloud, tol_mm: float | None = None, far_mm: float | None = None
) -> BoolArray:
    """Points of the scan after that were not on the surface before.

    A point is new when its distance from the surface before, along the local normal of
    its nearest point before, exceeds ``tol_mm``, or when no point before lies within
    ``far_mm``. Comparing along the normal rather than point to point is what lets a cut
    shallower than the scans' spacing be seen: the points of two scans of the same surface
    lie up to half a spacing apart sideways, but only the noise apart along the normal.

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

    Returns
    -------
    mask : (N,) bool
    """
    post = _cloud(after, "after")
    pre = _cloud(before, "before")
    stats = scan_statistics(pre)
    tol = max(NEW_SURFACE_SIGMAS * stats.noise_mm, NEW_SURFACE_MIN_TOL_MM) if tol_mm is None else tol_mm
    far = FAR_SPACINGS * stats.spacing_mm if far_mm is None else far_mm
    dist, idx = cKDTree(pre).query(post, k=1, workers=-1)
    along = np.abs(np.einsum("ij,ij->i", post - pre[idx], stats.normals[idx]))
    return np.asarray((along > tol) | (dist > far))


def fit_cut_plane(
    after_mm: Cloud,
    before_mm: Cloud,
    commanded: FloatArray,
    *,
    below_band_mm: float = BELOW_BAND_MM,
    above_band_mm: float = ABOVE_BAND_MM,
    tol_mm: float | None = None,
    min_inliers: int = MIN_CUT_FACE_POINTS,
) -> PlaneFit | None:
    """Fit the plane actually cut, parallel to the commanded one, to the new cut face.

    Parameters
    ----------
    after_mm : (N, 3) float
        The scan after the step, registered onto the workpiece frame.
    before_mm : (M, 3) float
        The scan before the step, registered.
    commanded : (3,) float
        The commanded plane ``[roll_deg, pitch_deg, z_mm]``.
    below_band_mm, above_band_mm : float
        The band of ``n.p`` searched, ``[z_cmd - below, z_cmd + above]``.
    tol_mm : float, optional
        ``new_surface_mask``'s normal tolerance (default: from the scan before's noise).
    min_inliers : int
        Fewest inliers that make a face.

    Returns
    -------
    PlaneFit, or None
        None when no cut face is found: fewer than ``min_inliers`` inliers, no peak
        (``PEAK_CONTRAST``) or a spread too wide for a face (``MAX_FACE_SPREAD_MM``). The
        caller decides what that means (a protective stop, a plane that missed the
        workpiece).
    """
    cmd = np.asarray(commanded, dtype=np.float64)
    if cmd.shape != (3,):
        raise ValueError(f"commanded must be (3,), got {cmd.shape}")
    post = _cloud(after_mm, "after_mm")
    normal, z_cmd = plane_frames(cmd)[2], float(cmd[2])
    lo, hi = z_cmd - below_band_mm, z_cmd + above_band_mm
    height = post @ normal
    in_band = (height >= lo) & (height <= hi)
    if in_band.sum() < min_inliers:
        return None
    candidates = np.flatnonzero(in_band)
    candidates = candidates[new_surface_mask(post[candidates], before_mm, tol_mm)]
    h = height[candidates]
    if len(h) < min_inliers:
        return None
    peak = _density_peak(h, lo, hi)
    location, sigma, inliers = _clipped_location(h, peak)
    n_in = int(inliers.sum())
    width = 2.0 * _half_width(sigma)
    background = (len(h) - n_in) / max(hi - lo - width, width) * width
    if n_in < min_inliers or n_in < PEAK_CONTRAST * background or sigma > MAX_FACE_SPREAD_MM:
        return None
    return PlaneFit(
        z_actual_mm=location,
        deviation_mm=location - z_cmd,
        n_inliers=n_in,
        residual_mm=sigma,
        area_mm2=_cell_area(post[candidates[inliers]] @ plane_frames(cmd)[:2].T),
        inlier_fraction=n_in / len(h),
    )


def _density_peak(h: FloatArray, lo: float, hi: float) -> float:
    """Mode of a Gaussian kernel density of ``h`` ``(n,)`` over ``[lo, hi]``."""
    n_bins = max(int(np.ceil((hi - lo) / HISTOGRAM_BIN_MM)), 1)
    counts, edges = np.histogram(h, bins=n_bins, range=(lo, hi))
    density = gaussian_filter1d(
        counts.astype(np.float64), PEAK_BANDWIDTH_MM / HISTOGRAM_BIN_MM, mode="constant"
    )
    i = int(np.argmax(density))
    return float(0.5 * (edges[i] + edges[i + 1]))


def _clipped_location(h: FloatArray, peak: float, max_rounds: int = 20) -> tuple[float, float, BoolArray]:
    """Clipped mean of ``h`` ``(n,)`` around ``peak``: location, robust sigma, inlier mask."""
    half = INLIER_SIGMAS * PEAK_BANDWIDTH_MM
    inliers = np.abs(h - peak) <= half
    location, sigma = peak, 0.0
    for _ in range(max_rounds):
        if not inliers.any():
            break
        centre = float(np.median(h[inliers]))
        sigma = 1.4826 * float(np.median(np.abs(h[inliers] - centre)))
        half = _half_width(sigma)
        updated = np.abs(h - centre) <= half
        location = float(np.mean(h[updated])) if updated.any() else centre
        if np.array_equal(updated, inliers):
            break
        inliers = updated
    return location, sigma, inliers


def _half_width(sigma: float) -> float:
    """Half-width of the inlier window for a robust sigma."""
    return float(np.clip(INLIER_SIGMAS * sigma, MIN_INLIER_HALF_WIDTH_MM, MAX_INLIER_HALF_WIDTH_MM))


def _cell_area(uv: FloatArray) -> float:
    """Area of the ``AREA_CELL_MM`` cells that hold ``AREA_CELL_POINTS`` of ``uv`` ``(n, 2)``."""
    cells = np.floor(uv / AREA_CELL_MM).astype(np.int64)
    _, counts = np.unique(cells, axis=0, return_counts=True)
    return float(np.count_nonzero(counts >= AREA_CELL_POINTS)) * AREA_CELL_MM**2


def _cloud(points: Cloud, name: str) -> Cloud:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{name} has non-finite coordinates")
    return pts
