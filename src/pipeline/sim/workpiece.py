"""The robot cell's workpiece: an exact solid (manifold3d), cut by planes ``n.p = z``.

:class:`Workpiece` measures what a plane would remove without cutting (:class:`Removal`: the
volume, the contact area, i.e. the cross-section of the solid by the plane, the removed piece's
bounding box in the plane frame and the cut face's centroid) and cuts it; the cell's physics
(:mod:`pipeline.sim.robot_cell`) turns that removal into forces and a deviation.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import trimesh

from pipeline.geometry.planes import plane_frames
from pipeline.objects.cad import to_trimesh
from pipeline.types import FloatArray

CONTACT_VOLUME_MM3 = 1e-6
"""A plane that removes less than this touches nothing. Exact CSG of a plane through a vertex
or along a face leaves round-off slivers (about 1e-12 mm^3 on a part of tens of mm); the
lightest real contact, 0.01 mm over 1 mm^2, removes 1e-2 mm^3."""


@dataclass(frozen=True)
class Removal:
    """What one plane removes from the solid, measured exactly."""

    volume_mm3: float
    contact_area_mm2: float
    """Area of the cut face: the cross-section of the solid by the plane."""
    width_mm: float
    """Extent of the removed piece along ``e1`` of :func:`plane_frames`."""
    height_mm: float
    """Extent along ``e2``."""
    depth_mm: float
    """Largest height of the removed piece above the plane (along ``n``)."""
    contact_centroid_mm: FloatArray
    """``(3,)`` centroid of the cut face, workpiece frame (the origin where there is none)."""

    @property
    def contact(self) -> bool:
        return self.volume_mm3 > CONTACT_VOLUME_MM3 and self.contact_area_mm2 > 0.0

    @property
    def mean_depth_mm(self) -> float:
        """``V = volume / A``, mm; 0 without contact."""
        return self.volume_mm3 / self.contact_area_mm2 if self.contact else 0.0

    @property
    def features(self) -> FloatArray:
        """``(5,)`` ``[V, A, w, h, d]`` (mm, mm^2, mm, mm, mm); all 0 without contact."""
        if not self.contact:
            return np.zeros(5)
        v = self.mean_depth_mm
        return np.array([v, self.contact_area_mm2, self.width_mm, self.height_mm, self.depth_mm])


def to_manifold(mesh: trimesh.Trimesh) -> mf.Manifold:
    """The exact solid of a watertight mesh; ValueError for one manifold3d rejects."""
    solid = mf.Manifold(
        mf.Mesh64(
            vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint64),
        )
    )
    if solid.status() != mf.Error.NoError or solid.is_empty():
        raise ValueError(f"mesh is not a closed manifold solid ({solid.status()})")
    return solid


class Workpiece:
    """The true shape: an exact solid, cut by planes ``n.p = z`` (SPEC.md, Units, frames, action)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        self.initial = to_manifold(mesh)
        self.solid = self.initial
        self._mesh: trimesh.Trimesh | None = None

    def reset(self) -> None:
        self.solid, self._mesh = self.initial, None

    def removal(self, action: FloatArray) -> Removal:
        """What the plane ``action = [roll, pitch, z]`` would remove, without cutting."""
        frame = plane_frames(np.asarray(action, dtype=np.float64))
        z = float(action[2])
        piece, _ = self.solid.split_by_plane(tuple(frame[2]), z)
        volume = float(piece.volume())
        to_plane = np.zeros((3, 4))
        to_plane[:, :3] = frame  # rows e1, e2, n: the plane frame's coordinates of a point
        section = self.solid.transform(to_plane).slice(z)
        area = float(section.area())
        if volume <= CONTACT_VOLUME_MM3 or area <= 0.0:
            return Removal(volume, area, 0.0, 0.0, 0.0, np.zeros(3))
        uvw = np.asarray(piece.to_mesh64().vert_properties, dtype=np.float64)[:, :3] @ frame.T
        extent = np.ptp(uvw, axis=0)
        centre = np.zeros(2)
        for ring in section.to_polygons():  # shoelace; holes wind the other way and subtract
            p, q = np.asarray(ring, dtype=np.float64), np.roll(np.asarray(ring, dtype=np.float64), -1, 0)
            cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
            centre += ((p + q) * cross[:, None]).sum(axis=0) / 6.0
        centroid = np.array([*(centre / area), z]) @ frame
        return Removal(volume, area, float(extent[0]), float(extent[1]), float(uvw[:, 2].max() - z), centroid)

    def cut(self, action: FloatArray) -> None:
        """Remove everything with ``n.p > z``: keep ``n.p <= z`` (manifold3d keeps the side the
        normal points to, so trim by ``-n`` at offset ``-z``)."""
        n = plane_frames(np.asarray(action, dtype=np.float64))[2]
        self.solid, self._mesh = self.solid.trim_by_plane(tuple(-n), -float(action[2])), None

    def mesh(self) -> trimesh.Trimesh:
        """The current solid as a watertight trimesh, mm (cached until the next cut)."""
        if self._mesh is None:
            self._mesh = to_trimesh(self.solid)
        return self._mesh
