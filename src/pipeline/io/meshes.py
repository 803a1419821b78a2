"""CAD meshes on disk: load one and check that it can stand for a solid workpiece.

:func:`load_mesh` reads an STL, OBJ or PLY file (or any other mesh format trimesh reads) in
millimetres and checks it step by step: the file exists, parses, has triangles, is
watertight, consistently wound and outward-facing. :func:`check_inside` then checks that a
target solid lies inside its initial solid with exact CSG (manifold3d). Every failure is an
:class:`~pipeline.errors.InputError` naming the file and the problem in a few words.
"""

from __future__ import annotations

import contextlib
import logging
import re
from collections.abc import Iterator
from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from pipeline.constants import WATERTIGHT_VOLUME_RTOL
from pipeline.errors import InputError

MESH_FORMATS = ("stl", "obj", "ply", "off", "glb", "gltf")
"""File suffixes read as meshes (the formats trimesh loads as triangle meshes)."""

_BINARY_CONTROL = re.compile(rb"[\x00-\x08\x0e-\x1f]")
"""Bytes that never occur in a text file (NUL and the C0 controls except tab, LF, VT, FF, CR)."""


@contextlib.contextmanager
def _quiet_trimesh() -> Iterator[None]:
    """Silence trimesh's logger while it parses a file.

    trimesh logs parse trouble as warnings on a logger without handlers, which Python then
    prints to stderr; the user must see our one-line error only.
    """
    logger = logging.getLogger("trimesh")
    disabled = logger.disabled
    logger.disabled = True
    try:
        yield
    finally:
        logger.disabled = disabled


def _is_text(data: bytes) -> bool:
    return _BINARY_CONTROL.search(data) is None


def _sniff(data: bytes, fmt: str) -> str | None:
    """Why ``data`` cannot be a ``fmt`` file, or None if it plausibly is one.

    trimesh returns an empty mesh for many corrupt files instead of failing; this tells
    "corrupt" apart from "valid but empty".
    """
    if fmt == "stl":
        if len(data) >= 84 and 84 + 50 * int.from_bytes(data[80:84], "little") == len(data):
            return None  # binary STL whose triangle count matches its size
        if data.lstrip()[:5].lower() == b"solid" and _is_text(data):
            return None  # ASCII STL
        return "cannot be parsed (neither a binary nor an ASCII STL file)"
    if fmt == "ply":
        return None if data.startswith(b"ply") else "cannot be parsed (no PLY header)"
    if fmt in ("obj", "off", "gltf") and not _is_text(data):
        return f"cannot be parsed (binary bytes in a text {fmt.upper()} file)"
    return None


def _edge_counts(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """How many faces share each distinct undirected edge, ``(E,) int``."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1).astype(np.int64)
    _, counts = np.unique(edges[:, 0] * n_vertices + edges[:, 1], return_counts=True)
    return counts


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Load a triangle mesh and check that it bounds a solid.

    Parameters
    ----------
    path : str or Path
        STL, OBJ or PLY file (OFF, GLB, glTF also work), coordinates in mm.

    Returns
    -------
    mesh : trimesh.Trimesh
        Vertices ``(V, 3) float`` merged by position, faces ``(F, 3) int``; watertight,
        consistently wound, positive volume.

    Raises
    ------
    InputError
        Naming ``path`` and the first problem found: not found, unknown format, cannot be
        parsed, no triangles, non-finite coordinates, not watertight (with the number of
        open edges), inconsistent winding, inside out.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("mesh file not found", p)
    fmt = p.suffix.lower().lstrip(".")
    if fmt not in MESH_FORMATS:
        raise InputError(f"unknown mesh format '{p.suffix}' (use STL, OBJ or PLY)", p)
    data = p.read_bytes()
    if not data.strip():
        raise InputError("no triangles (empty file)", p)
    problem = _sniff(data, fmt)
    if problem is not None:
        raise InputError(problem, p)
    try:
        with _quiet_trimesh():
            loaded = trimesh.load(str(p), file_type=fmt, force="mesh", process=False)
    except Exception as exc:  # a parser's failure on a bad file, whatever its type
        detail = str(exc).splitlines()[0][:80] if str(exc) else type(exc).__name__
        raise InputError(f"cannot be parsed ({detail})", p) from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError("cannot be parsed (no triangle mesh in the file)", p)
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if len(faces) == 0:
        raise InputError("no triangles (empty mesh)", p)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise InputError(f"{bad} vertices have NaN or infinite coordinates", p)
    with _quiet_trimesh():
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    counts = _edge_counts(mesh.faces, len(mesh.vertices))
    open_edges = int((counts == 1).sum())
    if open_edges:
        raise InputError(f"not watertight ({open_edges} open edges)", p)
    shared = int((counts > 2).sum())
    if shared:
        raise InputError(f"not watertight ({shared} edges shared by more than two faces)", p)
    if not mesh.is_winding_consistent:
        raise InputError("faces are not consistently oriented", p)
    if mesh.volume <= 0.0:
        raise InputError(f"inside out (faces point inward, volume {mesh.volume:.6g} mm^3)", p)
    return mesh


def to_manifold(mesh: trimesh.Trimesh, path: str | Path) -> manifold3d.Manifold:
    """The mesh as an exact manifold3d solid (float64), or an InputError naming ``path``."""
    solid = manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint64),
        )
    )
    status = solid.status()
    if status != manifold3d.Error.NoError:
        raise InputError(f"not a valid solid for CSG (manifold3d: {status.name})", path)
    return solid


def check_inside(
    initial: trimesh.Trimesh,
    target: trimesh.Trimesh,
    initial_path: str | Path,
    target_path: str | Path,
) -> float:
    """Check that the target solid lies inside the initial solid.

    The volume of ``target - initial`` (exact CSG, manifold3d) may be at most
    :data:`~pipeline.constants.WATERTIGHT_VOLUME_RTOL` of the target's volume: coincident
    faces (the shared base) leave only round-off slivers.

    Parameters
    ----------
    initial, target : trimesh.Trimesh
        Watertight meshes from :func:`load_mesh`.
    initial_path, target_path : str or Path
        Their files, for the error message.

    Returns
    -------
    outside_mm3 : float
        Volume of the target outside the initial shape, in mm^3 (within tolerance).

    Raises
    ------
    InputError
        Naming ``target_path`` when too much of the target lies outside.
    """
    solid_initial = to_manifold(initial, initial_path)
    solid_target = to_manifold(target, target_path)
    target_volume = solid_target.volume()
    outside = (solid_target - solid_initial).volume()
    if outside > WATERTIGHT_VOLUME_RTOL * target_volume:
        share = 100.0 * outside / target_volume
        raise InputError(
            f"target is not inside the initial shape {Path(initial_path).name}: "
            f"{outside:.4g} mm^3 ({share:.2g} % of the target) lies outside",
            target_path,
        )
    return float(outside)
