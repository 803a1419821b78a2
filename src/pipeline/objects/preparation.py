"""The ``prepare`` and ``objects`` sections, and one object's clouds, action bounds and metadata.

For every object of the ``objects`` section, :func:`prepare_object` samples D even surface
points from each of its two meshes (:func:`pipeline.objects.sampling.sample_surface_even`) and
derives its action bounds (:mod:`pipeline.objects.bounds`). Each object draws from its own
generator (:func:`object_rng`), seeded by the sampling seed and the object's name, so adding an
object changes no other object's clouds.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.config import check_range, from_mapping
from pipeline.constants import Z_RANGE_MARGIN_MM
from pipeline.errors import InputError
from pipeline.types import Cloud

if TYPE_CHECKING:
    import trimesh


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
"""Object names become folder names: letters, digits, ``_ . -``, not starting with a dot."""


def _check_bounds(where: str, bounds: tuple[float, float]) -> None:
    lo, hi = bounds
    check_range(f"{where}[0]", lo, -90.0, 90.0)
    check_range(f"{where}[1]", hi, -90.0, 90.0)
    if not lo < hi:
        raise ValueError(f"{where} must have lo < hi, got [{lo}, {hi}]")


@dataclass(frozen=True)
class PrepareConfig:
    """The ``prepare`` section of params.yaml."""

    n_points: int = 2048
    """D: surface points per cloud, the same for the initial and the target cloud."""
    seed: int = 0
    """Sampling seed; each object's generator is ``default_rng([seed, crc32(name)])``."""
    oversample: int = 16
    """Uniform surface samples per kept point, thinned by farthest-point sampling."""
    roll_bounds_deg: tuple[float, float] = (-25.0, 25.0)
    """Allowed roll ``[lo, hi]`` in degrees (the paper's parameter table)."""
    pitch_bounds_deg: tuple[float, float] = (-25.0, 25.0)
    """Allowed pitch ``[lo, hi]`` in degrees (the paper's parameter table)."""
    z_margin_mm: float = Z_RANGE_MARGIN_MM
    """The derived z range starts this far below the deepest plane that touches the target."""
    tilt_grid: int = 21
    """Tilts per axis (corners included) over which the z range is derived."""
    z_bounds_mm: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Per-object override ``{name: [lo, hi]}`` of the derived z range, mm."""

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range value."""
        check_range("prepare.n_points", self.n_points, 16, 1_000_000)
        check_range("prepare.seed", self.seed, 0, None)
        check_range("prepare.oversample", self.oversample, 1, 1024)
        _check_bounds("prepare.roll_bounds_deg", self.roll_bounds_deg)
        _check_bounds("prepare.pitch_bounds_deg", self.pitch_bounds_deg)
        check_range("prepare.z_margin_mm", self.z_margin_mm, 0.0, None)
        check_range("prepare.tilt_grid", self.tilt_grid, 2, 1001)
        for name, (lo, hi) in self.z_bounds_mm.items():
            if not lo < hi:
                raise ValueError(f"prepare.z_bounds_mm.{name} must have lo < hi, got [{lo}, {hi}]")


@dataclass(frozen=True)
class ObjectEntry:
    """One entry of the ``objects`` section: the two meshes of a workpiece."""

    initial: str
    """Mesh of the initial shape (base + target + material), STL, OBJ or PLY, mm."""
    target: str
    """Mesh of the target shape (base + target), same frame."""
    base_top_mm: float | None = None
    """Height of the base's top face, mm, if known (recorded in the metadata)."""

    def validate(self) -> None:
        """Raise ValueError if a mesh path is empty."""
        for key in ("initial", "target"):
            if not getattr(self, key).strip():
                raise ValueError(f"{key} must name a mesh file")


@dataclass(frozen=True)
class Preparation:
    """The result of :func:`prepare_object` for one object."""

    name: str
    """Object name."""
    initial: Cloud
    """``(D, 3) float`` initial cloud, mm."""
    target: Cloud
    """``(D, 3) float`` target cloud, mm."""
    meta: dict[str, Any]
    """JSON-ready metadata (see :func:`prepare_object`)."""


def object_rng(seed: int, name: str) -> np.random.Generator:
    """The generator for one object: depends on the seed and the name only."""
    return np.random.default_rng([seed, zlib.crc32(name.encode("utf-8"))])


def _box(cloud: Cloud) -> dict[str, list[float]]:
    return {"min": [float(v) for v in cloud.min(axis=0)], "max": [float(v) for v in cloud.max(axis=0)]}


def prepare_object(
    name: str,
    initial_mesh: trimesh.Trimesh,
    target_mesh: trimesh.Trimesh,
    config: PrepareConfig,
    rng: np.random.Generator,
) -> Preparation:
    """Clouds, action bounds and metadata of one object (pure: no files, no output).

    Parameters
    ----------
    name : str
        Object name (selects a ``z_bounds_mm`` override).
    initial_mesh, target_mesh : trimesh.Trimesh
        Checked meshes, mm, object frame.
    config : PrepareConfig
    rng : numpy.random.Generator
        Split into one stream per cloud, so each cloud depends on its own mesh only.

    Returns
    -------
    prepared : Preparation
        ``initial`` and ``target`` are ``(D, 3)``; ``meta`` holds ``object, n_points, seed,
        oversample, cloud_bounds {initial, target: {min, max}}, volumes_mm3 {initial,
        target}, initial_shape_error`` (Chamfer of the initial cloud against the target
        cloud, mm^2) and ``action_bounds {lower, upper, z_source, tilt_grid, z_margin_mm}``.
    """
    from pipeline.geometry.chamfer import chamfer
    from pipeline.objects.bounds import action_bounds
    from pipeline.objects.sampling import sample_surface_even

    initial_rng, target_rng = rng.spawn(2)
    initial = sample_surface_even(initial_mesh, config.n_points, initial_rng, config.oversample)
    target = sample_surface_even(target_mesh, config.n_points, target_rng, config.oversample)
    bounds = action_bounds(
        np.asarray(initial_mesh.vertices),
        np.asarray(target_mesh.vertices),
        config.roll_bounds_deg,
        config.pitch_bounds_deg,
        config.tilt_grid,
        config.z_margin_mm,
        config.z_bounds_mm.get(name),
    )
    meta: dict[str, Any] = {
        "object": name,
        "n_points": config.n_points,
        "seed": config.seed,
        "oversample": config.oversample,
        "cloud_bounds": {"initial": _box(initial), "target": _box(target)},
        "volumes_mm3": {"initial": float(initial_mesh.volume), "target": float(target_mesh.volume)},
        "initial_shape_error": float(chamfer(initial, target)),
        "action_bounds": {
            **bounds.as_dict(),
            "tilt_grid": config.tilt_grid,
            "z_margin_mm": config.z_margin_mm,
        },
    }
    return Preparation(name=name, initial=initial, target=target, meta=meta)


def load_objects(params: dict[str, Any], source: Path) -> dict[str, ObjectEntry]:
    """The ``objects`` section as entries by name; a missing or malformed one is an InputError."""
    section = params.get("objects")
    if section is None:
        raise InputError("no 'objects' section (name each object's initial and target mesh)", source)
    if not isinstance(section, dict) or not section:
        raise InputError("section 'objects' must map object names to their meshes", source)
    entries: dict[str, ObjectEntry] = {}
    for name, entry in section.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise InputError(f"object name {name!r} must be letters, digits, '_', '.' or '-'", source)
        entries[name] = from_mapping(ObjectEntry, entry, f"objects.{name}", source)
    return entries


def _with_sources(meta: dict[str, Any], entry: ObjectEntry) -> dict[str, Any]:
    """Metadata with the mesh paths (and base height, if given) after the sampling keys."""
    head = ("object", "n_points", "seed", "oversample")
    out = {key: meta[key] for key in head}
    out["initial_mesh"] = entry.initial
    out["target_mesh"] = entry.target
    if entry.base_top_mm is not None:
        out["base_top_mm"] = entry.base_top_mm
    out.update({key: value for key, value in meta.items() if key not in head})
    return out
