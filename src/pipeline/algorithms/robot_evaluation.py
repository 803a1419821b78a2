"""The robot evaluation's CSDMs and metrics (the paper's section VII on a cell).

On the training object Proposed uses the last two episodes' CSDM of each seed, elsewhere the
final one of each seed, twice; the reference line lies ``robot.reference_margin`` above
Proposed's mean final error (a real cell has no ground truth, so no Proposed-GT).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.algorithms.robot_config import RobotConfig
from pipeline.constants import OVERCUT_TOLERANCE_MM
from pipeline.errors import InputError
from pipeline.run_names import robot_tag

if TYPE_CHECKING:
    from pipeline.models.csdm import CSDM


def load_robot_csdms(
    models_dir: Path, cfg: RobotConfig, inputs: str, training: bool
) -> list[tuple[CSDM, int]]:
    """``robot.runs`` CSDMs with their data sizes: on the training object the last
    ``runs / seeds`` episodes of each seed, elsewhere the final one of each seed, repeated."""
    from pipeline.io.csdm_files import read_csdm_folder

    per_seed = max(1, cfg.runs // len(cfg.seeds))
    out = []
    for seed in cfg.seeds:
        folder = models_dir / robot_tag(inputs, seed)
        info_path = folder / "registered.json"
        if not info_path.is_file():
            raise InputError(
                "no robot CSDM here (run `grind robot-mbrl` for this input set and seed)", folder
            )
        info = json.loads(info_path.read_text(encoding="utf-8"))
        final = int(info["episode"])
        episodes = range(final - per_seed + 1, final + 1) if training else [final] * per_seed
        for e in episodes:
            out.append((read_csdm_folder(folder / f"episode_{max(e, 1):02d}"), int(info["data_steps"])))
    return out[: cfg.runs]


def robot_metrics(
    episodes: dict[str, list[Any]],
    margin: float,
    data_steps: dict[str, int],
    overcut_tolerance_mm: float = OVERCUT_TOLERANCE_MM,
    seed: int = 0,
) -> dict[str, Any]:
    """:func:`pipeline.algorithms.evaluation.summarize` with the reference line above Proposed,
    plus the cell's truth per method (``true_final_shape_error_mean`` with its bootstrap ``_ci95``;
    ``seed`` seeds every interval, as in ``summarize``, which counts the protective stops)."""
    from pipeline.algorithms.evaluation import ci_key, summarize
    from pipeline.algorithms.statistics import bootstrap_ci, ci_rng

    proposed = np.array([e.errors[-1] for e in episodes["Proposed"]])
    reference = (1.0 + margin) * float(proposed.mean())
    metrics, curves, table = summarize(
        episodes, margin, data_steps, reference, overcut_tolerance_mm=overcut_tolerance_mm, seed=seed
    )
    key = "true_final_shape_error_mean"
    for m, eps in episodes.items():
        truth = np.array([e.steps["true_shape_error"].iloc[-1] for e in eps], dtype=np.float64)
        ci = bootstrap_ci(truth, ci_rng(seed, m, key))
        metrics[m][key] = float(truth.mean())
        metrics[m][ci_key(key)] = None if ci is None else list(ci)
    metrics["reference_method"] = "Proposed"
    metrics["pairing"] = (
        "paired by run: run r of every method meets the same cell-noise seed and starts from a fresh "
        "workpiece of the same shape; the methods' models (and so their plans) differ, so a pair shares "
        "its noise, not its cuts"
    )
    return {"metrics": metrics, "curves": curves, "table": table}
