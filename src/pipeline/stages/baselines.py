"""``grind baselines``: the paper's learned baselines on one object, paired with Proposed's runs.

DirectReg (``directreg.methods_for``: S, M and, with ``directreg.long_runs``, L on the training
object; DirectReg-A and -AB or -AC on the others) plans with the same MPC as Proposed;
MFRL-SAC (on ``sac.object`` only) acts from its trained actor. Each runs as many times, for as
many steps and with the same simulator seeds as the other methods on that object (``evaluate``
on the training object, ``generalize`` elsewhere), so run r of a baseline meets the noise run r
of Proposed met. Proposed's runs are read back from the evaluation's step table and enter the
summary only to pair the tests (``p_value_vs_proposed`` and the rest); the reference line is the
evaluation's. Writes ``<metrics-dir>/baselines-<object>.json`` with the keys of ``A.json``, its
curves and step table beside the evaluation's, and one final cloud per method.

This is a stage of its own rather than more methods of ``evaluate``: the baselines' models are
trained by their own stages, and a change to them reruns only this one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from pipeline.config import as_dict, load_section, read_params
from pipeline.errors import InputError
from pipeline.stages.common import TIMING_HELP, console, fail_cleanly, progress, records_time
from pipeline.stages.directreg_config import DirectRegConfig
from pipeline.stages.evaluate import EvaluateConfig, mlflow_record, no_record, print_summary, write_outputs
from pipeline.stages.generalize import GeneralizeConfig
from pipeline.stages.mbrl import MBRLConfig
from pipeline.stages.shared import MPCConfig, PreparedObject, load_prepared, make_simulator

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.algorithms.episode import Episode
    from pipeline.algorithms.policies import Policy
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.stages.evaluate import EpisodeRecord

PLAN_SEED_OFFSET = 100
"""Baseline k's planning generator is ``[seed, r, PLAN_SEED_OFFSET + k]``: apart from every
evaluation method's ``[seed, r, 1 + index]``."""
PAIRED_WITH = "Proposed"


@dataclass(frozen=True)
class Protocol:
    """How the other methods ran on this object: runs, steps, simulator seed, alpha."""

    runs: int
    steps: int
    seed: int
    alpha: float
    stage: str
    """``evaluate`` or ``generalize``: whose settings these are."""


def protocol_for(params: Path, object_name: str) -> Protocol:
    """The training object's protocol is ``evaluate``'s, any other's ``generalize``'s."""
    ev = load_section(params, "evaluate", EvaluateConfig)
    if object_name == ev.object:
        return Protocol(ev.runs, ev.steps, ev.seed, ev.alpha, "evaluate")
    gen = load_section(params, "generalize", GeneralizeConfig)
    seeds = load_section(params, "mbrl", MBRLConfig).seeds
    return Protocol(gen.runs_per_model * len(seeds), gen.steps, gen.seed, gen.alpha, "generalize")


def episodes_from_table(table: pd.DataFrame, method: str, initial_error: float) -> list[Episode]:
    """A method's runs read back from an evaluation's step table (``reports/runs/<obj>.parquet``):
    each run's steps in order and its shape errors ``[initial, after step 1, ...]``."""
    from pipeline.algorithms.episode import STEP_COLUMNS, Episode

    rows = table[table["method"] == method]
    out = []
    for _, run in rows.groupby("run", sort=True):
        steps = run.sort_values("t")[[c for c in STEP_COLUMNS if c in run]].reset_index(drop=True)
        errors = np.concatenate([[initial_error], steps["shape_error"].to_numpy(dtype=np.float64)])
        out.append(Episode(steps, errors, np.zeros((0, 3))))
    return out


def baseline_policies(
    params: Path,
    obj: PreparedObject,
    runs: int,
    alpha: float,
    directreg_dir: Path | None,
    sac_dir: Path | None,
) -> tuple[dict[str, list[Policy]], dict[str, int], dict[str, str]]:
    """The baselines that run on ``obj``: ``(policies per method, data steps, model sources)``.

    DirectReg methods come from ``directreg.methods_for(obj)``, each loaded from
    ``<directreg_dir>/<variant>`` (by name from the MLflow registry); MFRL-SAC from ``sac_dir``
    when ``obj`` is ``sac.object``. A method whose model folder is missing is an InputError.
    """
    from pipeline.directreg.policy import directreg_policy, load_variant
    from pipeline.sac.config import SACConfig
    from pipeline.sac.policy import METHOD as SAC_METHOD
    from pipeline.sac.policy import load_trained_sac, sac_policy

    policies: dict[str, list[Policy]] = {}
    data: dict[str, int] = {}
    sources: dict[str, str] = {}
    if directreg_dir is not None:
        dr = load_section(params, "directreg", DirectRegConfig)
        mpc_cfg = load_section(params, "mpc", MPCConfig)
        for method, variant in dr.methods_for(obj.name).items():
            model = load_variant(directreg_dir / variant)
            policy = directreg_policy(method, model, obj, mpc_cfg, alpha)
            policies[method] = [policy] * runs  # one planner: run_episode resets it per run
            meta = model.metadata
            data[method] = int(meta.get("steps_per_object", 0)) * len(meta.get("objects", [obj.name]))
            sources[method] = model.source
    if sac_dir is not None and load_section(params, "sac", SACConfig).object == obj.name:
        sac = load_trained_sac(sac_dir)
        policies[SAC_METHOD] = [sac_policy(sac, obj)] * runs
        data[SAC_METHOD] = sac.data_steps
        sources[SAC_METHOD] = sac.source
    return policies, data, sources


def run_baselines(
    obj: PreparedObject,
    policies: dict[str, list[Policy]],
    sim_cfg: ResistanceModel,
    protocol: Protocol,
    record: EpisodeRecord = no_record,
) -> dict[str, list[Episode]]:
    """Every run of every baseline: run r meets simulator ``[seed, r]``'s noise, as run r of
    every evaluation method did; each is recorded by ``record(method, r)`` while it runs."""
    from pipeline.algorithms.episode import run_episode

    episodes: dict[str, list[Episode]] = {m: [] for m in policies}
    total = sum(len(p) for p in policies.values()) * protocol.steps
    with progress() as bar:
        task = bar.add_task(f"baselines {obj.name}", total=total)
        for k, (method, policy_runs) in enumerate(policies.items()):
            for r, policy in enumerate(policy_runs):
                bar.update(task, description=f"baselines {obj.name}: {method} run {r + 1}")
                sim = make_simulator(obj, sim_cfg, np.random.default_rng([protocol.seed, r]))
                plan_rng = np.random.default_rng([protocol.seed, r, PLAN_SEED_OFFSET + k])
                with record(method, r) as log:
                    log("shape_error", sim.shape_error(), 0)

                    def on_step(t: int, sim: Any = sim, log: Any = log) -> None:
                        bar.advance(task)
                        log("shape_error", sim.shape_error(), t)

                    e = run_episode(sim, policy, protocol.steps, plan_rng, on_step)
                    log("final_shape_error", float(e.errors[-1]), 0)
                    log("protective_stops", float(e.steps["protective_stop"].sum()), 0)
                episodes[method].append(e)
    return episodes


def summarize_baselines(
    episodes: dict[str, list[Episode]],
    proposed: list[Episode],
    evaluation: dict[str, Any],
    data_steps: dict[str, int],
    overcut_tolerance_mm: float,
) -> tuple[dict[str, Any], Any, Any]:
    """The baselines' metrics, curves and step table, paired with Proposed's runs and measured
    against the evaluation's reference line; Proposed itself is left out of all three."""
    from pipeline.algorithms.evaluation import summarize

    n = len(proposed)
    for method, eps in episodes.items():
        if len(eps) != n or any(len(e.errors) != len(proposed[0].errors) for e in eps):
            raise ValueError(f"{method}: {len(eps)} runs do not pair with Proposed's {n} runs")
    metrics, curves, table = summarize(
        {PAIRED_WITH: proposed, **episodes}, 0.0, data_steps, float(evaluation["reference_line"]),
        overcut_tolerance_mm=overcut_tolerance_mm, seed=int(evaluation.get("ci_seed", 0)),
    )  # fmt: skip
    del metrics[PAIRED_WITH]
    ours = [c for c in curves.columns if c == PAIRED_WITH or c.startswith(f"{PAIRED_WITH}_")]
    curves = curves.drop(columns=ours)
    table = table[table["method"] != PAIRED_WITH].reset_index(drop=True)
    metrics["paired_with"] = PAIRED_WITH
    return metrics, curves, table


@fail_cleanly
@records_time("baselines")
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    object_name: str = typer.Option("A", "--object", help="The object to run the baselines on."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    reports_dir: Path = typer.Option(
        Path("reports"), help="Where the evaluation wrote metrics/<object>.json and runs/<object>.parquet."
    ),
    directreg_dir: Path | None = typer.Option(
        Path("models/directreg"), help="Folder of the `grind directreg-train` outputs (one per variant)."
    ),
    sac_dir: Path | None = typer.Option(
        Path("models/sac/MFRL-SAC"), help="Output folder of `grind sac-train`."
    ),
    headline_dir: Path | None = typer.Option(None, help="Headline metrics, one JSON per method (for DVC)."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Run DirectReg and MFRL-SAC on one object, paired with Proposed's evaluation runs."""
    import json

    import pandas as pd

    from pipeline.sim.resistance import ResistanceModel

    started = time.perf_counter()
    protocol = protocol_for(params, object_name)
    sim_cfg = load_section(params, "sim", ResistanceModel)
    metrics_in = reports_dir / "metrics" / f"{object_name}.json"
    runs_in = reports_dir / "runs" / f"{object_name}.parquet"
    for path in (metrics_in, runs_in):
        if not path.is_file():
            raise InputError(f"the evaluation of {object_name} has not run (`grind {protocol.stage}`)", path)
    try:
        evaluation = json.loads(metrics_in.read_text(encoding="utf-8"))
        line, initial = float(evaluation["reference_line"]), float(evaluation["initial_shape_error"])
    except (ValueError, KeyError, TypeError):
        raise InputError("not an evaluation's metrics (no reference_line)", metrics_in) from None
    try:
        table = pd.read_parquet(runs_in)
    except Exception as exc:  # pyarrow raises several types for a corrupt file
        raise InputError(f"not a readable step table ({type(exc).__name__})", runs_in) from None
    proposed = episodes_from_table(table, PAIRED_WITH, initial)
    if len(proposed) != protocol.runs:
        raise InputError(
            f"{PAIRED_WITH} has {len(proposed)} runs there, {protocol.stage} now asks for {protocol.runs} "
            f"(re-run `grind {protocol.stage}`)",
            runs_in,
        )
    obj = load_prepared(clouds_dir, object_name)
    policies, data_steps, sources = baseline_policies(
        params, obj, protocol.runs, protocol.alpha, directreg_dir, sac_dir
    )
    if not policies:
        raise InputError(f"no learned baseline runs on object {object_name} with these params", params)
    for method, source in sources.items():
        console.print(f"baselines: {method} from {source}")
    config = {
        "baselines": as_dict(protocol),
        "sim": as_dict(sim_cfg),
        "params": read_params(params).get("mpc"),
    }
    record = mlflow_record("baselines", obj.name, config, protocol.seed)
    episodes = run_baselines(obj, policies, sim_cfg, protocol, record)
    tolerance = float(evaluation.get("overcut_tolerance_mm", 0.5))
    metrics, curves, steps = summarize_baselines(episodes, proposed, evaluation, data_steps, tolerance)
    metrics["object"] = obj.name
    metrics["initial_shape_error"] = initial
    metrics["reference_line"] = line
    for method, source in sources.items():
        metrics[method]["model_source"] = source
    metrics["elapsed_s"] = round(time.perf_counter() - started, 1)
    name = f"baselines-{obj.name}"
    write_outputs(
        metrics, curves, steps, episodes,
        reports_dir / "metrics" / f"{name}.json", reports_dir / "curves" / f"{name}.csv",
        reports_dir / "runs" / f"{name}.parquet", reports_dir / "shapes" / name,
    )  # fmt: skip
    if headline_dir is not None:
        from pipeline.io.headline import write_headline

        write_headline(headline_dir, metrics)
    print_summary(metrics)
