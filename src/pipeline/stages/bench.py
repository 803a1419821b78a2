"""``grind bench``: the speed of one MPC planning step, fast path against brute force.

Prints one JSON line: ``{"K", "H", "D", "median_s", "bruteforce_median_s", "speedup",
"max_rel_cost_diff", ...}``. Both implementations score the same candidates; the last figure
is the largest relative difference between their costs. Speed is measured here, never
asserted in a test.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer

from pipeline.console import console
from pipeline.io.clouds import read_cloud
from pipeline.io.metadata import read_meta
from pipeline.stages.command import fail_cleanly

if TYPE_CHECKING:
    from pipeline.models.csdm import CSDM
    from pipeline.models.deviation import DeviationModel
    from pipeline.sim.resistance import ResistanceModel

INPUTS = ("V_geom", "roll")


def bench_csdm(model: ResistanceModel, n: int, rng: np.random.Generator) -> CSDM:
    """A CSDM fitted to ``n`` noisy samples of the simulator's deviation (a typical size), with
    the stop model learned from the same samples, as the pipeline trains it."""
    from pipeline.models.csdm import CSDM
    from pipeline.models.stop import DEFAULT_C, StopModel

    v = rng.uniform(0.0, 4.0, n)
    roll = rng.uniform(-25.0, 25.0, n)
    feats = np.stack([v, np.zeros(n), np.zeros(n), 1.5 * v], axis=1)
    acts = np.stack([roll, np.zeros(n), np.zeros(n)], axis=1)
    dz, phys = model.sample_deviation(feats, acts, rng)
    x, ok = np.stack([v, roll], axis=1), ~phys.protective_stop
    stop = StopModel.fit(x, phys.protective_stop, INPUTS, DEFAULT_C)
    return CSDM(INPUTS, n_restarts=0, stop=stop).fit(x[ok], dz[ok], rng)


def run_bench(
    state: np.ndarray,
    target: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    deviation: DeviationModel,
    k: int,
    horizon: int,
    repeats: int,
    bruteforce_repeats: int,
    rng: np.random.Generator,
    device: str | None = None,
) -> dict[str, object]:
    """Time one planning step's cost evaluation both ways on the same candidates."""
    import torch

    from pipeline.planning.optimizers import uniform_sequences
    from pipeline.planning.rollout import RolloutEvaluator

    evaluator = RolloutEvaluator(target, backend="fast")
    reference = RolloutEvaluator(target, backend="torch", device=device or "cpu")
    candidates = [
        uniform_sequences(lower, upper, k, horizon, rng) for _ in range(max(repeats, bruteforce_repeats))
    ]
    evaluator.evaluate(state, candidates[0][:8], deviation, 3.0)  # compile the kernels
    fast_times, fast_costs = [], []
    for i in range(repeats):
        t0 = time.perf_counter()
        fast_costs.append(evaluator.evaluate(state, candidates[i], deviation, 3.0).costs)
        fast_times.append(time.perf_counter() - t0)
    brute_times = []
    max_rel = 0.0
    for i in range(bruteforce_repeats):
        t0 = time.perf_counter()
        ref = reference.evaluate(state, candidates[i], deviation, 3.0).costs
        brute_times.append(time.perf_counter() - t0)
        fast = (
            fast_costs[i] if i < repeats else evaluator.evaluate(state, candidates[i], deviation, 3.0).costs
        )
        max_rel = max(max_rel, float(np.max(np.abs(fast - ref) / np.maximum(np.abs(ref), 1e-300))))
    median = statistics.median(fast_times)
    brute = statistics.median(brute_times)
    return {
        "K": k,
        "H": horizon,
        "D": int(state.shape[0]),
        "median_s": round(median, 4),
        "bruteforce_median_s": round(brute, 4),
        "speedup": round(brute / median, 2),
        "max_rel_cost_diff": max_rel,
        "repeats": repeats,
        "bruteforce_repeats": bruteforce_repeats,
        "bruteforce_device": str(reference.device),
        "threads": torch.get_num_threads(),
    }


@fail_cleanly
def command(
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    object_name: str = typer.Option("A", "--object", help="Object to plan on."),
    k: int = typer.Option(1000, "-K", help="Candidate sequences per planning step."),
    horizon: int = typer.Option(5, "-H", help="Planning horizon."),
    repeats: int = typer.Option(5, help="Timed runs of the fast path (median reported)."),
    bruteforce_repeats: int = typer.Option(
        1, help="Timed runs of the brute force (slow: about a minute each)."
    ),
    seed: int = typer.Option(0, help="Seed of the candidates and of the benchmark CSDM's data."),
    device: str = typer.Option("cpu", help="torch device of the brute force (cpu or cuda)."),
) -> None:
    """Time one MPC planning step on an object: the fast exact cost against brute force."""
    from pipeline.sim.resistance import ResistanceModel

    folder = clouds_dir / object_name
    state = read_cloud(folder / "initial.ply")
    target = read_cloud(folder / "target.ply")
    meta = read_meta(folder / "meta.json")
    lower = np.asarray(meta["action_bounds"]["lower"], dtype=np.float64)
    upper = np.asarray(meta["action_bounds"]["upper"], dtype=np.float64)
    rng = np.random.default_rng(seed)
    console.print(f"bench: object {object_name}, K={k}, H={horizon}, D={len(state)}; fitting a CSDM")
    deviation = bench_csdm(ResistanceModel(), 300, rng)
    console.print("bench: timing the fast path, then the brute force (about a minute)")
    result = run_bench(
        state, target, lower, upper, deviation, k, horizon, repeats, bruteforce_repeats, rng, device
    )
    result["object"] = object_name
    print(json.dumps(result))
