"""Training MFRL-SAC: stable-baselines3's SAC on ``n_envs`` copies of the grinding env.

Seeding: ``SAC(seed=...)`` seeds SB3's generators (it sets Python's, numpy's and torch's
global ones, from which SB3 draws the network init and the replay sampling; SB3 offers no
generator to pass) and the action space's (the warm-up actions); env ``i`` is first reset with
``seed + i``, and its own generator then drives the cell's noise. The same seed on the same
device gives the same weights.

Snapshot selection (SB3's ``EvalCallback`` practice): every ``eval_every`` steps, and at the
end, the deterministic policy grinds ``eval_episodes`` episodes on an env of its own, each
episode from a fixed seed (``seed + 10000 + k``: every snapshot meets the same noise, and none
the evaluation stage's); the agent returned carries the weights of the best snapshot by mean
return. SAC's learning curve on this task oscillates by a factor of several in shape error
between neighbouring snapshots, and this keeps a trough from being the one reported. Those
episodes are extra environment steps, never stored or learned from; they are counted apart
(:attr:`TrainedSAC.eval_steps`).

The core knows nothing of MLflow or the console: it reports through ``on_step(steps_done)``
and ``on_log(metrics, step)``, which the stage wires to its progress bar and MLflow run.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from pipeline.sac.config import SACConfig

if TYPE_CHECKING:
    from stable_baselines3 import SAC
    from stable_baselines3.common.base_class import BaseAlgorithm

OnStep = Callable[[int], None]
"""``on_step(steps_done)``: after every vectorised step (``steps_done`` counts all envs)."""
OnLog = Callable[[dict[str, float], int], None]
"""``on_log(metrics, steps_done)``: every ``log_every`` steps and at the end."""

EVAL_SEED_OFFSET = 10_000
"""Snapshot evaluation episode ``k`` is reset with ``seed + EVAL_SEED_OFFSET + k``."""

LOSSES = {"train/actor_loss": "actor_loss", "train/critic_loss": "critic_loss", "train/ent_coef": "ent_coef"}
"""SB3's logger keys of the last gradient phase -> our metric names."""


@dataclass
class TrainedSAC:
    """A trained agent and its learning curve."""

    model: SAC
    curve: list[dict[str, float]] = field(default_factory=list)
    """One row per logging window: ``step``, ``episodes`` (finished so far), the window's mean
    ``episode_return``, ``final_shape_error`` and ``overcuts_per_episode``, and the last losses."""
    evals: list[dict[str, float]] = field(default_factory=list)
    """One row per snapshot evaluation: ``step``, ``eval_return``, ``eval_final_shape_error``."""
    best_step: int = -1
    """The snapshot whose weights :attr:`model` holds (-1: the final one, no evaluation)."""
    eval_steps: int = 0
    """Environment steps spent evaluating snapshots (not training data)."""


def evaluate_snapshot(
    model: BaseAlgorithm, env: gym.Env[Any, Any], episodes: int, seed: int
) -> tuple[float, float]:
    """Mean return and final shape error of the deterministic policy over ``episodes`` episodes,
    episode ``k`` reset with ``seed + k``. Draws from no generator of the agent's."""
    returns, errors = [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        returns.append(float(info["episode_return"]))
        errors.append(float(info["final_shape_error"]))
    return float(np.mean(returns)), float(np.mean(errors))


def _reporter(
    on_step: OnStep | None,
    on_log: OnLog | None,
    cfg: SACConfig,
    eval_env: gym.Env[Any, Any] | None,
    out: TrainedSAC,
) -> Any:
    """An SB3 callback (its base class is imported here, when training starts)."""
    from stable_baselines3.common.callbacks import BaseCallback

    every = cfg.log_every

    class Reporter(BaseCallback):
        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.window: list[tuple[float, float, float]] = []
            self.episodes = 0
            self.next_log = every
            self.logged_at = -1
            self.next_eval = cfg.eval_every
            self.evaluated_at = -1
            self.best_return = -np.inf
            self.best: dict[str, Any] | None = None

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode_return" in info:
                    self.window.append(
                        (info["episode_return"], info["final_shape_error"], info["episode_overcuts"])
                    )
            n = int(self.num_timesteps)
            if on_step is not None:
                on_step(n)
            if n >= self.next_log:
                self.flush(n)
                while self.next_log <= n:
                    self.next_log += every
            if eval_env is not None and n >= self.next_eval:
                self.evaluate(n)
                while self.next_eval <= n:
                    self.next_eval += cfg.eval_every
            return True

        def _on_training_end(self) -> None:
            n = int(self.num_timesteps)
            if self.logged_at != n:
                self.flush(n)
            if eval_env is not None and self.evaluated_at != n:
                self.evaluate(n)
            if self.best is not None:
                self.model.policy.load_state_dict(self.best)

        def evaluate(self, n: int) -> None:
            assert eval_env is not None
            seed = cfg.seed + EVAL_SEED_OFFSET
            mean_return, mean_error = evaluate_snapshot(self.model, eval_env, cfg.eval_episodes, seed)
            out.eval_steps += cfg.eval_episodes * cfg.steps
            out.evals.append(
                {"step": float(n), "eval_return": mean_return, "eval_final_shape_error": mean_error}
            )
            self.evaluated_at = n
            if mean_return > self.best_return:
                self.best_return = mean_return
                self.best = copy.deepcopy(self.model.policy.state_dict())
                out.best_step = n
            if on_log is not None:
                on_log({"eval_return": mean_return, "eval_final_shape_error": mean_error}, n)

        def flush(self, n: int) -> None:
            self.episodes += len(self.window)
            row: dict[str, float] = {"step": float(n), "episodes": float(self.episodes)}
            if self.window:
                returns, errors, overcuts = np.asarray(self.window, dtype=np.float64).T
                row.update(
                    episode_return=float(returns.mean()),
                    final_shape_error=float(errors.mean()),
                    overcuts_per_episode=float(overcuts.mean()),
                )
            values = self.model.logger.name_to_value
            row.update({ours: float(values[key]) for key, ours in LOSSES.items() if key in values})
            self.window = []
            self.logged_at = n
            out.curve.append(row)
            if on_log is not None:
                on_log({k: v for k, v in row.items() if k != "step"}, n)

    return Reporter()


def build_sac(make_env: Callable[[int], gym.Env[Any, Any]], cfg: SACConfig, device: str) -> SAC:
    """SB3's SAC with the ``sac`` section's settings on ``cfg.n_envs`` envs ``make_env(i)``."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([functools.partial(make_env, i) for i in range(cfg.n_envs)])
    model = SAC(
        "MlpPolicy", venv, learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, tau=cfg.tau, gamma=cfg.gamma,
        train_freq=(cfg.train_freq, "step"), gradient_steps=cfg.gradient_steps,
        policy_kwargs={"net_arch": list(cfg.net_arch)}, seed=cfg.seed, device=device, verbose=0,
    )  # fmt: skip
    model.set_logger(Logger(folder=None, output_formats=[]))  # values kept for the callback, printed nowhere
    return model


def train_sac(
    make_env: Callable[[int], gym.Env[Any, Any]],
    cfg: SACConfig,
    device: str = "cpu",
    on_step: OnStep | None = None,
    on_log: OnLog | None = None,
) -> TrainedSAC:
    """Train SAC for ``cfg.total_steps`` environment steps (all envs together).

    Parameters
    ----------
    make_env : int -> gym.Env
        Builds env ``i`` (an :class:`~pipeline.sac.env.SACGrindingEnv`); SB3 seeds it.
    cfg : SACConfig
    device : str
        ``auto``, ``cpu`` or ``cuda``.
    """
    model = build_sac(make_env, cfg, device)
    out = TrainedSAC(model)
    eval_env = make_env(cfg.n_envs) if cfg.eval_every > 0 else None
    reporter = _reporter(on_step, on_log, cfg, eval_env, out)
    # log_interval=None: SB3 never dumps (and so never clears) its logger; the reporter reads it.
    model.learn(cfg.total_steps, callback=reporter, log_interval=None)  # type: ignore[arg-type]
    return out
