"""The paper's method learned by the paper's planner: ``grind mbrl --planner paper`` plans every
episode with random shooting over the fixed z range, the paper's cost (no stop term), the first
plane executed and no finish rule, registers its CSDMs apart from ours, and ``grind evaluate
--paper-models-dir`` gives them to Proposed-paper alone."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app

ROOT = Path(__file__).resolve().parents[1]


def invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def chains(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[Any]]]:
    """Tiny A, one seed, two episodes of two steps: ours and the paper's chain from the same data,
    with every MPC the mbrl stage built."""
    from pipeline.planning import mpc_config
    from pipeline.stages import mbrl

    if not (ROOT / "data/objects/A_initial.stl").exists():
        pytest.skip("data/objects meshes missing (run `grind objects`)")
    work = tmp_path_factory.mktemp("paper-chain")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    params = yaml.safe_load((ROOT / "params.tiny.yaml").read_text(encoding="utf-8"))
    params["mbrl"].update(seeds=[0], n_episodes=2, steps=2)
    params["evaluate"].update(runs=2, steps=2, first_step_plannings=0)
    params["compute"] = {"workers": 1}
    (work / "params.yaml").write_text(yaml.safe_dump(params), encoding="utf-8")
    built: dict[str, list[Any]] = {"ours": [], "paper": []}
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{work / 'mlflow.db'}")
    try:
        invoke("prepare", "--object", "A")
        invoke("collect", "--seed", "0", "--out", "data/collect/seed0.parquet")
        for planner, folder in (("ours", "csdm"), ("paper", "csdm-paper")):

            def spy(*args: Any, planner: str = planner, **kwargs: Any) -> Any:
                mpc = mpc_config.make_mpc(*args, **kwargs)
                built[planner].append(mpc)
                return mpc

            mp.setattr(mbrl, "make_mpc", spy)
            invoke(
                "mbrl", "--seed", "0", "--alpha", "3.0", "--data", "data/collect/seed0.parquet",
                "--planner", planner, "--out-dir", f"models/{folder}/A/seed0-alpha3.0",
                "--curve", f"reports/{planner}.json",
            )  # fmt: skip
        yield work, built
    finally:
        mp.undo()


def test_the_paper_chain_plans_with_the_papers_planner(chains: Any) -> None:
    from pipeline.planning.optimizers import RandomShooting

    _, built = chains
    (ours,), (paper,) = built["ours"], built["paper"]  # one MPC per chain, for all its episodes
    assert isinstance(paper.optimizer, RandomShooting)
    assert (paper.surface, paper.price_stops, paper.finish_improvement, paper.first_cut) == (
        False, False, None, False,
    )  # fmt: skip
    assert (ours.price_stops, ours.first_cut) == (True, True)  # ours keeps the mpc section's rules


def test_the_chains_register_apart_and_evaluate_reads_both(chains: Any) -> None:
    work, _ = chains
    ours = json.loads((work / "models/csdm/A/seed0-alpha3.0/registered.json").read_text())
    paper = json.loads((work / "models/csdm-paper/A/seed0-alpha3.0/registered.json").read_text())
    assert (ours["name"], paper["name"]) == ("csdm-A", "csdm-paper-A")
    assert json.loads((work / "reports/paper.json").read_text())["planner"] == "paper"
    invoke("evaluate", "--models-dir", "models/csdm/A", "--paper-models-dir", "models/csdm-paper/A")
    metrics = json.loads((work / "reports/metrics/A.json").read_text())
    assert metrics["Proposed-paper"]["runs"] == metrics["Proposed"]["runs"] == 2


def test_proposed_paper_plans_with_the_paper_chains_csdms_and_proposed_with_ours(chains: Any) -> None:
    from pipeline.algorithms.comparison import build_policies
    from pipeline.config import load_section
    from pipeline.io.prepared import load_prepared
    from pipeline.planning.mpc_config import MPCConfig
    from pipeline.sim.resistance import ResistanceModel
    from pipeline.tracking import load_trained

    work, _ = chains
    obj = load_prepared(work / "data/clouds", "A")
    mpc_cfg = load_section(work / "params.yaml", "mpc", MPCConfig)
    ours = load_trained(work / "models/csdm/A", (0,), 3.0, 1)[:1]
    paper = load_trained(work / "models/csdm-paper/A", (0,), 3.0, 1)[:1]
    methods = ("Proposed", "Proposed-surface", "Proposed-paper")
    policies: Any = build_policies(methods, obj, mpc_cfg, ResistanceModel(), ours, 1, 3.0, paper)
    assert policies["Proposed-paper"][0].deviation is paper[0].model
    assert policies["Proposed"][0].deviation is policies["Proposed-surface"][0].deviation is ours[0].model
    alone: Any = build_policies(methods, obj, mpc_cfg, ResistanceModel(), ours, 1, 3.0)
    assert alone["Proposed-paper"][0].deviation is ours[0].model  # no chain of its own: ours
