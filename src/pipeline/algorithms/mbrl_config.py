"""params.yaml sections ``collect`` and ``mbrl``: the initial random data and the MBRL loop."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import check_range


@dataclass(frozen=True)
class CollectConfig:
    """params.yaml section ``collect``."""

    object: str = "A"
    """The object MBRL learns on."""
    n_init: int = 15
    """N_init: random cutting surfaces."""
    volume_range_mm: tuple[float, float] = (0.0, 4.0)
    """Their V_geom range, mm (simulation: [0, 4]; real robot: [0.1, 2.0])."""

    def validate(self) -> None:
        check_range("collect.n_init", self.n_init, 2, 100_000)
        lo, hi = self.volume_range_mm
        check_range("collect.volume_range_mm[0]", lo, 0.0)
        if hi <= lo:
            raise ValueError(f"collect.volume_range_mm must be [lo, hi] with lo < hi, got {[lo, hi]}")


@dataclass(frozen=True)
class MBRLConfig:
    """params.yaml section ``mbrl``."""

    seeds: tuple[int, ...] = (0, 1, 2)
    """Initial data sets (one ``collect`` output each)."""
    alphas: tuple[float, ...] = (3.0,)
    """Variance scales alpha to learn with (paper, simulation: 3.0)."""
    n_episodes: int = 12
    """N_episode."""
    steps: int = 40
    """T: steps per episode."""

    def validate(self) -> None:
        if not self.seeds or not self.alphas:
            raise ValueError("mbrl.seeds and mbrl.alphas must not be empty")
        for a in self.alphas:
            check_range("mbrl.alphas[]", a, 0.0)
        check_range("mbrl.n_episodes", self.n_episodes, 1, 10_000)
        check_range("mbrl.steps", self.steps, 1, 10_000)
