"""Stage ``prepare``: CAD meshes to point clouds and per-object metadata.

For every object named in params.yaml's ``objects`` section, check its two meshes (see
:func:`pipeline.io.meshes.load_mesh` and :func:`~pipeline.io.meshes.check_inside`), sample D
even surface points from each (:func:`pipeline.objects.sampling.sample_surface_even`), derive
its action bounds (:mod:`pipeline.objects.bounds`) and write::

    <out_dir>/<name>/initial.ply   (D, 3) initial cloud, mm
    <out_dir>/<name>/target.ply    (D, 3) target cloud, mm
    <out_dir>/<name>/meta.json     object, D, seed, meshes, bounds, volumes, action bounds

Every named object's meshes are checked before anything is written, so a bad mesh leaves
earlier outputs as they were. Each object draws from its own generator, seeded by the
sampling seed and the object's name, so adding an object changes no other object's clouds.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from pipeline.config import check_range, from_mapping, read_params
from pipeline.constants import Z_RANGE_MARGIN_MM
from pipeline.errors import InputError
from pipeline.io.atomic import write_json_atomic
from pipeline.io.clouds import write_cloud
from pipeline.stages.common import TIMING_HELP, console, fail_cleanly, progress, records_time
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
class PreparedObject:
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
) -> PreparedObject:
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
    prepared : PreparedObject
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
    return PreparedObject(name=name, initial=initial, target=target, meta=meta)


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


@fail_cleanly
@records_time("prepare")
def command(
    params: Annotated[Path, typer.Option(help="params.yaml to read (sections objects, prepare).")] = Path(
        "params.yaml"
    ),
    out_dir: Annotated[
        Path, typer.Option(help="Folder for <name>/initial.ply, target.ply, meta.json.")
    ] = Path("data/clouds"),
    objects: Annotated[
        list[str] | None,
        typer.Option("--object", "-o", help="Object to prepare (repeat for several); default: all."),
    ] = None,
    timing: Annotated[Path | None, typer.Option(help=TIMING_HELP)] = None,
) -> None:
    """Check each object's CAD meshes, sample its point clouds and write them with metadata."""
    from pipeline.io.meshes import check_inside, load_mesh

    raw = read_params(params)
    config = from_mapping(PrepareConfig, raw.get("prepare"), "prepare", params)
    entries = load_objects(raw, params)
    for name in config.z_bounds_mm:
        if name not in entries:
            raise InputError(f"prepare.z_bounds_mm names unknown object '{name}'", params)
    names = list(entries) if not objects else list(dict.fromkeys(objects))
    for name in names:
        if name not in entries:
            raise InputError(f"unknown object '{name}' (known: {', '.join(entries)})", params)

    # Check every mesh before anything is written.
    meshes: dict[str, tuple[trimesh.Trimesh, trimesh.Trimesh]] = {}
    for name in names:
        entry = entries[name]
        initial, target = load_mesh(entry.initial), load_mesh(entry.target)
        check_inside(initial, target, entry.initial, entry.target)
        meshes[name] = (initial, target)

    prepared: list[PreparedObject] = []
    with progress() as bar:
        task = bar.add_task("sampling", total=len(names))
        for name in names:
            bar.update(task, description=f"sampling {name}")
            initial, target = meshes[name]
            try:
                prepared.append(prepare_object(name, initial, target, config, object_rng(config.seed, name)))
            except ValueError as exc:
                raise InputError(str(exc), entries[name].target) from None
            bar.advance(task)

    for item in prepared:
        folder = out_dir / item.name
        write_cloud(folder / "initial.ply", item.initial)
        write_cloud(folder / "target.ply", item.target)
        write_json_atomic(folder / "meta.json", _with_sources(item.meta, entries[item.name]))
        ab, error = item.meta["action_bounds"], item.meta["initial_shape_error"]
        console.print(
            f"{item.name}: {config.n_points} points, z [{ab['lower'][2]:.3f}, {ab['upper'][2]:.3f}] mm "
            f"({ab['z_source']}), initial shape error {error:.4f} mm^2 -> {folder}",
            soft_wrap=True,
        )
