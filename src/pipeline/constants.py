"""Numerical tolerances, each in one place with the reason for its value."""

from __future__ import annotations

PROJECTION_TOL_MM = 1e-9
"""Projected points lie on their plane to this distance. Coordinates are tens of
millimetres, so float64 round-off in ``p - (n.p - z) n`` is about 1e-14 mm; 1e-9 leaves
five orders of margin and still catches a wrong formula."""

WATERTIGHT_VOLUME_RTOL = 1e-6
"""The target must lie inside the initial shape: the volume of ``target - initial`` may be
at most this fraction of the target's volume. Exact CSG on coincident faces leaves
slivers of about 1e-9 of the volume; a real protrusion is orders larger."""

Z_RANGE_MARGIN_MM = 0.5
"""The lower end of an object's z range lies this far below the deepest plane that still
touches the target without cutting it, so that the planner can command a cut that the
deviation then lifts back onto the target (SPEC.md, Units, frames, action)."""

COST_RTOL = 1e-6
"""The fast MPC cost must agree with the brute-force reference to this relative
difference (issue 3, section 6). Both are float64; the only differences are summation
order, about 1e-13 relative."""

OVERCUT_TOLERANCE_MM = 0.1
"""Default over-cut tolerance (params ``evaluate``, ``generalize``, ``robot``
``overcut_tolerance_mm``): a cut this shallow into the target is within a 3D printer's layer
(about 0.1 mm) and is sanded away; a deeper one ruins the part."""

REGISTRATION_MIN_EIGENVALUE = 0.005
"""A scan's registration is degenerate when the smallest eigenvalue of its point-to-plane normal
equations, per point and in millimetres (``J^T J / n`` with the rotation scaled by the points'
rms radius and each point's own normal in the scan, :mod:`pipeline.perception.constraint`), is
under this: a slide of the largest pose error (1 mm, RECORDING.md) along that direction moves
the points only sqrt(0.005) = 0.07 mm rms off their surfaces, so the rms residual rises from the
worst depth noise (0.05 mm) to less than 1.7 times it, too little to tell the slid fit from the
right one. Measured on the virtual cell's scans (pose errors up to 1 mm): 0.017 to 0.019 on
every scan of four 8-step sessions on object A and on first scans of A, 0.017 of B, 0.023 of C
(their weakest direction is x or the rotation about z: the sensor sees the x sides at a grazing
angle), three times above; 0.0001 for A's base alone (a cut through the part at z = 5.3, which
then slid 0.24 mm with rmse 0.021 mm); 0 for a single plane or a plane and one face across it."""
