"""The CAD of objects A, B and C: watertight solids with the dimensions the module states."""

from __future__ import annotations

import math

import manifold3d as mf
import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.objects import cad


@pytest.fixture(scope="module")
def built() -> dict[str, cad.ObjectMeshes]:
    return {name: cad.build_object(name) for name in cad.OBJECT_NAMES}


def _manifold(mesh: trimesh.Trimesh) -> mf.Manifold:
    return mf.Manifold(
        mf.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )


@pytest.mark.parametrize("name", cad.OBJECT_NAMES)
def test_meshes_are_watertight_solids(built: dict[str, cad.ObjectMeshes], name: str) -> None:
    for mesh in (built[name].initial, built[name].target):
        assert mesh.is_watertight
        assert mesh.is_winding_consistent
        assert mesh.is_volume
        assert mesh.volume > 0
        assert len(mesh.split(only_watertight=False)) == 1  # one piece


@pytest.mark.parametrize("name", cad.OBJECT_NAMES)
def test_target_inside_initial_and_material_positive(built: dict[str, cad.ObjectMeshes], name: str) -> None:
    obj = built[name]
    initial, target = _manifold(obj.initial), _manifold(obj.target)
    assert initial.status() == mf.Error.NoError and target.status() == mf.Error.NoError
    outside = (target - initial).volume()
    assert outside <= 1e-6 * target.volume()
    material = (initial - target).volume()
    assert material > 0.05 * obj.initial.volume  # a real layer to grind, not a sliver
    assert material == pytest.approx(obj.initial.volume - obj.target.volume, rel=1e-3)


@pytest.mark.parametrize("name", cad.OBJECT_NAMES)
def test_bounding_boxes(built: dict[str, cad.ObjectMeshes], name: str) -> None:
    obj = built[name]
    heights = cad.expected_top_mm(name)
    half = cad.BASE_WIDTH_MM / 2.0
    for mesh, top in ((obj.initial, heights["material_top"]), (obj.target, heights["target_top"])):
        np.testing.assert_allclose(mesh.bounds[0], [-half, -half, 0.0], atol=1e-6)
        np.testing.assert_allclose(mesh.bounds[1, :2], [half, half], atol=1e-6)
        assert mesh.bounds[1, 2] == pytest.approx(top, abs=1e-6)
    assert obj.base_top_mm == cad.BASE_TOP_MM == 12.0


def test_analytic_heights() -> None:
    assert cad.expected_top_mm("A") == {"target_top": 18.5, "material_top": 23.5}
    assert cad.expected_top_mm("B") == {"target_top": 17.0, "material_top": 22.0}
    assert cad.expected_top_mm("C") == {"target_top": 19.0, "material_top": 24.0}


def _top_z(mesh: trimesh.Trimesh, xy: tuple[float, float]) -> float:
    """Height of the highest surface point above ``xy`` (a vertical line through the mesh)."""
    tri = mesh.triangles  # (F, 3, 3)
    a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    p = np.asarray(xy, dtype=np.float64)
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    u = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    v = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    inside = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = tri[:, 0, 2] + u * (tri[:, 1, 2] - tri[:, 0, 2]) + v * (tri[:, 2, 2] - tri[:, 0, 2])
    return float(np.max(z[inside]))


def test_base_profile(built: dict[str, cad.ObjectMeshes]) -> None:
    half = cad.BASE_WIDTH_MM / 2.0
    corner_r = cad.BASE_CORNER_RADIUS_MM * (1.0 - 1.0 / math.sqrt(2.0))
    corner = half - corner_r - 0.05
    a = built["A"].target
    # Full height in the middle of a side; at the corner the cove scoops it down to 3.5 mm.
    # (A's dome leaves the top face bare there.)
    assert _top_z(a, (corner, corner)) == pytest.approx(cad.BASE_COVE_CORNER_Z_MM, abs=0.3)
    assert _top_z(a, (0.0, half - 0.05)) == pytest.approx(cad.BASE_TOP_MM, abs=1e-6)
    arc = cad.cove_arc()
    np.testing.assert_allclose(arc[-1], [cad.BASE_TOP_RADIUS_MM, cad.BASE_TOP_MM], atol=1e-9)
    centre_dist = np.linalg.norm(arc - arc.mean(axis=0), axis=1)
    assert np.all(np.diff(arc[:, 0]) < 0) and np.all(np.diff(arc[:, 1]) > 0)  # up and inward
    assert centre_dist.max() < cad.BASE_COVE_RADIUS_MM
    # Hollow: the arc's middle lies inside the straight chord (below-left of it).
    chord_mid = 0.5 * (arc[0] + arc[-1])
    assert arc[len(arc) // 2, 0] + arc[len(arc) // 2, 1] < chord_mid.sum()


def test_target_shapes(built: dict[str, cad.ObjectMeshes]) -> None:
    # A: a spherical cap on the top face; its crown 6.5 mm above it.
    a = built["A"].target
    rad = (19.5**2 + 6.5**2) / (2 * 6.5)
    for r in (0.0, 8.0, 15.0):
        want = 18.5 - rad + math.sqrt(rad**2 - r**2)
        assert _top_z(a, (r, 0.0)) == pytest.approx(want, abs=0.05)
    # B: four planes z = 17 - 0.2 max(|x|, |y|), edges on the diagonals.
    b = built["B"].target
    for x, y in [(0.0, 0.0), (10.0, 3.0), (-6.0, 12.0), (13.0, -13.0), (19.0, 0.0)]:
        assert _top_z(b, (x, y)) == pytest.approx(17.0 - 0.2 * max(abs(x), abs(y)), abs=1e-6)
    # C: rounded crown at 19, facets of 15 degrees lower down.
    c = built["C"].target
    assert _top_z(c, (0.0, 0.0)) == pytest.approx(19.0, abs=0.02)
    slope = math.tan(math.radians(cad.C_FACET_SLOPE_DEG))
    assert _top_z(c, (12.0, 0.0)) == pytest.approx(19.0 + 1.3 - slope * 12.0, abs=1e-6)


def test_materials_cover_their_targets(built: dict[str, cad.ObjectMeshes]) -> None:
    assert _top_z(built["A"].initial, (11.0, 11.0)) == pytest.approx(23.5)
    assert _top_z(built["A"].initial, (13.0, 0.0)) < 18.5  # outside the prism: dome
    assert _top_z(built["B"].initial, (11.5, 0.0)) == pytest.approx(22.0)
    assert _top_z(built["B"].initial, (0.0, 12.5)) < 17.0
    assert _top_z(built["C"].initial, (14.5, 3.5)) == pytest.approx(24.0)
    assert _top_z(built["C"].initial, (8.0, 8.0)) < 19.0  # between the arms: target


def test_unknown_object() -> None:
    with pytest.raises(KeyError, match="unknown object"):
        cad.build_object("D")


def test_deterministic() -> None:
    for name in cad.OBJECT_NAMES:
        one, two = cad.build_object(name), cad.build_object(name)
        np.testing.assert_array_equal(one.initial.vertices, two.initial.vertices)
        np.testing.assert_array_equal(one.target.faces, two.target.faces)


def test_cli_writes_six_stl_files(tmp_path) -> None:
    result = CliRunner().invoke(app, ["objects", "--out-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == [f"{n}_{k}.stl" for n in cad.OBJECT_NAMES for k in ("initial", "target")]
    for path in tmp_path.iterdir():
        assert path.stat().st_size < 1_500_000
        assert path.read_bytes()[:5] != b"solid"  # binary STL
        mesh = trimesh.load_mesh(path)
        assert mesh.is_watertight and mesh.volume > 0


def test_cli_rejects_unknown_name(tmp_path) -> None:
    result = CliRunner().invoke(app, ["objects", "A", "Q", "--out-dir", str(tmp_path)])
    assert result.exit_code == 2
    assert "unknown object 'Q'" in result.output
    assert "Traceback" not in result.output
    assert not any(tmp_path.iterdir())
