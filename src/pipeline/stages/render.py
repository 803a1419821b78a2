"""Command ``render``: a saved cloud, or an object's prepared clouds, as a two-view PNG.

``grind render --cloud PATH [--target PATH] [--base-top MM] --out out.png`` draws any saved
cloud (PLY or any format Open3D reads); with a target, points still above it are drawn as
material. ``grind render --object A [--clouds-dir data/clouds] --out out.png`` draws
``<clouds-dir>/A/initial.ply`` against ``<clouds-dir>/A/target.ply`` and takes the base's
top height from ``<clouds-dir>/A/meta.json`` when that file has ``base_top_mm``.
See :mod:`pipeline.viz.render` for the colours, the views and the backends.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from pipeline.console import console
from pipeline.errors import InputError
from pipeline.io.clouds import read_cloud
from pipeline.stages.command import fail_cleanly
from pipeline.types import Cloud


@contextlib.contextmanager
def _native_output_silenced() -> Iterator[None]:
    """Silence what Open3D and its C readers print (``RPly: Invalid file format``, warnings).

    A corrupt cloud must give one line; :func:`read_cloud` already turns it into an
    :class:`InputError` naming the file, so the library's own chatter only repeats it.
    """
    import open3d as o3d

    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _read(path: Path) -> Cloud:
    with _native_output_silenced():
        return read_cloud(path)


def read_base_top(meta_path: Path) -> float | None:
    """``base_top_mm`` from an object's ``meta.json``; ``None`` if the file or key is absent."""
    if not meta_path.is_file():
        return None
    try:
        meta: Any = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", meta_path) from None
    if not isinstance(meta, dict) or meta.get("base_top_mm") is None:
        return None
    value = meta["base_top_mm"]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"base_top_mm must be a number, got {value!r}", meta_path)
    return float(value)


@fail_cleanly
def command(
    out: Annotated[Path, typer.Option(help="PNG to write (two views side by side).")],
    cloud: Annotated[Path | None, typer.Option(help="Cloud to draw (PLY, PCD, XYZ, ...).")] = None,
    target: Annotated[
        Path | None, typer.Option(help="Target cloud: points farther from it are drawn as material.")
    ] = None,
    base_top: Annotated[
        float | None, typer.Option("--base-top", help="Base top height, mm: points below it are base.")
    ] = None,
    object_name: Annotated[
        str | None, typer.Option("--object", help="Draw this object's prepared initial cloud.")
    ] = None,
    clouds_dir: Annotated[
        Path, typer.Option(help="Folder of prepared clouds, one sub-folder per object.")
    ] = Path("data/clouds"),
) -> None:
    """Render a point cloud as a PNG: top and isometric views, material, target and base coloured."""
    from pipeline.viz.render import render_views

    if (cloud is None) == (object_name is None):
        raise InputError("give exactly one of --cloud PATH or --object NAME")
    if object_name is not None:
        folder = clouds_dir / object_name
        cloud_path = folder / "initial.ply"
        target_path: Path | None = target if target is not None else folder / "target.ply"
        if base_top is None:
            base_top = read_base_top(folder / "meta.json")
        title = f"Object {object_name}: {cloud_path}"
    else:
        assert cloud is not None
        cloud_path, target_path, title = cloud, target, str(cloud)
    points = _read(cloud_path)
    target_points = _read(target_path) if target_path is not None else None
    try:
        backend = render_views(points, target_points, base_top, title, out)
    except RuntimeError as exc:  # only when GRIND_RENDER_BACKEND=open3d forces a failing renderer
        raise InputError(str(exc)) from None
    console.print(f"{out}: {len(points)} points, drawn with {backend}")
