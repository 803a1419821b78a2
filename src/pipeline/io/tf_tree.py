"""The frame tree of a recording (``/tf``, ``/tf_static``): pure, no ROS, no files.

A :class:`TfTree` holds the edges ``parent -> child`` that ``tf2_msgs/msg/TFMessage`` messages
carry. Each edge maps coordinates in the child frame into the parent frame, ``p_parent = R p_child
+ t`` (a ``geometry_msgs/msg/TransformStamped``: ``header.frame_id`` the parent,
``child_frame_id`` the child, ``transform`` the child's pose in the parent). An edge seen on
``/tf_static`` is **static** and holds at all times; one seen on ``/tf`` is **moving**: at a time
between two of its samples it is interpolated between them (linear in translation, slerp in
rotation, as tf2 does); within ``tolerance`` before its first or after its last sample it holds
that sample; farther out it is a :class:`TfGap` (the caller marks the message unusable). An edge
published on both topics is moving. :meth:`TfTree.lookup` chains edges along the (shortest) path
between two frames, in either direction (an edge walked from parent to child is inverted), and
answers for many stamps at once (a wrench stream).

Times are integer nanoseconds (the ``header.stamp`` of the tf samples and of the message being
transformed); translations are metres, quaternions ``(x, y, z, w)``.

Library: ``scipy.spatial.transform`` (``Rotation``, ``Slerp``), not ``pytransform3d``'s
``TemporalTransformManager``. The latter interpolates a moving transform by screw linear
interpolation (ScLERP), which couples translation to rotation, where RECORDING.md (and tf2)
interpolate the translation linearly and the rotation by slerp; it either clips or raises outside
the samples, with no tolerance, so the rule above would be ours either way; and it would add a
dependency (with matplotlib and lxml) for what is a breadth-first search over a handful of frames.
scipy is already a dependency, its ``Slerp`` is vectorised over query times, and its rotations
compose and invert exactly as needed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pipeline.types import BoolArray, FloatArray, IntArray

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class TfSample:
    """One ``geometry_msgs/msg/TransformStamped``: the child frame's pose in the parent frame."""

    parent: str
    child: str
    stamp_ns: int
    """``header.stamp``."""
    translation_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    """``(x, y, z, w)``, unit (normalised on reading)."""
    static: bool
    """Published on ``/tf_static``."""


@dataclass(frozen=True)
class Rigid:
    """Rigid motions ``p -> R p + t``, one per query stamp (``len(rotation)`` of them)."""

    rotation: Rotation
    """Of K rotations (a stacked ``Rotation``)."""
    translation_m: FloatArray
    """``(K, 3)`` float, metres."""

    @classmethod
    def identity(cls, k: int) -> Rigid:
        return cls(Rotation.identity(k), np.zeros((k, 3)))

    def __len__(self) -> int:
        return len(self.translation_m)

    def then(self, outer: Rigid) -> Rigid:
        """``outer`` after ``self``: ``p -> R_o (R_s p + t_s) + t_o``."""
        return Rigid(
            outer.rotation * self.rotation, outer.rotation.apply(self.translation_m) + outer.translation_m
        )

    def inverse(self) -> Rigid:
        inv = self.rotation.inv()
        return Rigid(inv, -inv.apply(self.translation_m))

    def apply(self, points: FloatArray, index: int = 0) -> FloatArray:
        """Points ``(N, 3)`` moved by the ``index``-th motion (units of ``translation_m``)."""
        return (
            self.rotation[index].apply(np.asarray(points, dtype=np.float64).reshape(-1, 3))
            + self.translation_m[index]
        )


@dataclass(frozen=True)
class TfGap:
    """A stamp farther than the tolerance outside a moving edge's samples."""

    parent: str
    child: str
    stamp_ns: int
    first_ns: int
    last_ns: int
    tolerance_ns: int

    def describe(self, frame: str, target: str) -> str:
        """One line: the message's frame, the stamp asked for, the moving edge and its span."""
        s = 1.0 / NS_PER_S
        return (
            f"in frame '{frame}' has no transform to '{target}' at stamp {self.stamp_ns * s:.3f} s "
            f"(the moving transform '{self.parent}' -> '{self.child}' is known from {self.first_ns * s:.3f} "
            f"to {self.last_ns * s:.3f} s only, tolerance {self.tolerance_ns * s:g} s)"
        )


class TfUnconnectedError(ValueError):
    """Two frames the tree does not connect; names the frame and every frame the tree knows."""

    def __init__(self, source: str, target: str, known: Sequence[str]) -> None:
        self.source, self.target, self.known = source, target, tuple(known)
        listed = ", ".join(f"'{f}'" for f in self.known) or "none"
        super().__init__(f"frame '{source}' is not connected to '{target}' (the tree's frames: {listed})")


@dataclass(frozen=True)
class TfLookup:
    """The transforms from one frame into another at K stamps."""

    motion: Rigid
    """Identity where ``gaps`` has a gap."""
    gaps: tuple[TfGap | None, ...]
    """Per stamp: None, or the first moving edge of the chain that does not reach the stamp."""


@dataclass(frozen=True)
class EdgeSamples:
    """Every sample of one ``parent -> child`` edge, as arrays (how a reader collects a bag's tf)."""

    static: BoolArray
    """``(n,)``: published on ``/tf_static``."""
    stamps_ns: IntArray
    """``(n,)`` ``header.stamp``."""
    poses: FloatArray
    """``(n, 7)``: translation (m), then the unit quaternion ``(x, y, z, w)``."""


class _Edge:
    """One ``parent -> child`` edge: a static pose, or moving samples sorted by stamp."""

    def __init__(self, parent: str, child: str, samples: EdgeSamples) -> None:
        self.parent, self.child = parent, child
        static = np.asarray(samples.static, dtype=bool)
        self.static = bool(static.all())
        chosen = np.flatnonzero(static)[-1:] if self.static else np.flatnonzero(~static)
        stamps = np.asarray(samples.stamps_ns, dtype=np.int64)[chosen]
        poses = np.asarray(samples.poses, dtype=np.float64).reshape(-1, 7)[chosen]
        # One sample per stamp (the last one given); sorted by stamp.
        _, last = np.unique(stamps[::-1], return_index=True)
        keep = len(stamps) - 1 - last
        self.stamps = stamps[keep]
        self.translations = poses[keep, :3]
        self.rotations = Rotation.from_quat(poses[keep, 3:])
        t0 = int(self.stamps[0])
        self._slerp = Slerp((self.stamps - t0) / NS_PER_S, self.rotations) if len(self.stamps) > 1 else None

    def _held(self, k: int) -> Rigid:
        """The edge's only (or static) pose, K times."""
        quats = np.repeat(self.rotations.as_quat().reshape(-1, 4)[-1:], k, axis=0)
        return Rigid(Rotation.from_quat(quats), np.repeat(self.translations[-1:], k, axis=0))

    def at(self, stamps_ns: IntArray, tolerance_ns: int) -> tuple[Rigid, list[TfGap | None]]:
        k = len(stamps_ns)
        if self.static:
            return self._held(k), [None] * k
        first, last = int(self.stamps[0]), int(self.stamps[-1])
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        outside = (stamps < first - tolerance_ns) | (stamps > last + tolerance_ns)
        gaps: list[TfGap | None] = [None] * k
        for i in np.flatnonzero(outside):
            gaps[i] = TfGap(self.parent, self.child, int(stamps[i]), first, last, tolerance_ns)
        clipped = np.clip(stamps, first, last)
        if self._slerp is None:
            return self._held(k), gaps
        rotation = self._slerp((clipped - first) / NS_PER_S)
        # Linear in translation between the samples around each stamp (integer ns differences).
        upper = np.clip(np.searchsorted(self.stamps, clipped, side="right"), 1, len(self.stamps) - 1)
        lower = upper - 1
        span = (self.stamps[upper] - self.stamps[lower]).astype(np.float64)
        alpha = ((clipped - self.stamps[lower]).astype(np.float64) / span)[:, None]
        translation = (1.0 - alpha) * self.translations[lower] + alpha * self.translations[upper]
        return Rigid(rotation, translation), gaps


class TfTree:
    """The edges of ``/tf`` and ``/tf_static``, looked up between any two frames they connect."""

    def __init__(self, samples: Iterable[TfSample] = ()) -> None:
        rows: dict[tuple[str, str], list[TfSample]] = {}
        for sample in samples:
            rows.setdefault((sample.parent, sample.child), []).append(sample)
        edges = {
            key: EdgeSamples(
                np.array([r.static for r in group], dtype=bool),
                np.array([r.stamp_ns for r in group], dtype=np.int64),
                np.array([(*r.translation_m, *r.quaternion) for r in group], dtype=np.float64),
            )
            for key, group in rows.items()
        }
        self._set_edges(edges)

    @classmethod
    def from_edges(cls, edges: Mapping[tuple[str, str], EdgeSamples]) -> TfTree:
        """A tree of ``(parent, child) -> samples``."""
        tree = cls()
        tree._set_edges(edges)
        return tree

    def _set_edges(self, edges: Mapping[tuple[str, str], EdgeSamples]) -> None:
        self.edges = {key: _Edge(*key, group) for key, group in edges.items() if len(group.stamps_ns)}
        self._neighbours: dict[str, list[tuple[_Edge, bool]]] = {}
        for edge in self.edges.values():
            self._neighbours.setdefault(edge.child, []).append((edge, True))  # child -> parent: as is
            self._neighbours.setdefault(edge.parent, []).append((edge, False))  # parent -> child: inverted

    @property
    def frames(self) -> tuple[str, ...]:
        """Every frame an edge names, sorted."""
        return tuple(sorted(self._neighbours))

    def __bool__(self) -> bool:
        return bool(self.edges)

    def path(self, source: str, target: str) -> list[tuple[_Edge, bool]] | None:
        """The edges from ``source`` to ``target`` (each with whether it is walked child to parent),
        or None where the tree does not connect them. ``[]`` for a frame to itself."""
        if source == target:
            return []
        came: dict[str, tuple[str, _Edge, bool]] = {}
        queue = deque([source])
        seen = {source}
        while queue:
            frame = queue.popleft()
            for edge, up in self._neighbours.get(frame, []):
                nxt = edge.parent if up else edge.child
                if nxt in seen:
                    continue
                seen.add(nxt)
                came[nxt] = (frame, edge, up)
                if nxt == target:
                    chain = []
                    while nxt != source:
                        prev, e, u = came[nxt]
                        chain.append((e, u))
                        nxt = prev
                    return chain[::-1]
                queue.append(nxt)
        return None

    def connects(self, source: str, target: str) -> bool:
        return self.path(source, target) is not None

    def lookup(
        self, target: str, source: str, stamps_ns: Sequence[int] | IntArray, tolerance_ns: int
    ) -> TfLookup:
        """The motions that carry coordinates in ``source`` into ``target`` at each stamp.

        Raises
        ------
        TfUnconnectedError
            Where the tree does not connect the two frames.
        """
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        chain = self.path(source, target)
        if chain is None:
            raise TfUnconnectedError(source, target, self.frames)
        motion = Rigid.identity(len(stamps))
        gaps: list[TfGap | None] = [None] * len(stamps)
        for edge, up in chain:
            step, edge_gaps = edge.at(stamps, tolerance_ns)
            motion = motion.then(step if up else step.inverse())
            gaps = [g if g is not None else e for g, e in zip(gaps, edge_gaps, strict=True)]
        bad = np.array([g is not None for g in gaps], dtype=bool)
        if bad.any():
            translation = motion.translation_m.copy()
            translation[bad] = 0.0
            quats = motion.rotation.as_quat().reshape(-1, 4)
            quats[bad] = (0.0, 0.0, 0.0, 1.0)
            motion = Rigid(Rotation.from_quat(quats), translation)
        return TfLookup(motion, tuple(gaps))
