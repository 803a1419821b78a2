"""CSAM rollouts of candidate action sequences and the MPC cost (paper, eqs. 5-6).

For K candidate sequences of H planes from the current state ``s_t``, step ``tau`` computes
the removal features of the commanded plane on the predicted cloud, asks the deviation model
for ``dz`` and its variance, cuts the plane actually predicted (``z + dz``) and scores the
result:

``C = mean_tau [ d_CD(s_hat_tau, target) + penalty * overcut_tau + eta * var_tau ]``

where ``overcut_tau`` says the predicted plane has a target point on its removed side. A plane
that removes nothing touches nothing: its deviation and variance are 0.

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
"""Grid cell edge as a multiple of the target's median point spacing: about two points per
occupied cell of a surface, so a ring-1 search sees a few dozen points."""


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


def _check_sequences(sequences: ActionSequences) -> FloatArray:
    seq = np.asarray(sequences, dtype=np.float64)
    if seq.ndim != 3 or seq.shape[2] != 3:
        raise ValueError(f"action sequences must be (K, H, 3), got {seq.shape}")
    return seq


def _assemble(
    chamfer: FloatArray,
    overcut: FloatArray,
    variance: FloatArray,
    deviation: FloatArray,
    features: FloatArray,
    eta: float,
    penalty: float,
) -> Rollout:
    costs = (chamfer + penalty * overcut + eta * variance).mean(axis=1)
    return Rollout(costs, chamfer, overcut.astype(bool), variance, deviation, features)


class RolloutEvaluator:
    """Rolls candidate sequences through the CSAM towards one target and scores them.

    Parameters
    ----------
    target : (Dt, 3) float
        Target cloud.
    overcut_penalty : float
        Cost added at a step whose predicted plane over-cuts (paper: 1000).
    backend : {"auto", "fast", "torch"}
    device : torch device for the torch backend (default: CUDA when available, else CPU).
    """

    def __init__(
        self,
        target: Cloud,
        overcut_penalty: float = 1000.0,
        backend: str = "auto",
        device: str | None = None,
    ) -> None:
        if backend not in ("auto", "fast", "torch"):
            raise ValueError(f"backend must be auto, fast or torch, got {backend!r}")
        self.target = np.ascontiguousarray(target, dtype=np.float64)
        self.overcut_penalty = float(overcut_penalty)
        cuda = torch.cuda.is_available()
        self.device = torch.device(device or ("cuda" if cuda else "cpu"))
        self.backend = ("torch" if self.device.type == "cuda" else "fast") if backend == "auto" else backend
        spacing, _ = cKDTree(self.target).query(self.target, k=2)
        self.cell = float(GRID_CELL_FACTOR * np.median(spacing[:, 1]))

    def evaluate(
        self, state: Cloud, sequences: ActionSequences, deviation: DeviationModel, eta: float
    ) -> Rollout:
        """Roll out and score ``sequences`` ``(K, H, 3)`` from ``state`` ``(D, 3)``."""
        if self.backend == "torch":
            return self.evaluate_reference(state, sequences, deviation, eta)
        return self.evaluate_fast(state, sequences, deviation, eta)

    # -- the fast, exact CPU path ------------------------------------------------------------

    def _grid(self, state: Cloud) -> tuple[FloatArray, IntArrayLike, float]:
        lo = np.minimum(state.min(axis=0), self.target.min(axis=0)) - self.cell
        hi = np.maximum(state.max(axis=0), self.target.max(axis=0)) + self.cell
        dims = np.maximum(np.ceil((hi - lo) / self.cell).astype(np.int64), 1)
        return lo, dims, self.cell

    def evaluate_fast(
        self, state: Cloud, sequences: ActionSequences, deviation: DeviationModel, eta: float
    ) -> Rollout:
        """Compiled incremental kernels; same contract as :meth:`evaluate`."""
        seq = _check_sequences(sequences)
        s = np.ascontiguousarray(state, dtype=np.float64)
        k_count, horizon = seq.shape[:2]
        origin, dims, h = self._grid(s)
        t_start, t_order = kernels.build_grid(self.target, origin, h, dims)
        s_start, s_order = kernels.build_grid(s, origin, h, dims)
        to_t, to_i = kernels.nearest_all(s, self.target, t_order, t_start, origin, h, dims)
        from_t, from_i = kernels.nearest_all(self.target, s, s_order, s_start, origin, h, dims)
        clouds = np.repeat(s[None], k_count, axis=0)
        to_target = np.repeat(to_t[None], k_count, axis=0)
        to_idx = np.repeat(to_i[None], k_count, axis=0)
        from_target = np.repeat(from_t[None], k_count, axis=0)
        from_idx = np.repeat(from_i[None], k_count, axis=0)
        chamfer = np.empty((k_count, horizon))
        overcut = np.empty((k_count, horizon))
        variance = np.empty((k_count, horizon))
        dzs = np.empty((k_count, horizon))
        feats = np.empty((k_count, horizon, 4))
        for tau in range(horizon):
            actions = np.ascontiguousarray(seq[:, tau])
            frames = np.ascontiguousarray(plane_frames(actions))
            feats[:, tau] = kernels.removal_features_batch(clouds, frames, actions[:, 2])
            dzs[:, tau], variance[:, tau] = predict_deviation(deviation, feats[:, tau], actions)
            normals = np.ascontiguousarray(frames[:, 2])
            offsets = actions[:, 2] + dzs[:, tau]
            chamfer[:, tau], overcut[:, tau] = kernels.cut_and_score(
                clouds, to_target, to_idx, from_target, from_idx, normals, offsets,
                self.target, t_order, t_start, origin, h, dims,
            )  # fmt: skip
        return _assemble(chamfer, overcut, variance, dzs, feats, eta, self.overcut_penalty)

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
        clouds = torch.as_tensor(np.asarray(state, dtype=np.float64), device=dev).expand(k_count, -1, -1).clone()
        d_count, t_count = clouds.shape[1], target.shape[0]
        chunk = max(1, chunk_pairs // (d_count * t_count))
        chamfer = np.empty((k_count, horizon))
        overcut = np.empty((k_count, horizon))
        variance = np.empty((k_count, horizon))
        dzs = np.empty((k_count, horizon))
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
            dzs[:, tau], variance[:, tau] = predict_deviation(deviation, f, actions)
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
        return _assemble(chamfer, overcut, variance, dzs, feats, eta, self.overcut_penalty)


IntArrayLike = np.ndarray
