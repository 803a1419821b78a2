"""``grind plan``: the next cutting surface for a scanned workpiece.

``grind plan --scan FILE --object NAME --model URI_OR_FOLDER`` reads a scan (a PLY or PCD file
in mm, workpiece frame, or a bag whose last scan it takes, with the commands before it),
registers it onto the object's initial mesh, plans with the MPC (params ``mpc`` and
``cell_planning``) and prints the next plane, the predicted deviation with its standard
deviation, the stop probability, the shape error now and predicted after the cut, whether the
plan is safe from over-cutting, and whether the part is finished. ``--json`` prints one JSON
object; ``--out PNG`` draws the predicted result. The planner is the library's
(:class:`pipeline.algorithms.plan_service.ScanPlanner`), the one ``grind serve`` keeps running.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from pipeline.console import console
from pipeline.stages.command import fail_cleanly


@fail_cleanly
def command(
    scan: Path = typer.Option(..., help="A PLY/PCD scan (mm, workpiece frame) or a bag (its last scan)."),
    object_name: str = typer.Option(..., "--object", help="The workpiece (params.yaml `objects`)."),
    model: str = typer.Option(..., help="The CSDM: models:/NAME@ALIAS or a model folder."),
    params: Path = typer.Option(
        Path("params.yaml"), help="Params file (objects, mpc, cell_planning, scanner)."
    ),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    seed: int = typer.Option(
        0, min=0, help="Seed of the planner's draws (numpy default_rng; `grind serve` uses the same)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    out: Path | None = typer.Option(None, help="Draw the predicted result as a PNG here."),
) -> None:
    """Plan the next cutting surface for a scanned workpiece."""
    from pipeline.algorithms.plan_service import ScanPlanner, read_scan

    started = time.perf_counter()
    planner = ScanPlanner.load(params, clouds_dir, object_name, model)
    points, done = read_scan(scan, planner.setup.recording)
    planned = planner.plan(points, done, seed, source=scan)
    cut, seen, obj, targets = planned.cut, planned.seen, planner.setup.obj, planner.targets
    answer = planned.answer()
    answer["seconds"] = round(time.perf_counter() - started, 3)
    if out is not None:
        from pipeline.viz.render import render_views

        base_top = obj.meta.get("base_top_mm")
        title = f"{object_name}: after the planned cut" if not cut.finished else f"{object_name}: finished"
        shown = cut.predicted_state if not cut.finished else seen.state
        render_views(shown, targets.visible, base_top, title, out)
    if as_json:
        print(json.dumps(answer))
        return
    if cut.finished:
        console.print(
            f"plan: finished (shape error {cut.shape_error_now:.4f} mm^2; no plane lowers it further)"
        )
        return
    roll, pitch, z = cut.action
    console.print(
        f"plan: next cut roll {roll:+.2f} deg, pitch {pitch:+.2f} deg, z {z:.3f} mm\n"
        f"plan: predicted deviation {cut.predicted_deviation_mm:+.3f} "
        f"± {cut.predicted_deviation_std_mm:.3f} mm, "
        f"stop probability {cut.stop_probability:.3f}\n"
        f"plan: shape error {cut.shape_error_now:.4f} -> {cut.predicted_shape_error:.4f} mm^2, "
        f"{'safe from over-cutting' if cut.overcut_safe else 'NOT safe from over-cutting'} "
        f"({answer['seconds']:.2f} s)"
    )
