"""Stage ``objects``: write the CAD meshes of the paper's objects as binary STL.

For every name (default: A, B and C) it builds the object with
:func:`pipeline.objects.cad.build_object` and writes::

    <out_dir>/<name>_initial.stl   base + target + material, mm
    <out_dir>/<name>_target.stl    base + target, mm

These are the meshes params.yaml's ``objects`` section names for ``grind prepare``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from pipeline.console import console
from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path
from pipeline.stages.command import fail_cleanly

if TYPE_CHECKING:
    import trimesh


def write_stl(path: Path, mesh: trimesh.Trimesh) -> Path:
    """Write a mesh as binary STL, atomically."""
    from trimesh.exchange.stl import export_stl

    with atomic_path(path) as tmp:
        tmp.write_bytes(export_stl(mesh))
    return path


@fail_cleanly
def command(
    names: Annotated[
        list[str] | None,
        # The names of pipeline.objects.cad.OBJECT_NAMES, written out: that module imports
        # trimesh, which --help must not (tests/test_cli_help.py checks they agree).
        typer.Argument(help="Objects to build (default: all of A, B, C)."),
    ] = None,
    out_dir: Annotated[
        Path, typer.Option(help="Folder for <name>_initial.stl and <name>_target.stl.")
    ] = Path("data/objects"),
) -> None:
    """Build the CAD meshes of objects A, B and C and write them as binary STL (mm)."""
    from pipeline.objects.cad import OBJECT_NAMES, build_object

    chosen = list(names) if names else list(OBJECT_NAMES)
    unknown = [n for n in chosen if n not in OBJECT_NAMES]
    if unknown:
        raise InputError(f"unknown object {unknown[0]!r} (known: {', '.join(OBJECT_NAMES)})")
    for name in dict.fromkeys(chosen):
        obj = build_object(name)
        for kind, mesh in (("initial", obj.initial), ("target", obj.target)):
            path = write_stl(out_dir / f"{name}_{kind}.stl", mesh)
            console.print(
                f"{path}: {len(mesh.faces)} triangles, {mesh.volume:.0f} mm^3, "
                f"z {mesh.bounds[0, 2]:.1f}..{mesh.bounds[1, 2]:.1f} mm"
            )
