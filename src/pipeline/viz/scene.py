"""The scene every render draws, for :mod:`pipeline.viz.render`: the views, the framing, the
light and the spheres, and the two backends that draw a coloured cloud from each view.
:data:`VIEWS` are the cameras (a top view and an isometric view), each framed to hold the
whole cloud; every point is drawn as a sphere (an icosphere mesh), Lambert-shaded under one
low light. :func:`_open3d_render` draws the views with Open3D's offscreen renderer in the
calling process (the child process's side: :mod:`pipeline.viz.render` runs it in one), and
:func:`_matplotlib_views` as a matplotlib 3D scatter with the same colours, light, views and
framing. The functions take arrays; they read and write no files.
"""

from __future__ import annotations

import dataclasses
from typing import cast

import numpy as np
import numpy.typing as npt

from pipeline.types import FloatArray, IntArray

UInt8Image = npt.NDArray[np.uint8]
"""``(H, W, 3)`` RGB image."""

BACKGROUND = (1.0, 1.0, 1.0)
"""White background, as in the paper's figures."""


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
