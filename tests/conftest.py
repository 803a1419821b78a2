"""Shared test fixtures: a small box-shaped workpiece with a known target."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "params.tiny.yaml"


def box_surface(half: float, top: float, n: int, levels: int) -> np.ndarray:
    """Points on the top and the four sides of ``[-half, half]^2 x [0, top]``: an n x n grid on
    the top face and n points per side edge at ``levels`` heights from 0 up to (not incl.) top."""
    g = np.linspace(-half, half, n)
    xx, yy = np.meshgrid(g, g)
    parts = [np.c_[xx.ravel(), yy.ravel(), np.full(xx.size, top)]]
    for z in np.linspace(0.0, top, levels, endpoint=False):
        for s in (-half, half):
            parts.append(np.c_[np.full(n, s), g, np.full(n, z)])
            parts.append(np.c_[g, np.full(n, s), np.full(n, z)])
    return np.vstack(parts)


@pytest.fixture(scope="module")
def workpiece() -> tuple[np.ndarray, np.ndarray]:
    """A 20 mm box (initial, 369 points) over a 15 mm box of the same footprint (target)."""
    return box_surface(20.0, 20.0, 9, 8), box_surface(20.0, 15.0, 9, 6)


@pytest.fixture(scope="session")
def small_cell_project(
    tmp_path_factory: pytest.TempPathFactory,
) -> Callable[[str], tuple[Path, dict[str, Any]]]:
    """``make(name)``: a scratch project for the cell commands, ``(folder, params)``: the CAD meshes
    copied, ``params.yaml`` with object A only, D = 512 and K = 64, H = 2 (fast plans)."""

    def make(name: str) -> tuple[Path, dict[str, Any]]:
        work = tmp_path_factory.mktemp(name)
        shutil.copytree(ROOT / "data/objects", work / "data/objects")
        params = yaml.safe_load((ROOT / "params.yaml").read_text())
        params["objects"] = {"A": params["objects"]["A"]}
        params["prepare"].update(n_points=512, oversample=8)
        params["recording"]["state_points"] = 512
        params["mpc"].update(n_samples=64, horizon=2)
        (work / "params.yaml").write_text(yaml.safe_dump(params))
        return work, params

    return make


@contextlib.contextmanager
def _entered(work: Path) -> Iterator[Path]:
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{work / 'mlflow.db'}")
    try:
        from typer.testing import CliRunner

        from pipeline.cli import app

        result = CliRunner().invoke(app, ["prepare", "--out-dir", "data/clouds"])
        assert result.exit_code == 0, result.output
        yield work
    finally:
        mp.undo()


@pytest.fixture(scope="session")
def enter_project() -> Callable[[Path], contextlib.AbstractContextManager[Path]]:
    """``with enter_project(work):`` inside a scratch project of :func:`small_cell_project` (its
    params.yaml written): its folder the working directory, its own MLflow store, its clouds
    prepared (``grind prepare``); all undone on leaving."""
    return _entered


@pytest.fixture(scope="session")
def tiny_object_a() -> Any:
    """Object A prepared as params.tiny.yaml prepares it (D = 256), a ``PreparedObject``."""
    from pipeline.config import load_section
    from pipeline.io.meshes import load_mesh
    from pipeline.objects.preparation import PrepareConfig, object_rng, prepare_object
    from pipeline.objects.prepared import PreparedObject

    meshes = [ROOT / "data/objects/A_initial.stl", ROOT / "data/objects/A_target.stl"]
    if not all(p.exists() for p in meshes):
        pytest.skip("data/objects meshes missing (run `grind objects`)")
    cfg = load_section(TINY, "prepare", PrepareConfig)
    prep = prepare_object("A", *(load_mesh(p) for p in meshes), cfg, object_rng(cfg.seed, "A"))
    bounds = prep.meta["action_bounds"]
    return PreparedObject(
        "A", prep.initial, prep.target, np.asarray(bounds["lower"]), np.asarray(bounds["upper"]), prep.meta
    )
