"""CAD of the three workpieces (paper, Fig. 5), built by exact CSG with manifold3d.

Every object is a grey **base** shared by all three, a blue **target** on it and white
**material** over the target that the grinding removes. Two watertight meshes describe it
(SPEC.md, Objects): ``initial = base | target | material`` and ``target = base | target``.

Frame and units (SPEC.md, Units, frames, action): millimetres; the origin is the centre of
the base's bottom face, +z points up through the material. The base's top face is the plane
``z = BASE_TOP_MM``.

The base is a 40 mm rounded-square block whose four corners are scooped by a concave cove
(a circular arc revolved about the z axis): seen from a corner, each side's top edge falls
in a bell from full height at the middle of the side to 3.5 mm at the corner, as in the
paper's renders and the printed part. The top face is the rounded square clipped by a disc,
so its sides are straight in the middle and round at the corners.

Every slope of a target under the material is chosen so that a belt tilted within the
action bounds (roll, pitch in [-25, 25] deg) can lie tangent to it: the planner can finish
the target flush. The functions here are pure: no files, no logging.
"""

from __future__ import annotations

import dataclasses
import math

import manifold3d as mf
import numpy as np
import trimesh

from pipeline.types import FloatArray

OBJECT_NAMES: tuple[str, ...] = ("A", "B", "C")
"""The paper's three objects."""

CIRCLE_SEGMENTS = 128
"""Segments on every full circle (revolve, sphere, cylinder). The chord sag on the largest
circle (the base's 20.5 mm top radius) is 20.5 * (1 - cos(pi / 128)) = 0.006 mm, far below
a 3D printer's 0.1 mm layer, and every binary STL stays under 1 MB."""

CORNER_SEGMENTS = 24
"""Segments on each 90-degree rounded corner of the base outline (sag 0.006 mm at 6 mm)."""

OVERLAP_MM = 1.0
"""Every solid that sits on the base starts this far below the base top, inside the base, so
the unions never meet on coplanar faces (exact CSG handles them, but a transversal overlap
leaves no slivers)."""

# --- base (shared) -------------------------------------------------------------------------

BASE_WIDTH_MM = 40.0
"""Side of the square footprint: a block a UR5e gripper holds comfortably."""

BASE_CORNER_RADIUS_MM = 6.0
"""Radius of the footprint's rounded vertical edges."""

BASE_TOP_MM = 12.0
"""Height of the base's top face: the plane on which every target stands."""

BASE_TOP_RADIUS_MM = 20.5
"""Radius of the disc that clips the top face. Just over half the width (20 mm), so each
side keeps its full height only over its middle 9 mm (|y| < sqrt(20.5^2 - 20^2) = 4.5 mm)
and the top face reads as a disc with four flats, as in the paper's top views."""

BASE_COVE_CORNER_Z_MM = 3.5
"""Height at which the corner cove meets the outermost point of each rounded corner: the
scoop takes 70 % of the base's height at the corners, as in the paper's renders."""

BASE_COVE_RADIUS_MM = 12.0
"""Radius of the concave arc (in the r-z half-plane) that is revolved into the cove. Its
chord, from the top face's rim to the corner, is 10 mm long; a 12 mm arc is hollow by
1.1 mm; it leaves the top face at 83 deg and meets the corner at 33 deg, so the edge of each side
falls in a smooth bell from the middle to the corners."""

# --- object A: spherical dome under a square prism ------------------------------------------

A_DOME_FOOTPRINT_RADIUS_MM = 19.5
"""Radius of the dome's circular footprint on the base top: the top face's inscribed circle
(20 mm) less a 0.5 mm ledge, so the blue disc fills the top face as in the paper."""

A_DOME_HEIGHT_MM = 6.5
"""Cap height of the dome above the base top (crown at z = 18.5). With the 19.5 mm footprint
the sphere's radius is 32.5 mm; over the whole 24 mm prism the tangent plane then needs at
most |pitch| = asin(12 / 32.5) = 21.7 deg and |roll| = 23.4 deg (at the prism's corners),
inside the 25 deg bounds. A 7 mm cap would need 25.2 deg at the corners."""

A_PRISM_WIDTH_MM = 24.0
"""Side of the square material prism, centred on the crown: 60 % of the base, as in the
paper's renders."""

A_MATERIAL_CLEARANCE_MM = 5.0
"""Height of the prism's flat top above the dome's crown (prism top at z = 23.5).
Thick enough that the deepest cut the GCM alone would choose removes more than the
simulator's protective stop allows in one step (V_geom about 3 mm at the default force limit),
so the material must come off in several cuts, as on the paper's printed parts."""

# --- object B: shallow four-facet pyramid under a round puck --------------------------------

B_APEX_RISE_MM = 5.0
"""Height of the pyramid's apex above the base top (apex at z = 17)."""

B_EDGE_RISE_MM = 1.0
"""Height of the target's vertical wall at the middle of each side: the facets fall
4 mm over the 20 mm half-width, a slope of atan(0.2) = 11.3 deg. The target covers the
whole top face, its outline extruded up to the facets, as in the paper's renders."""

B_PUCK_RADIUS_MM = 12.0
"""Radius of the cylindrical material puck, centred on the apex."""

B_MATERIAL_CLEARANCE_MM = 5.0
"""Height of the puck's flat top above the apex (puck top at z = 22); thick for the same reason
as A's."""

# --- object C: faceted, rounded pyramid under a plus-shaped prism ---------------------------

C_TOP_RISE_MM = 7.0
"""Height of the target's rounded top above the base top (top at z = 19)."""

C_FACETS = 8
"""Number of planar facets; facet k faces the azimuth 360 k / 8 deg, so four of them face
the sides of the base and the cross's arms run up their middles."""

C_FACET_SLOPE_DEG = 15.0
"""Slope of every facet: shallow enough for any belt tilt, steep enough to read as a
pyramid. The target's wall at the middle of each side is then 2.94 mm high."""

C_APEX_EXCESS_MM = 1.3
"""How far the sharp apex of the facets would rise above the rounded top: the sphere
rounds off the top 1.3 mm, a cap of about 6 mm radius at the crown."""

C_SPHERE_RADIUS_MM = 60.0
"""Radius of the sphere (centred on the z axis, top at z = 19) that rounds the pyramid.
Its steepest slope inside the top face is asin(20.5 / 60) = 20 deg."""

C_CROSS_ARM_WIDTH_MM = 8.0
"""Width of each arm of the plus-shaped material prism."""

C_CROSS_SPAN_MM = 30.0
"""Tip-to-tip length of each arm; the tips stay 5 mm inside the base's sides."""

C_MATERIAL_CLEARANCE_MM = 5.0
"""Height of the cross's flat top above the target's top (cross top at z = 24); thick for the
same reason as A's."""


@dataclasses.dataclass(frozen=True)
class ObjectMeshes:
    """The two CAD meshes of one object, in mm, object frame.

    Attributes
    ----------
    name : str
        ``"A"``, ``"B"`` or ``"C"``.
    initial : trimesh.Trimesh
        Watertight ``base | target | material``: the workpiece before grinding.
    target : trimesh.Trimesh
        Watertight ``base | target``: the shape to grind down to.
    base_top_mm : float
        Height of the base's top face; points below it belong to the base.
    """

    name: str
    initial: trimesh.Trimesh
    target: trimesh.Trimesh
    base_top_mm: float


# --- small solids ---------------------------------------------------------------------------


def _rounded_square(width: float, radius: float) -> FloatArray:
    """Counter-clockwise outline of a centred square with rounded corners.

    Returns
    -------
    outline : (4 * (CORNER_SEGMENTS + 1), 2) float
    """
    half = width / 2.0 - radius
    pts = []
    for k, (cx, cy) in enumerate([(half, -half), (half, half), (-half, half), (-half, -half)]):
        angles = np.linspace(-np.pi / 2 + k * np.pi / 2, k * np.pi / 2, CORNER_SEGMENTS + 1)
        pts.append(np.column_stack([cx + radius * np.cos(angles), cy + radius * np.sin(angles)]))
    return np.concatenate(pts)


def _prism(outline: FloatArray, z0: float, z1: float) -> mf.Manifold:
    """Extrude a counter-clockwise ``(n, 2)`` outline from ``z = z0`` to ``z = z1``."""
    section = mf.CrossSection([np.asarray(outline, dtype=np.float64)])
    return mf.Manifold.extrude(section, z1 - z0).translate((0.0, 0.0, z0))


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> mf.Manifold:
    """Axis-aligned box ``[x0, x1] x [y0, y1] x [z0, z1]``."""
    return mf.Manifold.cube((x1 - x0, y1 - y0, z1 - z0)).translate((x0, y0, z0))


def _below_plane(solid: mf.Manifold, normal: tuple[float, float, float], point: FloatArray) -> mf.Manifold:
    """Keep the part of ``solid`` with ``n . (p - point) <= 0``, for any non-zero ``normal``."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return solid.trim_by_plane(tuple(-n), float(-n @ np.asarray(point, dtype=np.float64)))


def _sphere(radius: float, centre_z: float) -> mf.Manifold:
    """Sphere of ``radius`` centred at ``(0, 0, centre_z)``."""
    return mf.Manifold.sphere(radius, CIRCLE_SEGMENTS).translate((0.0, 0.0, centre_z))


def _half_space_below(z: float) -> mf.Manifold:
    """A box holding everything of the object below ``z`` (a half-space for our purposes)."""
    big = 4.0 * BASE_WIDTH_MM
    return _box(-big, big, -big, big, -big, z)


def _corner_distance() -> float:
    """Distance from the z axis to the outermost point of a rounded corner, in mm."""
    return math.sqrt(2.0) * (BASE_WIDTH_MM / 2.0 - BASE_CORNER_RADIUS_MM) + BASE_CORNER_RADIUS_MM


def cove_arc(n_points: int = 32) -> FloatArray:
    """The cove's profile in the (r, z) half-plane, from beyond the corner up to the top face.

    A circular arc of radius :data:`BASE_COVE_RADIUS_MM` through the top face's rim
    ``(BASE_TOP_RADIUS_MM, BASE_TOP_MM)`` and the outermost corner point at
    ``z = BASE_COVE_CORNER_Z_MM``, hollow side out (its centre lies outside the base, above
    the corner). It starts 1 mm of arc beyond the corner so the revolved solid clears the
    block there.

    Returns
    -------
    arc : (n_points, 2) float
        ``(r, z)`` points in mm, from outside the corner to the top face's rim.
    """
    top = np.array([BASE_TOP_RADIUS_MM, BASE_TOP_MM])
    corner = np.array([_corner_distance(), BASE_COVE_CORNER_Z_MM])
    chord = corner - top
    half = 0.5 * float(np.linalg.norm(chord))
    u = chord / (2.0 * half)
    outward_up = np.array([-u[1], u[0]]) if -u[1] > 0 else np.array([u[1], -u[0]])
    rho = BASE_COVE_RADIUS_MM
    centre = 0.5 * (top + corner) + np.sqrt(rho * rho - half * half) * outward_up
    a_top = np.arctan2(*(top - centre)[::-1])
    a_corner = np.arctan2(*(corner - centre)[::-1])
    step = 1.0 / rho * np.sign(a_corner - a_top)  # 1 mm of arc past the corner
    angles = np.linspace(a_corner + step, a_top, n_points)
    return centre + rho * np.column_stack([np.cos(angles), np.sin(angles)])


def _base_column(top: float) -> mf.Manifold:
    """The base's plan shape, corner coves included, extruded from ``z = 0`` to ``top``.

    Above the base top the column keeps the top face's outline (vertical walls), which is
    what the targets of B and C stand on.
    """
    block = _prism(_rounded_square(BASE_WIDTH_MM, BASE_CORNER_RADIUS_MM), 0.0, top)
    arc = cove_arc()
    far = float(arc[0, 0]) + 1.0
    profile = np.concatenate(
        [
            [[0.0, -1.0], [far, -1.0], [far, arc[0, 1]]],
            arc,
            [[BASE_TOP_RADIUS_MM, top + 1.0], [0.0, top + 1.0]],
        ]
    )
    keep = mf.Manifold.revolve(mf.CrossSection([profile]), CIRCLE_SEGMENTS)
    return block ^ keep


# --- the three objects ----------------------------------------------------------------------


def _object_a() -> tuple[mf.Manifold, mf.Manifold]:
    a, h = A_DOME_FOOTPRINT_RADIUS_MM, A_DOME_HEIGHT_MM
    radius = (a * a + h * h) / (2.0 * h)
    dome = _sphere(radius, BASE_TOP_MM + h - radius)
    target = _base_column(BASE_TOP_MM + h + 1.0) ^ (dome + _half_space_below(BASE_TOP_MM))
    w = A_PRISM_WIDTH_MM / 2.0
    top = BASE_TOP_MM + h + A_MATERIAL_CLEARANCE_MM
    material = _box(-w, w, -w, w, BASE_TOP_MM - OVERLAP_MM, top)
    return target, target + material


def _object_b() -> tuple[mf.Manifold, mf.Manifold]:
    apex = np.array([0.0, 0.0, BASE_TOP_MM + B_APEX_RISE_MM])
    slope = (B_APEX_RISE_MM - B_EDGE_RISE_MM) / (BASE_WIDTH_MM / 2.0)
    solid = _base_column(apex[2] + 1.0)
    for nx, ny in [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)]:
        # Facet z = apex - slope * (nx x + ny y): keep slope * (n . p_xy) + z <= apex.
        solid = _below_plane(solid, (slope * nx, slope * ny, 1.0), apex)
    target = solid
    top = apex[2] + B_MATERIAL_CLEARANCE_MM
    puck = mf.Manifold.cylinder(
        top - (BASE_TOP_MM - OVERLAP_MM), B_PUCK_RADIUS_MM, circular_segments=CIRCLE_SEGMENTS
    ).translate((0.0, 0.0, BASE_TOP_MM - OVERLAP_MM))
    return target, target + puck


def _object_c() -> tuple[mf.Manifold, mf.Manifold]:
    top_z = BASE_TOP_MM + C_TOP_RISE_MM
    apex = np.array([0.0, 0.0, top_z + C_APEX_EXCESS_MM])
    slope = math.tan(math.radians(C_FACET_SLOPE_DEG))
    solid = _base_column(apex[2] + 1.0)
    for k in range(C_FACETS):
        phi = 2.0 * math.pi * k / C_FACETS
        solid = _below_plane(solid, (slope * math.cos(phi), slope * math.sin(phi), 1.0), apex)
    rounding = _sphere(C_SPHERE_RADIUS_MM, top_z - C_SPHERE_RADIUS_MM) + _half_space_below(BASE_TOP_MM)
    target = solid ^ rounding
    half_w, half_s = C_CROSS_ARM_WIDTH_MM / 2.0, C_CROSS_SPAN_MM / 2.0
    z0, z1 = BASE_TOP_MM - OVERLAP_MM, top_z + C_MATERIAL_CLEARANCE_MM
    cross = _box(-half_s, half_s, -half_w, half_w, z0, z1) + _box(-half_w, half_w, -half_s, half_s, z0, z1)
    return target, target + cross


_BUILDERS = {"A": _object_a, "B": _object_b, "C": _object_c}


def to_trimesh(solid: mf.Manifold) -> trimesh.Trimesh:
    """Convert a manifold3d solid to a trimesh, float64 vertices.

    Returns
    -------
    mesh : trimesh.Trimesh
        ``(V, 3)`` float vertices in mm, ``(F, 3)`` int faces, outward normals.
    """
    mesh = solid.to_mesh64()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=True)


def build_object(name: str) -> ObjectMeshes:
    """Build one of the paper's objects.

    Parameters
    ----------
    name : str
        One of :data:`OBJECT_NAMES`.

    Returns
    -------
    ObjectMeshes
        ``initial`` and ``target`` as watertight meshes in mm, object frame, and the base's
        top height. The same name always gives the same vertices.

    Raises
    ------
    KeyError
        For an unknown name.
    """
    if name not in _BUILDERS:
        raise KeyError(f"unknown object {name!r} (known: {', '.join(OBJECT_NAMES)})")
    target, initial = _BUILDERS[name]()
    return ObjectMeshes(
        name=name, initial=to_trimesh(initial), target=to_trimesh(target), base_top_mm=BASE_TOP_MM
    )


def expected_top_mm(name: str) -> dict[str, float]:
    """Analytic heights of an object, for checks and reports.

    Returns
    -------
    heights : dict
        ``target_top`` (crown, apex or rounded top of the target) and ``material_top``
        (flat top of the material), both z in mm.
    """
    if name == "A":
        target_top = BASE_TOP_MM + A_DOME_HEIGHT_MM
        return {"target_top": target_top, "material_top": target_top + A_MATERIAL_CLEARANCE_MM}
    if name == "B":
        target_top = BASE_TOP_MM + B_APEX_RISE_MM
        return {"target_top": target_top, "material_top": target_top + B_MATERIAL_CLEARANCE_MM}
    if name == "C":
        target_top = BASE_TOP_MM + C_TOP_RISE_MM
        return {"target_top": target_top, "material_top": target_top + C_MATERIAL_CLEARANCE_MM}
    raise KeyError(f"unknown object {name!r} (known: {', '.join(OBJECT_NAMES)})")
