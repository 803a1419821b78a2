"""Rendering clouds to PNG: colours, size, both backends, the fallback and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import InputError
from pipeline.io.clouds import write_cloud
from pipeline.objects.cad import BASE_TOP_MM, build_object
from pipeline.objects.sampling import sample_surface_even
from pipeline.viz import render


@pytest.fixture(scope="module")
def clouds() -> dict[str, np.ndarray]:
    """Independent 2048-point samplings of object A's meshes, as ``grind prepare`` draws them."""
    obj = build_object("A")
    rng = np.random.default_rng(0)
    return {
        "initial": sample_surface_even(obj.initial, 2048, rng, 16),
        "target": sample_surface_even(obj.target, 2048, rng, 16),
    }


@pytest.fixture
def fresh_backend_state(monkeypatch: pytest.MonkeyPatch) -> None:
    """Forget any Open3D failure of earlier tests and any backend forced from outside."""
    monkeypatch.setattr(render, "_open3d_failure", None)
    monkeypatch.delenv(render.BACKEND_ENV, raising=False)


def _pixel_counts(png: Path) -> dict[str, int]:
    """Material-, target- and base-coloured pixels in the views (below the header)."""
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=np.int64)[render.HEADER_PX :]
    r, b = rgb[..., 0], rgb[..., 2]
    return {
        "material": int(np.sum((r - b >= 10) & (r > 60))),  # cream: red over blue, any shade
        "target": int(np.sum(b - r > 40)),
        "base": int(np.sum((np.abs(r - b) < 12) & (r < 200) & (r > 20))),
    }


# --- colouring ------------------------------------------------------------------------------


def test_independent_samplings_of_one_surface_are_on_it(clouds: dict[str, np.ndarray]) -> None:
    obj = build_object("A")
    other, _ = trimesh.sample.sample_surface(obj.target, 2048, seed=np.random.default_rng(1))
    dist = render.surface_distance(other, clouds["target"])
    assert np.median(dist) < 0.02
    labels = render.classify_points(other, clouds["target"], None)
    assert np.mean(labels == render.LABEL_TARGET) > 0.98


def test_classify_points_material_target_base(clouds: dict[str, np.ndarray]) -> None:
    labels = render.classify_points(clouds["initial"], clouds["target"], BASE_TOP_MM)
    z = clouds["initial"][:, 2]
    assert np.all(labels[z <= BASE_TOP_MM] == render.LABEL_BASE)
    assert np.all(labels[z > 20.9] == render.LABEL_MATERIAL)  # the prism's top, 2.5 mm over the crown
    assert 0.1 < np.mean(labels == render.LABEL_MATERIAL) < 0.35
    obj = build_object("A")
    points, faces = trimesh.sample.sample_surface(obj.target, 2048, seed=np.random.default_rng(2))
    lifted = points + 1.0 * obj.target.face_normals[faces]  # 1 mm out along the surface normal
    lifted_labels = render.classify_points(lifted, clouds["target"], None)
    assert np.mean(lifted_labels == render.LABEL_MATERIAL) > 0.98
    no_target = render.classify_points(clouds["initial"], None, None)
    assert np.all(no_target == render.LABEL_MATERIAL)


def test_label_colours_shape() -> None:
    colours = render.label_colours(np.array([0, 1, 2, 1]))
    assert colours.shape == (4, 3)
    np.testing.assert_allclose(colours[2], render.COLOURS["material"])


# --- PNGs -----------------------------------------------------------------------------------


def test_png_size_and_colours(
    clouds: dict[str, np.ndarray], tmp_path: Path, fresh_backend_state: None
) -> None:
    out = tmp_path / "a.png"
    backend = render.render_views(clouds["initial"], clouds["target"], BASE_TOP_MM, "Object A", out)
    assert backend in ("open3d", "matplotlib")
    assert Image.open(out).size == render.IMAGE_SIZE_PX
    counts = _pixel_counts(out)
    assert counts["material"] > 5000
    assert counts["target"] > 5000
    assert counts["base"] > 5000

    done = tmp_path / "done.png"
    render.render_views(clouds["target"], clouds["target"], BASE_TOP_MM, "Object A target", done)
    counts = _pixel_counts(done)
    assert counts["material"] == 0
    assert counts["target"] > 5000


def test_matplotlib_backend_forced(
    clouds: dict[str, np.ndarray], tmp_path: Path, fresh_backend_state: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(render.BACKEND_ENV, "matplotlib")

    def no_open3d(*args: object, **kwargs: object) -> None:
        raise AssertionError("Open3D must not run when matplotlib is forced")

    monkeypatch.setattr(render, "_open3d_views", no_open3d)
    out = tmp_path / "mpl.png"
    assert render.render_views(clouds["initial"], clouds["target"], BASE_TOP_MM, "A", out) == "matplotlib"
    assert Image.open(out).size == render.IMAGE_SIZE_PX
    counts = _pixel_counts(out)
    assert counts["material"] > 5000 and counts["target"] > 5000
    done = tmp_path / "mpl_done.png"
    render.render_views(clouds["target"], clouds["target"], BASE_TOP_MM, "A", done)
    assert _pixel_counts(done)["material"] == 0


def test_fallback_is_announced_once_and_remembered(
    clouds: dict[str, np.ndarray],
    tmp_path: Path,
    fresh_backend_state: None,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    calls = []

    def broken(*args: object, **kwargs: object) -> None:
        calls.append(1)
        raise RuntimeError("child exited with status -6: no Vulkan device")

    monkeypatch.setattr(render, "_open3d_views", broken)
    for i in range(2):
        backend = render.render_views(clouds["target"], None, None, "t", tmp_path / f"{i}.png")
        assert backend == "matplotlib"
    assert len(calls) == 1  # the failure is remembered for the process
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "render: Open3D offscreen renderer unavailable "
        "(child exited with status -6: no Vulkan device), using matplotlib"
    ]
    assert render.open3d_failure() is not None


def test_forced_open3d_failure_raises(
    clouds: dict[str, np.ndarray], tmp_path: Path, fresh_backend_state: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("timed out after 60 s")

    monkeypatch.setattr(render, "_open3d_views", broken)
    with pytest.raises(RuntimeError, match="timed out"):
        render.render_views(clouds["target"], None, None, "t", tmp_path / "x.png", backend="open3d")
    assert not (tmp_path / "x.png").exists()


def test_bad_backend_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(render.BACKEND_ENV, "vulkan")
    with pytest.raises(InputError, match="GRIND_RENDER_BACKEND"):
        render.requested_backend()


# --- CLI ------------------------------------------------------------------------------------


def test_cli_renders_prepared_object(
    clouds: dict[str, np.ndarray], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(render.BACKEND_ENV, "matplotlib")  # the CLI's wiring, not the backend
    folder = tmp_path / "clouds" / "A"
    write_cloud(folder / "initial.ply", clouds["initial"])
    write_cloud(folder / "target.ply", clouds["target"])
    (folder / "meta.json").write_text(json.dumps({"object": "A", "base_top_mm": 12.0}))
    out = tmp_path / "a.png"
    args = ["render", "--object", "A", "--clouds-dir", str(tmp_path / "clouds"), "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert Image.open(out).size == render.IMAGE_SIZE_PX
    counts = _pixel_counts(out)
    assert counts["material"] > 5000 and counts["base"] > 5000

    single = tmp_path / "one.png"
    args = ["render", "--cloud", str(folder / "target.ply"), "--base-top", "12", "--out", str(single)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert single.is_file()


@pytest.mark.parametrize("problem", ["missing", "corrupt"])
def test_cli_bad_cloud_is_one_line(tmp_path: Path, problem: str) -> None:
    path = tmp_path / "cloud.ply"
    if problem == "corrupt":
        path.write_bytes(b"ply\nformat nonsense\n\x00\x01")
    out = tmp_path / "x.png"
    result = CliRunner().invoke(app, ["render", "--cloud", str(path), "--out", str(out)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and lines[0].startswith("error:")
    assert "Traceback" not in result.output
    assert not out.exists()


def test_cli_needs_exactly_one_source(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["render", "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 2
    assert "exactly one of --cloud" in result.output
