"""An object as ``grind prepare`` left it: its clouds, its action bounds and its metadata."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pipeline.types import Cloud, FloatArray


@dataclass(frozen=True)
class PreparedObject:
    """An object's clouds and action bounds, as ``grind prepare`` wrote them."""

    name: str
    initial: Cloud
    target: Cloud
    lower: FloatArray
    upper: FloatArray
    meta: dict[str, Any]

    @property
    def initial_error(self) -> float:
        """``d_CD(initial, target)``, mm^2."""
        from pipeline.geometry import chamfer

        return float(chamfer(self.initial, self.target))
