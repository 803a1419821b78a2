"""``grind ingest``: recordings of a grinding cell (ROS 1 / ROS 2 bags) to the step table.

``grind ingest BAG... --object NAME --out FILE.parquet`` reads each session (RECORDING.md),
registers every scan onto the object's initial mesh, fits the actually cut plane of every
step, and writes the step table (:data:`pipeline.perception.steps.STEP_TABLE_COLUMNS`) plus a
summary (steps, usable, stops, deviation statistics) printed and written beside it as JSON.
With ``--truth`` (the side files ``grind record`` writes) the summary also gives the
recovered deviation's error and whether every protective stop was found.

A path may be a bag, the files of a split session, or a folder of sessions (a folder without
``metadata.yaml`` holding ``.bag`` files or ROS 2 bag folders, read in name order). A bag that
cannot be read at all is named with its problem in one line and skipped (where it is the only
session, that line is the whole output, and the exit status 2); the bad steps of a partly bad bag
are kept with ``usable = false`` and their ``problem``. Every error and problem is one line, never
wrapped. The exit status is non-zero when nothing usable remains.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer
from rich.progress import TaskID

from pipeline.config import load_section
from pipeline.console import console, line, progress
from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path, write_json_atomic
from pipeline.io.object_meshes import load_object_meshes
from pipeline.io.sessions import group_sessions
from pipeline.perception.recording_config import RecordingConfig
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    import pandas as pd


def read_truth(paths: list[Path]) -> dict[str, pd.DataFrame]:
    """Truth side files of ``grind record``: session name -> its per-step truth table."""
    import pandas as pd

    truth = {}
    for path in paths:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            truth[str(data["session"])] = pd.DataFrame(data["steps"])
        except FileNotFoundError:
            raise InputError("truth file not found", path) from None
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            raise InputError(
                "not a truth file of `grind record` (needs 'session' and 'steps')", path
            ) from None
    return truth


def accuracy(table: pd.DataFrame, truth: dict[str, pd.DataFrame]) -> dict[str, Any]:
    """The recovered deviation against the truth, and the stops found.

    Returns ``deviation_abs_error_mm`` (median, p95, max, n over usable, uninterrupted steps
    with a fitted plane), ``stops_true``, ``stops_found`` (true stops flagged in the table),
    ``stops_false`` (flagged, not true).
    """
    errors: list[float] = []
    stops_true = stops_found = stops_false = 0
    for session, steps in table.groupby("session", sort=False):
        if session not in truth:
            continue
        ref = truth[str(session)].set_index("step")
        joined = steps.join(ref[["deviation_mm", "protective_stop"]].add_suffix("_true"), on="step")
        true_stop = joined["protective_stop_true"].astype(bool)
        stops_true += int(true_stop.sum())
        stops_found += int((true_stop & joined["protective_stop"].astype(bool)).sum())
        stops_false += int((~true_stop & joined["protective_stop"].astype(bool)).sum())
        ok = joined["usable"].astype(bool) & ~joined["protective_stop"].astype(bool) & ~true_stop
        ok &= joined["cut_face_points"] > 0
        errors += list(np.abs(joined.loc[ok, "deviation_mm"] - joined.loc[ok, "deviation_mm_true"]))
    err = np.asarray(errors, dtype=np.float64)
    stats = (
        {
            "median": float(np.median(err)),
            "p95": float(np.percentile(err, 95)),
            "max": float(err.max()),
            "n": len(err),
        }
        if err.size
        else {"n": 0}
    )
    return {"deviation_abs_error_mm": stats, "stops_true": stops_true, "stops_found": stops_found,
            "stops_false": stops_false}  # fmt: skip


def _print_summary(summary: dict[str, Any], out: Path) -> None:
    dev = summary["deviation_mm"]
    console.print(
        f"ingest: {summary['sessions']} session(s), {summary['steps']} steps, {summary['usable']} usable, "
        f"{summary['protective_stops']} protective stops -> {out}"
    )
    if dev:
        console.print(
            f"ingest: deviation {dev['mean']:+.3f} ± {dev['std']:.3f} mm "
            f"(min {dev['min']:+.3f}, max {dev['max']:+.3f})"
        )
    for problem in summary["problems"]:
        line(f"ingest: unusable: {problem}")
    acc = summary.get("accuracy")
    if acc:
        e = acc["deviation_abs_error_mm"]
        if e["n"]:
            console.print(
                f"ingest: against the truth: |deviation error| median {e['median']:.4f} mm, "
                f"95th percentile {e['p95']:.4f} mm (n = {e['n']}); "
                f"stops found {acc['stops_found']} of {acc['stops_true']}, false {acc['stops_false']}"
            )


@fail_cleanly
@records_time("ingest")
def command(
    bags: list[Path] = typer.Argument(
        ..., help="Sessions: ROS 1 .bag files, ROS 2 bag folders, or folders of them (read in name order)."
    ),
    object_name: str = typer.Option(..., "--object", help="The workpiece's object (params.yaml `objects`)."),
    params: Path = typer.Option(Path("params.yaml"), help="Params file (objects and `recording`)."),
    out: Path = typer.Option(Path("data/ingest/steps.parquet"), help="Step table to write (Parquet)."),
    summary_out: Path | None = typer.Option(
        None, "--summary", help="Summary JSON (default: OUT with .json)."
    ),
    truth: list[Path] = typer.Option([], help="Truth side files of `grind record`, to measure accuracy."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Read grinding-cell recordings and write their step table (RECORDING.md)."""
    import pandas as pd

    from pipeline.perception.registration import ReferenceSurface
    from pipeline.perception.steps import STEP_TABLE_COLUMNS, ingest_session, summarize_table

    cfg = load_section(params, "recording", RecordingConfig)
    meshes = load_object_meshes(params, object_name)
    truths = read_truth(truth)
    reference = ReferenceSurface(meshes.initial)
    tables, failed = [], 0
    sessions = group_sessions(bags)
    with progress() as bar:
        for paths in sessions:
            try:
                session = cfg.read_session(paths)
            except InputError as exc:
                if len(sessions) == 1:
                    raise  # its one line is the whole story
                line(f"error: {exc}")
                failed += 1
                continue
            task = bar.add_task(f"ingest {session.name}", total=max(len(session.commands), 1))

            def on_step(done: int, total: int, task: TaskID = task) -> None:
                bar.update(task, completed=done)

            tables.append(ingest_session(session, reference, cfg.settings, on_step))
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=list(STEP_TABLE_COLUMNS))
    summary: dict[str, Any] = summarize_table(table) if tables else {"sessions": 0, "steps": 0, "usable": 0}
    summary["unreadable_bags"] = failed
    if truths and tables:
        summary["accuracy"] = accuracy(table, truths)
    if not tables or not table["usable"].any():
        for problem in summary.get("problems", []):
            line(f"ingest: unusable: {problem}")
        raise InputError(f"nothing usable in {len(sessions)} session(s): no step table written", bags[0])
    with atomic_path(out) as tmp:
        table.to_parquet(tmp, index=False)
    write_json_atomic(summary_out or out.with_suffix(".json"), summary)
    _print_summary(summary, out)
