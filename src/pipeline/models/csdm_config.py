"""params.yaml section ``csdm``: the CSDM's inputs, its GP restarts and its stop model."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config import check_range


def _default_stop_c() -> float:
    """:data:`pipeline.models.stop.DEFAULT_C`, read when a config is built (that module imports
    scikit-learn, which ``--help`` must not)."""
    from pipeline.models.stop import DEFAULT_C

    return DEFAULT_C


@dataclass(frozen=True)
class CSDMConfig:
    """params.yaml section ``csdm``."""

    inputs: tuple[str, ...] = ("V_geom", "roll")
    """Input columns: simulation ``[V_geom, roll]``; real robot ``[V_geom, w, h, d, roll, pitch]``."""
    n_restarts: int = 1
    """Restarts of the GP marginal-likelihood optimiser per fit."""
    stop_c: float = field(default_factory=_default_stop_c)
    """Inverse L2 strength of the logistic protective-stop model (larger: a sharper boundary
    from fewer stops)."""

    def validate(self) -> None:
        from pipeline.models.csdm import INPUT_COLUMNS

        bad = [name for name in self.inputs if name not in INPUT_COLUMNS]
        if bad or not self.inputs:
            raise ValueError(
                f"csdm.inputs must name columns of {list(INPUT_COLUMNS)}, got {list(self.inputs)}"
            )
        check_range("csdm.n_restarts", self.n_restarts, 0, 50)
        check_range("csdm.stop_c", self.stop_c, 1e-6, 1e6)
