"""Array aliases shared by the whole package.

Every alias is a float64 or bool numpy array; the shape lives in the name and in the
docstrings that use it (as trimesh and mbrl-lib do).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

Cloud = FloatArray
"""``(D, 3)`` surface point cloud in millimetres, object frame."""

Clouds = FloatArray
"""``(K, D, 3)`` batch of K clouds."""

Actions = FloatArray
"""``(K, 3)`` actions ``[roll_deg, pitch_deg, z_mm]``; a single action is ``(3,)``."""

ActionSequences = FloatArray
"""``(K, H, 3)`` candidate action sequences for MPC."""

Normals = FloatArray
"""``(K, 3)`` unit plane normals."""
