"""Render a surface point cloud as a PNG: a top view and an isometric view side by side.

Each point is coloured by what it is (the paper's renders, Fig. 5 to 7): **material** still
above the target (cream white), the **target** surface (blue) and the **base** (dark grey).
A point is on the target when it lies within :data:`MATERIAL_TOL_MM` of the target's
surface, estimated from the target cloud by small flat patches; it is on the base when
it lies below the base's top face.

Backends. The points are drawn as shaded spheres by Open3D's offscreen renderer (Filament
on Vulkan or EGL), in a child process with a time limit: a renderer that cannot start may
abort the process rather than raise, and on a software Vulkan device (llvmpipe) Filament
hangs now and then, in-process after manifold3d's CSG has run and in any second
``render_to_image`` of a process, so each child renders one frame that holds every view.
The first render of a process is also the availability check; a failure (no Vulkan/EGL, a
crash, a timeout) is remembered for the rest of the process, announced in one line on
stderr, and every render falls back to a matplotlib 3D scatter with the same colours,
light, views and framing. ``GRIND_RENDER_BACKEND=matplotlib`` (or ``open3d``) forces a
backend; ``auto`` (the default) tries Open3D first.


The functions take arrays and one output path; they read no files. This module holds the
backend choice, Open3D's child process and the PNG; the colouring is
:mod:`pipeline.viz.colours`, the views and the backends' drawing :mod:`pipeline.viz.scene`
(their names are importable from here too).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path
from pipeline.types import Cloud, FloatArray
from pipeline.viz.colours import (
    BASE_TOL_MM,
    COLOURS,
    LABEL_BASE,
    LABEL_MATERIAL,
    LABEL_TARGET,
    MATERIAL_TOL_MM,
    NORMAL_NEIGHBOURS,
    PATCH_RADIUS_FACTOR,
    PLANE_NEIGHBOURS,
    _as_cloud,
    classify_points,
    estimate_normals,
    label_colours,
    mean_spacing_mm,
    surface_distance,
)
from pipeline.viz.scene import BACKGROUND, VIEWS, UInt8Image, View, _matplotlib_views, _open3d_render

__all__ = [
    "BACKENDS",
    "BACKEND_ENV",
    "BACKGROUND",
    "BASE_TOL_MM",
    "COLOURS",
    "HEADER_PX",
    "IMAGE_SIZE_PX",
    "LABEL_BASE",
    "LABEL_MATERIAL",
    "LABEL_TARGET",
    "MATERIAL_TOL_MM",
    "NORMAL_NEIGHBOURS",
    "OPEN3D_TIMEOUT_S",
    "PATCH_RADIUS_FACTOR",
    "PLANE_NEIGHBOURS",
    "SPHERE_RADIUS_FACTOR",
    "VIEWS",
    "VIEW_PX",
    "UInt8Image",
    "View",
    "classify_points",
    "compose_png",
    "estimate_normals",
    "label_colours",
    "mean_spacing_mm",
    "open3d_failure",
    "render_view_images",
    "render_views",
    "requested_backend",
    "surface_distance",
]

VIEW_PX = 560
"""Side of each square view, in pixels."""

HEADER_PX = 84
"""Height of the header strip above the views (title, legend, view names), in pixels."""

IMAGE_SIZE_PX = (2 * VIEW_PX, VIEW_PX + HEADER_PX)
"""``(width, height)`` of every PNG :func:`render_views` writes."""

BACKEND_ENV = "GRIND_RENDER_BACKEND"
"""Environment variable that picks the backend: ``auto`` (default), ``open3d``, ``matplotlib``."""

BACKENDS = ("auto", "open3d", "matplotlib")

OPEN3D_TIMEOUT_S = 60.0
"""Wall-clock limit of one Open3D child process. Importing Open3D and starting Filament on a
software Vulkan device take about a second, each view well under one (2048 spheres, two
CPU cores); ten times that on a loaded machine still fits. A hung driver must not hang a
pipeline stage."""

SPHERE_RADIUS_FACTOR = 0.8
"""Sphere radius over the cloud's mean spacing ``sqrt(area / D)``: neighbouring spheres
overlap, so the cloud reads as a surface and still shows its sampling."""


_open3d_failure: str | None = None
"""Why Open3D failed in this process, once it has; ``None`` while it works or is untried."""


# --- Open3D backend (runs in a child process) -----------------------------------------------


def _worker_main(argv: Sequence[str]) -> None:
    """Child-process entry: read the scene from ``argv[0]``, write the views to ``argv[1]``.

    Ends with ``os._exit`` once the output is on disk: Filament's teardown may abort when a
    renderer is destroyed with geometry in it, and nothing is left to clean up.
    """
    with np.load(argv[0]) as data:
        images = _open3d_render(
            data["points"], data["colours"], data["normals"], float(data["radius"]), int(data["size_px"])
        )
    arrays: dict[str, Any] = dict(images)
    np.savez(argv[1], **arrays)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _open3d_views(
    points: FloatArray, colours: FloatArray, normals: FloatArray, radius: float, size_px: int
) -> dict[str, UInt8Image]:
    """Run :func:`_open3d_render` in a child process; ``RuntimeError`` with the reason on failure."""
    package_root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    code = "import sys; from pipeline.viz.render import _worker_main; _worker_main(sys.argv[1:])"
    with tempfile.TemporaryDirectory(prefix="grind-render-") as tmp:
        scene_path, out_path = Path(tmp) / "scene.npz", Path(tmp) / "views.npz"
        np.savez(scene_path, points=points, colours=colours, normals=normals, radius=radius, size_px=size_px)
        try:
            proc = subprocess.run(
                [sys.executable, "-c", code, str(scene_path), str(out_path)],
                capture_output=True,
                text=True,
                timeout=OPEN3D_TIMEOUT_S,
                env=env,
                check=False,
            )
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"timed out after {OPEN3D_TIMEOUT_S:.0f} s") from None
        if proc.returncode != 0 or not out_path.is_file():
            lines = [ln.strip() for ln in (proc.stderr or "").splitlines() if ln.strip()]
            why = lines[-1][:160] if lines else "no message"
            raise RuntimeError(f"child exited with status {proc.returncode}: {why}")
        with np.load(out_path) as data:
            return {view.name: np.asarray(data[view.name], dtype=np.uint8) for view in VIEWS}


# --- backend selection ----------------------------------------------------------------------


def requested_backend(backend: str | None = None) -> str:
    """The backend asked for: ``backend`` if given, else :data:`BACKEND_ENV`, else ``auto``."""
    choice = (backend or os.environ.get(BACKEND_ENV) or "auto").strip().lower()
    if choice not in BACKENDS:
        raise InputError(f"{BACKEND_ENV}={choice!r} is not one of {', '.join(BACKENDS)}")
    return choice


def open3d_failure() -> str | None:
    """Why the Open3D renderer failed in this process, or ``None`` if it has not."""
    return _open3d_failure


def render_view_images(
    cloud: Cloud,
    colours: FloatArray,
    backend: str | None = None,
    size_px: int = VIEW_PX,
) -> tuple[dict[str, UInt8Image], str]:
    """Render a coloured cloud from every view in :data:`VIEWS`.

    Parameters
    ----------
    cloud : (D, 3) float
        Points in mm.
    colours : (D, 3) float in [0, 1]
        RGB per point (e.g. ``label_colours(classify_points(...))``).
    backend : str, optional
        ``auto``, ``open3d`` or ``matplotlib``; default from :data:`BACKEND_ENV`.
    size_px : int
        Side of each square view.

    Returns
    -------
    images : dict of str to (size_px, size_px, 3) uint8
        One image per view name (``top``, ``isometric``).
    backend : str
        ``open3d`` or ``matplotlib``: the one that drew them.

    Raises
    ------
    RuntimeError
        If ``open3d`` was forced and cannot render.
    """
    global _open3d_failure
    pts = _as_cloud(cloud, "cloud")
    rgb = np.clip(np.asarray(colours, dtype=np.float64).reshape(len(pts), 3), 0.0, 1.0)
    radius = SPHERE_RADIUS_FACTOR * mean_spacing_mm(pts)
    normals = estimate_normals(pts)
    choice = requested_backend(backend)
    if choice == "open3d" or (choice == "auto" and _open3d_failure is None):
        try:
            return _open3d_views(pts, rgb, normals, radius, size_px), "open3d"
        except RuntimeError as exc:
            if choice == "open3d":
                raise RuntimeError(f"Open3D offscreen renderer failed ({exc})") from None
            _open3d_failure = str(exc)
            print(
                f"render: Open3D offscreen renderer unavailable ({exc}), using matplotlib",
                file=sys.stderr,
            )
    return _matplotlib_views(pts, rgb, normals, radius, size_px), "matplotlib"


# --- the PNG --------------------------------------------------------------------------------


def compose_png(
    images: Mapping[str, UInt8Image], title: str, out_path: str | Path, subtitle: str = ""
) -> Path:
    """Write the views side by side under a header, atomically.

    Parameters
    ----------
    images : dict of str to (VIEW_PX, VIEW_PX, 3) uint8
        Keyed by the names in :data:`VIEWS`.
    title : str
        First header line (object or file name).
    out_path : path
        PNG to write; :data:`IMAGE_SIZE_PX` pixels. The views fill its bottom
        ``VIEW_PX`` rows exactly, pixel for pixel.
    subtitle : str
        Optional text after the legend.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    width, height = IMAGE_SIZE_PX
    dpi = 100.0
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor=BACKGROUND)
    canvas = FigureCanvasAgg(fig)
    for i, view in enumerate(VIEWS):
        img = np.asarray(images[view.name], dtype=np.uint8)
        fig.figimage(img, xo=i * VIEW_PX, yo=0, origin="upper")
        fig.text(
            (i + 0.5) * VIEW_PX / width, (VIEW_PX + 6) / height, view.label, ha="center", va="bottom",
            fontsize=12,
        )  # fmt: skip
    fig.text(0.5, 1.0 - 8 / height, title, ha="center", va="top", fontsize=15, weight="bold")
    legend = [("material", "material"), ("target", "target surface"), ("base", "base")]
    x = 0.5 - 0.16
    y = 1.0 - 46 / height
    for key, text in legend:
        fig.patches.append(
            Rectangle(
                (x, y), 12 / width, 12 / height, transform=fig.transFigure, facecolor=COLOURS[key],
                edgecolor="0.3", linewidth=0.6,
            )
        )  # fmt: skip
        fig.text(x + 18 / width, y + 6 / height, text, va="center", fontsize=10)
        x += 0.11
    if subtitle:
        fig.text(x, y + 6 / height, subtitle, va="center", fontsize=10, color="0.3")
    with atomic_path(out_path, suffix=".png") as tmp:
        canvas.print_png(str(tmp))
    return Path(out_path)


def render_views(
    cloud: Cloud,
    target: Cloud | None,
    base_top_mm: float | None,
    title: str,
    out_path: str | Path,
    backend: str | None = None,
    tol_mm: float = MATERIAL_TOL_MM,
) -> str:
    """Colour a cloud against its target and write the two-view PNG.

    Parameters
    ----------
    cloud : (D, 3) float
        Surface samples of the shape to draw, mm, object frame.
    target : (Dt, 3) float or None
        Surface samples of the target shape.
    base_top_mm : float or None
        Height of the base's top face; points below it are drawn as base.
    title : str
        Header of the picture.
    out_path : path
        PNG to write (:data:`IMAGE_SIZE_PX`), atomically.
    backend : str, optional
        See :func:`render_view_images`.
    tol_mm : float
        See :func:`classify_points`.

    Returns
    -------
    backend : str
        ``open3d`` or ``matplotlib``.
    """
    pts = _as_cloud(cloud, "cloud")
    labels = classify_points(pts, target, base_top_mm, tol_mm)
    images, used = render_view_images(pts, label_colours(labels), backend=backend)
    n_mat = int(np.sum(labels == LABEL_MATERIAL))
    subtitle = f"{n_mat} of {len(pts)} points are material"
    compose_png(images, title, out_path, subtitle=subtitle)
    return used
