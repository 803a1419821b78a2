"""CSAM rollouts of candidate action sequences and the MPC cost (paper, eqs. 5-6).

For K candidate sequences of H planes from the current state ``s_t``, step ``tau`` computes
the removal features of the commanded plane on the predicted cloud, asks the deviation model
for ``dz`` and its variance, cuts the plane actually predicted (``z + dz``) and scores the
result:

``C = mean_tau [ d_CD(s_hat_tau, target) + penalty * overcut_tau + eta * var_tau
+ stop_penalty * p_stop_tau ]``

where ``overcut_tau`` says the predicted plane has a target point on its removed side and
``p_stop_tau`` is the deviation model's probability of a protective stop (ours, past the
paper: :mod:`pipeline.models.stop`; 0 for a model that knows no stop). A plane that removes
nothing touches nothing: its deviation, variance and stop probability are 0.

Two implementations share this contract. :class:`RolloutEvaluator` with ``backend="fast"``
runs compiled, incremental, exact kernels on the CPU (:mod:`pipeline.geometry.kernels`);
``backend="torch"`` is the straightforward batched brute force (every pair of points, every
candidate), kept as the reference the fast path is checked against and used on a GPU, where
brute force is fast. ``backend="auto"`` picks torch on CUDA when present, else fast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from pipeline.geometry import kernels
from pipeline.geometry.planes import plane_frames
from pipeline.models.deviation import DeviationModel, predict_deviation
from pipeline.types import ActionSequences, Cloud, FloatArray

EXACT_CDIST = "donot_use_mm_for_euclid_dist"
"""torch.cdist mode that computes each distance from coordinate differences."""

GRID_CELL_FACTOR = 4.0
"""Ring-search grid cell edge as a multiple of the target's median point spacing: about two
points per occupied cell of a surface, so a ring-1 search sees a few dozen points. Used only
by the exact fall-backs (queries far from the target) and the rare full searches of a cut cloud."""

LIST_CELL_FACTOR = 2.0
"""Cell edge of the target's certified candidate lists, in median spacings. Smaller cells
give shorter lists but more of them; one spacing scanned fewer entries yet ran no faster (the
lists then outgrow the cache) and took eight times longer to build."""

LIST_CAP = 128
"""Longest certified list kept; cells farther from the target (whose lists grow with the
distance) use the ring search instead. 64 sent the cut points of an initial state with 5 mm
of material to the ring search and doubled the rollout's time there."""

LIST_MARGIN_FACTOR = 8.0
"""The lists cover the target's box grown by this many spacings (where the cut points land),
clipped to the state's box grown by :data:`GRID_CELL_FACTOR` spacings."""

MOVED_CELL_FACTOR = 3.0
"""Cell edge of the grid of the points one plane moves, in median spacings: a target point
looks for a nearer moved point within about its nearest distance, one to a few spacings."""

MAX_RING_CELLS = 2**15
"""Most cells of the ring-search grid (a cut cloud's grid is rebuilt in it for full searches,
so its size is paid each time); a wider box gets coarser cells, still exact."""

MAX_LIST_CELLS = 2**18
"""Most cells of the certified lists' grid; a wider target box gets coarser cells."""

INDEX_MARGIN_FACTOR = 4.0
"""The target's index covers the state's box grown by this many median spacings (about 2 mm on
object A), so that states a little wider than the one it was built for reuse it."""

BLOCK_CELL_FACTOR = 6.0
"""Edge of the blocks (groups of nearby points with a bounding box) that a plane skips when
they lie below it, in median spacings."""


@dataclass(frozen=True)
class Rollout:
    """Everything a rollout predicted, per candidate ``k`` and horizon step ``tau``."""

    costs: FloatArray
    """``(K,)`` MPC cost of each sequence (NaN kept as NaN; the optimizer ranks it last)."""
    chamfer: FloatArray
    """``(K, H)`` predicted shape error after each step, mm^2."""
    overcut: FloatArray
    """``(K, H)`` bool: the predicted plane over-cuts."""
    variance: FloatArray
    """``(K, H)`` predictive variance of the deviation, mm^2."""
    deviation: FloatArray
    """``(K, H)`` predicted deviation ``dz``, mm."""
    features: FloatArray
    """``(K, H, 4)`` removal features of the commanded planes."""
    stop: FloatArray
    """``(K, H)`` predicted probability of a protective stop."""


def _check_sequences(sequences: ActionSequences) -> FloatArray:
    seq = np.asarray(sequences, dtype=np.float64)
    if seq.ndim != 3 or seq.shape[2] != 3:
        raise ValueError(f"action sequences must be (K, H, 3), got {seq.shape}")
    return seq


@dataclass(frozen=True)
class Penalties:
    """The constraint terms of the cost, each added per step."""

    overcut: float = 1000.0
    """Cost of a step whose predicted plane cuts the target (paper: 1000)."""
    stop: float = 1000.0
    """Cost of a step per unit of predicted protective-stop probability."""


def _assemble(
    chamfer: FloatArray,
    overcut: FloatArray,
    variance: FloatArray,
    deviation: FloatArray,
    features: FloatArray,
    stop: FloatArray,
    eta: float,
    penalties: Penalties,
) -> Rollout:
    costs = (chamfer + penalties.overcut * overcut + eta * variance + penalties.stop * stop).mean(axis=1)
    # A NaN deviation makes the plane n.p = z + NaN, which the geometry reads as "cuts
    # nothing": a finite, harmless-looking cost. The sequence is broken, so its cost is NaN
    # (the optimizers rank NaN last and count it).
    broken = ~(np.isfinite(deviation) & np.isfinite(variance) & np.isfinite(stop)).all(axis=1)
    costs = np.where(broken, np.nan, costs)
    return Rollout(costs, chamfer, overcut.astype(bool), variance, deviation, features, stop)


def _median_spacing(points: FloatArray) -> float:
    """Median distance from a point to its nearest other point; a positive fallback for
    degenerate clouds (one point, or more than half of them duplicates)."""
    if points.shape[0] >= 2:
        nn, _ = cKDTree(points).query(points, k=2)
        spacing = float(np.median(nn[:, 1]))
        if np.isfinite(spacing) and spacing > 0.0:
            return spacing
    extent = float(np.ptp(points, axis=0).max()) if points.shape[0] else 0.0
    return extent / 16.0 if extent > 0.0 else 1.0


def _cell_within(box: tuple[FloatArray, FloatArray], h: float, max_cells: int) -> float:
    """Cell edge >= h giving a grid of at most ``max_cells`` cells over ``box``."""
    extent = np.maximum(box[1] - box[0], 0.0)
    while np.prod(np.maximum(np.ceil(extent / h), 1.0)) > max_cells:
        h *= 1.25
    return float(h)


def _hull_vertices(points: Cloud) -> FloatArray:
    """The points of a cloud ``(N, 3)`` on its convex hull (all of them for a degenerate cloud):
    the largest ``n.p`` over the cloud is the largest over these, at a fraction of the cost."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.ascontiguousarray(points, dtype=np.float64)
    try:
        return np.ascontiguousarray(pts[ConvexHull(pts).vertices])
    except (QhullError, ValueError):
        return pts


def _finite_max_abs(values: FloatArray) -> float:
    """Largest finite ``|value|`` (0 if none): the scale of the round-off margins."""
    a = np.abs(np.asarray(values, dtype=np.float64))
    finite = a[np.isfinite(a)]
    return float(finite.max()) if finite.size else 0.0


class RolloutEvaluator:
    """Rolls candidate sequences through the CSAM towards one target and scores them.

    Parameters
    ----------
    target : (Dt, 3) float
        Target cloud.
    overcut_penalty : float
        Cost added at a step whose predicted plane over-cuts (paper: 1000).
    stop_penalty : float
        Cost added at a step per unit of predicted protective-stop probability.
    backend : {"auto", "fast", "torch"}
    device : torch device for the torch backend (default: CUDA when available, else CPU).
    overcut_target : (Do, 3) float, optional
        The cloud the over-cut check uses when it differs from the Chamfer's target: on a real
        cell the Chamfer compares what the sensor sees (:mod:`pipeline.perception.state`)
        while the over-cut check keeps the whole target. A plane over-cuts when it over-cuts
        either cloud.
    """

    def __init__(
        self,
        target: Cloud,
        overcut_penalty: float = 1000.0,
        backend: str = "auto",
        device: str | None = None,
        stop_penalty: float = 1000.0,
        overcut_target: Cloud | None = None,
    ) -> None:
        if backend not in ("auto", "fast", "torch"):
            raise ValueError(f"backend must be auto, fast or torch, got {backend!r}")
        self.target = np.ascontiguousarray(target, dtype=np.float64)
        self.penalties = Penalties(float(overcut_penalty), float(stop_penalty))
        self.overcut_target = None if overcut_target is None else _hull_vertices(overcut_target)
        cuda = torch.cuda.is_available()
        self.device = torch.device(device or ("cuda" if cuda else "cpu"))
        self.backend = ("torch" if self.device.type == "cuda" else "fast") if backend == "auto" else backend
        self.spacing = _median_spacing(self.target)
        self.cell = GRID_CELL_FACTOR * self.spacing
        self._index: kernels.TargetIndex | None = None
        self._covered: tuple[FloatArray, FloatArray] | None = None
        self._workspace: kernels.RolloutBuffers | None = None

    def evaluate(
        self, state: Cloud, sequences: ActionSequences, deviation: DeviationModel, eta: float
    ) -> Rollout:
        """Roll out and score ``sequences`` ``(K, H, 3)`` from ``state`` ``(D, 3)``."""
        if self.backend == "torch":
            rollout = self.evaluate_reference(state, sequences, deviation, eta)
        else:
            rollout = self.evaluate_fast(state, sequences, deviation, eta)
        return rollout if self.overcut_target is None else self._with_overcut_target(sequences, rollout, eta)

    def _with_overcut_target(self, sequences: ActionSequences, rollout: Rollout, eta: float) -> Rollout:
        """The rollout with its over-cut flags widened to :attr:`overcut_target` (the vertices of
        the cloud's convex hull: a plane's support over a cloud is its support over the hull)."""
        assert self.overcut_target is not None
        seq = _check_sequences(sequences)
        normals = plane_frames(seq)[..., 2, :]  # (K, H, 3)
        # One horizon step at a time: (K, Do) dot products, not (K, H, Do).
        support = np.stack(
            [(normals[:, tau] @ self.overcut_target.T).max(axis=1) for tau in range(seq.shape[1])], 1
        )
        wider = rollout.overcut.astype(bool) | (support > seq[..., 2] + rollout.deviation)
        return _assemble(
            rollout.chamfer, wider.astype(np.float64), rollout.variance, rollout.deviation,
            rollout.features, rollout.stop, eta, self.penalties,
        )  # fmt: skip

    # -- the fast, exact CPU path ------------------------------------------------------------

    def _grid(self, state: FloatArray) -> kernels.TargetIndex:
        """The target's index, built on first use and again when a state leaves the box it
        covers (states shrink as they are cut, so normally once per evaluator)."""
        lo_s, hi_s = state.min(axis=0), state.max(axis=0)
        cov = self._covered
        if self._index is None or cov is None or np.any(lo_s < cov[0]) or np.any(hi_s > cov[1]):
            # Cover a margin around the state: measured states (scans) differ in extent from
            # one step to the next, and an index rebuilt every step costs as much as a rollout.
            lo_s, hi_s = lo_s - INDEX_MARGIN_FACTOR * self.spacing, hi_s + INDEX_MARGIN_FACTOR * self.spacing
            lo_t, hi_t = self.target.min(axis=0), self.target.max(axis=0)
            ring = (np.minimum(lo_s, lo_t) - self.cell, np.maximum(hi_s, hi_t) + self.cell)
            grow = LIST_MARGIN_FACTOR * self.spacing
            lists = (np.maximum(lo_t - grow, ring[0]), np.minimum(hi_t + grow, ring[1]))
            self._index = kernels.build_target_index(
                self.target,
                ring,
                _cell_within(ring, self.cell, MAX_RING_CELLS),
                lists,
                _cell_within(lists, LIST_CELL_FACTOR * self.spacing, MAX_LIST_CELLS),
                BLOCK_CELL_FACTOR * self.spacing,
                LIST_CAP,
            )
            self._covered = (np.minimum(lo_s, lo_t), np.maximum(hi_s, hi_t))
        return self._index

    def _buffers(self, k_count: int, d_count: int) -> kernels.RolloutBuffers:
        """Empty rollout buffers for K candidates of D points, reused from the last call of the
        same shape: a fresh set (about 120 MB of address space at K = 1000, D = Dt = 2048) costs
        more in page faults than a whole rollout. Holds no results between calls, only memory;
        like the rest of the evaluator it is not meant for concurrent calls."""
        ws = self._workspace
        if ws is None or ws.moved_index.shape != (k_count, d_count):
            ws = kernels.empty_buffers(k_count, d_count, self.target.shape[0])
            self._workspace = ws
        ws.n_moved[:] = 0
        ws.n_changed[:] = 0
        return ws

    def evaluate_fast(
        self, state: Cloud, sequences: ActionSequences, deviation: DeviationModel, eta: float
    ) -> Rollout:
        """Compiled incremental kernels; same contract as :meth:`evaluate`."""
        seq = _check_sequences(sequences)
        s = np.ascontiguousarray(state, dtype=np.float64)
        k_count, horizon = seq.shape[:2]
        tg = self._grid(s)
        st = kernels.build_state_index(
            s, tg, BLOCK_CELL_FACTOR * self.spacing, MOVED_CELL_FACTOR * self.spacing
        )
        buf = self._buffers(k_count, s.shape[0])
        frames = np.ascontiguousarray(plane_frames(seq))  # (K, H, 3, 3)
        scale = max(np.abs(s).max(), np.abs(tg.points).max())
        chamfer = np.empty((k_count, horizon))
        overcut = np.empty((k_count, horizon))
        variance = np.empty((k_count, horizon))
        dzs = np.empty((k_count, horizon))
        stops = np.empty((k_count, horizon))
        feats = np.empty((k_count, horizon, 4))
        if k_count == 0 or horizon == 0:
            return _assemble(chamfer, overcut, variance, dzs, feats, stops, eta, self.penalties)
        commanded = np.ascontiguousarray(seq[:, :, 2].T)  # (H, K)
        tol = max(tg.tol, kernels.tolerance(max(scale, _finite_max_abs(commanded))))
        workers = kernels.workers(k_count)
        first = np.ascontiguousarray(frames[:, 0])
        feats[:, 0] = kernels.state_features(st, first, commanded[0], tol, workers)
        for tau in range(horizon):
            actions = np.ascontiguousarray(seq[:, tau])
            pred = predict_deviation(deviation, feats[:, tau], actions)
            dzs[:, tau], variance[:, tau], stops[:, tau] = pred
            normals = np.ascontiguousarray(frames[:, tau, 2])
            offsets = actions[:, 2] + dzs[:, tau]
            last = tau + 1 == horizon
            next_frames = np.empty((0, 3, 3)) if last else np.ascontiguousarray(frames[:, tau + 1])
            next_offsets = np.empty(0) if last else commanded[tau + 1]
            step_tol = max(tol, kernels.tolerance(_finite_max_abs(offsets)))
            chamfer[:, tau], overcut[:, tau], f = kernels.rollout_step(
                tg, st, buf, normals, offsets, next_frames, next_offsets, step_tol, workers
            )
            if not last:
                feats[:, tau + 1] = f
        return _assemble(chamfer, overcut, variance, dzs, feats, stops, eta, self.penalties)

    # -- the brute-force reference (torch; the GPU path) ----------------------------------

    def evaluate_reference(
        self,
        state: Cloud,
        sequences: ActionSequences,
        deviation: DeviationModel,
        eta: float,
        chunk_pairs: int = 2**23,
    ) -> Rollout:
        """Straightforward batched brute force in torch; same contract as :meth:`evaluate`.

        Every step computes all ``D x Dt`` distances of every candidate (``torch.cdist``
        without the matrix-product shortcut, whose cancellation would cost exactness; in
        chunks of at most ``chunk_pairs`` pairs), float64 throughout.
        """
        seq = _check_sequences(sequences)
        dev = self.device
        k_count, horizon = seq.shape[:2]
        target = torch.as_tensor(self.target, device=dev)
        start = torch.as_tensor(np.asarray(state, dtype=np.float64), device=dev)
        clouds = start.expand(k_count, -1, -1).clone()
        d_count, t_count = clouds.shape[1], target.shape[0]
        chunk = max(1, chunk_pairs // (d_count * t_count))
        chamfer = np.empty((k_count, horizon))
        overcut = np.empty((k_count, horizon))
        variance = np.empty((k_count, horizon))
        dzs = np.empty((k_count, horizon))
        stops = np.empty((k_count, horizon))
        feats = np.empty((k_count, horizon, 4))
        for tau in range(horizon):
            actions = seq[:, tau]
            frames = torch.as_tensor(plane_frames(actions), device=dev)
            offsets = torch.as_tensor(actions[:, 2], device=dev)
            coords = torch.einsum("kdj,kaj->kda", clouds, frames)  # (K, D, 3): u, v, height + z
            height = coords[..., 2] - offsets[:, None]
            removed = height > 0
            count = removed.sum(dim=1)
            any_removed = count > 0
            v_geom = torch.where(removed, height, 0.0).sum(dim=1) / count.clamp(min=1)
            inf = torch.tensor(torch.inf, dtype=torch.float64, device=dev)
            ext = [
                torch.where(
                    any_removed,
                    torch.where(removed, coords[..., a], -inf).amax(dim=1)
                    - torch.where(removed, coords[..., a], inf).amin(dim=1),
                    0.0,
                )
                for a in (0, 1)
            ]
            depth = torch.where(removed, height, 0.0).amax(dim=1)
            f = torch.stack([v_geom, ext[0], ext[1], depth], dim=1).cpu().numpy()
            feats[:, tau] = f
            dzs[:, tau], variance[:, tau], stops[:, tau] = predict_deviation(deviation, f, actions)
            normals = frames[:, 2]
            cut = offsets + torch.as_tensor(dzs[:, tau], device=dev)
            s = torch.einsum("kdj,kj->kd", clouds, normals) - cut[:, None]
            moved = s > 0
            clouds = torch.where(moved[..., None], clouds - s[..., None] * normals[:, None, :], clouds)
            support = (normals @ target.T).amax(dim=1)
            overcut[:, tau] = (support > cut).cpu().numpy()
            for k0 in range(0, k_count, chunk):
                c = clouds[k0 : k0 + chunk]
                dist = torch.cdist(c, target.expand(c.shape[0], -1, -1), compute_mode=EXACT_CDIST)
                forward = dist.amin(dim=2).square().mean(dim=1)
                backward = dist.amin(dim=1).square().mean(dim=1)
                chamfer[k0 : k0 + chunk, tau] = (forward + backward).cpu().numpy()
        return _assemble(chamfer, overcut, variance, dzs, feats, stops, eta, self.penalties)
