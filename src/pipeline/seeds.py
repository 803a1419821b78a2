"""Independent random generators from one seed (numpy's SeedSequence)."""

from __future__ import annotations

import numpy as np


def generators(seed: int | tuple[int, ...] | list[int], n: int) -> list[np.random.Generator]:
    """``n`` independent generators from one seed (numpy's SeedSequence.spawn)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]
