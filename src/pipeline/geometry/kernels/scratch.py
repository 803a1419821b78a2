"""One thread's scratch arrays for :func:`~pipeline.geometry.kernels.rollout.rollout_step`
(:class:`_Scratch`, made by :func:`_new_scratch`): per-point and per-target-point working
copies of the state, into which a candidate's changes are scattered and then undone.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from pipeline.geometry.kernels.moved import MOVED_DIMS
from pipeline.geometry.kernels.primitives import JIT, StateIndex, TargetIndex
from pipeline.types import BoolArray, FloatArray, IntArray


class _Scratch(NamedTuple):
    """One thread's working arrays for :func:`_rollout_worker`; between candidates they hold
    the state's values (every change is undone)."""

    slot: IntArray
    """``(D,)`` row of each cloud point in the candidate's moved arrays, -1 if never moved."""
    moved_now: BoolArray
    """``(D,)`` moved by the current plane."""
    moved_rows: IntArray
    """``(D,)`` the rows moved by the current plane, first ``nm``."""
    moved_cell: IntArray
    """``(D,)`` buffers of the grid of the points moved now (:func:`grid_moved`)."""
    moved_start: IntArray
    """``(MOVED_DIMS^2 + 1,)``."""
    moved_order: IntArray
    """``(D,)``."""
    from_d: FloatArray
    """``(Dt,)`` the candidate's target-to-cloud squared distances."""
    from_i: IntArray
    """``(Dt,)`` and nearest cloud points."""
    changed_slot: IntArray
    """``(Dt,)`` row of each target point in the candidate's changed arrays, -1 if unchanged."""
    bmax: FloatArray
    """``(Bt,)`` an upper bound of ``from_d`` over each target block."""
    pending: IntArray
    """``(Dt,)`` target points left for the full search."""
    pending_guess: IntArray
    """``(Dt,)`` a near cloud point for each."""
    cloud: FloatArray
    """``(D, 3)`` the whole cut cloud, assembled only for the full search."""
    grid_cell: IntArray
    """``(D,)`` buffers of its ring-search grid."""
    grid_start: IntArray
    """``(G + 1,)``."""
    grid_order: IntArray
    """``(D,)``."""


@nb.njit(**JIT)
def _new_scratch(tg: TargetIndex, st: StateIndex) -> _Scratch:
    d_count, t_count = st.points.shape[0], tg.points.shape[0]
    return _Scratch(
        np.full(d_count, -1, dtype=np.int64),
        np.zeros(d_count, dtype=np.bool_),
        np.empty(d_count, dtype=np.int64),
        np.empty(d_count, dtype=np.int64),
        np.empty(MOVED_DIMS * MOVED_DIMS + 1, dtype=np.int64),
        np.empty(d_count, dtype=np.int64),
        st.from_target.copy(),
        st.from_index.copy(),
        np.full(t_count, -1, dtype=np.int64),
        st.from_block_max.copy(),
        np.empty(t_count, dtype=np.int64),
        np.empty(t_count, dtype=np.int64),
        st.points.copy(),
        np.empty(d_count, dtype=np.int64),
        np.empty(tg.dims[0] * tg.dims[1] * tg.dims[2] + 1, dtype=np.int64),
        np.empty(d_count, dtype=np.int64),
    )
