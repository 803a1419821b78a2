"""DirectReg's training data: the simulator under uniformly random actions (issue 10).

Episode ``e`` of object ``o`` starts from the initial shape and cuts ``T`` planes drawn
uniformly within the object's action bounds, in the simulator with its deviation and
protective stop; its noise and its actions come from ``SeedSequence([seed, crc32(o), e])``
alone, so episode ``e`` is the same whatever the data set's size: the first 4.5K steps of the
91K data set are the 4.5K one, and the A part of A+B is the A data set.

Each step keeps the commanded action, the deviation, the stop flag and the next cloud
subsampled to the auto-encoder's N points. The subsample is a fixed set of N indices into the
simulator's D points (farthest-point sampling of the object's initial cloud,
:func:`subsample_index`): the GCM moves point i to point i, so the same indices follow the
surface through every cut. Clouds are kept as float16 offsets from the object's subsampled
initial cloud (most points never move: runs of zeros that compress well, and float16 keeps an
offset of up to 16 mm to 0.008 mm). :mod:`pipeline.directreg.storage` writes them to disk.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from pipeline.sim.resistance import ResistanceModel
from pipeline.sim.simulator import GrindingSimulator
from pipeline.types import Cloud, FloatArray, IntArray


def subsample_index(cloud: Cloud, n_points: int) -> IntArray:
    """Farthest-point sampling: ``n_points`` indices ``(N,)`` into ``cloud`` ``(D, 3)``.

    Starts at the highest point (the material the first cuts take), then adds the point
    farthest from those chosen; deterministic, evenly spread. ``n_points >= D`` gives all.
    """
    pts = np.asarray(cloud, dtype=np.float64)
    d = pts.shape[0]
    if n_points >= d:
        return np.arange(d, dtype=np.int64)
    chosen = np.empty(n_points, dtype=np.int64)
    chosen[0] = int(np.argmax(pts[:, 2]))
    dist = np.square(pts - pts[chosen[0]]).sum(axis=1)
    for i in range(1, n_points):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.square(pts - pts[chosen[i]]).sum(axis=1))
    return chosen


class _UnscoredSimulator(GrindingSimulator):
    """The simulator, bit for bit, without the shape error each step reports: its exact
    Chamfer (8 ms of a step's 8.4 ms at D = 2048) is not part of the training data."""

    def shape_error(self) -> float:
        return float("nan")


def episode_generators(seed: int, name: str, episode: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The simulator's and the actions' generators of episode ``episode`` of object ``name``."""
    sim_seq, action_seq = np.random.SeedSequence([seed, zlib.crc32(name.encode()), episode]).spawn(2)
    return np.random.default_rng(sim_seq), np.random.default_rng(action_seq)


@dataclass(frozen=True)
class TransitionData:
    """M transitions ``(s_t, a_t, s_{t+1})`` of one or more objects, N points per cloud.

    Row ``i`` is step ``t[i]`` of episode ``episode[i]`` of object ``objects[object_id[i]]``;
    its state ``s_t`` is the previous row's next cloud, or the object's initial cloud at
    ``t = 1`` (episodes are stored whole and in order, the last one possibly cut short).
    """

    objects: tuple[str, ...]
    """Object names, in the order of ``object_id``."""
    initial: npt.NDArray[np.float32]
    """``(n_objects, N, 3)`` each object's subsampled initial cloud, mm."""
    index: IntArray
    """``(n_objects, N)`` the subsample's indices into each object's D simulator points."""
    lower: npt.NDArray[np.float32]
    """``(n_objects, 3)`` each object's action bounds, lower."""
    upper: npt.NDArray[np.float32]
    """``(n_objects, 3)`` each object's action bounds, upper."""
    object_id: npt.NDArray[np.int8]
    """``(M,)``."""
    episode: npt.NDArray[np.int32]
    """``(M,)`` episode number within its object, from 0."""
    t: npt.NDArray[np.int16]
    """``(M,)`` step within the episode, 1..T."""
    actions: npt.NDArray[np.float32]
    """``(M, 3)`` commanded ``[roll, pitch, z]``."""
    offsets: npt.NDArray[np.float16]
    """``(M, N, 3)`` next cloud minus the object's subsampled initial cloud, mm."""
    dz: npt.NDArray[np.float32]
    """``(M,)`` the deviation the simulator made, mm."""
    stop: npt.NDArray[np.bool_]
    """``(M,)`` the protective stop tripped."""
    seed: int
    """The data set's seed (with the object's name and the episode, every episode's)."""
    episode_steps: int
    """T."""

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.initial.shape[1])

    def next_clouds(self, rows: torch.Tensor | npt.NDArray[np.int64]) -> torch.Tensor:
        """``(B, N, 3)`` float32 clouds ``s_{t+1}`` of the given rows, mm."""
        r = np.asarray(rows, dtype=np.int64)
        base = torch.from_numpy(self.initial[self.object_id[r]])
        return base + torch.from_numpy(self.offsets[r]).float()

    def clouds(self, rows: torch.Tensor | npt.NDArray[np.int64]) -> torch.Tensor:
        """``(B, N, 3)`` float32 clouds ``s_t`` of the given rows, mm."""
        r = np.asarray(rows, dtype=np.int64)
        first = torch.from_numpy(self.t[r] == 1)
        prev = self.next_clouds(np.maximum(r - 1, 0))
        base = torch.from_numpy(self.initial[self.object_id[r]])
        return torch.where(first[:, None, None], base, prev)

    def head(self, steps: int) -> TransitionData:
        """The first ``steps`` rows of each object (the smaller data set of the same seed)."""
        keep = np.concatenate([np.flatnonzero(self.object_id == o)[:steps] for o in range(len(self.objects))])
        return self.select(keep)

    def select(self, rows: npt.NDArray[np.int64]) -> TransitionData:
        """The given rows, which must keep whole-episode prefixes (as :meth:`head` does)."""
        from dataclasses import replace

        return replace(
            self, object_id=self.object_id[rows], episode=self.episode[rows], t=self.t[rows],
            actions=self.actions[rows], offsets=self.offsets[rows], dz=self.dz[rows], stop=self.stop[rows],
        )  # fmt: skip


def concatenate(parts: list[TransitionData]) -> TransitionData:
    """Data sets of different objects (same N, seed and T) as one."""
    if not parts:
        raise ValueError("no data sets to concatenate")
    first = parts[0]
    for p in parts[1:]:
        if (p.n_points, p.seed, p.episode_steps) != (first.n_points, first.seed, first.episode_steps):
            raise ValueError("data sets differ in N, seed or T")
    names: list[str] = []
    for p in parts:
        names += [n for n in p.objects if n not in names]
    remap = [np.array([names.index(n) for n in p.objects], dtype=np.int8) for p in parts]
    pick = {n: (i, p.objects.index(n)) for i, p in reversed(list(enumerate(parts))) for n in p.objects}

    def per_object(attr: str) -> npt.NDArray:
        return np.stack([getattr(parts[pick[n][0]], attr)[pick[n][1]] for n in names])

    return TransitionData(
        objects=tuple(names), initial=per_object("initial"), index=per_object("index"),
        lower=per_object("lower"), upper=per_object("upper"),
        object_id=np.concatenate([m[p.object_id] for m, p in zip(remap, parts, strict=True)]),
        episode=np.concatenate([p.episode for p in parts]), t=np.concatenate([p.t for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        offsets=np.concatenate([p.offsets for p in parts]),
        dz=np.concatenate([p.dz for p in parts]), stop=np.concatenate([p.stop for p in parts]),
        seed=first.seed, episode_steps=first.episode_steps,
    )  # fmt: skip


def generate(
    name: str,
    initial: Cloud,
    target: Cloud,
    lower: FloatArray,
    upper: FloatArray,
    model: ResistanceModel,
    steps: int,
    episode_steps: int,
    n_points: int,
    seed: int,
    on_step: Callable[[int], None] | None = None,
) -> TransitionData:
    """``steps`` simulator transitions of one object under uniform random actions.

    Parameters
    ----------
    name : the object's name (part of every episode's seed)
    initial, target : (D, 3), (Dt, 3) float, the object's clouds
    lower, upper : (3,) float, its action bounds
    model : the simulator's constants
    steps : M, transitions in all (the last episode is cut short when T does not divide M)
    episode_steps : T
    n_points : N, points kept per cloud
    seed : the data set's seed
    on_step : called with the number of steps done
    """
    if steps < 1 or episode_steps < 1:
        raise ValueError(f"steps and episode_steps must be positive, got {steps}, {episode_steps}")
    index = subsample_index(initial, n_points)
    start = np.asarray(initial, dtype=np.float64)[index]
    n = len(index)
    actions = np.empty((steps, 3), dtype=np.float32)
    offsets = np.empty((steps, n, 3), dtype=np.float16)
    dz = np.empty(steps, dtype=np.float32)
    stop = np.empty(steps, dtype=bool)
    episode = np.empty(steps, dtype=np.int32)
    t_col = np.empty(steps, dtype=np.int16)
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    sim = _UnscoredSimulator(initial, target, model, np.random.default_rng(0))
    row = 0
    e = 0
    while row < steps:
        sim_rng, action_rng = episode_generators(seed, name, e)
        sim.reset(sim_rng)
        for t in range(1, episode_steps + 1):
            if row == steps:
                break
            action = lo + (hi - lo) * action_rng.random(3)
            result = sim.step(action)
            actions[row] = action
            offsets[row] = result.cloud[index] - start
            dz[row], stop[row] = result.deviation_mm, result.protective_stop
            episode[row], t_col[row] = e, t
            row += 1
            if on_step is not None:
                on_step(row)
        e += 1
    return TransitionData(
        objects=(name,), initial=start[None].astype(np.float32), index=index[None],
        lower=lo[None].astype(np.float32), upper=hi[None].astype(np.float32),
        object_id=np.zeros(steps, dtype=np.int8), episode=episode, t=t_col, actions=actions,
        offsets=offsets, dz=dz, stop=stop, seed=int(seed), episode_steps=int(episode_steps),
    )  # fmt: skip
