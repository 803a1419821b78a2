"""The ``grind`` command line: one subcommand per pipeline stage (``grind <stage> --help``).

A stage module is imported only when its command is named, to run it or to print its help.
The stage modules import torch, numba, scikit-learn, MLflow, Open3D, pandas and the like inside
the functions that use them, so ``grind <stage> --help`` answers in a fraction of a second
(``tests/test_cli_help.py`` checks that none imports torch, MLflow, scikit-learn, Open3D or numba).
"""

from __future__ import annotations

import importlib
from typing import Any

import typer
import typer.core
import typer.main
from typer._click import Command, Context, HelpFormatter

from pipeline.allocator import keep_freed_memory

STAGES: dict[str, tuple[str, str]] = {
    "objects": ("pipeline.stages.objects", "Write the CAD meshes of objects A, B and C."),
    "prepare": ("pipeline.stages.prepare", "Check each object's meshes and sample its point clouds."),
    "collect": ("pipeline.stages.collect", "Initial random cutting surfaces of one seed."),
    "mbrl": ("pipeline.stages.mbrl", "MBRL episodes of every seed and alpha, fanned out, logged to MLflow."),
    "directreg-data": (
        "pipeline.stages.directreg_data",
        "DirectReg: random-action transitions of one variant.",
    ),
    "directreg-train": (
        "pipeline.stages.directreg_train",
        "DirectReg: train one variant, registered in MLflow.",
    ),
    "sac-train": ("pipeline.stages.sac", "Train MFRL-SAC (model-free Soft Actor-Critic), logged to MLflow."),
    "sac-sweep": (
        "pipeline.stages.sac_sweep",
        "Compare MFRL-SAC settings at a reduced budget (the sac_sweep section).",
    ),
    "evaluate": ("pipeline.stages.evaluate", "Compare the methods on the training object."),
    "generalize": ("pipeline.stages.generalize", "Use the learned CSDM unchanged on other objects."),
    "baselines": (
        "pipeline.stages.baselines",
        "DirectReg and MFRL-SAC on one object, paired with Proposed's runs.",
    ),
    "planners": ("pipeline.stages.planners", "Final shape error against the sample budget, per planner."),
    "report": ("pipeline.stages.report", "Build reports/report.html and its Markdown twin."),
    "render": ("pipeline.stages.render", "Draw an object or a saved cloud as a PNG."),
    "bench": ("pipeline.stages.bench", "Time one MPC planning step: fast exact cost vs brute force."),
    "experiments": ("pipeline.stages.experiments", "Queue the documented DVC experiments, or collect them."),
    "record": (
        "pipeline.stages.record",
        "Grind a session on the virtual robot cell and write it as a ROS bag.",
    ),
    "ingest": ("pipeline.stages.ingest", "Read grinding-cell recordings (ROS bags) into the step table."),
    "train": ("pipeline.stages.train", "Train a CSDM on ingested recordings."),
    "plan": ("pipeline.stages.plan", "The next cutting surface for a scanned workpiece."),
    "serve": ("pipeline.stages.serve", "Keep `grind plan` running: POST a scan, get the next cut (HTTP)."),
    "robot-collect": (
        "pipeline.stages.robot_collect",
        "Robot experiment: record and ingest the random initial cuts.",
    ),
    "robot-mbrl": ("pipeline.stages.robot_mbrl", "Robot experiment: MBRL on the virtual cell, through bags."),
    "robot-evaluate": (
        "pipeline.stages.robot_evaluate",
        "Robot experiment: compare the methods on the cell.",
    ),
}
"""Command name -> (module holding its ``command`` function, one-line help)."""


class LazyStages(typer.core.TyperGroup):
    """A group that lists the stages from :data:`STAGES` and imports one only to run it."""

    def list_commands(self, ctx: Context) -> list[str]:
        return list(STAGES)

    def get_command(self, ctx: Context, cmd_name: str) -> Command | None:
        if cmd_name not in STAGES:
            return None
        module = importlib.import_module(STAGES[cmd_name][0])
        single = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
        single.command(cmd_name, help=STAGES[cmd_name][1])(module.command)
        command = typer.main.get_command(single)
        command.name = cmd_name
        return command

    def format_help(self, ctx: Context, formatter: HelpFormatter) -> None:
        # Plain click help: typer's rich help would import every stage to read its help.
        super(typer.core.TyperGroup, self).format_help(ctx, formatter)

    def format_commands(self, ctx: Context, formatter: HelpFormatter) -> None:
        with formatter.section("Commands"):
            formatter.write_dl([(name, help_text) for name, (_, help_text) in STAGES.items()])


app = typer.Typer(
    name="grind",
    cls=LazyStages,
    help="Cutting-surface-aware MBRL for robotic grinding: the stages of the pipeline.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Cutting-surface-aware MBRL for robotic grinding: the stages of the pipeline."""


def main(*args: Any) -> None:
    """Console-script entry point."""
    keep_freed_memory()
    app()


if __name__ == "__main__":
    main()
