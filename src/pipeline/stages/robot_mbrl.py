"""``grind robot-mbrl``: MBRL on the virtual robot cell for every (chain, seed), through bags.

A chain is an input set of ``robot.inputs`` learned with our planner (``6in``: Proposed, ``2in``:
Proposed-2in) or with the paper's (``paper-6in``: Proposed-paper's chain; random shooting over
the fixed z range, the paper's cost, the first plane executed, no stop model). By default the
stage runs every chain that ``robot.methods`` evaluates, for every seed of ``robot.seeds``;
``--chain`` and ``--seed`` pick some. The runs are independent tasks of the executor
(``compute``): each builds its own lab and writes its own bags.

One run: the CSDM (the chain's inputs) is trained on the seed's ingested initial data; each of
``robot.n_episodes`` episodes then grinds ``cell_planning.steps`` planes on a fresh workpiece with
the chain's planner, is written as a bag into ``--bags-dir``, ingested, appended and the CSDM
retrained: the bag is the only way data reaches the model. Writes into ``--out-dir`` (replaced
whole): each episode's CSDM in MLflow's format (``episode_XX/``), the training data
(``data.parquet``), ``registered.json``; ``--curve`` gets the learning curve (observed and true
final shape error per episode). The paths are templates: ``{seed}``, ``{object}`` and ``{tag}``
(the run's folder name, ``6in-seed0``, ``paper-6in-seed1``) are filled per run. MLflow (one run per chain
and seed) is written here, once every run came back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from pipeline.algorithms.robot_config import INPUT_SET_OF, PLANNER_OF, RobotConfig
from pipeline.config import load_section
from pipeline.console import console
from pipeline.errors import InputError
from pipeline.run_names import robot_tag
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time
from pipeline.stages.run_paths import check_template, fill

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.models.csdm import CSDM

RUN_FIELDS = ("tag", "seed", "object")
"""The fields a per-run path template may hold."""

PAPER_PREFIX = "paper-"
"""A chain named ``paper-<inputs>`` learns with the paper's planner."""


def chain_of(method: str) -> str:
    """The chain a learned method of ``robot.methods`` evaluates: ``6in``, ``2in``, ``paper-6in``."""
    inputs = INPUT_SET_OF[method]
    return inputs if PLANNER_OF[method] == "ours" else f"{PAPER_PREFIX}{inputs}"


def split_chain(chain: str) -> tuple[str, str]:
    """``(inputs, planner)`` of a chain name."""
    if chain.startswith(PAPER_PREFIX):
        return chain.removeprefix(PAPER_PREFIX), "paper"
    return chain, "ours"


@dataclass(frozen=True)
class ChainRun:
    """One (chain, seed): what a worker needs to run it (small, so a task carries it)."""

    params: Path
    clouds_dir: Path
    chain: str
    seed: int
    data: Path
    bags_dir: Path

    @property
    def tag(self) -> str:
        inputs, planner = split_chain(self.chain)
        return robot_tag(inputs, self.seed, planner)


@dataclass(frozen=True)
class EpisodeRecord:
    """What the stage's process logs of one episode (the session itself stays in its bag)."""

    episode: int
    observed_errors: Any
    """``(T + 1,)`` shape error per step, measured from the scans."""
    true_final: float
    stops: int
    data_steps: int
    csdm: CSDM


@dataclass(frozen=True)
class ChainResult:
    """One run's episodes, its final training data and the cell's reference error."""

    episodes: list[EpisodeRecord]
    data: pd.DataFrame
    reference_error: float
    config: dict[str, Any]


def run_chain(run: ChainRun) -> ChainResult:
    """Run one (chain, seed) of robot MBRL: a task of ``grind robot-mbrl`` (any process)."""
    from pipeline.algorithms import cell_lab
    from pipeline.algorithms.cell_setup import make_lab
    from pipeline.config import as_dict
    from pipeline.models.csdm_config import CSDMConfig
    from pipeline.stages.train import read_step_tables

    cfg = load_section(run.params, "robot", RobotConfig)
    csdm_cfg = load_section(run.params, "csdm", CSDMConfig)
    inputs, planner = split_chain(run.chain)
    initial = read_step_tables([run.data])
    lab, mpc, setup = make_lab(run.params, run.clouds_dir, cfg.object, cfg.format)
    if planner == "paper":  # the paper's planner: random shooting, fixed z, no stop term
        mpc = setup.planner(paper=True)[0]
    _, episodes = cell_lab.run_robot_mbrl(
        lab, [initial], mpc, cfg.inputs[inputs], cfg.n_episodes, setup.planning.steps, run.seed,
        csdm_cfg.n_restarts, csdm_cfg.stop_c, run.bags_dir,
    )  # fmt: skip
    records = [
        EpisodeRecord(
            e.episode,
            e.recorded.observed_errors,
            float(e.recorded.truth["steps"][-1]["shape_error"]),
            int(e.table["protective_stop"].sum()),
            int((~e.data["protective_stop"]).sum()),
            e.csdm,
        )
        for e in episodes
    ]
    config = {
        "robot": as_dict(cfg), "cell_planning": as_dict(setup.planning), "mpc": as_dict(setup.mpc_cfg),
        "csdm": as_dict(csdm_cfg), "robot_cell": as_dict(lab.cell_model), "seed": run.seed, "inputs": inputs,
        "planner": planner,
    }  # fmt: skip
    return ChainResult(records, episodes[-1].data, lab.targets.reference_error, config)


@fail_cleanly
@records_time("robot-mbrl")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    chain: list[str] = typer.Option(
        [],
        help="Chain to run (repeatable): an input set of robot.inputs (6in, 2in) or paper-6in; "
        "default: every chain robot.methods evaluates.",
    ),
    seed: list[int] = typer.Option([], help="Seed to run (repeatable; default: robot.seeds)."),
    data: Path = typer.Option(
        Path("data/robot/collect/seed{seed}.parquet"), help="Ingested initial data of each seed ({seed})."
    ),
    bags_dir: Path = typer.Option(Path("data/robot/mbrl/{tag}"), help="Folder for each run's episode bags."),
    out_dir: Path = typer.Option(
        Path("models/robot/{object}/{tag}"),
        help="Folder for each run's models and data ({tag}: 6in-seed0, ...).",
    ),
    curve: Path = typer.Option(Path("reports/robot/mbrl/{tag}.json"), help="Each run's learning curve JSON."),
    headline: Path | None = typer.Option(
        None, help="Each run's headline metrics JSON: final learning-curve value, data size ({tag})."
    ),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Run robot MBRL of every chain and seed, every episode recorded and ingested."""
    from pipeline.executor import ComputeConfig, Task, run_all
    from pipeline.planning.warm_up import warm_kernels

    cfg = load_section(params, "robot", RobotConfig)
    compute = load_section(params, "compute", ComputeConfig)
    chains = list(dict.fromkeys(chain or [chain_of(m) for m in cfg.methods if m in INPUT_SET_OF]))
    for name in chains:
        inputs, _ = split_chain(name)
        if inputs not in cfg.inputs:
            raise InputError(
                f"--chain {name}: no input set {inputs!r} in robot.inputs ({', '.join(sorted(cfg.inputs))}; "
                f"prefix {PAPER_PREFIX} for the paper's planner)",
                params,
            )
    seeds = list(dict.fromkeys(seed or cfg.seeds))
    runs = [ChainRun(params, clouds_dir, c, s, data, bags_dir) for c in chains for s in seeds]
    fields = [{"seed": r.seed, "tag": r.tag, "object": cfg.object} for r in runs]
    check_template("--data", data, ["seed", "object"], [{"seed": s, "object": cfg.object} for s in seeds])
    for option, template in (("--bags-dir", bags_dir), ("--out-dir", out_dir), ("--curve", curve)):
        check_template(option, template, RUN_FIELDS, fields)
    if headline is not None:
        check_template("--headline", headline, RUN_FIELDS, fields)
    runs = [
        ChainRun(params, clouds_dir, r.chain, r.seed, fill(data, f), fill(bags_dir, f))
        for r, f in zip(runs, fields, strict=True)
    ]
    from pipeline.stages.train import read_step_tables

    for path in dict.fromkeys(r.data for r in runs):  # a bad file is one line here, before any run starts
        read_step_tables([path])
    tasks = [Task(r.tag, run_chain, (r,)) for r in runs]
    results = run_all(tasks, compute, f"robot-mbrl {cfg.object}", warm=warm_kernels)
    for r, f, result in zip(runs, fields, results, strict=True):  # recorded once every run came back
        columns = list(cfg.inputs[split_chain(r.chain)[0]])
        _record(
            cfg.object, columns, r, result, fill(out_dir, f), fill(curve, f), headline and fill(headline, f)
        )


def _record(
    obj: str, columns: list[str], run: ChainRun, result: ChainResult, out_dir: Path, curve: Path,
    headline: Path | None,
) -> None:  # fmt: skip
    """One run's MLflow run, model folder (written whole, atomically), curve and headline."""
    import mlflow

    from pipeline import tracking
    from pipeline.io.atomic import atomic_dir, write_json_atomic

    inputs, planner = split_chain(run.chain)
    model_name = f"csdm-robot-paper-{obj}" if planner == "paper" else f"csdm-robot-{obj}"
    method = (
        "Proposed-paper" if planner == "paper" else "Proposed" if inputs == "6in" else f"Proposed-{inputs}"
    )
    rows: list[dict[str, float]] = []
    uris: dict[int, str] = {}
    tags = {"object": obj, "seed": str(run.seed), "inputs": inputs, "method": method}
    with (
        tracking.stage_run("robot-mbrl", f"robot-mbrl-{obj}-{run.tag}", result.config, tags) as mlrun,
        atomic_dir(out_dir) as tmp,
    ):
        for e in result.episodes:
            tracking.log_curve(f"shape_error_ep{e.episode:02d}", e.observed_errors)
            mlflow.log_metric("learning_curve", float(e.observed_errors[-1]), step=e.episode)
            mlflow.log_metric("data_steps", float(e.data_steps), step=e.episode)
            tracking.save_csdm(e.csdm, tmp / f"episode_{e.episode:02d}")
            uris[e.episode] = tracking.log_csdm(e.csdm, f"csdm_ep{e.episode:02d}", step=e.episode)
            rows.append({
                "episode": e.episode, "shape_error": float(e.observed_errors[-1]),
                "true_shape_error": e.true_final, "protective_stops": e.stops, "data_steps": e.data_steps,
            })  # fmt: skip
            console.print(
                f"robot-mbrl {run.tag}: episode {e.episode}: shape error {e.observed_errors[0]:.3f} -> "
                f"{e.observed_errors[-1]:.3f} (true {e.true_final:.3f}), {e.stops} stops, "
                f"{e.data_steps} steps of data"
            )
        final = result.episodes[-1]
        result.data.to_parquet(tmp / "data.parquet", index=False)
        alias = f"seed{run.seed}-{inputs}"
        version = tracking.register_csdm(uris[final.episode], model_name, alias)
        registered = {
            "name": model_name, "version": version, "alias": alias, "object": obj,
            "run_id": mlrun.info.run_id, "episode": final.episode, "inputs": columns,
            "input_set": inputs, "data_steps": final.data_steps, "reference_error": result.reference_error,
        }  # fmt: skip
        (tmp / "registered.json").write_text(json.dumps(registered, indent=2) + "\n", encoding="utf-8")
    write_json_atomic(
        curve,
        {"seed": run.seed, "inputs": inputs, "columns": columns, "object": obj,
         "learning_curve": rows, "final_shape_error": rows[-1]["shape_error"]},
    )  # fmt: skip
    if headline is not None:
        from pipeline.io.headline import write_curve_headline

        write_curve_headline(headline, rows[-1]["shape_error"], final.data_steps)
    console.print(f"robot-mbrl: registered {model_name} v{version} as @{alias}; models in {out_dir}")
