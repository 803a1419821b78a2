"""Registering a scan onto the workpiece's initial CAD surface (RECORDING.md, Units and frames).

Every scan, the first included, is off by a small rigid motion (up to about 0.5 mm and
0.5 deg) from the sensor's pose error. ``register_scan`` finds the rigid transform that
carries it onto the initial CAD surface, using only the surface that no commanded cut so
far can have touched (``untouched_mask``): cut faces are new surface the CAD does not have,
and fitting them to it would pull the scan along the cut normals.

Method: Open3D's point-to-plane ICP from the identity, target the dense reference sample
of the CAD surface with its exact face normals, coarse to fine in the maximum
correspondence distance (``ICP_STAGES_MM``), with a Tukey robust kernel.

- Point-to-plane, not point-to-point: a scan never samples the same points as the
  reference, so point-to-point pulls each scan point onto the nearest reference *sample*
  and is biased by the sampling (about half the reference spacing), and it converges
  slowly along flat faces, where sliding costs almost nothing. Point-to-plane measures the
  distance to the tangent plane of the CAD surface, so it converges to the surface itself,
  in a few Gauss-Newton iterations.
- Not a global method (FPFH + RANSAC, FGR): the error is bounded and small, so the
  identity is inside ICP's basin of convergence. Global feature matching would be slower
  and less exact, and it would need ICP afterwards anyway.
- A robust kernel: the depth noise, the odd stray point and the scan points on cut faces
  that slip under the margin (a cut deeper than ``UNTOUCHED_MARGIN_MM``) get small or
  zero weight instead of pulling the fit.

Late in a session the untouched surface can shrink to faces that do not hold the pose: the fit
slides along them, fitness and rmse unchanged. Its normal equations tell (``Registration.
constraint``, :mod:`pipeline.perception.constraint`); ``fallback`` takes the pose along the weak
directions from an earlier scan of the same clamping (:mod:`pipeline.perception.steps`: the
session's previous registered scan).

Pure: meshes and arrays in, arrays out; nothing here reads files or logs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial import cKDTree

from pipeline.geometry.gcm import cut_heights
from pipeline.perception.constraint import PoseConstraint, refit_strong, scan_constraint
from pipeline.perception.surface_change import cloud_array
from pipeline.types import Actions, BoolArray, Cloud, FloatArray, IntArray

REFERENCE_POINTS = 50_000
"""Samples of the CAD surface. On object A (5523 mm^2) they lie about 0.33 mm apart
(sqrt(area / N)), so a scan point on the surface has a sample within the fine stage's
0.5 mm reach (fitness 0.999 measured); sampling and the KD-tree take about 40 ms."""

REFERENCE_SEED = 0
"""Seed of the area-weighted surface sampling: the same mesh gives the same reference, bit
for bit."""

UNTOUCHED_MARGIN_MM = 1.5
"""A point counts as untouched when it lies this far below every commanded plane so far
(``n.p < z - margin``). The actual cut lies at most 0.5 mm below its command (the most
negative deviation), a scan point moves at most 0.5 mm + 0.5 deg x 36 mm (the farthest
point of a 40 mm workpiece from the origin) = 0.81 mm under the pose error before it is
registered, and the depth noise adds 3 sigma = 0.15 mm: 1.46 mm in all."""

ICP_STAGES_MM: tuple[float, ...] = (2.0, 0.5)
"""Maximum correspondence distances, coarse to fine. The first is 2.5 times the largest
displacement of the pose error (0.81 mm), so every scan point finds its surface at the
start; the last is 1.5 times the reference spacing, so a noisy scan point always has a
sample in reach while points more than 0.5 mm off the surface are left out. A middle stage
(1 mm) changed no error by 0.0001 mm on object A and costs about 30 ms a scan (Open3D
builds the target's KD-tree at every stage)."""

TUKEY_FRACTION = 0.25
"""Tukey's biweight constant k of a stage, as a fraction of its correspondence distance:
residuals past k get zero weight. A quarter keeps the pose error's largest residuals in
the coarse stage (k = 0.5 mm) and rejects the odd point near a cut edge."""

TUKEY_MIN_MM = 0.15
"""Smallest Tukey constant, that of the fine stage: 3 sigma of the worst depth noise
(0.05 mm), so noise residuals keep most of their weight while a point 0.2 mm or more off
the CAD surface (on a cut face that slipped under the margin) gets none. Measured on object
A with a cut 1.5 mm deeper than commanded, a 0.5 mm margin and 5 % outliers (six scans):
largest point error 0.015 mm, against 0.029 mm with k = 0.25 mm and 0.096 mm with k at the
full correspondence distance."""

ICP_MAX_ITERATIONS = 30
"""Iterations per stage at most. From the sensor's pose error, point-to-plane ICP reaches
``ICP_RELATIVE_CHANGE`` in 5 to 8 iterations of the coarse stage and 3 to 4 of the fine one
(object A); the cap only bounds a bad case."""

ICP_RELATIVE_CHANGE = 1e-7
"""A stage stops when fitness and rmse change by less than this relative amount."""

COARSE_EVERY = 4
"""The coarse ICP stages use every 4th scan point (a scan's 10K points, 2.5K of them still
sample the surface every ~0.7 mm, far finer than the 2 mm correspondence reach); the last
stage uses them all, so the result is as exact as before at a third less time."""

MIN_UNTOUCHED_POINTS = 200
"""Fewest untouched scan (and reference) points to register on. Six degrees of freedom need
points on surfaces with at least three independent normals, and 200 points average a
0.05 mm noise down to about 0.004 mm; fewer leave too little surface to trust either."""

MAX_CORRECTION_MM = 3.0
"""A larger displacement of any scan point is divergence, not the sensor's pose error
(at most 0.81 mm)."""

MAX_CORRECTION_DEG = 3.0
"""A larger rotation is divergence, not the sensor's pose error (at most 0.5 deg)."""

MAX_RMSE_MM = 0.25
"""Largest point-to-plane rms residual of a good fit: five times the worst depth noise
(0.05 mm; a good fit measures 0.04 mm). A fit that slid onto the wrong faces leaves
residuals of the order of the correspondence distance (0.5 mm)."""

MIN_FITNESS = 0.3
"""Fewest untouched scan points, as a fraction, that must lie within the finest
correspondence distance of the reference after the fit. A converged fit on the CAD
surface has nearly all of them; a cut face that slipped under the margin can take half
(object A, a 1.5 mm deeper cut over the whole prism top); a fit on the wrong faces, or a
scan of something else, keeps few."""


@dataclasses.dataclass(frozen=True)
class Registration:
    """A scan registered onto the initial CAD surface.

    Attributes
    ----------
    transform : (4, 4) float
        Homogeneous rigid transform from the scan's frame to the workpiece frame.
    points : (N, 3) float
        The whole scan, registered: ``points = scan @ R.T + t``.
    rmse_mm : float
        Root mean square point-to-plane residual of the untouched scan points in reach of
        the reference (``fitness`` of them).
    fitness : float
        Fraction of the untouched scan points within the finest correspondence distance of
        the untouched reference.
    n_used : int
        Untouched scan points the fit used.
    n_reference : int
        Untouched reference points the fit used.
    correction_mm : float
        Largest displacement of a scan point under ``transform``.
    correction_deg : float
        Rotation angle of ``transform``.
    constraint : PoseConstraint
        The point-to-plane normal equations at the fit's solution: ``constraint.degenerate``
        where the untouched surface does not hold the pose.
    fallback_directions : int
        Weak directions whose pose was taken from ``register_scan``'s ``fallback`` (0: none).
    """

    transform: FloatArray
    points: Cloud
    rmse_mm: float
    fitness: float
    n_used: int
    n_reference: int
    correction_mm: float
    correction_deg: float
    constraint: PoseConstraint
    fallback_directions: int = 0


class ReferenceSurface:
    """A dense, seeded, area-weighted sample of a CAD surface with its outward face normals.

    Built once per object from its initial mesh; read-only afterwards.

    Attributes
    ----------
    points : (R, 3) float
        Samples on the surface, mm, object frame.
    normals : (R, 3) float
        Outward unit normals: the normal of the face each sample lies on.
    faces : (R,) int
        Index of the mesh face each sample lies on.
    tree : scipy.spatial.cKDTree
        KD-tree over ``points``.
    """

    def __init__(self, mesh: trimesh.Trimesh, n_points: int = REFERENCE_POINTS, seed: int = REFERENCE_SEED):
        if n_points < MIN_UNTOUCHED_POINTS:
            raise ValueError(f"n_points must be at least {MIN_UNTOUCHED_POINTS}, got {n_points}")
        if len(mesh.faces) == 0 or mesh.area <= 0.0:
            raise ValueError("the reference mesh has no surface")
        points, faces = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
        self.points: Cloud = np.ascontiguousarray(points, dtype=np.float64)
        self.faces: IntArray = np.asarray(faces, dtype=np.int64)
        self.normals: FloatArray = np.ascontiguousarray(mesh.face_normals[self.faces], dtype=np.float64)
        for array in (self.points, self.normals, self.faces):
            array.flags.writeable = False
        self.tree = cKDTree(self.points)

    @property
    def n_points(self) -> int:
        """R, the number of samples."""
        return len(self.points)

    def cloud(self, mask: BoolArray | None = None) -> o3d.geometry.PointCloud:
        """The samples (all, or those where ``mask``, ``(R,) bool``) as an Open3D cloud with normals."""
        keep = np.ones(self.n_points, dtype=bool) if mask is None else mask
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points[keep]))
        cloud.normals = o3d.utility.Vector3dVector(self.normals[keep])
        return cloud


def untouched_mask(points: Cloud, commanded: Actions, margin_mm: float = UNTOUCHED_MARGIN_MM) -> BoolArray:
    """Points that no commanded cut so far can have touched.

    Parameters
    ----------
    points : (N, 3) float
    commanded : (M, 3) float
        Every plane commanded so far, ``[roll_deg, pitch_deg, z_mm]``; ``M = 0`` is allowed.
    margin_mm : float
        How far below each plane a point must lie.

    Returns
    -------
    mask : (N,) bool
        ``n.p < z - margin_mm`` for every commanded plane.
    """
    pts = cloud_array(points, "points")
    cmds = np.asarray(commanded, dtype=np.float64).reshape(-1, 3)
    if len(cmds) == 0:
        return np.ones(len(pts), dtype=bool)
    heights = cut_heights(pts, cmds).reshape(len(cmds), len(pts))
    return np.asarray(np.all(heights < -margin_mm, axis=0))


def register_scan(
    scan_mm: Cloud,
    reference: ReferenceSurface,
    commanded_so_far: Actions,
    *,
    margin_mm: float = UNTOUCHED_MARGIN_MM,
    max_iterations: int = ICP_MAX_ITERATIONS,
    stages_mm: tuple[float, ...] = ICP_STAGES_MM,
    fallback: FloatArray | None = None,
) -> Registration:
    """Register a scan onto the initial CAD surface, on the surface no cut can have touched.

    Parameters
    ----------
    scan_mm : (N, 3) float
        The scan, mm, nominally in the workpiece frame (off by the sensor's pose error).
    reference : ReferenceSurface
        The object's initial CAD surface.
    commanded_so_far : (M, 3) float
        The planes commanded before this scan, ``[roll_deg, pitch_deg, z_mm]``; ``(0, 3)``
        for the scan before the first step.
    margin_mm : float
        ``untouched_mask``'s margin, for scan and reference alike.
    max_iterations : int
        ICP iterations per stage at most.
    stages_mm : tuple of float
        Maximum correspondence distances, coarse to fine.
    fallback : (4, 4) float, optional
        The transform of an earlier scan of the same clamping. Where the fit is degenerate
        (``constraint.degenerate``) the pose along its weak directions is then taken from it
        and the fit redone along the others from there (:func:`pipeline.perception.constraint.
        refit_strong`; ``fallback_directions`` says how many); without it a degenerate fit is
        returned as ICP left it, flagged.

    Returns
    -------
    Registration

    Raises
    ------
    ValueError
        Too few untouched points, or the fit diverged (a correction beyond
        ``MAX_CORRECTION_MM`` / ``MAX_CORRECTION_DEG``, fitness under ``MIN_FITNESS`` or rmse
        over ``MAX_RMSE_MM``; it names the degeneracy of a degenerate fit without a
        ``fallback``). The message is one line.
    """
    scan = cloud_array(scan_mm, "scan_mm")
    if not stages_mm or max_iterations < 1:
        raise ValueError("need at least one ICP stage and one iteration")
    used = untouched_mask(scan, commanded_so_far, margin_mm)
    ref_used = untouched_mask(reference.points, commanded_so_far, margin_mm)
    n_used, n_ref = int(used.sum()), int(ref_used.sum())
    if min(n_used, n_ref) < MIN_UNTOUCHED_POINTS:
        raise ValueError(
            f"too few untouched points to register on: {n_used} scan and {n_ref} reference points "
            f"lie {margin_mm} mm below every commanded plane, need {MIN_UNTOUCHED_POINTS}"
        )
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan[used]))
    target = reference.cloud(ref_used)
    reg = o3d.pipelines.registration
    criteria = reg.ICPConvergenceCriteria(ICP_RELATIVE_CHANGE, ICP_RELATIVE_CHANGE, max_iterations)
    transform = np.eye(4)
    coarse = source.uniform_down_sample(COARSE_EVERY) if len(source.points) >= COARSE_EVERY * 1000 else source
    # Open3D sums ICP's normal equations over its TBB threads in whatever order they finish, so
    # with more than one the fitted pose varies in its last bits from run to run (and a measured
    # shape error by an ulp). One thread makes it the same every time.
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        for i, distance in enumerate(stages_mm):
            kernel = reg.TukeyLoss(k=max(TUKEY_FRACTION * distance, TUKEY_MIN_MM))
            estimation = reg.TransformationEstimationPointToPlane(kernel)
            points = source if i + 1 == len(stages_mm) else coarse
            result = reg.registration_icp(points, target, distance, transform, estimation, criteria)
            transform = np.array(result.transformation, dtype=np.float64)
    finally:
        o3d.utility.set_max_threads(threads)
    stages = tuple((d, max(TUKEY_FRACTION * d, TUKEY_MIN_MM)) for d in stages_mm)
    constraint = _constraint(scan[used], transform, reference, ref_used, stages[-1])
    if not constraint.degenerate:
        return _finish(scan, transform, used, reference, ref_used, stages_mm[-1], constraint, 0)
    if fallback is None:
        try:
            return _finish(scan, transform, used, reference, ref_used, stages_mm[-1], constraint, 0)
        except ValueError as exc:
            raise ValueError(f"{exc}; the fit is degenerate ({constraint.describe()})") from None
    transform = refit_strong(
        scan[used], reference.points, reference.normals, reference.tree, ref_used,
        np.asarray(fallback, dtype=np.float64), constraint, stages, max_iterations,
    )  # fmt: skip
    return _finish(scan, transform, used, reference, ref_used, stages_mm[-1], constraint, constraint.n_weak)


def _constraint(
    points: Cloud,
    transform: FloatArray,
    reference: ReferenceSurface,
    ref_used: BoolArray,
    stage: tuple[float, float],
) -> PoseConstraint:
    """The normal equations of the fit of the untouched scan points ``(n, 3)`` by ``transform``
    (:func:`pipeline.perception.constraint.scan_constraint`, the last ``stage``'s reach and
    kernel). A fit that slid far off (an exactly singular system can send it metres away) is
    judged at the pose the scan came in."""
    moved = points @ transform[:3, :3].T + transform[:3, 3]
    if not np.max(np.linalg.norm(moved - points, axis=1)) <= MAX_CORRECTION_MM:
        moved = points
    return scan_constraint(moved, reference.points, reference.normals, reference.tree, ref_used, *stage)


def _finish(
    scan: Cloud,
    transform: FloatArray,
    used: BoolArray,
    reference: ReferenceSurface,
    ref_used: BoolArray,
    reach_mm: float,
    constraint: PoseConstraint,
    fallback_directions: int,
) -> Registration:
    """The registration of ``scan`` ``(N, 3)`` by ``transform``, checked (``reach_mm``: the last
    stage's correspondence distance)."""
    rotation, shift = transform[:3, :3], transform[:3, 3]
    registered = scan @ rotation.T + shift
    correction_mm = float(np.max(np.linalg.norm(registered - scan, axis=1)))
    correction_deg = float(np.rad2deg(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0))))
    rmse, fitness = _fit_quality(registered[used], reference, ref_used, reach_mm)
    if correction_mm > MAX_CORRECTION_MM or correction_deg > MAX_CORRECTION_DEG:
        raise ValueError(
            f"registration diverged: a correction of {correction_mm:.2f} mm and {correction_deg:.2f} deg "
            f"exceeds {MAX_CORRECTION_MM} mm / {MAX_CORRECTION_DEG} deg"
        )
    if fitness < MIN_FITNESS or not rmse <= MAX_RMSE_MM:
        raise ValueError(
            f"registration diverged: fitness {fitness:.2f} (need {MIN_FITNESS}) and point-to-plane rmse "
            f"{rmse:.3f} mm (at most {MAX_RMSE_MM})"
        )
    registered.flags.writeable = False
    transform = np.array(transform, dtype=np.float64)
    transform.flags.writeable = False
    return Registration(
        transform=transform,
        points=registered,
        rmse_mm=rmse,
        fitness=fitness,
        n_used=int(used.sum()),
        n_reference=int(ref_used.sum()),
        correction_mm=correction_mm,
        correction_deg=correction_deg,
        constraint=constraint,
        fallback_directions=fallback_directions,
    )


def _fit_quality(
    points: Cloud, reference: ReferenceSurface, ref_used: BoolArray, reach_mm: float
) -> tuple[float, float]:
    """Point-to-plane rmse and fitness of registered points ``(n, 3)`` on the untouched reference."""
    dist, idx = reference.tree.query(points, k=1, distance_upper_bound=reach_mm, workers=-1)
    found = np.isfinite(dist)
    found[found] &= ref_used[idx[found]]
    if not found.any():
        return float("inf"), 0.0
    q = idx[found]
    residual = np.einsum("ij,ij->i", points[found] - reference.points[q], reference.normals[q])
    return float(np.sqrt(np.mean(residual**2))), float(found.mean())
