"""The plane actually cut, fitted to the new cut face (RECORDING.md, What a reader derives per step).

The plane cut lies parallel to the commanded one, ``n.p = z_cmd + dz`` (SPEC.md, the
deviation is one axis, along the normal), so the fit is one-dimensional: the offset
``z_actual`` of the new cut face along ``n``.

1. Seeds: points of the scan after that lie near the commanded plane, ``n.p`` in
   ``[z_cmd - BELOW_BAND_MM, z_cmd + ABOVE_BAND_MM]``, and were not on the surface before
   (:func:`pipeline.perception.surface_change.new_surface_mask`).
2. The face is a sharp peak in the distribution of the seeds' ``n.p`` (its width is the
   depth noise); outliers, newly uncovered old surface and stray points spread over the
   band. The peak of a Gaussian kernel density (a fine histogram, smoothed) locates it, and
   a clipped mean around it (the seeds within ``INLIER_SIGMAS`` robust sigmas of the median,
   iterated) places it.
3. The whole face: every point of the scan after within the inlier window of that plane
   where the surface before lay at or above the plane (the material the cut removed was
   there; :func:`pipeline.perception.surface_change.height_before`), the location refined
   by a clipped mean over them until the set stops changing. The seeds alone are only the
   part of a face deeper than the noise allows a point to be called new: a small corner cut,
   whose depth runs from zero at its rim to a few tenths of a millimetre at the corner, has
   a sixth to a half of its points among them, and selecting points by their depth below the
   surface before also selects the depth noise that pushed them down. The height of the
   surface before is measured on the scan before alone, so this selection does not bias the
   offset; the old surface the plane meets lies below the plane and is left out.
4. A face of ``MIN_CUT_FACE_POINTS`` points or more is fitted; a smaller one is named
   (:class:`SmallFace`, with its count), never dropped silently. A partial view leaves fewer
   points but moves none of them, so it does not bias the offset.

Pure: arrays in, arrays out; nothing here reads files or logs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.ndimage import gaussian_filter1d

from pipeline.geometry.planes import plane_frames
from pipeline.perception.surface_change import cloud_array, height_before, new_surface_mask, scan_statistics
from pipeline.types import BoolArray, Cloud, FloatArray

BELOW_BAND_MM = 1.0
"""How far below the commanded plane a cut face is looked for: the deepest deviation
(-0.5 mm), the registration's error (under 0.05 mm) and 5 sigma of the depth noise
(0.25 mm), rounded up."""

ABOVE_BAND_MM = 9.0
"""How far above the commanded plane a cut face is looked for: the shallowest deviation of a
completed step (+8 mm) and 1 mm of margin. A protective stop leaves nearly the whole
commanded removal in place, so its face, if any, lies above this and the fit returns None."""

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

MIN_CUT_FACE_POINTS = 20
"""Fewest points of a new cut face that is fitted, however small its area (RECORDING.md,
Steps: a corner cut of 3 x 4 mm is one). Twenty points of 0.03 to 0.05 mm depth noise place
the offset to 0.01 mm (sigma over sqrt 20), a fifth of the accuracy asked of a step; a
smaller face is named with its count (:class:`SmallFace`) and its step left unusable. On four
8-step virtual-cell sessions on A (0.03 mm noise, pose errors) the 24 completed steps gave 21
faces fitted within 0.0032 mm of the plane cut and 3 named, of 13, 14 and 17 points (14, 14 and
18 rays of the sensor hit those faces); with 30 points and the seeds alone, 20 and 4 unnamed."""

MIN_SEED_POINTS = 5
"""Fewest new points (step 1) in the peak that make a face worth growing. The seeds are the
part of a face deeper than ``NEW_SURFACE_SIGMAS`` of noise; an old point is flagged new about
3 times in 100 000 (on the 27 steps of those sessions, at most 3 new points off the face in
any 0.2 mm slab), while a 3 x 4 mm corner cut 0.3 mm deep (virtual scanner, 0.03 mm noise) has
about 13."""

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
        Points of the new cut face the offset was fitted to (step 3 of the module).
    residual_mm : float
        Robust spread (1.4826 MAD) of the inliers' ``n.p`` about ``z_actual``.
    area_mm2 : float
        Visible area of the face: the area of the ``AREA_CELL_MM`` cells of the plane that
        hold at least ``AREA_CELL_POINTS`` inliers.
    inlier_fraction : float
        Seeds in the face's peak over all seeds (new points in the band).
    n_seeds : int
        New points (step 1) in the face's peak.
    """

    z_actual_mm: float
    deviation_mm: float
    n_inliers: int
    residual_mm: float
    area_mm2: float
    inlier_fraction: float
    n_seeds: int


@dataclasses.dataclass(frozen=True)
class SmallFace:
    """A new cut face found, with fewer than ``MIN_CUT_FACE_POINTS`` points: too small to fit.

    Attributes
    ----------
    n_points : int
        Points of the face (step 3 of the module).
    z_estimate_mm : float
        Where the face lies, from those points (not a fit to trust).
    """

    n_points: int
    z_estimate_mm: float


def fit_cut_plane(
    after_mm: Cloud,
    before_mm: Cloud,
    commanded: FloatArray,
    *,
    below_band_mm: float = BELOW_BAND_MM,
    above_band_mm: float = ABOVE_BAND_MM,
    tol_mm: float | None = None,
    min_points: int = MIN_CUT_FACE_POINTS,
) -> PlaneFit | SmallFace | None:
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
    min_points : int
        Fewest points of a face that is fitted.

    Returns
    -------
    PlaneFit, SmallFace or None
        A face of ``min_points`` or more is fitted; a smaller one is a :class:`SmallFace`
        with its count. None when no cut face is found: fewer than ``MIN_SEED_POINTS``
        seeds in the peak, no peak (``PEAK_CONTRAST``) or a spread too wide for a face
        (``MAX_FACE_SPREAD_MM``). The caller decides what that means (a protective stop, a
        plane that missed the workpiece).
    """
    cmd = np.asarray(commanded, dtype=np.float64)
    if cmd.shape != (3,):
        raise ValueError(f"commanded must be (3,), got {cmd.shape}")
    post, pre = cloud_array(after_mm, "after_mm"), cloud_array(before_mm, "before_mm")
    frame = plane_frames(cmd)
    normal, z_cmd = frame[2], float(cmd[2])
    lo, hi = z_cmd - below_band_mm, z_cmd + above_band_mm
    height = post @ normal
    band = np.flatnonzero((height >= lo) & (height <= hi))
    if len(band) < MIN_SEED_POINTS:
        return None
    stats = scan_statistics(pre)
    seeds = new_surface_mask(post[band], pre, tol_mm, stats=stats)
    h = height[band][seeds]
    if len(h) < MIN_SEED_POINTS:
        return None
    location, sigma, inliers = _clipped_location(h, _density_peak(h, lo, hi))
    n_seeds = int(inliers.sum())
    width = 2.0 * _half_width(sigma)
    background = (len(h) - n_seeds) / max(hi - lo - width, width) * width
    if n_seeds < MIN_SEED_POINTS or n_seeds < PEAK_CONTRAST * background or sigma > MAX_FACE_SPREAD_MM:
        return None
    before_height, far = height_before(post[band], pre, stats, normal)
    face, location, sigma = _grow_face(height[band], before_height, far, location, sigma)
    n_face = int(face.sum())
    if n_face < min_points:
        return SmallFace(n_points=n_face, z_estimate_mm=location)
    return PlaneFit(
        z_actual_mm=location,
        deviation_mm=location - z_cmd,
        n_inliers=n_face,
        residual_mm=sigma,
        area_mm2=_cell_area(post[band][face] @ frame[:2].T),
        inlier_fraction=n_seeds / len(h),
        n_seeds=n_seeds,
    )


def _grow_face(
    h: FloatArray, before: FloatArray, far: BoolArray, location: float, sigma: float, max_rounds: int = 20
) -> tuple[BoolArray, float, float]:
    """The whole face around the seeds' plane (step 3): mask over ``h`` ``(n,)``, location, sigma.

    ``before`` ``(n,)`` is the height of the surface before at each point, ``far`` where there
    was none to compare with.
    """
    face = np.zeros(len(h), dtype=bool)
    for _ in range(max_rounds):
        updated = (np.abs(h - location) <= _half_width(sigma)) & ((before >= location) | far)
        if not updated.any() or np.array_equal(updated, face):
            break
        face = updated
        centre = float(np.median(h[face]))
        sigma = 1.4826 * float(np.median(np.abs(h[face] - centre)))
        location = float(np.mean(h[face]))
    return face, location, sigma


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
