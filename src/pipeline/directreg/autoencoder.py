"""DirectReg's point-cloud auto-encoder (paper, section VI-B: a PCAE with a PointNet encoder).

The encoder is PointNet's shared per-point MLP followed by a max-pool over the points and a
linear head to the latent vector; the decoder is an MLP from the latent vector to a fixed-size
cloud of N points (Achlioptas et al. 2018, "Learning representations and generative models
for 3D point clouds"). Both work in normalised coordinates ``(p - centre) / scale``, whose
constants are buffers of :class:`PointCloudAE` (fitted to the training clouds), so callers
pass and receive millimetres.

:func:`chamfer_torch` is :func:`pipeline.geometry.chamfer`'s definition (squared distances,
mean over each cloud, both ways) in torch, batched, differentiable in the first argument; the
loss of the auto-encoder and the MPC cost of :mod:`pipeline.directreg.evaluator` both use it.

Nothing here reads files or draws from global random state: weights are initialised from a
``torch.Generator`` (:func:`init_linear`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn

CHAMFER_CHUNK = 8
"""Clouds per block of the batched Chamfer on a CPU: a block's ``8 x 256 x 256`` float32
distance matrix (2 MB) stays in a core's L2 cache, and the two min-reductions then run four
to five times faster than over one matrix of all K clouds (measured at K = 1000, N = 256)."""


TEMPLATE_WEIGHT_SCALE = 0.1
"""How much :meth:`PointCloudAE.set_template` shrinks the decoder's last weights: small enough
that the first decodings lie within a fraction of a millimetre-scale of the template, large
enough that the latent code moves them from the first step."""


def init_linear(module: nn.Module, generator: torch.Generator) -> None:
    """Re-initialise every ``nn.Linear`` in ``module`` as torch does by default (weights and
    biases uniform in ``+-1/sqrt(fan_in)``), drawing from ``generator``, not the global state."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            bound = 1.0 / math.sqrt(layer.in_features)
            with torch.no_grad():
                layer.weight.uniform_(-bound, bound, generator=generator)
                if layer.bias is not None:
                    layer.bias.uniform_(-bound, bound, generator=generator)


def mlp(sizes: Sequence[int], last_activation: bool = False) -> nn.Sequential:
    """Linear layers ``sizes[0] -> sizes[1] -> ...`` with ReLU between them."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PointNetEncoder(nn.Module):
    """``(B, N, 3)`` normalised clouds to ``(B, latent)``: shared MLP, max-pool, linear head.

    The shared MLP is applied to every point alike (PointNet's 1x1 convolutions, written as
    ``nn.Linear`` on the last axis, which runs faster on a CPU); the max over the points makes
    the code independent of their order.
    """

    def __init__(self, widths: Sequence[int], latent: int) -> None:
        super().__init__()
        self.point_mlp = mlp([3, *widths], last_activation=True)
        self.head = nn.Linear(widths[-1], latent)

    def forward(self, clouds: torch.Tensor) -> torch.Tensor:
        return self.head(self.point_mlp(clouds).amax(dim=1))


class PointDecoder(nn.Module):
    """``(B, latent)`` to ``(B, N, 3)`` normalised clouds through an MLP."""

    def __init__(self, latent: int, widths: Sequence[int], n_points: int) -> None:
        super().__init__()
        self.n_points = int(n_points)
        self.net = mlp([latent, *widths, 3 * self.n_points])

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        return self.net(latents).view(latents.shape[0], self.n_points, 3)


class PointCloudAE(nn.Module):
    """Encoder and decoder with the coordinate normalisation, in millimetres outside.

    Parameters
    ----------
    n_points : N, points of every cloud in and out
    latent : size of the latent vector
    encoder_widths : the shared per-point MLP's widths
    decoder_widths : the decoder's hidden widths
    """

    centre: torch.Tensor
    """``(3,)`` buffer: the training clouds' mean point, mm."""
    scale: torch.Tensor
    """``()`` buffer: their RMS distance to it, mm."""

    def __init__(
        self, n_points: int, latent: int, encoder_widths: Sequence[int], decoder_widths: Sequence[int]
    ) -> None:
        super().__init__()
        self.n_points = int(n_points)
        self.latent = int(latent)
        self.encoder = PointNetEncoder(encoder_widths, latent)
        self.decoder = PointDecoder(latent, decoder_widths, n_points)
        self.register_buffer("centre", torch.zeros(3))
        self.register_buffer("scale", torch.ones(()))

    def fit_normalisation(self, clouds: torch.Tensor) -> None:
        """Set the centre (mean point) and scale (RMS distance to it) from ``(B, N, 3)`` mm."""
        pts = clouds.reshape(-1, 3).double()
        centre = pts.mean(dim=0)
        scale = (pts - centre).square().sum(dim=1).mean().sqrt()
        self.centre.copy_(centre.float())
        self.scale.copy_(scale.float().clamp_min(1e-6))

    def set_template(self, cloud: torch.Tensor, weight_scale: float = TEMPLATE_WEIGHT_SCALE) -> None:
        """Start the decoder at a template cloud ``(N, 3)`` mm: its last layer's bias becomes
        the normalised template and its weights shrink by ``weight_scale``, so every latent
        first decodes to about the template and training moves points from there.

        A decoder started from a blob near the centre (torch's default) found, in our trials,
        a collapsed minimum of Chamfer 13 mm^2 on object A, worse than the initial shape itself;
        started from a real shape it only has to learn the cuts.
        """
        last = self.decoder.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.bias.copy_(((cloud - self.centre) / self.scale).reshape(-1))
            last.weight.mul_(weight_scale)

    def encode(self, clouds: torch.Tensor) -> torch.Tensor:
        """``(B, N, 3)`` mm to ``(B, latent)``."""
        return self.encoder((clouds - self.centre) / self.scale)

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """``(B, latent)`` to ``(B, N, 3)`` mm."""
        return self.decoder(latents) * self.scale + self.centre

    def forward(self, clouds: torch.Tensor) -> torch.Tensor:
        """Reconstruction ``(B, N, 3)`` mm of ``(B, N, 3)`` mm."""
        return self.decode(self.encode(clouds))


def nearest(queries: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Squared distance and index of each query's nearest point, in blocks of
    :data:`CHAMFER_CHUNK` clouds.

    Parameters
    ----------
    queries : (B, M, 3) float
    points : (P, 3) float shared by all, or (B, P, 3)

    Returns
    -------
    sq_dists : (B, M) float, computed exactly from the coordinates of the pair found
    index : (B, M) int64 into ``points``
    """
    b = queries.shape[0]
    shared = points.dim() == 2
    chunk = b if queries.is_cuda else CHAMFER_CHUNK
    idx = torch.empty(queries.shape[:2], dtype=torch.int64, device=queries.device)
    with torch.no_grad():
        for s in range(0, b, chunk):
            q = queries[s : s + chunk]
            p = points if shared else points[s : s + chunk]
            idx[s : s + chunk] = _pairwise(q, p).min(dim=2).indices  # twice as fast as argmin
    found = points[idx] if shared else torch.gather(points, 1, idx[..., None].expand(-1, -1, 3))
    return (queries - found).square().sum(dim=-1), idx


def _pairwise(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``(b, M, P)`` squared distances, by ``|q|^2 + |p|^2 - 2 q.p`` (only to rank them)."""
    if p.dim() == 2:
        d = torch.addmm((p * p).sum(-1), q.reshape(-1, 3), p.T, alpha=-2.0).view(q.shape[0], q.shape[1], -1)
        return d.add_((q * q).sum(-1, keepdim=True))
    d = torch.baddbmm((p * p).sum(-1)[:, None, :], q, p.transpose(1, 2), alpha=-2.0)
    return d.add_((q * q).sum(-1, keepdim=True))


def _augment(q: torch.Tensor) -> torch.Tensor:
    """``[q, |q|^2, 1]`` ``(..., 5)`` of points ``(..., 3)``."""
    return torch.cat([q, (q * q).sum(-1, keepdim=True), torch.ones_like(q[..., :1])], dim=-1)


def _augment_target(p: torch.Tensor) -> torch.Tensor:
    """``[-2 p, 1, |p|^2]`` ``(5, P)`` of points ``(P, 3)``: ``_augment(q) @ this`` is the
    squared distance matrix in one product, with no pass over it to add the norms."""
    return torch.cat([-2.0 * p, torch.ones_like(p[:, :1]), (p * p).sum(-1, keepdim=True)], dim=-1).T


def match_to_target(
    clouds: torch.Tensor, target: torch.Tensor, with_index: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Both directions of the Chamfer against one shared target from one distance matrix per
    block of :data:`CHAMFER_CHUNK` clouds, without gradients (the planner's fast path).

    The squared distances come from the matrix (``|q|^2 + |p|^2 - 2 q.p``, clamped at 0);
    centre both clouds first (float32 then keeps about 1e-4 mm^2 at coordinates of 20 mm).

    Parameters
    ----------
    clouds : (B, N, 3) float
    target : (Nt, 3) float
    with_index : also return each cloud point's nearest target point (the min with indices
        costs three times the plain min)

    Returns
    -------
    forward : (B, N) squared distance of each cloud point to its nearest target point
    index : (B, N) int64, that target point (None without ``with_index``)
    backward : (B, Nt) squared distance of each target point to its nearest cloud point
    """
    b, n = clouds.shape[:2]
    chunk = b if clouds.is_cuda else CHAMFER_CHUNK
    forward = torch.empty((b, n), dtype=clouds.dtype, device=clouds.device)
    index = torch.empty((b, n), dtype=torch.int64, device=clouds.device) if with_index else None
    backward = torch.empty((b, target.shape[0]), dtype=clouds.dtype, device=clouds.device)
    with torch.no_grad():
        qa, pa = _augment(clouds), _augment_target(target)
        for s in range(0, b, chunk):
            q = qa[s : s + chunk]
            d = (q.reshape(-1, 5) @ pa).view(q.shape[0], n, -1)
            if index is not None:
                best = d.min(dim=2)
                forward[s : s + chunk], index[s : s + chunk] = best.values, best.indices
            else:
                forward[s : s + chunk] = d.amin(dim=2)
            backward[s : s + chunk] = d.amin(dim=1)
    return forward.clamp_min_(0.0), index, backward.clamp_min_(0.0)


def chamfer_torch(clouds: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Chamfer discrepancy (paper, eq. 4) of each cloud against its target, mm^2 if in mm.

    ``d_CD(s1, s2) = mean_p min_q |p - q|^2 + mean_q min_p |p - q|^2``, as
    :func:`pipeline.geometry.chamfer` defines it. The pairs are found without gradients and
    their distances recomputed from the coordinates, so the value is differentiable in both
    clouds (each point pulled towards its matched point).

    Parameters
    ----------
    clouds : (B, N, 3) float
    targets : (Nt, 3) float shared by all, or (B, Nt, 3)

    Returns
    -------
    d_cd : (B,) float
    """
    forward, _ = nearest(clouds, targets)
    t = targets if targets.dim() == 3 else targets.expand(clouds.shape[0], -1, -1)
    backward, _ = nearest(t, clouds)
    return forward.mean(dim=1) + backward.mean(dim=1)
