"""The compiled kernels' primitives: compile options, round-off margins, the
thread work counter, and the index and buffer types the kernels pass around.

See :mod:`pipeline.geometry.kernels` for how the pieces fit together.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from numba.core import cgutils, types
from numba.extending import intrinsic

from pipeline.types import FloatArray, IntArray

JIT = {"cache": True, "fastmath": False, "nogil": True}

NO_RC = {**JIT, "_nrt": False}
"""For the rollout's inner functions, which allocate nothing: compiled without the runtime's
reference counting. Numba otherwise updates the count of every array handed to an inlined
helper, atomically, on every call; that measured 10 to 20 % of the run time on one thread,
and more on two, where the shared indexes' counts bounce between the cores."""

REL_MARGIN = 1e-9
"""Relative slack on every squared-distance bound. A float64 squared distance carries at most
about 4 eps = 1e-15 relative round-off; 1e-9 is six orders above it and changes no work."""

ABS_MARGIN = 1e-11
"""Absolute slack per mm of coordinate magnitude (``tol = ABS_MARGIN * (1 + scale)``): the
round-off of a height ``n.p - z`` or of a cell index is a few eps times the coordinates' size
(about 1e-15 per mm); 1e-11 is four orders above it and far below any real gap."""


CHUNK = 16
"""Candidates a thread claims at a time: 16 float64 or int64 fill two cache lines, so threads
never share one, and 1000 candidates still make 63 chunks to balance."""


@intrinsic
def claim_chunk(typingctx, counter):
    """``counter[0] += 1`` atomically, returning the old value (``counter``: (1,) int64).

    Threads claim chunks of candidates from a shared counter, so that a thread the OS holds
    back (the machine is shared) leaves its work to the others instead of stalling the step.
    The results do not depend on which thread computes a candidate."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        zero = context.get_constant(types.intp, 0)
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [zero])
        return builder.atomic_rmw("add", ptr, context.get_constant(types.int64, 1), "seq_cst")

    return types.int64(counter), codegen


def workers(k_count: int) -> int:
    """Worker threads for K candidates: numba's thread count, at most K, at least 1."""
    return max(1, min(nb.get_num_threads(), int(k_count)))


def tolerance(scale: float) -> float:
    """Absolute slack ``tol`` for coordinates and plane offsets of magnitude up to ``scale`` mm."""
    return ABS_MARGIN * (1.0 + float(scale))


class TargetIndex(NamedTuple):
    """Everything the rollout knows about the target, built once (:func:`build_target_index`)."""

    points: FloatArray
    """``(Dt, 3)`` target, in block order (all indices below refer to this order)."""
    block_start: IntArray
    """``(Bt + 1,)``: block b is ``points[block_start[b]:block_start[b + 1]]``."""
    block_lo: FloatArray
    """``(Bt, 3)`` lower corner of each block's bounding box."""
    block_hi: FloatArray
    """``(Bt, 3)`` upper corner."""
    block_of: IntArray
    """``(Dt,)`` block of each point."""
    origin: FloatArray
    """``(3,)`` origin of the ring-search grid (shared with the clouds' grids)."""
    h: float
    """Ring-search cell edge, mm."""
    dims: IntArray
    """``(3,)`` ring-search cells per axis."""
    grid_start: IntArray
    """``(G + 1,)`` the target in the ring-search grid (:func:`build_grid`)."""
    grid_order: IntArray
    """``(Dt,)``."""
    list_origin: FloatArray
    """``(3,)`` corner of cell (0, 0, 0) of the certified lists' grid (:func:`build_cell_lists`)."""
    list_h: float
    """Its cell edge, mm."""
    list_dims: IntArray
    """``(3,)`` its cells per axis; cell ``g = (ix * ny + iy) * nz + iz``."""
    list_start: IntArray
    """``(G + 1,)``: the list of cell g is entries ``list_start[g]:list_start[g + 1]``; an empty
    list means "use the ring search" (a certified list is never empty)."""
    list_index: np.ndarray
    """``(E,)`` int32: the target point of each entry."""
    list_bound: np.ndarray
    """``(E,)`` float32: a lower bound of the squared distance from any query in the cell to
    that point, ascending within each list (float32 and int32 keep the lists in cache; the
    bound is rounded down, :func:`_f32_below`, and distances use the target's coordinates)."""
    tol: float
    """Absolute slack of the lists' cell boxes (:func:`tolerance` of the grid's extent)."""


class StateIndex(NamedTuple):
    """The rollout's start state and its exact distances to the target (per call)."""

    points: FloatArray
    """``(D, 3)`` state, in block order."""
    block_start: IntArray
    """``(Bs + 1,)`` blocks of the state, as :attr:`TargetIndex.block_start`."""
    block_lo: FloatArray
    """``(Bs, 3)``."""
    block_hi: FloatArray
    """``(Bs, 3)``."""
    to_target: FloatArray
    """``(D,)`` squared distance of each state point to its nearest target point."""
    from_target: FloatArray
    """``(Dt,)`` squared distance of each target point to its nearest state point."""
    from_index: IntArray
    """``(Dt,)`` index of that state point."""
    from_block_max: FloatArray
    """``(Bt,)`` largest ``from_target`` in each target block."""
    to_sum: float
    """``sum(to_target)``."""
    from_sum: float
    """``sum(from_target)``."""
    moved_h: float
    """Smallest cell edge of the grid of the points one plane moves (:func:`grid_moved`), mm."""


class RolloutBuffers(NamedTuple):
    """What each candidate changed so far, relative to the :class:`StateIndex` (mutated).

    Candidate k moved the points ``moved_index[k, :n_moved[k]]`` (state indices, each once) to
    ``moved_points[k, :n_moved[k]]``, whose nearest squared distances to the target are
    ``moved_to_target``; target points ``changed_index[k, :n_changed[k]]`` now have nearest
    squared distance ``changed_from`` to state point ``changed_from_index``.
    """

    n_moved: IntArray
    """``(K,)``."""
    moved_index: IntArray
    """``(K, D)``."""
    moved_points: FloatArray
    """``(K, D, 3)``."""
    moved_to_target: FloatArray
    """``(K, D)``."""
    n_changed: IntArray
    """``(K,)``."""
    changed_index: IntArray
    """``(K, Dt)``."""
    changed_from: FloatArray
    """``(K, Dt)``."""
    changed_from_index: IntArray
    """``(K, Dt)``."""


def empty_buffers(k_count: int, d_count: int, t_count: int) -> RolloutBuffers:
    """Buffers for K candidates that changed nothing yet. Only the used prefix of each row is
    ever touched, so the memory actually written grows with the points moved."""
    return RolloutBuffers(
        np.zeros(k_count, dtype=np.int64),
        np.empty((k_count, d_count), dtype=np.int64),
        np.empty((k_count, d_count, 3)),
        np.empty((k_count, d_count)),
        np.zeros(k_count, dtype=np.int64),
        np.empty((k_count, t_count), dtype=np.int64),
        np.empty((k_count, t_count)),
        np.empty((k_count, t_count), dtype=np.int64),
    )
