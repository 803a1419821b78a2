"""Stage ``prepare``: even sampling, derived action bounds, config checks and the real CLI."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
import yaml
from scipy.spatial import cKDTree
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import from_mapping
from pipeline.errors import InputError
from pipeline.geometry import chamfer, overcuts
from pipeline.objects.bounds import action_bounds, derive_z_range, support, tilt_grid_normals
from pipeline.objects.preparation import PrepareConfig, object_rng, prepare_object
from pipeline.objects.sampling import farthest_point_indices, sample_surface_even

REPO = Path(__file__).resolve().parents[1]


def _box(extents: tuple[float, float, float], z0: float = 0.0) -> trimesh.Trimesh:
    """A box centred in x and y, standing on ``z = z0``."""
    box = trimesh.creation.box(extents)
    box.apply_translation((0.0, 0.0, z0 + extents[2] / 2))
    return box


def _min_spacing(cloud: np.ndarray) -> float:
    dists, _ = cKDTree(cloud).query(cloud, k=2)
    return float(dists[:, 1].min())


# --- sampling -------------------------------------------------------------------------------


def test_sampling_gives_exactly_d_points_on_the_surface() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    cloud = sample_surface_even(mesh, 300, np.random.default_rng(0), oversample=8)
    assert cloud.shape == (300, 3)
    assert cloud.dtype == np.float64
    # Distance from every point to every triangle, brute force (trimesh.proximity needs rtree).
    triangles = np.repeat(mesh.triangles[None], len(cloud), axis=0).reshape(-1, 3, 3)
    points = np.repeat(cloud, len(mesh.faces), axis=0)
    closest = trimesh.triangles.closest_point(triangles, points)
    dist = np.linalg.norm(closest - points, axis=1).reshape(len(cloud), -1).min(axis=1)
    assert dist.max() < 1e-9
    assert len(np.unique(cloud, axis=0)) == 300


def test_sampling_is_even_compared_with_uniform() -> None:
    mesh = _box((20.0, 20.0, 20.0))
    even = sample_surface_even(mesh, 256, np.random.default_rng(1), oversample=16)
    uniform, _ = trimesh.sample.sample_surface(mesh, 256, seed=np.random.default_rng(1))
    # 256 points on 2400 mm^2 are ~3 mm apart; uniform samples clump to a small fraction of that.
    assert _min_spacing(even) > 5.0 * _min_spacing(np.asarray(uniform))
    assert _min_spacing(even) > 1.0


def test_sampling_same_seed_identical_different_seed_different() -> None:
    mesh = _box((20.0, 10.0, 5.0))
    a = sample_surface_even(mesh, 128, np.random.default_rng(7), oversample=4)
    b = sample_surface_even(mesh, 128, np.random.default_rng(7), oversample=4)
    c = sample_surface_even(mesh, 128, np.random.default_rng(8), oversample=4)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


def test_farthest_point_indices_on_a_line() -> None:
    points = np.stack([np.arange(11.0), np.zeros(11), np.zeros(11)], axis=1)
    assert farthest_point_indices(points, 3, start=0).tolist() == [0, 10, 5]
    with pytest.raises(ValueError):
        farthest_point_indices(points, 12, start=0)


# --- action bounds --------------------------------------------------------------------------


def _box_support(half: tuple[float, float], height: float, normals: np.ndarray) -> np.ndarray:
    """Analytic support of the box ``[-a, a] x [-b, b] x [0, height]`` (normals with n_z > 0)."""
    return half[0] * np.abs(normals[:, 0]) + half[1] * np.abs(normals[:, 1]) + height * normals[:, 2]


def test_tilt_grid_includes_corners_and_zero() -> None:
    normals = tilt_grid_normals((-10.0, 10.0), (-20.0, 20.0), 3)
    assert normals.shape == (9, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert any(np.allclose(n, [0.0, 0.0, 1.0]) for n in normals)
    # Corner roll = 10, pitch = 20: n = (sin p, -sin r cos p, cos r cos p).
    r, p = np.deg2rad(10.0), np.deg2rad(20.0)
    corner = [np.sin(p), -np.sin(r) * np.cos(p), np.cos(r) * np.cos(p)]
    assert any(np.allclose(n, corner) for n in normals)


def test_z_range_of_wide_box_at_zero_tilt_is_its_height() -> None:
    initial, target = _box((40.0, 40.0, 30.0)), _box((40.0, 40.0, 20.0))
    z_lo, z_hi = derive_z_range(initial.vertices, target.vertices, (-10.0, 10.0), (-10.0, 10.0), 3, 0.5)
    # A wide box is lowest at zero tilt: the plane z = 20 rests on its top face.
    assert z_lo == pytest.approx(20.0 - 0.5, abs=1e-12)
    # The initial box reaches highest at a corner tilt.
    corner = tilt_grid_normals((10.0, 10.0 + 1e-9), (10.0, 10.0 + 1e-9), 2)[:1]
    assert z_hi == pytest.approx(float(_box_support((20.0, 20.0), 30.0, corner)[0]), abs=1e-9)


def test_z_range_of_tall_thin_box_is_lowest_when_tilted() -> None:
    # A 2 x 2 x 50 pillar: tilting drops its top corner below 50 (a dome's side does the same).
    initial, target = _box((4.0, 4.0, 60.0)), _box((2.0, 2.0, 50.0))
    normals = tilt_grid_normals((-25.0, 25.0), (-25.0, 25.0), 5)
    expected_lo = _box_support((1.0, 1.0), 50.0, normals).min() - 0.25
    expected_hi = _box_support((2.0, 2.0), 60.0, normals).max()
    z_lo, z_hi = derive_z_range(initial.vertices, target.vertices, (-25.0, 25.0), (-25.0, 25.0), 5, 0.25)
    assert z_lo == pytest.approx(expected_lo, abs=1e-9)
    assert z_hi == pytest.approx(expected_hi, abs=1e-9)
    assert z_lo + 0.25 < 50.0 - 1.0


def test_support_plane_touches_without_over_cutting() -> None:
    target = trimesh.creation.icosphere(subdivisions=2, radius=8.0)
    normals = tilt_grid_normals((-25.0, 25.0), (-25.0, 25.0), 5)
    h = support(target.vertices, normals)
    rolls, pitches = np.meshgrid(np.linspace(-25, 25, 5), np.linspace(-25, 25, 5), indexing="ij")
    at = np.stack([rolls.ravel(), pitches.ravel(), h], axis=1)
    assert not overcuts(target.vertices, at).any()
    assert overcuts(target.vertices, at - [0.0, 0.0, 1e-6]).all()


def test_z_override_replaces_derived_range() -> None:
    box = _box((10.0, 10.0, 10.0))
    bounds = action_bounds(box.vertices, box.vertices, (-25.0, 25.0), (-20.0, 20.0), 5, 0.5, (1.0, 2.0))
    assert bounds.as_dict() == {
        "lower": [-25.0, -20.0, 1.0],
        "upper": [25.0, 20.0, 2.0],
        "z_source": "params",
    }


# --- config ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("section", "fragment"),
    [
        ({"n_points": 8}, "prepare.n_points = 8 is out of range"),
        ({"seed": -1}, "prepare.seed"),
        ({"oversample": 0}, "prepare.oversample"),
        ({"roll_bounds_deg": [10.0, -10.0]}, "prepare.roll_bounds_deg must have lo < hi"),
        ({"pitch_bounds_deg": [-95.0, 25.0]}, "prepare.pitch_bounds_deg[0] = -95.0 is out of range"),
        ({"tilt_grid": 1}, "prepare.tilt_grid"),
        ({"z_margin_mm": -1.0}, "prepare.z_margin_mm"),
        ({"z_bounds_mm": {"A": [5.0, 5.0]}}, "prepare.z_bounds_mm.A must have lo < hi"),
        ({"n_point": 100}, "unknown key 'prepare.n_point'"),
    ],
)
def test_config_rejects_bad_values(section: dict[str, object], fragment: str) -> None:
    with pytest.raises(InputError, match=r"params\.yaml: ") as info:
        from_mapping(PrepareConfig, section, "prepare", "params.yaml")
    assert fragment in str(info.value)


def test_config_defaults() -> None:
    config = from_mapping(PrepareConfig, {}, "prepare", "params.yaml")
    assert (config.n_points, config.seed, config.oversample, config.tilt_grid) == (2048, 0, 16, 21)
    assert config.roll_bounds_deg == config.pitch_bounds_deg == (-25.0, 25.0)
    assert config.z_margin_mm == 0.5
    assert config.z_bounds_mm == {}


# --- pure core ------------------------------------------------------------------------------


def test_prepare_object_core() -> None:
    config = PrepareConfig(n_points=64, oversample=4, tilt_grid=3)
    initial, target = _box((40.0, 40.0, 30.0)), _box((40.0, 40.0, 20.0))
    prepared = prepare_object("X", initial, target, config, object_rng(0, "X"))
    assert prepared.initial.shape == prepared.target.shape == (64, 3)
    meta = prepared.meta
    assert meta["object"] == "X"
    assert meta["volumes_mm3"] == {"initial": pytest.approx(48000.0), "target": pytest.approx(32000.0)}
    assert meta["initial_shape_error"] == pytest.approx(float(chamfer(prepared.initial, prepared.target)))
    assert meta["cloud_bounds"]["target"]["max"][2] <= 20.0 + 1e-9
    assert meta["action_bounds"]["lower"] == [-25.0, -25.0, pytest.approx(19.5)]
    assert meta["action_bounds"]["z_source"] == "derived"
    json.dumps(meta)  # JSON-ready


def test_object_generators_depend_on_seed_and_name_only() -> None:
    assert object_rng(0, "A").random() == object_rng(0, "A").random()
    assert object_rng(0, "A").random() != object_rng(0, "B").random()
    assert object_rng(0, "A").random() != object_rng(1, "A").random()


# --- the CLI --------------------------------------------------------------------------------

runner = CliRunner()
SMALL = {"n_points": 64, "oversample": 4, "tilt_grid": 5}


def _write_params(root: Path, objects: Mapping[str, object] | None, prepare: Mapping[str, object]) -> Path:
    data: dict[str, object] = {"prepare": prepare}
    if objects is not None:
        data["objects"] = objects
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture
def project(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A tiny project: objects P (STL) and Q (OBJ initial, PLY target); cwd is its root."""
    (tmp_path / "objects").mkdir()
    _box((40.0, 40.0, 30.0)).export(tmp_path / "objects/P_initial.stl")
    _box((40.0, 40.0, 20.0)).export(tmp_path / "objects/P_target.stl")
    _box((30.0, 30.0, 25.0)).export(tmp_path / "objects/Q_initial.obj")
    _box((20.0, 20.0, 15.0)).export(tmp_path / "objects/Q_target.ply")
    objects = {
        "P": {"initial": "objects/P_initial.stl", "target": "objects/P_target.stl", "base_top_mm": 12.0},
        "Q": {"initial": "objects/Q_initial.obj", "target": "objects/Q_target.ply"},
    }
    _write_params(tmp_path, objects, SMALL)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _run(*args: str):  # -> click.testing.Result
    return runner.invoke(app, ["prepare", "--out-dir", "clouds", *args])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _untouched(folder: Path) -> dict[str, tuple[bytes, int, int]]:
    """Bytes, inode and mtime of every file: an atomic rewrite, even of equal bytes, changes the inode."""
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_ino, p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_cli_writes_clouds_and_metadata(project: Path) -> None:
    result = _run()
    assert result.exit_code == 0, result.output
    assert "Traceback" not in result.output
    for name in ("P", "Q"):
        folder = project / "clouds" / name
        assert sorted(p.name for p in folder.iterdir()) == ["initial.ply", "meta.json", "target.ply"]
        for kind in ("initial", "target"):
            pcd = o3d.io.read_point_cloud(folder / f"{kind}.ply")
            assert len(pcd.points) == 64
        meta = json.loads((folder / "meta.json").read_text(encoding="utf-8"))
        assert meta["object"] == name and meta["n_points"] == 64 and meta["seed"] == 0
        assert meta["initial_mesh"].startswith(f"objects/{name}_initial")
        assert set(meta["action_bounds"]) >= {"lower", "upper", "z_source"}
        lo, hi = meta["action_bounds"]["lower"], meta["action_bounds"]["upper"]
        assert lo[:2] == [-25.0, -25.0] and hi[:2] == [25.0, 25.0] and lo[2] < hi[2]
    p_meta = json.loads((project / "clouds/P/meta.json").read_text(encoding="utf-8"))
    assert p_meta["base_top_mm"] == 12.0
    assert p_meta["action_bounds"]["lower"][2] == pytest.approx(19.5)
    assert "base_top_mm" not in json.loads((project / "clouds/Q/meta.json").read_text(encoding="utf-8"))


def test_cli_is_reproducible_and_objects_independent(project: Path) -> None:
    assert _run("--object", "P").exit_code == 0
    alone = _snapshot(project / "clouds" / "P")
    assert _run().exit_code == 0  # now P and Q
    assert _snapshot(project / "clouds" / "P") == alone
    _write_params(
        project, yaml.safe_load((project / "params.yaml").read_text())["objects"], {**SMALL, "seed": 1}
    )
    assert _run("--object", "P").exit_code == 0
    assert _snapshot(project / "clouds" / "P")["initial.ply"] != alone["initial.ply"]


def test_cli_z_override(project: Path) -> None:
    objects = yaml.safe_load((project / "params.yaml").read_text())["objects"]
    _write_params(project, objects, {**SMALL, "z_bounds_mm": {"Q": [10.0, 30.0]}})
    assert _run().exit_code == 0
    meta = json.loads((project / "clouds/Q/meta.json").read_text(encoding="utf-8"))
    assert meta["action_bounds"]["lower"][2] == 10.0 and meta["action_bounds"]["upper"][2] == 30.0
    assert meta["action_bounds"]["z_source"] == "params"


def _break_missing(root: Path) -> str:
    (root / "objects/Q_target.ply").unlink()
    return "objects/Q_target.ply: mesh file not found"


def _break_corrupt(root: Path) -> str:
    (root / "objects/Q_initial.obj").write_bytes(np.random.default_rng(0).bytes(2000))
    return "objects/Q_initial.obj: cannot be parsed"


def _break_empty(root: Path) -> str:
    (root / "objects/Q_initial.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n", encoding="utf-8")
    return "objects/Q_initial.obj: no triangles"


def _break_open(root: Path) -> str:
    box = _box((20.0, 20.0, 15.0))
    trimesh.Trimesh(box.vertices, box.faces[:-1], process=False).export(root / "objects/Q_target.ply")
    return "objects/Q_target.ply: not watertight (3 open edges)"


def _break_outside(root: Path) -> str:
    _box((20.0, 20.0, 40.0)).export(root / "objects/Q_target.ply")  # taller than Q_initial
    return "objects/Q_target.ply: target is not inside the initial shape Q_initial.obj"


def _break_params(root: Path) -> str:
    objects = yaml.safe_load((root / "params.yaml").read_text())["objects"]
    _write_params(root, objects, {**SMALL, "n_points": 3})
    return "params.yaml: prepare.n_points = 3 is out of range"


def _break_no_objects(root: Path) -> str:
    _write_params(root, None, SMALL)
    return "params.yaml: no 'objects' section"


def _break_entry(root: Path) -> str:
    objects = yaml.safe_load((root / "params.yaml").read_text())["objects"]
    del objects["Q"]["target"]
    _write_params(root, objects, SMALL)
    return "params.yaml: objects.Q.target is required"


BREAKERS = {
    "missing": _break_missing,
    "corrupt": _break_corrupt,
    "empty": _break_empty,
    "open": _break_open,
    "outside": _break_outside,
    "params": _break_params,
    "no_objects": _break_no_objects,
    "entry": _break_entry,
}


@pytest.mark.parametrize("kind", sorted(BREAKERS))
def test_cli_bad_input_is_one_line_and_leaves_outputs(project: Path, kind: str) -> None:
    assert _run().exit_code == 0
    before = _untouched(project / "clouds")
    expected = BREAKERS[kind](project)
    result = _run()
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.output.strip().splitlines()
    assert lines == [lines[0]] and lines[0].startswith(f"error: {expected}"), result.output
    # P comes first and is good, yet nothing was rewritten: every mesh is checked first.
    assert _untouched(project / "clouds") == before


def test_cli_unknown_object(project: Path) -> None:
    assert _run().exit_code == 0
    before = _untouched(project / "clouds")
    result = _run("--object", "P", "--object", "Z")
    assert result.exit_code == 2
    assert result.output.strip() == "error: params.yaml: unknown object 'Z' (known: P, Q)"
    assert _untouched(project / "clouds") == before


REAL = [REPO / "data" / "objects" / f"{name}_{kind}.stl" for name in "ABC" for kind in ("initial", "target")]


def test_cli_on_real_objects(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if not all(p.is_file() for p in REAL):
        pytest.skip("data/objects/{A,B,C}_{initial,target}.stl not generated yet")
    monkeypatch.chdir(REPO)
    result = runner.invoke(app, ["prepare", "--params", "params.yaml", "--out-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    n_points = yaml.safe_load((REPO / "params.yaml").read_text())["prepare"]["n_points"]
    for name in "ABC":
        meta = json.loads((tmp_path / name / "meta.json").read_text(encoding="utf-8"))
        assert len(o3d.io.read_point_cloud(tmp_path / name / "target.ply").points) == n_points
        z_lo, z_hi = meta["action_bounds"]["lower"][2], meta["action_bounds"]["upper"][2]
        assert z_lo < z_hi
        assert meta["cloud_bounds"]["initial"]["max"][2] <= z_hi + 1e-9
        assert meta["volumes_mm3"]["target"] < meta["volumes_mm3"]["initial"]
        assert meta["initial_shape_error"] > 0.0
