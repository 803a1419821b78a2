"""Training DirectReg: the auto-encoder on the clouds, then the latent transition.

Phase 1 fits the point-cloud auto-encoder to every cloud of the training rows (the next
clouds and each object's initial cloud) with the Chamfer discrepancy as the loss. Phase 2
freezes it, encodes every ``s_t`` and ``s_{t+1}`` once, and fits ``z' = z + f(z, a)`` to the
encoded pairs by mean squared error in the latent space: cheap (no decoding, no Chamfer per
step), and the usual way of learning dynamics on a fixed representation. The last episodes of
each object (``val_fraction``) are held out; each epoch reports the training loss and, on
them, the auto-encoder's Chamfer or the one-step prediction's Chamfer of the decoded next
cloud against the true one (mm^2), beside the Chamfer of "nothing changes" (``s_t`` itself).

Deterministic with a seed on a CPU: weights come from :func:`~pipeline.directreg.autoencoder.init_linear`
with a seeded ``torch.Generator``, batches from ``torch.randperm`` on the same generator, no
DataLoader workers, and ``torch.use_deterministic_algorithms`` while training. On a GPU the
batches go to it (bit-for-bit repeatability is then not promised).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pipeline.directreg.autoencoder import PointCloudAE, chamfer_torch, init_linear
from pipeline.directreg.dataset import TransitionData
from pipeline.directreg.transition import DirectRegNet, LatentTransition

EpochHook = Callable[[dict[str, Any]], None]
"""Called after every epoch with its row of :attr:`TrainResult.history`."""
BatchHook = Callable[[str, int, int], None]
"""``(phase, batches done, batches in the phase)``: drives a progress bar."""

VAL_ROWS = 1024
"""Held-out rows an epoch's validation scores (fewer if fewer are held out): enough for a
mean Chamfer to two digits, a few seconds at most on a CPU."""


@dataclass(frozen=True)
class Architecture:
    """The networks' sizes."""

    latent: int = 64
    """Size of the latent vector."""
    encoder_widths: tuple[int, ...] = (64, 128, 256)
    """PointNet's shared per-point MLP."""
    decoder_widths: tuple[int, ...] = (256, 512)
    """The decoder's hidden layers (its output is 3 N)."""
    transition_widths: tuple[int, ...] = (256, 256)
    """The latent transition's hidden layers."""


@dataclass(frozen=True)
class Schedule:
    """How long and how fast to train."""

    ae_epochs: int = 3
    transition_epochs: int = 20
    batch_size: int = 128
    learning_rate: float = 1e-3
    val_fraction: float = 0.05
    seed: int = 0


@dataclass
class TrainResult:
    net: DirectRegNet
    history: list[dict[str, Any]] = field(default_factory=list)
    """One row per epoch: ``phase`` (``ae`` or ``transition``), ``epoch`` (from 1),
    ``train_loss`` and the validation numbers of that phase."""
    train_rows: int = 0
    val_rows: int = 0


def build_net(n_points: int, arch: Architecture, generator: torch.Generator) -> DirectRegNet:
    """An untrained DirectReg network with weights drawn from ``generator``."""
    ae = PointCloudAE(n_points, arch.latent, arch.encoder_widths, arch.decoder_widths)
    net = DirectRegNet(ae, LatentTransition(arch.latent, arch.transition_widths))
    init_linear(net, generator)
    return net


def split_rows(data: TransitionData, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Training and held-out row indices: the last ``val_fraction`` of each object's episodes
    (at least one when there are two or more) are held out."""
    train, val = [], []
    for o in range(len(data.objects)):
        rows = np.flatnonzero(data.object_id == o)
        episodes = np.unique(data.episode[rows])
        n_val = min(len(episodes) - 1, math.ceil(val_fraction * len(episodes))) if val_fraction > 0 else 0
        held = (
            np.isin(data.episode[rows], episodes[len(episodes) - n_val :])
            if n_val > 0
            else np.zeros(len(rows), bool)
        )
        train.append(rows[~held])
        val.append(rows[held])
    return np.concatenate(train), np.concatenate(val)


@contextlib.contextmanager
def deterministic() -> Iterator[None]:
    """``torch.use_deterministic_algorithms(True)`` for the block, then as it was."""
    before = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before)


def _batches(n: int, size: int, generator: torch.Generator) -> list[torch.Tensor]:
    return list(torch.randperm(n, generator=generator).split(size))


def train_autoencoder(
    net: DirectRegNet,
    data: TransitionData,
    train_rows: np.ndarray,
    val_rows: np.ndarray,
    schedule: Schedule,
    generator: torch.Generator,
    device: torch.device,
    on_epoch: EpochHook | None = None,
    on_batch: BatchHook | None = None,
) -> list[dict[str, Any]]:
    """Phase 1: fit ``net.ae`` to the training rows' next clouds and the initial clouds."""
    ae = net.ae
    initial = torch.from_numpy(data.initial)
    ae.fit_normalisation(torch.cat([initial, data.next_clouds(train_rows[:4096])]))
    ae.set_template(initial[0])
    ae.to(device)
    n = len(train_rows) + len(data.objects)
    val_clouds = data.next_clouds(val_rows[:VAL_ROWS]).to(device) if len(val_rows) else None
    opt = torch.optim.Adam(ae.parameters(), lr=schedule.learning_rate)
    rows_t = torch.from_numpy(train_rows)
    history = []
    for epoch in range(1, schedule.ae_epochs + 1):
        ae.train()
        total, count = 0.0, 0
        batches = _batches(n, schedule.batch_size, generator)
        for b, sel in enumerate(batches):
            is_initial = sel >= len(train_rows)
            clouds = data.next_clouds(rows_t[sel.clamp_max(len(train_rows) - 1)])
            if bool(is_initial.any()):
                clouds[is_initial] = initial[sel[is_initial] - len(train_rows)]
            clouds = clouds.to(device)
            loss = chamfer_torch(ae(clouds), clouds).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(sel)
            count += len(sel)
            if on_batch is not None:
                on_batch("ae", b + 1, len(batches))
        row: dict[str, Any] = {"phase": "ae", "epoch": epoch, "train_loss": total / max(count, 1)}
        if val_clouds is not None:
            ae.eval()
            with torch.no_grad():
                row["val_chamfer_mm2"] = float(chamfer_torch(ae(val_clouds), val_clouds).mean())
        history.append(row)
        if on_epoch is not None:
            on_epoch(row)
    return history


@torch.no_grad()
def encode_all(
    net: DirectRegNet, data: TransitionData, rows: np.ndarray, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Latents ``(B, L)`` of ``s_t`` and ``s_{t+1}`` of the given rows (whole-episode prefixes
    in order, as :func:`split_rows` gives them), each cloud encoded once."""
    net.eval()
    nxt = (
        torch.cat(
            [
                net.encode(data.next_clouds(chunk).to(device)).cpu()
                for chunk in torch.from_numpy(rows).split(512)
            ]
        )
        if len(rows)
        else torch.empty(0, net.ae.latent)
    )
    start = net.encode(torch.from_numpy(data.initial).to(device)).cpu()
    first = torch.from_numpy(data.t[rows] == 1)
    prev = torch.cat([nxt[:1], nxt[:-1]]) if len(rows) else nxt
    cur = torch.where(first[:, None], start[torch.from_numpy(data.object_id[rows].astype(np.int64))], prev)
    return cur, nxt


def train_transition(
    net: DirectRegNet,
    data: TransitionData,
    train_rows: np.ndarray,
    val_rows: np.ndarray,
    schedule: Schedule,
    generator: torch.Generator,
    device: torch.device,
    on_epoch: EpochHook | None = None,
    on_batch: BatchHook | None = None,
) -> list[dict[str, Any]]:
    """Phase 2: fit ``net.transition`` on the frozen encoder's latents (MSE)."""
    net.to(device)
    lower = torch.from_numpy(data.lower.min(axis=0)).float()
    upper = torch.from_numpy(data.upper.max(axis=0)).float()
    net.transition.set_bounds(lower.to(device), upper.to(device))
    z, z_next = encode_all(net, data, train_rows, device)
    actions = torch.from_numpy(data.actions[train_rows]).float()
    val = val_rows[:VAL_ROWS]
    if len(val):
        vz, vz_next = encode_all(net, data, val_rows, device)
        vz, vz_next = vz[: len(val)].to(device), vz_next[: len(val)].to(device)
        v_actions = torch.from_numpy(data.actions[val]).float().to(device)
        v_now, v_next = data.clouds(val).to(device), data.next_clouds(val).to(device)
        with torch.no_grad():
            unchanged = float(chamfer_torch(v_now, v_next).mean())
    for p in net.ae.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam(net.transition.parameters(), lr=schedule.learning_rate)
    history = []
    for epoch in range(1, schedule.transition_epochs + 1):
        net.transition.train()
        total, count = 0.0, 0
        batches = _batches(len(train_rows), schedule.batch_size, generator)
        for b, sel in enumerate(batches):
            pred = net.step(z[sel].to(device), actions[sel].to(device))
            loss = (pred - z_next[sel].to(device)).square().sum(dim=1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(sel)
            count += len(sel)
            if on_batch is not None:
                on_batch("transition", b + 1, len(batches))
        row: dict[str, Any] = {"phase": "transition", "epoch": epoch, "train_loss": total / max(count, 1)}
        if len(val):
            net.eval()
            with torch.no_grad():
                pred = net.step(vz, v_actions)
                row["val_latent_mse"] = float((pred - vz_next).square().sum(dim=1).mean())
                row["val_chamfer_mm2"] = float(chamfer_torch(net.decode(pred), v_next).mean())
                row["val_unchanged_chamfer_mm2"] = unchanged
        history.append(row)
        if on_epoch is not None:
            on_epoch(row)
    for p in net.ae.parameters():
        p.requires_grad_(True)
    return history


def train_directreg(
    data: TransitionData,
    arch: Architecture,
    schedule: Schedule,
    device: torch.device | None = None,
    on_epoch: EpochHook | None = None,
    on_batch: BatchHook | None = None,
) -> TrainResult:
    """Both phases on ``data``; the same data, settings and seed give the same weights on a CPU."""
    dev = device or torch.device("cpu")
    generator = torch.Generator().manual_seed(schedule.seed)
    train_rows, val_rows = split_rows(data, schedule.val_fraction)
    if len(train_rows) == 0:
        raise ValueError("no training rows left after holding out the validation episodes")
    with deterministic():
        net = build_net(data.n_points, arch, generator)
        history = train_autoencoder(
            net, data, train_rows, val_rows, schedule, generator, dev, on_epoch, on_batch
        )
        history += train_transition(
            net, data, train_rows, val_rows, schedule, generator, dev, on_epoch, on_batch
        )
    net.to("cpu").eval()
    return TrainResult(net, history, len(train_rows), len(val_rows))
