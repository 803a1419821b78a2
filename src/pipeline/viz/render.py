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

The functions take arrays and one output path; they read no files.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path
from pipeline.types import Cloud, FloatArray, IntArray

UInt8Image = npt.NDArray[np.uint8]
"""``(H, W, 3)`` RGB image."""

MATERIAL_TOL_MM = 0.3
"""A point farther than this from the target surface is material still to grind. A cut
flush with the target leaves points on it (distance about 0); the thinnest material over
any target is 2.5 mm; and the flat-patch estimate of a sampled target errs by the
curvature sag s^2 / 2R = 0.04 mm (s = 1.6 mm spacing of 2048 points, R = 32.5 mm dome).
0.3 mm is three 3D-printer layers: between those, with margin on both sides."""

NORMAL_NEIGHBOURS = 10
"""Target points in each local plane fit: enough for a stable normal on a 2048-point cloud,
few enough to stay on one facet near an edge."""

PLANE_NEIGHBOURS = 8
"""Nearby target patches a point is measured against; the smallest distance wins, so a point
near a target edge is measured against the facet it lies on."""

PATCH_RADIUS_FACTOR = 0.65
"""Each target point stands for a flat disc of this many mean spacings in radius, in its
tangent plane. Measured on A, B and C (2048 evenly sampled target points as ``grind
prepare`` draws them, 2048 independent uniform query points, 3 seeds): 0.4 % of points on
the target come out as material (near the target's sharp edges), 0.5 % of points 1 mm out
along the normal come out as target, 13 % of points 0.5 mm out. Larger discs bridge over
edges (material next to a target edge turns blue), smaller ones leave gaps (target turns
white)."""

BASE_TOL_MM = 0.05
"""A point with ``z <= base_top_mm + BASE_TOL_MM`` is base. The base's top face is flat to
float round-off in CAD and moves only when a cut goes into the base; 0.05 mm keeps the
blue of a target that meets the top face at a slope (A's dome rim) from turning grey."""

LABEL_BASE, LABEL_TARGET, LABEL_MATERIAL = 0, 1, 2
"""Point labels from :func:`classify_points`."""

COLOURS: dict[str, tuple[float, float, float]] = {
    "base": (0.50, 0.50, 0.52),
    "target": (0.16, 0.40, 0.74),
    "material": (0.96, 0.93, 0.80),
}
"""RGB in [0, 1]: the paper's grey base, blue target and white material (cream, so that it
stays distinct from a white background and from grey in every shade)."""

BACKGROUND = (1.0, 1.0, 1.0)
"""White background, as in the paper's figures."""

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


@dataclasses.dataclass(frozen=True)
class View:
    """One camera: it looks at the cloud's centre along ``-direction``.

    Attributes
    ----------
    name, label : str
        Key in the returned dict and caption in the PNG.
    direction : (3,) float
        Unit vector from the centre towards the camera.
    up : (3,) float
        Unit vector that points up in the image.
    elev, azim : float
        The same camera for matplotlib's ``view_init``, in degrees.
    """

    name: str
    label: str
    direction: tuple[float, float, float]
    up: tuple[float, float, float]
    elev: float
    azim: float


_S3 = 1.0 / np.sqrt(3.0)
_S6 = 1.0 / np.sqrt(6.0)
VIEWS: tuple[View, ...] = (
    View("top", "top view", (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), 90.0, -90.0),
    # True isometric from the (+x, -y) corner: elevation atan(1 / sqrt(2)) = 35.26 deg.
    View(
        "isometric",
        "isometric view",
        (_S3, -_S3, _S3),
        (-_S6, _S6, 2.0 * _S6),
        float(np.degrees(np.arctan(1.0 / np.sqrt(2.0)))),
        -45.0,
    ),
)
"""The two views of every PNG, left to right."""

_open3d_failure: str | None = None
"""Why Open3D failed in this process, once it has; ``None`` while it works or is untried."""


# --- colouring ------------------------------------------------------------------------------


def _as_cloud(points: Cloud, what: str) -> FloatArray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{what} must be a non-empty (D, 3) array, got shape {pts.shape}")
    return pts


def estimate_normals(points: Cloud, k: int = NORMAL_NEIGHBOURS) -> FloatArray:
    """Unoriented unit normals by a local plane fit (PCA of each point's k neighbours).

    Parameters
    ----------
    points : (D, 3) float
    k : int
        Neighbours per fit, the point itself included.

    Returns
    -------
    normals : (D, 3) float
        Unit vectors, sign arbitrary.
    """
    pts = _as_cloud(points, "points")
    k = min(k, len(pts))
    if k < 3:
        return np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    _, idx = cKDTree(pts).query(pts, k=k)
    nbrs = pts[idx] - pts[idx].mean(axis=1, keepdims=True)  # (D, k, 3)
    cov = np.einsum("dki,dkj->dij", nbrs, nbrs)
    _, vecs = np.linalg.eigh(cov)  # eigenvalues ascending
    return vecs[:, :, 0]


def mean_spacing_mm(points: Cloud) -> float:
    """Typical distance between neighbouring samples, about ``sqrt(area / D)``, in mm.

    It is the mean distance to the third-nearest neighbour: for independent uniform samples
    of a surface that is 0.98 ``sqrt(area / D)``, and for evenly thinned samples (``grind
    prepare``'s farthest-point clouds, neighbours on a rough hexagonal grid) 1.0 to 1.1, so
    the estimate holds for both; the nearest neighbour alone would differ by a factor two.
    """
    pts = _as_cloud(points, "points")
    if len(pts) < 2:
        return 1.0
    k = min(4, len(pts))
    d, _ = cKDTree(pts).query(pts, k=k)
    spacing = float(np.mean(d[:, k - 1]))
    return spacing if spacing > 0 else 1.0


def surface_distance(cloud: Cloud, target: Cloud) -> FloatArray:
    """Distance of each point to the surface the target cloud samples.

    The target surface is approximated by one flat disc per target point (radius
    :data:`PATCH_RADIUS_FACTOR` spacings, in the point's tangent plane); a point's distance
    is the smallest to the discs of its :data:`PLANE_NEIGHBOURS` nearest target points. Two
    independent samplings of one surface then lie about 0 apart, where the plain
    nearest-point distance would be up to a spacing (about 1.6 mm at 2048 points).

    Parameters
    ----------
    cloud : (D, 3) float
    target : (Dt, 3) float

    Returns
    -------
    dist : (D,) float, mm
    """
    pts = _as_cloud(cloud, "cloud")
    tgt = _as_cloud(target, "target")
    normals = estimate_normals(tgt)
    radius = PATCH_RADIUS_FACTOR * mean_spacing_mm(tgt)
    k = min(PLANE_NEIGHBOURS, len(tgt))
    d, idx = cKDTree(tgt).query(pts, k=k)
    d, idx = d.reshape(len(pts), k), idx.reshape(len(pts), k)
    offsets = pts[:, None, :] - tgt[idx]  # (D, k, 3)
    height = np.abs(np.einsum("dki,dki->dk", offsets, normals[idx]))
    lateral = np.sqrt(np.maximum(d * d - height * height, 0.0))
    beyond = np.maximum(lateral - radius, 0.0)
    return np.sqrt(height * height + beyond * beyond).min(axis=1)


def classify_points(
    cloud: Cloud,
    target: Cloud | None,
    base_top_mm: float | None,
    tol_mm: float = MATERIAL_TOL_MM,
) -> IntArray:
    """Label each point base, target or material.

    Parameters
    ----------
    cloud : (D, 3) float
        Surface samples of the shape to draw, mm.
    target : (Dt, 3) float or None
        Surface samples of the target; without one every point above the base is material.
    base_top_mm : float or None
        Points with ``z <= base_top_mm + BASE_TOL_MM`` are base; without it, no point is.
    tol_mm : float
        Distance to the target surface beyond which a point is material.

    Returns
    -------
    labels : (D,) int
        :data:`LABEL_BASE`, :data:`LABEL_TARGET` or :data:`LABEL_MATERIAL`.
    """
    pts = _as_cloud(cloud, "cloud")
    labels = np.full(len(pts), LABEL_MATERIAL, dtype=np.int64)
    if target is not None:
        labels[surface_distance(pts, target) <= tol_mm] = LABEL_TARGET
    if base_top_mm is not None:
        labels[pts[:, 2] <= base_top_mm + BASE_TOL_MM] = LABEL_BASE
    return labels


def label_colours(labels: IntArray) -> FloatArray:
    """RGB of each label from :data:`COLOURS`.

    Parameters
    ----------
    labels : (D,) int

    Returns
    -------
    colours : (D, 3) float in [0, 1]
    """
    table = np.array([COLOURS["base"], COLOURS["target"], COLOURS["material"]], dtype=np.float64)
    return table[np.asarray(labels, dtype=np.int64)]


# --- cameras and framing --------------------------------------------------------------------


def _framing(points: FloatArray) -> tuple[FloatArray, float]:
    """Centre ``(3,)`` and half-width (mm) of a view that holds the cloud in any direction."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    half = 1.04 * float(np.max(np.linalg.norm(points - centre, axis=1)))
    return centre, max(half, 1e-3)


def _icosphere() -> tuple[FloatArray, IntArray]:
    """Unit icosphere, one subdivision: ``(42, 3)`` vertices, ``(80, 3)`` faces."""
    t = (1.0 + np.sqrt(5.0)) / 2.0
    verts = [
        [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
        [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
        [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
    ]  # fmt: skip
    faces = [
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ]  # fmt: skip
    v = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in verts]
    midpoint: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in midpoint:
            m = v[a] + v[b]
            v.append(m / np.linalg.norm(m))
            midpoint[key] = len(v) - 1
        return midpoint[key]

    out = []
    for a, b, c in faces:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        out += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    return np.array(v), np.array(out, dtype=np.int64)


# --- Open3D backend (runs in a child process) -----------------------------------------------


def _shading(view: View, point_normals: FloatArray, sphere_normals: FloatArray | None = None) -> FloatArray:
    """Lambert shading factor in [0, 1] under a low light over the viewer's left shoulder.

    The light stands 40 deg above the view plane, so that facets a few degrees apart (B's and
    C's pyramids) still differ visibly in brightness.

    Parameters
    ----------
    view : View
    point_normals : (N, 3) float
        Unoriented surface normals (estimated from the cloud); each is turned towards the
        camera, which is right for every point the camera can see. Shading by them makes the
        cloud read as the surface it samples.
    sphere_normals : (N, 3) float, optional
        Outward normals of the sphere each vertex lies on: adds the roundness of the dots.

    Returns
    -------
    shade : (N,) float
    """
    direction, up = np.array(view.direction), np.array(view.up)
    left = np.cross(direction, up)
    light = np.sin(np.radians(40.0)) * direction + np.cos(np.radians(40.0)) * (0.8 * up + 0.6 * left)
    light /= np.linalg.norm(light)
    facing = np.where((point_normals @ direction)[:, None] < 0.0, -point_normals, point_normals)
    lambert = np.clip(facing @ light, 0.0, 1.0)
    if sphere_normals is not None:
        lambert = 0.7 * lambert + 0.3 * np.clip(sphere_normals @ light, 0.0, 1.0)
    return np.clip(0.30 + 0.75 * lambert, 0.0, 1.0)


def _view_rotation(view: View) -> FloatArray:
    """``(3, 3)`` rotation whose rows are the view's right, up and towards-camera axes.

    Applied to ``p - centre`` it turns the view into a look down ``-z`` with ``+y`` up.
    """
    direction, up = np.array(view.direction), np.array(view.up)
    return np.stack([np.cross(up, direction), up, direction])


def _open3d_render(
    points: FloatArray, colours: FloatArray, normals: FloatArray, radius: float, size_px: int
) -> dict[str, UInt8Image]:
    """Render the views with Open3D in *this* process (the child's side).

    Every view is drawn in one frame: the scene holds one copy of the spheres per view,
    each turned so that a single orthographic camera looking down ``-z`` sees it from that
    view, side by side. Filament on a software Vulkan device (llvmpipe) now and then hangs
    in a second ``render_to_image`` of the same process, never (in some 80 runs here) in
    the first. The spheres use the unlit shader with shading computed here per vertex:
    exact colours, the same light as the matplotlib backend, and several times faster than
    Filament's PBR lighting on a CPU.
    """
    import open3d as o3d

    rendering = o3d.visualization.rendering
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    unit_v, unit_f = _icosphere()
    n_v, n_p = len(unit_v), len(points)
    centre, half = _framing(points)
    local = (points[:, None, :] - centre + radius * unit_v[None]).reshape(-1, 3)
    sphere_normals = np.tile(unit_v, (n_p, 1))
    point_normals = np.repeat(normals, n_v, axis=0)
    vertex_rgb = np.repeat(colours, n_v, axis=0)
    all_v, all_c, all_f = [], [], []
    for i, view in enumerate(VIEWS):
        rot = _view_rotation(view)
        offset = np.array([(2 * i + 1 - len(VIEWS)) * half, 0.0, 0.0])
        all_v.append(local @ rot.T + offset)
        shade = _shading(view, point_normals, sphere_normals)
        all_c.append(np.clip(vertex_rgb * shade[:, None], 0.0, 1.0))
        # Spheres nearest the camera first, so the depth test rejects what they hide.
        order = np.argsort(-((points - centre) @ rot[2]))
        all_f.append((unit_f[None] + n_v * order[:, None, None]).reshape(-1, 3) + i * n_v * n_p)
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.concatenate(all_v)),
        o3d.utility.Vector3iVector(np.concatenate(all_f).astype(np.int32)),
    )
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.concatenate(all_c))
    material = rendering.MaterialRecord()
    material.shader = "defaultUnlit"

    width = len(VIEWS) * size_px
    renderer = rendering.OffscreenRenderer(width, size_px)
    scene = renderer.scene
    scene.set_background([*BACKGROUND, 1.0])
    scene.view.set_post_processing(False)  # exact colours: no tone mapping, no FXAA
    scene.view.set_shadowing(False)
    scene.add_geometry("views", mesh, material)
    extent = len(VIEWS) * half
    scene.camera.set_projection(
        rendering.Camera.Projection.Ortho, -extent, extent, -half, half, 0.1, 8.0 * half
    )
    scene.camera.look_at([0.0, 0.0, 0.0], [0.0, 0.0, 4.0 * half], [0.0, 1.0, 0.0])
    frame = np.asarray(renderer.render_to_image())[:, :, :3]
    return {
        view.name: np.ascontiguousarray(frame[:, i * size_px : (i + 1) * size_px])
        for i, view in enumerate(VIEWS)
    }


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


# --- matplotlib backend ---------------------------------------------------------------------


def _matplotlib_views(
    points: FloatArray, colours: FloatArray, normals: FloatArray, radius: float, size_px: int
) -> dict[str, UInt8Image]:
    """Render the views as 3D scatter plots, Lambert-shaded by estimated normals."""
    # The Agg canvas directly: no pyplot, no change to the process's matplotlib backend.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import proj3d
    from mpl_toolkits.mplot3d.axes3d import Axes3D

    centre, half = _framing(points)
    dpi = 100.0
    images = {}
    for view in VIEWS:
        direction, up = np.array(view.direction), np.array(view.up)
        rgb = np.clip(colours * _shading(view, normals)[:, None], 0.0, 1.0)
        order = np.argsort(points @ direction)  # far first
        fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi, facecolor=BACKGROUND)
        canvas = FigureCanvasAgg(fig)
        ax = cast(
            Axes3D,
            fig.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d", proj_type="ortho", computed_zorder=False),
        )
        ax.set_facecolor(BACKGROUND)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
            setter(c - half, c + half)
        ax.set_box_aspect((1.0, 1.0, 1.0))
        ax.view_init(elev=view.elev, azim=view.azim)
        ax.set_axis_off()
        # Zoom so that `half` mm fill half the view, as the Open3D camera does.
        right = np.cross(up, direction)
        ends = np.stack([centre, centre + half * right])
        px_per_mm = size_px / (2.0 * half)
        zoom = 1.0
        for _ in range(3):
            canvas.draw()
            xs, ys, _ = proj3d.proj_transform(ends[:, 0], ends[:, 1], ends[:, 2], ax.get_proj())
            px = ax.transData.transform(np.column_stack([xs, ys]))
            zoom *= px_per_mm * half / float(np.linalg.norm(px[1] - px[0]))
            ax.set_box_aspect((1.0, 1.0, 1.0), zoom=zoom)
        # Flat discs painted in depth order hide more than spheres cut by a depth buffer:
        # at 0.85 of the sphere's diameter a disc covers about what the sphere shows.
        diameter_pt = 0.85 * 2.0 * radius * px_per_mm * 72.0 / dpi
        ax.scatter(
            points[order, 0],
            points[order, 1],
            points[order, 2],
            c=rgb[order],
            s=diameter_pt**2,
            marker="o",
            linewidths=0,
            depthshade=False,
        )
        canvas.draw()
        images[view.name] = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    return images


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
