"""Loading and checking CAD meshes (pipeline.io.meshes): every bad input is one clear InputError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.errors import InputError
from pipeline.io.meshes import check_inside, load_mesh


def _box(extents: tuple[float, float, float], z0: float = 0.0) -> trimesh.Trimesh:
    """A box centred in x and y, standing on ``z = z0``."""
    box = trimesh.creation.box(extents)
    box.apply_translation((0.0, 0.0, z0 + extents[2] / 2))
    return box


def _raises(path: Path, fragment: str) -> InputError:
    with pytest.raises(InputError) as info:
        load_mesh(path)
    message = str(info.value)
    assert str(path) in message
    assert fragment in message
    assert "\n" not in message
    return info.value


@pytest.mark.parametrize("ext", ["stl", "obj", "ply"])
def test_load_good_mesh_each_format(tmp_path: Path, ext: str) -> None:
    path = tmp_path / f"box.{ext}"
    _box((10.0, 20.0, 30.0)).export(path)
    mesh = load_mesh(path)
    assert mesh.is_watertight
    assert len(mesh.vertices) == 8
    assert mesh.volume == pytest.approx(6000.0)


def test_obj_with_normals_and_uvs_is_merged_watertight(tmp_path: Path) -> None:
    # Exporters often split vertices by normal or UV; the loader merges them by position.
    path = tmp_path / "box.obj"
    box = _box((10.0, 10.0, 10.0))
    path.write_text(trimesh.exchange.obj.export_obj(box, include_normals=True), encoding="utf-8")
    assert load_mesh(path).is_watertight


def test_missing_file(tmp_path: Path) -> None:
    _raises(tmp_path / "nope.stl", "mesh file not found")


def test_unknown_format(tmp_path: Path) -> None:
    path = tmp_path / "part.step"
    path.write_text("ISO-10303-21;\n", encoding="utf-8")
    _raises(path, "unknown mesh format")


@pytest.mark.parametrize("ext", ["stl", "obj", "ply"])
def test_garbage_bytes_cannot_be_parsed(tmp_path: Path, ext: str) -> None:
    path = tmp_path / f"garbage.{ext}"
    path.write_bytes(np.random.default_rng(0).bytes(1000))
    _raises(path, "cannot be parsed")


def test_text_that_is_not_stl(tmp_path: Path) -> None:
    path = tmp_path / "notes.stl"
    path.write_text("hello, this is not a mesh\n", encoding="utf-8")
    _raises(path, "cannot be parsed")


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.stl"
    path.write_bytes(b"")
    _raises(path, "no triangles")


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("zero.stl", b"\0" * 80 + (0).to_bytes(4, "little")),  # binary STL with 0 triangles
        ("ascii.stl", b"solid empty\nendsolid empty\n"),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"),  # vertices, no faces
    ],
)
def test_no_triangles(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    _raises(path, "no triangles")


def test_point_cloud_ply_has_no_triangles(tmp_path: Path) -> None:
    path = tmp_path / "points.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(path)
    _raises(path, "no triangles")


def test_open_box_is_not_watertight(tmp_path: Path) -> None:
    box = _box((10.0, 10.0, 10.0))
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    path = tmp_path / "open.stl"
    holed.export(path)
    _raises(path, "not watertight (3 open edges)")


def test_nan_vertex(tmp_path: Path) -> None:
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", encoding="utf-8")
    _raises(path, "NaN or infinite")


def test_inside_out_mesh(tmp_path: Path) -> None:
    box = _box((10.0, 10.0, 10.0))
    path = tmp_path / "inverted.stl"
    trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False).export(path)
    _raises(path, "inside out")


def test_target_inside_initial_with_shared_base() -> None:
    initial = _box((40.0, 40.0, 30.0))
    target = _box((40.0, 40.0, 20.0))  # shares the bottom face and the sides' lower part
    assert check_inside(initial, target, "i.stl", "t.stl") == pytest.approx(0.0, abs=1e-6)


def test_target_protruding_is_rejected() -> None:
    initial = _box((40.0, 40.0, 30.0))
    target = _box((40.0, 40.0, 20.0))
    target.apply_translation((5.0, 0.0, 0.0))  # 5 x 40 x 20 = 4000 mm^3 outside
    with pytest.raises(InputError) as info:
        check_inside(initial, target, "dir/i.stl", "dir/t.stl")
    message = str(info.value)
    assert message.startswith("dir/t.stl: target is not inside the initial shape i.stl")
    assert "4000 mm^3" in message


def test_tiny_protrusion_beyond_tolerance_is_rejected() -> None:
    initial = _box((40.0, 40.0, 30.0))
    target = _box((40.0, 40.0, 30.001))  # 1.6 mm^3 of 48 cm^3 sticks out: 3e-5 > rtol
    with pytest.raises(InputError, match="not inside"):
        check_inside(initial, target, "i.stl", "t.stl")
