"""params.yaml section ``robustness`` (the documented DVC experiments) and the ``dvc exp run
--queue`` commands that queue them.

The experiments (docs/experiments.md) are runs of ``dvc exp run`` with a few params changed, in
three groups: ``cells`` (alternative simulation cells), ``softer`` (a softer robot with a lower
force limit, for MBRL's first episode) and ``statistics`` (the default cell with 30 runs per
method instead of the paper's 6). ``stages`` names the DVC stages each group runs (with what they
depend on); a group without an entry runs the whole pipeline.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.errors import InputError

GROUPS = ("cells", "softer", "statistics")
"""The groups of params.yaml section ``robustness``, in the order they are queued."""


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
"""An experiment name DVC accepts as a Git ref component (no spaces, slashes or ``..``)."""

_STAGE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*(@[A-Za-z0-9._-]+)?$")
"""A DVC stage name as a target: ``evaluate``, ``generalize`` (every item) or ``generalize@B``."""


@dataclass(frozen=True)
class RobustnessConfig:
    """params.yaml section ``robustness``: experiment name -> its params overrides, per group."""

    cells: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Alternative simulation cells: the robustness table and the orderings across cells."""
    softer: dict[str, dict[str, Any]] = field(default_factory=dict)
    """A softer cell with a lower force limit: MBRL's first episode."""
    statistics: dict[str, dict[str, Any]] = field(default_factory=dict)
    """The default cell with more runs per method."""
    stages: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Group -> the DVC stages its experiments run (``dvc exp run`` targets, with what they depend
    on); a group not listed runs the whole pipeline."""

    def validate(self) -> None:
        """Raise ValueError for a bad name, a name used twice, an override not of ``section.key``
        or a ``stages`` entry that is not a group with a list of stage names."""
        for group, targets in self.stages.items():
            if group not in GROUPS:
                raise ValueError(f"robustness.stages: '{group}' is not a group ({', '.join(GROUPS)})")
            if not targets:
                raise ValueError(f"robustness.stages.{group} must be a non-empty list of DVC stage names")
            for target in targets:
                if not isinstance(target, str) or not _STAGE.match(target):
                    raise ValueError(f"robustness.stages.{group}: '{target}' is not a DVC stage name")
        seen: set[str] = set()
        for group in GROUPS:
            for name, overrides in getattr(self, group).items():
                where = f"robustness.{group}.{name}"
                if not _NAME.match(name) or ".." in name or name == "default":
                    raise ValueError(f"{where}: '{name}' is not a usable experiment name")
                if name in seen:
                    raise ValueError(f"{where}: the name '{name}' is used twice")
                seen.add(name)
                if not overrides:
                    raise ValueError(f"{where} changes nothing")
                for key, value in overrides.items():
                    if not re.match(r"^[A-Za-z_][\w-]*(\.[\w-]+)+$", str(key)):
                        raise ValueError(f"{where}: '{key}' is not of the form section.key")
                    if isinstance(value, dict) or value is None:
                        raise ValueError(f"{where}.{key} must be a number, string, bool or list")

    def targets(self, group: str) -> list[str]:
        """The DVC stages an experiment of ``group`` runs; empty: the whole pipeline."""
        return list(self.stages.get(group, []))

    def experiments(self) -> dict[str, tuple[str, dict[str, Any]]]:
        """Name -> (group, overrides), every group in :data:`GROUPS` order."""
        return {name: (g, dict(o)) for g in GROUPS for name, o in getattr(self, g).items()}


def load_config(params: Path) -> RobustnessConfig:
    """The ``robustness`` section, each override's section checked against the params file and
    each of ``stages`` against the stages of the ``dvc.yaml`` beside it, where there is one."""
    from pipeline.config import from_mapping, read_params

    data = read_params(params)
    cfg = from_mapping(RobustnessConfig, data.get("robustness"), "robustness", params)
    for name, (group, overrides) in cfg.experiments().items():
        for key in overrides:
            section = str(key).split(".", 1)[0]
            if not isinstance(data.get(section), dict):
                raise InputError(f"robustness.{group}.{name}: no section '{section}' to set {key} in", params)
    known = dvc_stages(params.parent / "dvc.yaml")
    for group, targets in cfg.stages.items():
        for target in targets:
            if known is not None and target.split("@", 1)[0] not in known:
                raise InputError(f"robustness.stages.{group}: no stage '{target}' in dvc.yaml", params)
    return cfg


def dvc_stages(dvc_yaml: Path) -> set[str] | None:
    """The stage names of ``dvc.yaml`` (a foreach or matrix stage by its own name); None where
    there is no such file or it does not parse."""
    import yaml

    if not dvc_yaml.is_file():
        return None
    try:
        data = yaml.safe_load(dvc_yaml.read_text(encoding="utf-8"))
    except yaml.YAMLError:
        return None
    stages = data.get("stages") if isinstance(data, dict) else None
    return set(stages) if isinstance(stages, dict) else None


def find_key(params: Mapping[str, Any], key: str) -> tuple[bool, Any]:
    """``(True, value)`` of the dotted ``key`` in nested ``params``; ``(False, None)`` if absent."""
    node: Any = params
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False, None
        node = node[part]
    return True, node


def format_value(value: Any) -> str:
    """A params value as ``dvc exp run -S`` parses it (YAML): JSON for numbers, bools and lists."""
    if isinstance(value, str):
        return value if re.match(r"^[\w./+-]+$", value) else json.dumps(value)
    return json.dumps(value)


def set_param(key: str, value: Any, params: Mapping[str, Any]) -> str:
    """``key=value`` for ``dvc exp run -S``; ``+key=value`` where params.yaml lacks the key (DVC's
    Hydra overrides refuse to set a key that is not there without the ``+``)."""
    return f"{'' if find_key(params, key)[0] else '+'}{key}={format_value(value)}"


def queue_commands(
    cfg: RobustnessConfig, params: Mapping[str, Any], names: Sequence[str] | None = None
) -> list[list[str]]:
    """One ``dvc exp run --queue -n <name> -S key=value ... [stage ...]`` argument list per
    experiment (``names``: those, in that order; default: all), against the params file's contents
    ``params``; the stages are its group's :meth:`RobustnessConfig.targets`."""
    known = cfg.experiments()
    chosen = list(known) if not names else list(names)
    unknown = [n for n in chosen if n not in known]
    if unknown:
        raise InputError(f"no experiment '{unknown[0]}' in robustness (known: {', '.join(known)})")
    commands = []
    for name in chosen:
        group, overrides = known[name]
        settings = [a for k, v in overrides.items() for a in ("-S", set_param(k, v, params))]
        commands.append(["dvc", "exp", "run", "--queue", "-n", name, *settings, *cfg.targets(group)])
    return commands
