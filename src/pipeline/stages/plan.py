"""``grind plan``: the next cutting surface for a scanned workpiece.

``grind plan --scan FILE --object NAME --model URI_OR_FOLDER`` reads a scan (a PLY or PCD file
in mm, workpiece frame, or a bag whose last scan it takes, with the commands before it),
registers it onto the object's initial mesh, plans with the MPC (params ``mpc`` and
``cell_planning``) and prints the next plane, the predicted deviation with its standard
deviation, the stop probability, the shape error now and predicted after the cut, whether the
plan is safe from over-cutting, and whether the part is finished. ``--json`` prints one JSON
object; ``--out PNG`` draws the predicted result.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer

from pipeline.algorithms.cell_setup import CellSetup
from pipeline.console import console
from pipeline.errors import InputError
from pipeline.perception.recording_config import RecordingConfig
from pipeline.stages.command import fail_cleanly
from pipeline.types import FloatArray

if TYPE_CHECKING:
    from pipeline.models.csdm import CSDM

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".pts")
MIN_EXTENT_MM = 2.0
"""A scan narrower than this in every direction is not a workpiece in mm (a scan saved in
metres is 1000 times smaller)."""


def load_model(uri: str) -> CSDM:
    """A CSDM from ``models:/NAME@ALIAS`` or a model folder; a missing or corrupt one is one line."""
    if not uri.startswith("models:/"):
        from pipeline.io.csdm_files import read_csdm_folder

        if not (Path(uri) / "MLmodel").is_file():
            raise InputError(
                "no MLflow model here (expected a folder with an MLmodel file, or models:/NAME@ALIAS)", uri
            )
        return read_csdm_folder(uri)
    from pipeline.tracking import load_csdm

    try:
        return load_csdm(uri)
    except Exception as exc:  # MLflow and skops raise many types for a bad model
        raise InputError(
            f"the CSDM could not be loaded ({type(exc).__name__}: {str(exc)[:160]})", uri
        ) from None


def read_scan(path: Path, cfg: RecordingConfig) -> tuple[FloatArray, FloatArray]:
    """The scan's points ``(N, 3)`` mm and the planes commanded before it ``(M, 3)``."""
    from pipeline.io.bags import read_session
    from pipeline.io.clouds import read_cloud

    if path.suffix.lower() in CLOUD_SUFFIXES:
        points = read_cloud(path)
        extent = float(np.ptp(points, axis=0).max())
        if extent < MIN_EXTENT_MM:
            raise InputError(
                f"the scan spans only {extent:.3g} mm: scans are read in mm (saved in metres?)", path
            )
        return points, np.zeros((0, 3))
    session = read_session([path], cfg.topics)
    good = [s for s in session.scans if s.points_mm is not None and not s.problem]
    if not good:
        raise InputError("no decodable scan in the bag", path)
    last = good[-1]
    if last.frame_id != cfg.frame_id:
        raise InputError(f"the last scan is in frame '{last.frame_id}', expected '{cfg.frame_id}'", path)
    assert last.points_mm is not None
    if len(last.points_mm) < cfg.min_scan_points:
        raise InputError(f"the last scan has only {len(last.points_mm)} valid points", path)
    done = [c.action for c in session.commands if c.stamp_ns < last.stamp_ns and not c.problem]
    return last.points_mm, np.asarray(done, dtype=np.float64).reshape(-1, 3)


@fail_cleanly
def command(
    scan: Path = typer.Option(..., help="A PLY/PCD scan (mm, workpiece frame) or a bag (its last scan)."),
    object_name: str = typer.Option(..., "--object", help="The workpiece (params.yaml `objects`)."),
    model: str = typer.Option(..., help="The CSDM: models:/NAME@ALIAS or a model folder."),
    params: Path = typer.Option(
        Path("params.yaml"), help="Params file (objects, mpc, cell_planning, scanner)."
    ),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    seed: int = typer.Option(0, help="Seed of the planner's draws."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    out: Path | None = typer.Option(None, help="Draw the predicted result as a PNG here."),
) -> None:
    """Plan the next cutting surface for a scanned workpiece."""
    from pipeline.algorithms.next_cut import observe, plan_next_cut
    from pipeline.perception.registration import ReferenceSurface

    started = time.perf_counter()
    setup = CellSetup.load(params, clouds_dir, object_name)
    rec_cfg, plan_cfg, meshes, obj = setup.recording, setup.planning, setup.meshes, setup.obj
    deviation = load_model(model)
    points, done = read_scan(scan, rec_cfg)
    try:
        seen = observe(points, ReferenceSurface(meshes.initial), done, rec_cfg.state_points)
    except ValueError as exc:
        raise InputError(
            f"the scan could not be registered onto {meshes.initial_path.name} ({exc})", scan
        ) from None
    mpc, targets = setup.planner()
    cut = plan_next_cut(
        seen.state, mpc, deviation, targets.full, plan_cfg.finish_improvement_mm2, np.random.default_rng(seed)
    )
    answer = cut.as_json()
    answer["registration_rmse_mm"] = float(seen.registration.rmse_mm)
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
