"""Shared test fixtures: a small box-shaped workpiece with a known target."""

from __future__ import annotations

import numpy as np
import pytest


def box_surface(half: float, top: float, n: int, levels: int) -> np.ndarray:
    """Points on the top and the four sides of ``[-half, half]^2 x [0, top]``: an n x n grid on
    the top face and n points per side edge at ``levels`` heights from 0 up to (not incl.) top."""
    g = np.linspace(-half, half, n)
    xx, yy = np.meshgrid(g, g)
    parts = [np.c_[xx.ravel(), yy.ravel(), np.full(xx.size, top)]]
    for z in np.linspace(0.0, top, levels, endpoint=False):
        for s in (-half, half):
            parts.append(np.c_[np.full(n, s), g, np.full(n, z)])
            parts.append(np.c_[g, np.full(n, s), np.full(n, z)])
    return np.vstack(parts)


@pytest.fixture(scope="module")
def workpiece() -> tuple[np.ndarray, np.ndarray]:
    """A 20 mm box (initial, 369 points) over a 15 mm box of the same footprint (target)."""
    return box_surface(20.0, 20.0, 9, 8), box_surface(20.0, 15.0, 9, 6)
