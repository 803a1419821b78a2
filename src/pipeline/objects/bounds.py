"""Per-object action bounds ``[roll, pitch, z]`` (SPEC.md, Units, frames, action).

Roll and pitch bounds come from params (the paper's table: [-25, 25] deg). The z range is
derived from the meshes through their support function ``h(n) = max_v n.v``, exact for a
polyhedron: over a grid of allowed tilts,

- ``z_lo = min_n h_target(n) - margin``: a little below the deepest plane that still touches
  the target without cutting it at some allowed tilt (a plane tangent to the side of a dome
  lies lower than the crown);
- ``z_hi = max_n h_initial(n)``: the top of the material; a plane above it removes nothing
  at any tilt.

Planes that would over-cut stay in the range; the cost and the over-cut check deal with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.planes import action_to_plane
from pipeline.types import FloatArray, Normals


@dataclass(frozen=True)
class ActionBounds:
    """Box of allowed actions ``[roll_deg, pitch_deg, z_mm]`` for one object."""

    lower: tuple[float, float, float]
    """``[roll_lo, pitch_lo, z_lo]``."""
    upper: tuple[float, float, float]
    """``[roll_hi, pitch_hi, z_hi]``."""
    z_source: str
    """``"derived"`` (from the meshes) or ``"params"`` (``prepare.z_bounds_mm``)."""

    def as_dict(self) -> dict[str, object]:
        """JSON form: ``{"lower": [3], "upper": [3], "z_source": str}``."""
        return {"lower": list(self.lower), "upper": list(self.upper), "z_source": self.z_source}


def tilt_grid_normals(
    roll_bounds: tuple[float, float], pitch_bounds: tuple[float, float], n_per_axis: int
) -> Normals:
    """Plane normals over an even grid of tilts, corners included.

    Parameters
    ----------
    roll_bounds, pitch_bounds : (2,) float
        ``[lo, hi]`` in degrees.
    n_per_axis : int
        Tilts per axis, at least 2 (both ends).

    Returns
    -------
    normals : (n_per_axis ** 2, 3) float
        Unit normals ``Rx(roll) Ry(pitch) [0, 0, 1]``.
    """
    if n_per_axis < 2:
        raise ValueError(f"need at least 2 tilts per axis (both ends), got {n_per_axis}")
    rolls = np.linspace(roll_bounds[0], roll_bounds[1], n_per_axis)
    pitches = np.linspace(pitch_bounds[0], pitch_bounds[1], n_per_axis)
    r, p = np.meshgrid(rolls, pitches, indexing="ij")
    actions = np.stack([r.ravel(), p.ravel(), np.zeros(r.size)], axis=1)
    normals, _ = action_to_plane(actions)
    return normals


def support(vertices: FloatArray, normals: Normals) -> FloatArray:
    """Support function ``h(n) = max_v n.v`` of a vertex set.

    Parameters
    ----------
    vertices : (V, 3) float
        Mesh vertices, mm.
    normals : (K, 3) float
        Unit directions.

    Returns
    -------
    h : (K,) float
        In mm: the plane ``n.p = h(n)`` touches the shape and cuts none of it.
    """
    v = np.asarray(vertices, dtype=np.float64)
    return (np.asarray(normals, dtype=np.float64) @ v.T).max(axis=1)


def derive_z_range(
    initial_vertices: FloatArray,
    target_vertices: FloatArray,
    roll_bounds: tuple[float, float],
    pitch_bounds: tuple[float, float],
    tilt_grid: int,
    z_margin_mm: float,
) -> tuple[float, float]:
    """The z range ``(z_lo, z_hi)`` in mm from the two meshes (see the module docstring).

    Parameters
    ----------
    initial_vertices : (Vi, 3) float
    target_vertices : (Vt, 3) float
    roll_bounds, pitch_bounds : (2,) float
        Allowed tilts, degrees.
    tilt_grid : int
        Tilts per axis, corners included.
    z_margin_mm : float
        How far ``z_lo`` lies below the deepest touching plane.

    Returns
    -------
    z_lo, z_hi : float
    """
    normals = tilt_grid_normals(roll_bounds, pitch_bounds, tilt_grid)
    z_lo = float(support(target_vertices, normals).min()) - z_margin_mm
    z_hi = float(support(initial_vertices, normals).max())
    if not z_lo < z_hi:
        raise ValueError(f"derived z range is empty: [{z_lo:.6g}, {z_hi:.6g}] mm")
    return z_lo, z_hi


def action_bounds(
    initial_vertices: FloatArray,
    target_vertices: FloatArray,
    roll_bounds: tuple[float, float],
    pitch_bounds: tuple[float, float],
    tilt_grid: int,
    z_margin_mm: float,
    z_override: tuple[float, float] | None = None,
) -> ActionBounds:
    """Action bounds for one object; ``z_override`` (from params) replaces the derived z range.

    Parameters and units as :func:`derive_z_range`; ``z_override`` is ``(lo, hi)`` in mm.
    """
    if z_override is not None:
        z_lo, z_hi = float(z_override[0]), float(z_override[1])
        if not z_lo < z_hi:
            raise ValueError(f"z range must have lo < hi, got [{z_lo}, {z_hi}]")
        source = "params"
    else:
        z_lo, z_hi = derive_z_range(
            initial_vertices, target_vertices, roll_bounds, pitch_bounds, tilt_grid, z_margin_mm
        )
        source = "derived"
    return ActionBounds(
        lower=(float(roll_bounds[0]), float(pitch_bounds[0]), z_lo),
        upper=(float(roll_bounds[1]), float(pitch_bounds[1]), z_hi),
        z_source=source,
    )
