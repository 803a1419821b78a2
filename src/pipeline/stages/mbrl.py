"""``grind mbrl``: MBRL episodes for every (seed, alpha) (Algorithm 1, lines 12-24).

The runs (``mbrl.seeds`` x ``mbrl.alphas``, or those ``--seed`` and ``--alpha`` name) are
independent tasks of the executor (``compute``). Each writes, into ``--out-dir`` (replaced
whole, atomically): each episode's CSDM in MLflow's model format (``episode_XX/``), all data so
far (``data.parquet``), the learning curve (``learning_curve.csv``) and ``registered.json`` (the
final CSDM's registered name and version). ``--curve`` gets the learning curve as JSON for
``dvc metrics``/``dvc plots``. The paths are templates: ``{tag}`` (``seed0-alpha3.0``),
``{seed}``, ``{alpha}`` and ``{object}`` are filled per run. One MLflow run per (seed, alpha)
holds its episodes, each episode's shape error step by step; the stage's own process writes
them once every run came back.

``--planner ours`` (the default) plans the episodes with the ``mpc`` section's planner (stop
cost, first-cut and finish rules); ``--planner paper`` with the paper's (random shooting over
the fixed z range, the paper's cost, the first plane executed, no stop model): the chain whose
CSDMs ``Proposed-paper`` evaluates, registered as ``csdm-paper-<object>``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from pipeline import tracking
from pipeline.algorithms.mbrl_config import CollectConfig, MBRLConfig
from pipeline.config import as_dict, load_section
from pipeline.console import console
from pipeline.errors import InputError
from pipeline.models.csdm_config import CSDMConfig
from pipeline.planning.mpc_config import MPCConfig, make_mpc
from pipeline.run_names import registry_alias, run_tag
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time
from pipeline.stages.run_paths import check_template, fill

PLANNERS = ("ours", "paper")
"""The planners an MBRL chain can learn with (``--planner``)."""

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.algorithms.mbrl import EpisodeOutcome


def read_data(path: Path) -> pd.DataFrame:
    """A collect/mbrl parquet table; a missing or corrupt file is one clear line."""
    import pandas as pd

    if not path.is_file():
        raise InputError("data file not found (run `grind collect` first)", path)
    try:
        data = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a corrupt file
        raise InputError(f"not a readable parquet file ({type(exc).__name__})", path) from None
    needed = {"V_geom", "roll", "dz", "protective_stop"}
    if not needed <= set(data.columns):
        raise InputError(f"missing columns {sorted(needed - set(data.columns))}", path)
    return data


@dataclass(frozen=True)
class MBRLRun:
    """One (seed, alpha): what a worker needs to run it (small, so a task carries it)."""

    params: Path
    clouds_dir: Path
    data: Path
    seed: int
    alpha: float
    planner: str


@dataclass(frozen=True)
class MBRLResult:
    """One run's episodes, the initial shape error and how long the run took."""

    outcomes: list[EpisodeOutcome]
    initial_error: float
    elapsed_s: float


def run_one(run: MBRLRun) -> MBRLResult:
    """The MBRL episodes of one (seed, alpha): a task of ``grind mbrl`` (any process)."""
    from pipeline.algorithms.mbrl import run_mbrl
    from pipeline.io.prepared import load_prepared
    from pipeline.seeds import generators
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.sim.simulator import make_simulator

    started = time.perf_counter()
    collect_cfg = load_section(run.params, "collect", CollectConfig)
    cfg = load_section(run.params, "mbrl", MBRLConfig)
    mpc_cfg = load_section(run.params, "mpc", MPCConfig)
    csdm_cfg = load_section(run.params, "csdm", CSDMConfig)
    sim_cfg = load_section(run.params, "sim", ResistanceModel)
    initial = read_data(run.data)
    obj = load_prepared(run.clouds_dir, collect_cfg.object)
    sim_rng, loop_rng = generators([run.seed, 2, round(run.alpha * 1000)], 2)
    sim = make_simulator(obj, sim_cfg, sim_rng)
    mpc = make_mpc(mpc_cfg, obj, run.alpha, obj.initial_error, paper=run.planner == "paper")
    outcomes = run_mbrl(
        initial, sim, mpc, csdm_cfg.inputs, cfg.n_episodes, cfg.steps, csdm_cfg.n_restarts, loop_rng,
        stop_c=csdm_cfg.stop_c,
    )  # fmt: skip
    return MBRLResult(outcomes, float(obj.initial_error), round(time.perf_counter() - started, 1))


@fail_cleanly
@records_time("mbrl")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    data: Path = typer.Option(
        Path("data/collect/seed{seed}.parquet"), help="Initial data of each seed ({seed})."
    ),
    seed: list[int] = typer.Option(
        [], help="Seed (the initial data set's; repeatable; default: mbrl.seeds)."
    ),
    alpha: list[float] = typer.Option([], help="Variance scale alpha (repeatable; default: mbrl.alphas)."),
    out_dir: Path = typer.Option(
        Path("models/csdm/{object}/{tag}"),
        help="Folder for each run's models and data ({tag}: seed0-alpha3.0).",
    ),
    curve: Path = typer.Option(Path("reports/mbrl/{tag}.json"), help="Each run's learning curve JSON."),
    headline: Path | None = typer.Option(
        None, help="Each run's headline metrics JSON: final learning-curve value, data size ({tag})."
    ),
    planner: str = typer.Option("ours", help="Planner of the episodes: ours (the mpc section's) or paper."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Run the MBRL episodes of every initial data set and alpha, logging to MLflow."""
    from pipeline.executor import ComputeConfig, Task, run_all
    from pipeline.planning.warm_up import warm_kernels

    if planner not in PLANNERS:
        raise InputError(f"--planner must be one of {', '.join(PLANNERS)}, got {planner!r}")
    collect_cfg = load_section(params, "collect", CollectConfig)
    cfg = load_section(params, "mbrl", MBRLConfig)
    compute = load_section(params, "compute", ComputeConfig)
    seeds = list(dict.fromkeys(seed or cfg.seeds))
    alphas = list(dict.fromkeys(alpha or cfg.alphas))
    obj = collect_cfg.object
    pairs = [(s, a) for s in seeds for a in alphas]
    fields: list[dict[str, object]] = [
        {"seed": s, "alpha": a, "tag": run_tag(s, a), "object": obj} for s, a in pairs
    ]
    check_template("--data", data, ["seed", "object"], [{"seed": s, "object": obj} for s in seeds])
    for option, template in (("--out-dir", out_dir), ("--curve", curve), ("--headline", headline)):
        if template is not None:
            check_template(option, template, ["tag", "seed", "alpha", "object"], fields)
    runs = [
        MBRLRun(params, clouds_dir, fill(data, f), s, a, planner)
        for (s, a), f in zip(pairs, fields, strict=True)
    ]
    for path in dict.fromkeys(r.data for r in runs):  # a bad file is one line here, before any run starts
        read_data(path)
    tasks = [Task(run_tag(r.seed, r.alpha), run_one, (r,)) for r in runs]
    label = f"mbrl{'-paper' if planner == 'paper' else ''} {obj}"
    results = run_all(tasks, compute, label, warm=warm_kernels)
    for r, f, result in zip(runs, fields, results, strict=True):  # recorded once every run came back
        _record(
            params,
            r,
            result,
            fill(out_dir, f),
            fill(curve, f),
            None if headline is None else fill(headline, f),
        )


def _record(
    params: Path, run: MBRLRun, result: MBRLResult, out_dir: Path, curve: Path, headline: Path | None
) -> None:
    """One run's MLflow run, model folder (written whole, atomically), curve and headline."""
    import mlflow
    import pandas as pd

    from pipeline.io.atomic import atomic_dir, write_json_atomic
    from pipeline.sim.resistance import ResistanceModel

    collect_cfg = load_section(params, "collect", CollectConfig)
    cfg = load_section(params, "mbrl", MBRLConfig)
    csdm_cfg = load_section(params, "csdm", CSDMConfig)
    paper = run.planner == "paper"
    mpc_cfg, sim_cfg = load_section(params, "mpc", MPCConfig), load_section(params, "sim", ResistanceModel)
    config: dict[str, Any] = {
        "collect": as_dict(collect_cfg), "mbrl": as_dict(cfg), "mpc": as_dict(mpc_cfg),
        "csdm": as_dict(csdm_cfg), "sim": as_dict(sim_cfg), "seed": run.seed, "alpha": run.alpha,
        "planner": run.planner,
    }  # fmt: skip
    obj, tag, alias = collect_cfg.object, run_tag(run.seed, run.alpha), registry_alias(run.seed, run.alpha)
    model_name = f"csdm-paper-{obj}" if paper else f"csdm-{obj}"
    method, chain = ("Proposed-paper", "mbrl-paper") if paper else ("Proposed", "mbrl")
    tags = {"object": obj, "seed": str(run.seed), "alpha": f"{run.alpha:g}", "method": method}
    curve_rows: list[dict[str, float]] = []
    uris: dict[int, str] = {}
    with (
        tracking.stage_run("mbrl", f"{chain}-{obj}-{tag}", config, tags) as mlrun,
        atomic_dir(out_dir) as tmp,
    ):
        for outcome in result.outcomes:
            e, errors = outcome.episode, outcome.result.errors
            tracking.log_curve(f"shape_error_ep{e:02d}", errors)  # step 0: the fresh workpiece
            mlflow.log_metric("learning_curve", float(errors[-1]), step=e)
            mlflow.log_metric("data_steps", float((~outcome.data["protective_stop"]).sum()), step=e)
            tracking.save_csdm(outcome.csdm, tmp / f"episode_{e:02d}")
            uris[e] = tracking.log_csdm(outcome.csdm, f"csdm_ep{e:02d}", step=e)
            stops = int(outcome.result.steps["protective_stop"].sum())
            curve_rows.append({"episode": e, "shape_error": float(errors[-1]), "protective_stops": stops})
            console.print(
                f"mbrl {tag}: episode {e}: shape error {errors[0]:.3f} -> {errors[-1]:.3f}, {stops} stops"
            )
        final = result.outcomes[-1]
        final.data.to_parquet(tmp / "data.parquet", index=False)
        pd.DataFrame(curve_rows).to_csv(tmp / "learning_curve.csv", index=False)
        version = tracking.register_csdm(uris[final.episode], model_name, alias)
        registered = {
            "name": model_name, "version": version, "alias": alias, "object": obj,
            "run_id": mlrun.info.run_id, "episode": final.episode, "inputs": list(csdm_cfg.inputs),
            "data_steps": int((~final.data["protective_stop"]).sum()),
            "reference_error": result.initial_error,
        }  # fmt: skip
        (tmp / "registered.json").write_text(json.dumps(registered, indent=2) + "\n", encoding="utf-8")
    write_json_atomic(
        curve,
        {"seed": run.seed, "alpha": run.alpha, "object": obj, "planner": run.planner,
         "learning_curve": curve_rows, "final_shape_error": curve_rows[-1]["shape_error"],
         "elapsed_s": result.elapsed_s},
    )  # fmt: skip
    if headline is not None:
        from pipeline.io.headline import write_curve_headline

        write_curve_headline(headline, curve_rows[-1]["shape_error"], registered["data_steps"])
    console.print(f"mbrl: registered {model_name} v{version} as @{alias}; models in {out_dir}")
