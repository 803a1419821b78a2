"""The planner's state on a real cell: D points of a registered scan, and the target it is
compared with.

A scan sees only the side of the workpiece that faces the sensor, so its points cannot be
compared with the whole target cloud: the unseen side would count as missing material
forever. We restrict both clouds to what the sensor sees. The state is the registered scan
thinned evenly to D points (farthest-point sampling, deterministic); the target is the
target mesh as the same sensor would see it, thinned the same way
(:func:`pipeline.sim.scanner.visible_cloud`). The Chamfer discrepancy, the GCM and the removal
features then work on the same kind of cloud everywhere: the features ``grind ingest``
computes for the CSDM's training (on the thinned scan before each step) are the ones the
planner computes on its state, so a CSDM learned from recordings is queried with the inputs it
was trained on. The over-cut check keeps the whole target (the CAD is known everywhere), so
a plane that would cut into the unseen side is still refused.

Why not carry the prepared cloud forward through the fitted planes? It needs the whole
history of a workpiece (a single scan file has none), its error grows with every plane fitted,
and its removal features (sides and top alike) would differ from those measured on scans.
"""

from __future__ import annotations

from pipeline.objects.sampling import thin_evenly
from pipeline.types import Cloud, FloatArray


def state_from_scan(points: FloatArray, n_points: int) -> Cloud:
    """Thin a registered scan ``(N, 3)`` evenly to ``(n_points, 3)``
    (:func:`pipeline.objects.sampling.thin_evenly`: deterministic, the same scan gives the same
    state; a scan of fewer points is returned whole)."""
    return thin_evenly(points, n_points)
