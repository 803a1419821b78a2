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

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from pipeline.config import from_mapping, read_params
from pipeline.console import console, progress
from pipeline.errors import InputError
from pipeline.io.atomic import write_json_atomic
from pipeline.io.clouds import write_cloud
from pipeline.objects.preparation import (
    Preparation,
    PrepareConfig,
    _with_sources,
    load_objects,
    object_rng,
    prepare_object,
)
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    import trimesh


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

    prepared: list[Preparation] = []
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
