"""``grind report``: one self-contained HTML page of the run's results, and its Markdown twin.

Reads (``R`` = ``--reports-dir``, ``D`` = ``--clouds-dir``; objects from ``evaluate.object``
and ``generalize.objects``, seeds and alphas from ``mbrl``):

required
    ``--params``; ``R/metrics/<training>.json``, ``R/curves/<training>.csv``,
    ``R/runs/<training>.parquet`` (``grind evaluate``); ``R/mbrl/seed<S>-alpha<A>.json`` for
    every seed and alpha (``grind mbrl``).
optional (reported as missing on the page)
    ``R/metrics|curves|runs/<obj>`` of the other objects (``grind generalize``);
    ``R/shapes/<obj>/<method>.ply``, each method's final cloud (its first run) for the renders,
    with ``D/<obj>/target.ply`` and ``base_top_mm`` of ``D/<obj>/meta.json``;
    ``R/first_actions/<obj>.csv`` (columns ``method, roll, pitch, z``: one row per planning of
    the first step from the initial shape); ``R/timings/*.json`` (one ``{stage, seconds}`` per stage run);
    ``--lock`` (``dvc.lock``, for the list of stages).
optional, the robot experiment (objects, methods, seeds and input sets from ``robot``, read
leniently; none there: the robot section says the robot stages have not run)
    ``R/metrics|curves|runs/robot-<obj>``; ``R/robot/mbrl/<inputs>-seed<S>.json``;
    ``R/shapes/robot-<obj>/<method>.ply`` with ``R/shapes/robot-<obj>/target.ply``.

A missing required input, or any input that is there but unreadable, is one line naming the
file (exit status 2) and nothing is written. Writes the PNGs to ``--figures-dir``, then the
Markdown, then the HTML, each atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.console import console
from pipeline.stages.command import fail_cleanly


def __getattr__(name: str) -> Any:
    """The loaders live in :mod:`pipeline.report.loading` (pandas, matplotlib and the renderer
    load with it), imported on first use so that ``grind report --help`` stays instant."""
    from pipeline.report import loading

    return getattr(loading, name)


@fail_cleanly
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file (its folder is the git repository)."),
    reports_dir: Path = typer.Option(
        Path("reports"), help="Folder of the stage outputs (metrics, curves, ...)."
    ),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare` (targets)."),
    lock: Path = typer.Option(Path("dvc.lock"), help="DVC lock file, for the list of stages (optional)."),
    out: Path = typer.Option(Path("reports/report.html"), help="The self-contained HTML report."),
    markdown: Path = typer.Option(Path("reports/report.md"), help="Its Markdown twin."),
    figures_dir: Path = typer.Option(Path("reports/figures"), help="Folder for the PNGs the Markdown links."),
) -> None:
    """Build the report page: learning curves, task performance, tables beside the paper's."""
    from pipeline.report.build import build_report
    from pipeline.report.loading import attach_robot, load_inputs, render_shapes, write_report

    inputs, to_render = load_inputs(params, reports_dir, clouds_dir, lock)
    robot_render = attach_robot(inputs, reports_dir, clouds_dir)
    n_missing = sum(1 for _, _, status in inputs.inputs if status != "read")
    console.print(f"report: read {len(inputs.inputs) - n_missing} inputs ({n_missing} optional not found)")
    renders, used, failed = render_shapes(to_render)
    inputs.renders = renders
    inputs.notes["renders"] = used
    inputs.missing.setdefault("renders", []).extend(failed)
    if inputs.robot is not None and robot_render:
        inputs.robot.renders, used, failed = render_shapes(robot_render, "Virtual robot cell, object")
        inputs.notes["robot"] = used
        inputs.missing.setdefault("robot", []).extend(failed)
    console.print("report: building figures and tables")
    report = build_report(inputs)
    write_report(report, out, markdown, figures_dir)
    console.print(
        f"report: wrote {out} ({len(report.figures)} figures, {len(report.tables)} tables), "
        f"{markdown} and {len(report.figures)} PNGs in {figures_dir}"
    )
