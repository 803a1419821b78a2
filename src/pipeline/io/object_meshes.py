"""An object's two CAD meshes, as the ``objects`` section of a params file names them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.config import read_params
from pipeline.errors import InputError

if TYPE_CHECKING:
    import trimesh


@dataclass(frozen=True)
class ObjectMeshes:
    """An object's two CAD meshes, checked."""

    name: str
    initial: trimesh.Trimesh
    target: trimesh.Trimesh
    initial_path: Path
    target_path: Path


def load_object_meshes(params: Path, name: str) -> ObjectMeshes:
    """The meshes of object ``name`` from the params file's ``objects`` section."""
    from pipeline.io.meshes import load_mesh
    from pipeline.objects.preparation import load_objects

    objects = load_objects(read_params(params), params)
    if name not in objects:
        known = ", ".join(objects) or "none"
        raise InputError(f"no object '{name}' in section 'objects' (known: {known})", params)
    entry = objects[name]
    initial, target = Path(entry.initial), Path(entry.target)
    return ObjectMeshes(name, load_mesh(initial), load_mesh(target), initial, target)
