"""The brute-force CSAM rollout in torch: the reference the fast kernels are checked against,
and the GPU path (:class:`pipeline.planning.rollout.RolloutEvaluator` with ``backend="torch"``).

Every step computes all ``D x Dt`` distances of every candidate (``torch.cdist`` without the
matrix-product shortcut, whose cancellation would cost exactness; in chunks of at most
``chunk_pairs`` pairs), float64 throughout.
"""

from __future__ import annotations

import numpy as np
import torch

from pipeline.geometry.planes import plane_frames
from pipeline.models.deviation import DeviationModel, predict_deviation
from pipeline.planning.cost import StepOutcomes, empty_outcomes
from pipeline.types import FloatArray

EXACT_CDIST = "donot_use_mm_for_euclid_dist"
"""torch.cdist mode that computes each distance from coordinate differences."""


def _chamfer(clouds: torch.Tensor, target: torch.Tensor, chunk: int) -> np.ndarray:
    """``d_CD`` ``(K,)`` of K clouds ``(K, D, 3)`` against one target ``(Dt, 3)``."""
    out = np.empty(clouds.shape[0])
    for k0 in range(0, clouds.shape[0], chunk):
        c = clouds[k0 : k0 + chunk]
        dist = torch.cdist(c, target.expand(c.shape[0], -1, -1), compute_mode=EXACT_CDIST)
        forward = dist.amin(dim=2).square().mean(dim=1)
        backward = dist.amin(dim=1).square().mean(dim=1)
        out[k0 : k0 + chunk] = (forward + backward).cpu().numpy()
    return out


def rollout_reference(
    target_points: FloatArray,
    state: FloatArray,
    seq: FloatArray,
    deviation: DeviationModel,
    device: torch.device,
    floors: FloatArray | None = None,
    chunk_pairs: int = 2**23,
) -> tuple[StepOutcomes, float]:
    """The outcomes of ``seq`` ``(K, H, 3)`` from ``state`` ``(D, 3)`` and the state's shape error.

    With ``floors`` ``(K, H)`` (surface sampling) the third components are fractions f of the way
    from each predicted cloud's highest point along the plane's normal down to the floor.
    """
    k_count, horizon = seq.shape[:2]
    target = torch.as_tensor(target_points, device=device)
    start = torch.as_tensor(state, device=device)
    d_count, t_count = start.shape[0], target.shape[0]
    chunk = max(1, chunk_pairs // (d_count * t_count))
    start_error = float(_chamfer(start[None], target, 1)[0])
    clouds = start.expand(k_count, -1, -1).clone()
    out = empty_outcomes(k_count, horizon)
    inf = torch.tensor(torch.inf, dtype=torch.float64, device=device)
    for tau in range(horizon):
        actions = seq[:, tau].copy()
        frames = torch.as_tensor(plane_frames(actions), device=device)
        normals = frames[:, 2]
        if floors is not None:
            top = torch.einsum("kdj,kj->kd", clouds, normals).amax(dim=1).cpu().numpy()
            actions[:, 2] = top - actions[:, 2] * np.maximum(top - floors[:, tau], 0.0)
        out.commanded_z[:, tau] = actions[:, 2]
        offsets = torch.as_tensor(actions[:, 2], device=device)
        coords = torch.einsum("kdj,kaj->kda", clouds, frames)  # (K, D, 3): u, v, height + z
        height = coords[..., 2] - offsets[:, None]
        removed = height > 0
        count = removed.sum(dim=1)
        any_removed = count > 0
        v_geom = torch.where(removed, height, 0.0).sum(dim=1) / count.clamp(min=1)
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
        out.features[:, tau] = f
        pred = predict_deviation(deviation, f, actions)
        out.deviation[:, tau], out.variance[:, tau], out.stop[:, tau] = pred
        cut = offsets + torch.as_tensor(out.deviation[:, tau], device=device)
        s = torch.einsum("kdj,kj->kd", clouds, normals) - cut[:, None]
        moved = s > 0
        clouds = torch.where(moved[..., None], clouds - s[..., None] * normals[:, None, :], clouds)
        top_target = (normals @ target.T).amax(dim=1)
        out.overcut[:, tau] = (top_target > cut).cpu().numpy()
        out.chamfer[:, tau] = _chamfer(clouds, target, chunk)
    return out, start_error
