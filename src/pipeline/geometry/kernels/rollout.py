"""One rollout step for all K candidates (:func:`rollout_step`), threads claiming chunks of
candidates, each in its own scratch (:mod:`.scratch`). The features of the first commanded
planes (:func:`~pipeline.geometry.kernels.features.state_features`) are :mod:`.features`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.geometry.kernels.grid import fill_grid, nearest, nearest_lifted
from pipeline.geometry.kernels.lists import nearest_listed
from pipeline.geometry.kernels.moved import (
    box_support,
    cloud_support,
    features_of,
    grid_moved,
    nearest_moved,
)
from pipeline.geometry.kernels.primitives import (
    CHUNK,
    JIT,
    NO_RC,
    REL_MARGIN,
    RolloutBuffers,
    StateIndex,
    TargetIndex,
    claim_chunk,
)
from pipeline.geometry.kernels.scratch import _new_scratch, _Scratch
from pipeline.types import FloatArray, IntArray


@nb.njit(**NO_RC)
def _rollout_worker(
    next_chunk: IntArray,
    tg: TargetIndex,
    st: StateIndex,
    buf: RolloutBuffers,
    normals: FloatArray,
    offsets: FloatArray,
    next_frames: FloatArray,
    next_offsets: FloatArray,
    next_depth: bool,
    next_floor: FloatArray,
    tol: float,
    chamfer: FloatArray,
    overcut: FloatArray,
    features: FloatArray,
    next_z: FloatArray,
    sc: _Scratch,
) -> None:
    """Chunks of candidates of :func:`rollout_step`, claimed from ``next_chunk`` until none is
    left, with this thread's scratch ``sc``.

    Candidate k's cloud is the state with the points ``moved_index[k, :m]`` replaced by the
    rows ``moved_points[k, :m]``; a point's ``slot`` is its row, or -1. Its target-to-cloud
    distances are the state's, with those of ``changed_index[k, :nc]`` replaced; they are
    scattered into this thread's scratch copy for the step and gathered back after.
    """
    # The indexes, unpacked.
    t_pts, t_start, t_lo, t_hi, t_block = tg.points, tg.block_start, tg.block_lo, tg.block_hi, tg.block_of
    g_origin, g_h, g_dims = tg.origin, tg.h, tg.dims
    l_origin, l_h, l_dims, l_start, l_index, l_bound = (
        tg.list_origin, tg.list_h, tg.list_dims, tg.list_start, tg.list_index, tg.list_bound,
    )  # fmt: skip
    s_pts, s_start, s_lo, s_hi = st.points, st.block_start, st.block_lo, st.block_hi
    s_to, s_from, s_from_i, s_bmax = st.to_target, st.from_target, st.from_index, st.from_block_max
    n_moved, moved_index, moved_points, moved_to = (
        buf.n_moved,
        buf.moved_index,
        buf.moved_points,
        buf.moved_to_target,
    )
    n_changed, changed_index, changed_from, changed_from_i = (
        buf.n_changed, buf.changed_index, buf.changed_from, buf.changed_from_index,
    )  # fmt: skip
    d_count, t_count = s_pts.shape[0], t_pts.shape[0]
    n_tblocks, n_sblocks = t_start.shape[0] - 1, s_start.shape[0] - 1
    with_next = next_frames.shape[0] > 0

    # This thread's scratch; between candidates it holds the state's values.
    slot, moved_now, moved_rows = sc.slot, sc.moved_now, sc.moved_rows
    moved_cell, moved_start, moved_order = sc.moved_cell, sc.moved_start, sc.moved_order
    from_d, from_i, changed_slot, bmax = sc.from_d, sc.from_i, sc.changed_slot, sc.bmax
    pending, pending_guess = sc.pending, sc.pending_guess
    cloud, grid_cell, grid_start, grid_order = sc.cloud, sc.grid_cell, sc.grid_start, sc.grid_order

    # Candidates are claimed in chunks of CHUNK, so that no two threads write to the same
    # cache line of the per-candidate arrays.
    k_count = normals.shape[0]
    n_chunks = (k_count + CHUNK - 1) // CHUNK
    while True:
        c = claim_chunk(next_chunk)
        if c >= n_chunks:
            break
        for k in range(c * CHUNK, min((c + 1) * CHUNK, k_count)):
            nx, ny, nz, z = normals[k, 0], normals[k, 1], normals[k, 2], offsets[k]
            rows, index = moved_points[k], moved_index[k]

            # Scatter candidate k's changes. The state's block maximum bounds every unchanged
            # distance, so the larger of it and the changed ones bounds each target block.
            m_before = n_moved[k]
            for p in range(m_before):
                slot[index[p]] = p
            nc = n_changed[k]
            for q in range(nc):
                j = changed_index[k, q]
                from_d[j], from_i[j] = changed_from[k, q], changed_from_i[k, q]
                changed_slot[j] = q
                bmax[t_block[j]] = max(bmax[t_block[j]], from_d[j])

            # Cut: Psi_s moves the points above the plane onto it (the GCM's formula, bit for
            # bit). The points moved earlier are visited one by one, since they left their
            # blocks. A state block whose box lies below the plane by more than tol is skipped:
            # its other points sit in the box, so their computed heights are at most its
            # support plus round-off far below tol, hence <= 0.
            m = m_before
            nm = 0
            for b in range(-1, n_sblocks):
                if b < 0:
                    pts, a, e = rows, 0, m_before
                else:
                    if box_support(nx, ny, nz, s_lo, s_hi, b) - z <= -tol:
                        continue
                    pts, a, e = s_pts, s_start[b], s_start[b + 1]
                for i in range(a, e):
                    if b >= 0 and slot[i] >= 0:
                        continue
                    s = (nx * pts[i, 0] + ny * pts[i, 1] + nz * pts[i, 2]) - z
                    if s > 0.0:
                        if b < 0:
                            p = i
                        else:
                            p = m
                            m += 1
                            slot[i] = p
                            index[p] = i
                        rows[p, 0] = pts[i, 0] - s * nx
                        rows[p, 1] = pts[i, 1] - s * ny
                        rows[p, 2] = pts[i, 2] - s * nz
                        moved_now[index[p]] = True
                        moved_rows[nm] = p
                        nm += 1

            if nm == 0:
                # Nothing moved: the distances stand; only the over-cut is new. A target block
                # below the plane by more than tol holds no point above it (as in the cut).
                oc = 0.0
                for b in range(n_tblocks):
                    if oc > 0.0:
                        break
                    if box_support(nx, ny, nz, t_lo, t_hi, b) - z <= -tol:
                        continue
                    for j in range(t_start[b], t_start[b + 1]):
                        if (nx * t_pts[j, 0] + ny * t_pts[j, 1] + nz * t_pts[j, 2]) - z > 0.0:
                            oc = 1.0
                            break
                overcut[k] = oc
            else:
                # Forward term: only the points moved now change; the certified lists answer
                # (almost) all, the ring search the rest.
                for r in range(nm):
                    p = moved_rows[r]
                    qx, qy, qz = rows[p, 0], rows[p, 1], rows[p, 2]
                    d, j = nearest_listed(qx, qy, qz, t_pts, l_origin, l_h, l_dims, l_start, l_index, l_bound)
                    if j < 0:
                        d, j = nearest(
                            qx, qy, qz, t_pts, tg.grid_order, tg.grid_start, g_origin, g_h, g_dims, -1, tol
                        )
                    moved_to[k, p] = d

                # The moved points in a grid, for nearest_moved.
                moved_grid = grid_moved(
                    rows, moved_rows, nm, nx, ny, nz, st.moved_h, moved_cell, moved_start, moved_order
                )

                # Backward term. Target point j (height s above the plane; squared distance d
                # to its nearest cloud point i before the cut) needs work only if
                # * i moved (case 1): the points that did not move are unchanged and were all
                #   at computed squared distance >= d, so if a moved point is now within d,
                #   the nearest moved point is the answer; otherwise (i moved away, which needs
                #   j above the plane) the whole cut cloud is searched, below;
                # * or a moved point can now be nearer than d (case 2): every moved point lies
                #   on the plane (within round-off far below tol), at distance >= |s| - tol
                #   from j; unless that bound squared is >= d (with REL_MARGIN for round-off),
                #   the moved points are searched for one nearer than d, the others being
                #   unchanged.
                # A target block is skipped when its box lies below the plane by more than
                # sqrt(bmax (1 + 4 REL)) + 2 tol: then every point's |s| - tol exceeds
                # sqrt(d (1 + 4 REL)) (no case 2), no cloud point within sqrt(d) of it can be
                # above the plane (no case 1), and no target point is above it (no over-cut).
                oc = 0.0
                n_pending = 0
                for b in range(n_tblocks):
                    below = z - box_support(nx, ny, nz, t_lo, t_hi, b) - 2.0 * tol
                    if below > 0.0 and below * below > bmax[b] * (1.0 + 4.0 * REL_MARGIN):
                        continue
                    for j in range(t_start[b], t_start[b + 1]):
                        tx, ty, tz = t_pts[j, 0], t_pts[j, 1], t_pts[j, 2]
                        s = (nx * tx + ny * ty + nz * tz) - z
                        if s > 0.0:
                            oc = 1.0
                        d_old, i_old = from_d[j], from_i[j]
                        if moved_now[i_old]:
                            # Start from where the old nearest point went.
                            p = slot[i_old]
                            dx, dy, dz = rows[p, 0] - tx, rows[p, 1] - ty, rows[p, 2] - tz
                            best, best_p = nearest_moved(
                                tx,
                                ty,
                                tz,
                                dx * dx + dy * dy + dz * dz,
                                p,
                                rows,
                                moved_grid,
                                moved_start,
                                moved_order,
                                tol,
                            )
                            if best > d_old:
                                pending[n_pending] = j
                                pending_guess[n_pending] = index[best_p]
                                n_pending += 1
                                continue
                        else:
                            lb = abs(s) - tol
                            if lb > 0.0 and lb * lb * (1.0 - REL_MARGIN) >= d_old:
                                continue
                            best, best_p = nearest_moved(
                                tx, ty, tz, d_old, -1, rows, moved_grid, moved_start, moved_order, tol
                            )
                            if best_p < 0:
                                continue
                        if changed_slot[j] < 0:
                            changed_slot[j] = nc
                            changed_index[k, nc] = j
                            nc += 1
                        from_d[j], from_i[j] = best, index[best_p]
                if n_pending > 0:
                    # Case 1 without a moved point within d: exact search of the whole cut
                    # cloud, in a grid built for it, from the nearest moved point. Every point
                    # of the cut cloud lies at or below the plane (within round-off far below
                    # tol), so for j at height s > 2 tol above it the search runs around j's
                    # foot on the plane, lifted by (s - 2 tol)^2 (:func:`nearest_lifted`; the
                    # 2 tol cover the round-off of the heights and of the foot).
                    for p in range(m):
                        for a in range(3):
                            cloud[index[p], a] = rows[p, a]
                    fill_grid(cloud, g_origin, g_h, g_dims, grid_cell, grid_start, grid_order)
                    for r in range(n_pending):
                        j = pending[r]
                        tx, ty, tz = t_pts[j, 0], t_pts[j, 1], t_pts[j, 2]
                        s = (nx * tx + ny * ty + nz * tz) - z
                        if s > 2.0 * tol:
                            cx, cy, cz, lift = tx - s * nx, ty - s * ny, tz - s * nz, (s - 2.0 * tol) ** 2
                        else:
                            cx, cy, cz, lift = tx, ty, tz, 0.0
                        best, best_i = nearest_lifted(
                            tx, ty, tz, cx, cy, cz, lift, cloud, grid_order, grid_start,
                            g_origin, g_h, g_dims, pending_guess[r], tol,
                        )  # fmt: skip
                        if changed_slot[j] < 0:
                            changed_slot[j] = nc
                            changed_index[k, nc] = j
                            nc += 1
                        from_d[j], from_i[j] = best, best_i
                    for p in range(m):
                        for a in range(3):
                            cloud[index[p], a] = s_pts[index[p], a]
                overcut[k] = oc

            # (Counts are written once: neighbouring candidates may belong to another thread.)
            n_moved[k] = m
            n_changed[k] = nc

            # Chamfer: the state's sums corrected by the candidate's changes.
            to_change = 0.0
            for p in range(m):
                to_change += moved_to[k, p] - s_to[index[p]]
            from_change = 0.0
            for q in range(nc):
                j = changed_index[k, q]
                from_change += from_d[j] - s_from[j]
            chamfer[k] = (st.to_sum + to_change) / d_count + (st.from_sum + from_change) / t_count

            if with_next:
                frame, z_next, out = next_frames[k], next_offsets[k], features[k]
                if next_depth:  # a fraction of the way from the cut cloud's top down to the floor
                    top = cloud_support(
                        frame[2, 0], frame[2, 1], frame[2, 2], s_pts, slot, rows, m, s_start, s_lo, s_hi
                    )
                    z_next = top - z_next * max(top - next_floor[k], 0.0)
                next_z[k] = z_next
                features_of(frame, z_next, tol, s_pts, slot, rows, m, s_start, s_lo, s_hi, out)

            # Gather the changes back and restore the scratch.
            for p in range(m):
                slot[index[p]] = -1
            for r in range(nm):
                moved_now[index[moved_rows[r]]] = False
            for q in range(nc):
                j = changed_index[k, q]
                changed_from[k, q], changed_from_i[k, q] = from_d[j], from_i[j]
                from_d[j], from_i[j] = s_from[j], s_from_i[j]
                changed_slot[j] = -1
                bmax[t_block[j]] = s_bmax[t_block[j]]


@nb.njit(parallel=True, **JIT)
def rollout_step(
    tg: TargetIndex,
    st: StateIndex,
    buf: RolloutBuffers,
    normals: FloatArray,
    offsets: FloatArray,
    next_frames: FloatArray,
    next_offsets: FloatArray,
    tol: float,
    workers: int,
    next_depth: bool = False,
    next_floor: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """One CSAM step of K candidates: cut, score, and the features of the next plane.

    Parameters
    ----------
    tg, st : the target's and the state's indexes
    buf : the candidates' changes so far; updated in place
    normals : (K, 3) float
    offsets : (K,) float
        The planes actually cut, ``n.p = z``.
    next_frames : (K, 3, 3) float, or (0, 3, 3) at the last step
        Rows ``e1, e2, n`` of the next commanded planes.
    next_offsets : (K,) or (0,) float
        The next commanded planes' offsets z or, with ``next_depth``, fractions f in [0, 1] of the
        way from the cut cloud's highest point along their normals down to ``next_floor``:
        ``z = top - f max(top - floor, 0)`` with ``top = max n.p`` over the cut cloud.
    next_floor : (K,) float, with ``next_depth``: the lowest z a fraction of 1 reaches.
    tol : float
        :func:`tolerance` of every coordinate and offset involved.
    workers : int
        Threads to use (:func:`workers`); they claim chunks of candidates as they go.

    Returns
    -------
    chamfer : (K,) float
        Chamfer discrepancy after the cut, mm^2.
    overcut : (K,) float
        1.0 where a target point lies strictly on the removed side of the plane, else 0.0.
    features : (K, 4) or (0, 4) float
        Removal features of the next commanded planes on the cut clouds.
    next_z : (K,) or (0,) float
        The next commanded planes' offsets z (``next_offsets`` itself without ``next_depth``).
    """
    k_count = normals.shape[0]
    chamfer = np.empty(k_count)
    overcut = np.zeros(k_count)
    features = np.zeros((next_frames.shape[0], 4))
    next_z = np.zeros(next_frames.shape[0])
    floor = np.zeros(next_frames.shape[0]) if next_floor is None else next_floor
    next_chunk = np.zeros(1, dtype=np.int64)
    for _ in nb.prange(workers):
        sc = _new_scratch(tg, st)
        _rollout_worker(
            next_chunk,
            tg,
            st,
            buf,
            normals,
            offsets,
            next_frames,
            next_offsets,
            next_depth,
            floor,
            tol,
            chamfer,
            overcut,
            features,
            next_z,
            sc,
        )
    return chamfer, overcut, features, next_z
