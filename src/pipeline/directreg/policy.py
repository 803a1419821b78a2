"""DirectReg as a policy: a trained model loaded by name, planned with the common MPC.

:func:`load_directreg` reads a model registered in MLflow (``models:/directreg-A@M``) or a
local model folder (``models/directreg/DirectReg-M``); :func:`directreg_policy` wraps it in
the same :class:`~pipeline.algorithms.policies.MPCPolicy` as Geometric and Proposed: the same
optimizer, budget (K, H), depth sampling and finishing rule (``planner_options(mpc)``), with
:class:`~pipeline.directreg.evaluator.DirectRegEvaluator` as the cost and
:class:`~pipeline.models.deviation.ZeroDeviation` as the (unused) deviation model.

This module is the room's bridge to the stages: it builds the MPC from the ``mpc`` section
through :func:`pipeline.planning.mpc_config.make_mpc`, imported when a policy is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from pipeline.directreg.storage import load_model

if TYPE_CHECKING:
    from pipeline.algorithms.policies import MPCPolicy
    from pipeline.directreg.transition import DirectRegNet
    from pipeline.objects.prepared import PreparedObject
    from pipeline.planning.mpc_config import MPCConfig
    from pipeline.planning.rollout import RolloutEvaluator


@dataclass(frozen=True)
class DirectRegModel:
    """A trained DirectReg network and what its training recorded."""

    net: DirectRegNet
    source: str
    """Where it was loaded from (a ``models:/`` URI or a folder)."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """The MLmodel metadata: ``variant``, ``objects``, ``steps_per_object``, ``n_points``,
    ``overcut`` and ``overcut_tolerance_mm`` (the planning rule it was trained for)."""

    @property
    def overcut(self) -> str:
        return str(self.metadata.get("overcut", "plane"))

    @property
    def overcut_tolerance_mm(self) -> float:
        return float(self.metadata.get("overcut_tolerance_mm", 0.5))


def load_directreg(uri_or_path: str | Path) -> DirectRegModel:
    """Load a DirectReg model from ``models:/<name>@<alias>`` (or ``/<version>``) or a local
    model folder; anything missing or corrupt is one :class:`~pipeline.errors.InputError` line."""
    net, metadata = load_model(uri_or_path)
    return DirectRegModel(net, str(uri_or_path), metadata)


def load_variant(folder: str | Path) -> DirectRegModel:
    """The model a ``grind directreg-train`` folder registered, loaded from the MLflow registry
    by name and version (``models:/directreg-A/3``); if the registry cannot give it, the
    folder's own copy (the same weights), with :attr:`DirectRegModel.source` saying which."""
    import json

    from pipeline.errors import InputError

    root = Path(folder)
    info_path = root / "directreg.json"
    if (root / "skipped.json").is_file():
        raise InputError("this DirectReg variant was not trained (directreg.long_runs is false)", root)
    if not info_path.is_file():
        raise InputError("no trained DirectReg model here (run `grind directreg-train`)", root)
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
        uri = f"models:/{info['registered_name']}/{int(info['version'])}"
    except (ValueError, KeyError, TypeError):
        raise InputError("not a readable directreg.json", info_path) from None
    try:
        return load_directreg(uri)
    except InputError:
        model = load_directreg(root)
        return DirectRegModel(model.net, f"{root} ({uri} not loadable)", model.metadata)


def directreg_policy(
    name: str,
    model: DirectRegModel,
    obj: PreparedObject,
    mpc_cfg: MPCConfig,
    alpha: float,
    device: str | None = None,
    overcut: str | None = None,
    overcut_tolerance_mm: float | None = None,
    sampling: str | None = None,
) -> MPCPolicy:
    """The MPC policy ``name`` (e.g. ``DirectReg-M``) planning with ``model`` on object ``obj``.

    ``alpha`` only sets eta, which multiplies a variance DirectReg does not have; it is taken
    so that the call reads like every other method's. The over-cut rule and tolerance are the
    ones the model was trained with (``directreg.overcut``), unless given; ``sampling``: a depth
    sampling other than the ``mpc`` section's (as :func:`~pipeline.planning.mpc_config.make_mpc` takes it).
    """
    from pipeline.algorithms.policies import MPCPolicy
    from pipeline.directreg.evaluator import DirectRegEvaluator
    from pipeline.models.deviation import ZeroDeviation
    from pipeline.planning.mpc_config import make_mpc

    evaluator = DirectRegEvaluator(
        model.net, obj.target, obj.initial, mpc_cfg.overcut_penalty, mpc_cfg.stop_price,
        overcut or model.overcut,
        model.overcut_tolerance_mm if overcut_tolerance_mm is None else overcut_tolerance_mm, device,
    )  # fmt: skip
    mpc = make_mpc(
        mpc_cfg, obj, alpha, obj.initial_error, cast("RolloutEvaluator", evaluator), sampling=sampling
    )
    return MPCPolicy(name, mpc, ZeroDeviation())
