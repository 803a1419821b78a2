"""Pure, batched geometry: cutting planes, the Geometric Cutting Model, Chamfer, over-cut.

Nothing here reads files, logs or knows about MLflow; every function takes arrays and
returns arrays, with shapes in its docstring.
"""

from pipeline.geometry.chamfer import chamfer, chamfer_bruteforce, nearest_sq_dists
from pipeline.geometry.gcm import (
    cut_heights,
    overcuts,
    psi_c,
    psi_s,
    removal_features,
)
from pipeline.geometry.planes import action_to_plane, plane_frames

__all__ = [
    "action_to_plane",
    "chamfer",
    "chamfer_bruteforce",
    "cut_heights",
    "nearest_sq_dists",
    "overcuts",
    "plane_frames",
    "psi_c",
    "psi_s",
    "removal_features",
]
