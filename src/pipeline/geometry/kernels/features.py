"""The removal features of the first commanded planes on the state (:func:`state_features`),
threads claiming chunks of planes.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.geometry.kernels.moved import features_of
from pipeline.geometry.kernels.primitives import CHUNK, JIT, NO_RC, StateIndex, claim_chunk
from pipeline.types import FloatArray, IntArray


@nb.njit(**NO_RC)
def _features_worker(
    next_chunk: IntArray,
    st: StateIndex,
    frames: FloatArray,
    offsets: FloatArray,
    tol: float,
    out: FloatArray,
    slot: IntArray,
    none: FloatArray,
) -> None:
    """Chunks of :func:`state_features`; ``slot`` is all -1 and ``none`` empty (0, 3)."""
    s_pts, s_start, s_lo, s_hi = st.points, st.block_start, st.block_lo, st.block_hi
    k_count = frames.shape[0]
    n_chunks = (k_count + CHUNK - 1) // CHUNK
    while True:
        c = claim_chunk(next_chunk)
        if c >= n_chunks:
            break
        for k in range(c * CHUNK, min((c + 1) * CHUNK, k_count)):
            features_of(frames[k], offsets[k], tol, s_pts, slot, none, 0, s_start, s_lo, s_hi, out[k])


@nb.njit(parallel=True, **JIT)
def state_features(
    st: StateIndex, frames: FloatArray, offsets: FloatArray, tol: float, workers: int
) -> FloatArray:
    """Removal features ``(K, 4)`` of K planes (``frames (K, 3, 3)``, ``offsets (K,)``) on the
    state, on ``workers`` threads (:func:`workers`)."""
    out = np.zeros((frames.shape[0], 4))
    next_chunk = np.zeros(1, dtype=np.int64)
    for _ in nb.prange(workers):
        slot = np.full(st.points.shape[0], -1, dtype=np.int64)
        _features_worker(next_chunk, st, frames, offsets, tol, out, slot, np.empty((0, 3)))
    return out
