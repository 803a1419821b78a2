"""CSAM rollouts of candidate action sequences and the MPC cost (paper, eqs. 5-6).

For K candidate sequences of H planes from the current state ``s_t``, step ``tau`` computes
the removal features of the commanded plane on the predicted cloud, asks the deviation model
for ``dz``, its variance and its stop probability ``P``, cuts the plane actually predicted
(``z + dz``) and scores the result with the cost of :mod:`pipeline.planning.cost` (the
paper's, or ours with protective stops priced by their expected cost). The rollout goes on from
the cut. ``overcut_tau`` says the predicted plane has a target point on its removed side. A
plane that removes nothing touches nothing: its deviation, variance and stop probability are 0.

A candidate's third component is z, the plane's offset (``surface=False``, the paper), or
(``surface=True``, ours) a fraction f in [0, 1] of the way down from the highest point of the
current or predicted shape along the plane's normal to a floor ``margin`` below the target's
highest point along it: ``z = top - f (top - floor)``, converted for each predicted state inside
the rollout. Every plane with f > 0 then touches material, and none is drawn where it could
only over-cut (a plane below the target's top along its normal over-cuts unless the deviation
holds it up, which ``margin`` allows for). :attr:`Rollout.commanded_z` holds the z's either way.

Two implementations share this contract. :class:`RolloutEvaluator` with ``backend="fast"``
runs compiled, incremental, exact kernels on the CPU (:mod:`pipeline.geometry.kernels`);
``backend="torch"`` is the straightforward batched brute force (every pair of points, every
candidate, :mod:`pipeline.planning.reference`), kept as the reference the fast path is checked
against and used on a GPU, where brute force is fast. ``backend="auto"`` picks torch on CUDA
when present, else fast.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry import kernels
from pipeline.geometry.planes import plane_frames
from pipeline.models.deviation import DeviationModel, predict_deviation
from pipeline.planning.cost import (
    STOP_COSTS,
    Penalties,
    Rollout,
    StepOutcomes,
    assemble,
    empty_outcomes,
    survival_costs,
)
from pipeline.types import ActionSequences, Cloud, FloatArray

__all__ = [
    "STOP_COSTS", "Penalties", "Rollout", "RolloutEvaluator", "StepOutcomes", "assemble", "empty_outcomes",
    "support", "survival_costs",
]  # fmt: skip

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


def _check_sequences(sequences: ActionSequences) -> FloatArray:
    seq = np.asarray(sequences, dtype=np.float64)
    if seq.ndim != 3 or seq.shape[2] != 3:
        raise ValueError(f"action sequences must be (K, H, 3), got {seq.shape}")
    return seq


def support(normals: FloatArray, points: Cloud) -> FloatArray:
    """``max_p n.p`` ``(K,)`` of K normals ``(K, 3)`` over a cloud (its hull vertices suffice)."""
    return np.asarray(normals @ np.asarray(points, dtype=np.float64).T).max(axis=1)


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


def _cuda_available() -> bool:
    """Whether torch sees a CUDA device, for ``backend="auto"``. A CPU build of torch (the one
    pinned here: ``torch/version.py`` says ``cuda = None``) cannot, so that is read from the file
    and torch is not imported (about 2 s on 2 cores); any other build is asked."""
    import importlib.util
    import re
    from pathlib import Path

    spec = importlib.util.find_spec("torch")
    if spec is None or not spec.submodule_search_locations:
        return False
    version = Path(next(iter(spec.submodule_search_locations))) / "version.py"
    try:
        if re.search(r"^cuda\b[^=]*=\s*None\s*$", version.read_text(encoding="utf-8"), re.MULTILINE):
            return False
    except OSError:
        pass
    import torch

    return bool(torch.cuda.is_available())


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
    stop_price : float
        Safety price of one protective stop, mm^2 (see the module docstring).
    stop_cost : {"survival", "expected"}
        How the expected stop cost weighs the horizon (:func:`assemble`).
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
        stop_price: float = 1.0,
        overcut_target: Cloud | None = None,
        stop_cost: str = "survival",
    ) -> None:
        if backend not in ("auto", "fast", "torch"):
            raise ValueError(f"backend must be auto, fast or torch, got {backend!r}")
        if stop_cost not in STOP_COSTS:
            raise ValueError(f"stop_cost must be expected or survival, got {stop_cost!r}")
        self.target = np.ascontiguousarray(target, dtype=np.float64)
        self.penalties = Penalties(float(overcut_penalty), float(stop_price), stop_cost)
        self.overcut_target = None if overcut_target is None else _hull_vertices(overcut_target)
        self.target_hull = _hull_vertices(self.target)
        if backend == "auto":
            cuda = (device or "").startswith("cuda") or (device is None and _cuda_available())
            backend = "torch" if cuda else "fast"
        self.backend = backend
        self._device = device
        self.spacing = _median_spacing(self.target)
        self.cell = GRID_CELL_FACTOR * self.spacing
        self._index: kernels.TargetIndex | None = None
        self._covered: tuple[FloatArray, FloatArray] | None = None
        self._workspace: kernels.RolloutBuffers | None = None

    @property
    def device(self) -> Any:
        """The torch device of the torch backend (default: CUDA when available, else CPU)."""
        import torch

        return torch.device(self._device or ("cuda" if torch.cuda.is_available() else "cpu"))

    def evaluate(
        self,
        state: Cloud,
        sequences: ActionSequences,
        deviation: DeviationModel,
        eta: float,
        *,
        surface: bool = False,
        margin: float = 0.0,
        stops: bool = True,
    ) -> Rollout:
        """Roll out and score ``sequences`` ``(K, H, 3)`` from ``state`` ``(D, 3)``.

        ``surface``: the third components are fractions of the way from the shape's highest
        point along each plane's normal down to ``margin`` (mm) below the target's (see the
        module docstring), not offsets. ``stops``: price protective stops (ours); False gives
        the paper's cost.
        """
        seq = _check_sequences(sequences)
        s = np.ascontiguousarray(state, dtype=np.float64)
        floors = self.floors(seq, margin) if surface else None
        if self.backend == "torch":
            from pipeline.planning.reference import rollout_reference

            out, start_error = rollout_reference(self.target, s, seq, deviation, self.device, floors)
        else:
            out, start_error = self._outcomes_fast(s, seq, deviation, floors)
        if self.overcut_target is not None:
            out = self._with_overcut_target(seq, out)
        return assemble(out, start_error, eta, self.penalties, stops)

    def floors(self, seq: FloatArray, margin: float) -> FloatArray:
        """``(K, H)`` the lowest z of each plane under surface sampling: ``margin`` below the
        target's highest point along the plane's normal."""
        normals = plane_frames(seq)[..., 2, :]
        return np.stack([support(normals[:, t], self.target_hull) for t in range(seq.shape[1])], 1) - margin

    def evaluate_reference(
        self, state: Cloud, sequences: ActionSequences, deviation: DeviationModel, eta: float, **kw: bool
    ) -> Rollout:
        """The torch brute force whatever the backend: the reference the fast path is tested on."""
        return self._evaluate_with("torch", state, sequences, deviation, eta, **kw)

    def evaluate_fast(
        self, state: Cloud, sequences: ActionSequences, deviation: DeviationModel, eta: float, **kw: bool
    ) -> Rollout:
        """The compiled CPU kernels whatever the backend."""
        return self._evaluate_with("fast", state, sequences, deviation, eta, **kw)

    def _evaluate_with(
        self, backend: str, state: Cloud, sequences: ActionSequences, deviation: DeviationModel,
        eta: float, **kw: bool,
    ) -> Rollout:  # fmt: skip
        chosen, self.backend = self.backend, backend
        try:
            return self.evaluate(state, sequences, deviation, eta, **kw)
        finally:
            self.backend = chosen

    def _with_overcut_target(self, seq: FloatArray, out: StepOutcomes) -> StepOutcomes:
        """The outcomes with their over-cut flags widened to :attr:`overcut_target` (the vertices
        of the cloud's convex hull: a plane's support over a cloud is its support over the hull)."""
        assert self.overcut_target is not None
        normals = plane_frames(seq)[..., 2, :]  # (K, H, 3)
        # One horizon step at a time: (K, Do) dot products, not (K, H, Do).
        top = np.stack([support(normals[:, tau], self.overcut_target) for tau in range(seq.shape[1])], 1)
        wider = out.overcut.astype(bool) | (top > out.commanded_z + out.deviation)
        return replace(out, overcut=wider.astype(np.float64))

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

    def _outcomes_fast(
        self, s: FloatArray, seq: FloatArray, deviation: DeviationModel, floors: FloatArray | None = None
    ) -> tuple[StepOutcomes, float]:
        """Compiled incremental kernels: the outcomes of ``seq`` ``(K, H, 3)`` from ``s`` and
        the state's own shape error; ``floors`` ``(K, H)``: surface sampling (:meth:`floors`)."""
        surface = floors is not None
        k_count, horizon = seq.shape[:2]
        tg = self._grid(s)
        st = kernels.build_state_index(
            s, tg, BLOCK_CELL_FACTOR * self.spacing, MOVED_CELL_FACTOR * self.spacing
        )
        start_error = st.to_sum / s.shape[0] + st.from_sum / tg.points.shape[0]
        buf = self._buffers(k_count, s.shape[0])
        frames = np.ascontiguousarray(plane_frames(seq))  # (K, H, 3, 3)
        scale = max(np.abs(s).max(), np.abs(tg.points).max())
        out = empty_outcomes(k_count, horizon)
        if k_count == 0 or horizon == 0:
            return out, start_error
        given = np.ascontiguousarray(seq[:, :, 2].T)  # (H, K): z, or fractions with surface
        if floors is not None:
            top = support(frames[:, 0, 2], _hull_vertices(s))
            out.commanded_z[:, 0] = top - given[0] * np.maximum(top - floors[:, 0], 0.0)
            # A resolved z lies between two supports (|n.p| <= sqrt(3) max |coordinate|).
            reach = 2.0 * scale + _finite_max_abs(floors)
        else:
            out.commanded_z[:] = seq[:, :, 2]
            reach = max(scale, _finite_max_abs(given))
        tol = max(tg.tol, kernels.tolerance(reach))
        workers = kernels.workers(k_count)
        first = np.ascontiguousarray(frames[:, 0])
        out.features[:, 0] = kernels.state_features(
            st, first, np.ascontiguousarray(out.commanded_z[:, 0]), tol, workers
        )
        for tau in range(horizon):
            actions = seq[:, tau].copy()  # a copy: the caller's sequences stay as given
            actions[:, 2] = out.commanded_z[:, tau]
            pred = predict_deviation(deviation, out.features[:, tau], actions)
            out.deviation[:, tau], out.variance[:, tau], out.stop[:, tau] = pred
            normals = np.ascontiguousarray(frames[:, tau, 2])
            offsets = actions[:, 2] + out.deviation[:, tau]
            last = tau + 1 == horizon
            next_frames = np.empty((0, 3, 3)) if last else np.ascontiguousarray(frames[:, tau + 1])
            next_given = np.empty(0) if last else given[tau + 1]
            next_floor = np.zeros(len(next_given)) if floors is None or last else floors[:, tau + 1].copy()
            step_tol = max(tol, kernels.tolerance(_finite_max_abs(offsets)))
            chamfer, overcut, f, next_z = kernels.rollout_step(
                tg, st, buf, normals, offsets, next_frames, next_given, step_tol, workers, surface, next_floor
            )
            out.chamfer[:, tau], out.overcut[:, tau] = chamfer, overcut
            if not last:
                out.features[:, tau + 1] = f
                out.commanded_z[:, tau + 1] = next_z
        return out, start_error
