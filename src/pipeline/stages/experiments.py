"""``grind experiments``: queue the documented DVC experiments and collect their headline metrics.

The experiments (params.yaml section ``robustness``, docs/experiments.md) are runs of
``dvc exp run`` with a few params changed, on the stages ``robustness.stages`` names for their
group (by default the simulated comparison, or MBRL alone), in three groups:

``cells``
    alternative simulation cells (a softer robot, a lower force limit, more deviation noise):
    the stop model's regularisation and the MPC's penalties were chosen on the default cell,
    so the robustness table asks which orderings of the methods survive on the others.
``softer``
    a softer robot with a lower force limit, where the first MBRL episodes meet the protective
    stop more often: the first episode's shape error and stops beside the default cell's.
``statistics``
    the default cell with 30 runs per method instead of the paper's 6.

``grind experiments queue`` queues each as ``dvc exp run --queue -n <name> -S key=value ...``
(``dvc queue start -j 1`` runs them); ``grind experiments collect`` reads ``dvc exp show --json``
and writes, for the default run and every finished experiment of a configured name, its params
overrides and headline metrics, and from the experiment's commit its learning curves (first
episode) and its statistics (stds, p-values), to one JSON file that the report reads when it exists.
"""

from __future__ import annotations

import enum
import shlex
from pathlib import Path

import typer

from pipeline.console import console
from pipeline.errors import InputError
from pipeline.io.dvc_experiments import (
    ReadFile,
    collect_experiments,
    git_reader,
    last_line,
    mismatches,
    params_differ_from_head,
    parse_exp_show,
    run_dvc,
)
from pipeline.io.robustness_config import load_config, queue_commands
from pipeline.stages.command import fail_cleanly


class Action(enum.StrEnum):
    """What ``grind experiments`` does."""

    queue = "queue"
    collect = "collect"


@fail_cleanly
def command(
    action: Action = typer.Argument(..., help="queue: queue the experiments; collect: gather their metrics."),
    params: Path = typer.Option(Path("params.yaml"), help="Params file with the section `robustness`."),
    names: str = typer.Option("", help="queue: comma-separated experiment names (default: all of them)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="queue: print the dvc commands, run nothing."),
    out: Path = typer.Option(Path("reports/experiments.json"), help="collect: the JSON the report reads."),
    from_json: Path | None = typer.Option(
        None, help="collect: read this saved `dvc exp show --json` output instead of running dvc."
    ),
    all_commits: bool = typer.Option(
        False, "--all-commits", help="collect: also experiments of older commits (`dvc exp show -A`)."
    ),
    headline_dir: str = typer.Option("reports/headline", help="collect: the headline metrics folder."),
    metrics_dir: str = typer.Option("reports/metrics", help="collect: the full metrics folder."),
    curves_dir: str = typer.Option("reports/mbrl", help="collect: the MBRL learning-curve folder."),
    timings_dir: str = typer.Option("reports/timings", help="collect: the stage-time folder."),
) -> None:
    """Queue the robustness experiments (`dvc exp run --queue`), or collect their headline metrics."""
    cfg = load_config(params)
    root = params.resolve().parent
    if action is Action.queue:
        chosen = [n.strip() for n in names.split(",") if n.strip()]
        from pipeline.config import read_params

        if params_differ_from_head(params):
            console.print(
                f"experiments: warning: {params} differs from the last commit; a queued experiment "
                "runs the workspace's params and code with its own settings on top"
            )
        for cmd in queue_commands(cfg, read_params(params), chosen):
            print(shlex.join(cmd), flush=True)
            if not dry_run:
                console.print(f"  {last_line(run_dvc(cmd, cwd=root))}")
        if not dry_run:
            console.print("experiments: queued; run them with `dvc queue start -j 1`")
        return
    from pipeline.io.atomic import write_json_atomic

    if from_json is not None:
        if not from_json.is_file():
            raise InputError("file not found", from_json)
        text = from_json.read_text(encoding="utf-8")
        read: ReadFile | None = None
    else:
        text = run_dvc(["dvc", "exp", "show", "--json", *(["--all-commits"] if all_commits else [])], root)
        read = git_reader(root)
    collected = collect_experiments(
        parse_exp_show(text), cfg, headline_dir, read, metrics_dir, curves_dir, timings_dir
    )
    for line in mismatches(collected):
        console.print(f"experiments: warning: {line}")
    write_json_atomic(out, collected)
    found = [n for n in collected["experiments"] if n != "default"]
    console.print(
        f"experiments: wrote {out}: default and {len(found)} experiments"
        + (f" ({', '.join(found)})" if found else "")
        + (f"; not there: {', '.join(collected['missing'])}" if collected["missing"] else "")
    )
    if collected["missing"] and not all_commits and from_json is None:
        console.print(
            "experiments: DVC lists only the experiments of the current commit; for those queued "
            "before it, add --all-commits"
        )
