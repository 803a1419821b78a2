"""Per-run paths of a stage that runs several runs at once: templates such as
``data/robot/collect/seed{seed}.parquet``, filled per run.

A stage that fans its runs out over the executor (``grind robot-collect``, ``grind robot-mbrl``)
takes one template per output; a literal path (no field) names the output of a single run.
"""

from __future__ import annotations

import string
from collections.abc import Mapping, Sequence
from pathlib import Path

from pipeline.errors import InputError


def fields_of(template: Path) -> set[str]:
    """The ``{field}`` names in ``template``."""
    return {name for _, name, _, _ in string.Formatter().parse(str(template)) if name}


def check_template(
    option: str, template: Path, known: Sequence[str], runs: Sequence[Mapping[str, object]]
) -> None:
    """InputError unless ``template`` uses only ``known`` fields and gives every run its own path.

    ``runs`` holds each run's field values; a template that does not tell two of them apart
    (``models/6in-seed0`` for three seeds) would have them overwrite each other.
    """
    unknown = sorted(fields_of(template) - set(known))
    if unknown:
        names = ", ".join("{" + k + "}" for k in known)
        raise InputError(f"{option} {template}: unknown field {{{unknown[0]}}} (known: {names})")
    paths = [fill(template, run) for run in runs]
    if len(set(paths)) < len(paths):
        missing = " or ".join("{" + k + "}" for k in known)
        raise InputError(f"{option} {template}: the same path for {len(paths)} runs; put {missing} in it")


def fill(template: Path, values: Mapping[str, object]) -> Path:
    """``template`` with its fields replaced by ``values``."""
    return Path(str(template).format_map(dict(values)))
