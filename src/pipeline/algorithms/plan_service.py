"""The next cut of a scan as ``grind plan`` and ``grind serve`` both answer it: one planner.

A :class:`ScanPlanner` holds what every plan of an object with a CSDM needs, built once: the
cell's setup (params ``recording``, ``cell_planning``, ``scanner``, ``mpc``, the meshes and the
prepared clouds), the CSDM, the registration's reference surface and the MPC with its targets.
``grind plan`` builds one, plans one scan and exits; ``grind serve`` builds one, plans a
warm-up scan (the compiled kernels load or compile once) and then plans every request with it.

**The same scan gives the same answer from either.** :meth:`ScanPlanner.plan` draws from a
fresh ``numpy.random.default_rng(seed)`` each time (``seed`` is ``grind plan --seed``, 0 by
default, and the ``seed`` of a request, the server's ``--seed`` by default, also 0), and it
resets the optimizer first (an optimizer that keeps a mean or elites between plans would carry
one request's plan into the next). The rest keeps no state that changes a result: the
evaluator's target index and buffers are caches of exact computations.

This module imports only light modules at its top (``grind plan --help`` and ``grind serve
--help`` import it); the registration, the MPC, the GP and the readers load when a planner is
built or a scan read.
"""

from __future__ import annotations

import contextlib
import sys
import tempfile
import threading
import types
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.algorithms.cell_setup import CellSetup
from pipeline.errors import InputError
from pipeline.perception.recording_config import RecordingConfig
from pipeline.types import FloatArray

if TYPE_CHECKING:
    from pipeline.algorithms.next_cut import NextCut, Observation
    from pipeline.models.csdm import CSDM
    from pipeline.perception.registration import ReferenceSurface
    from pipeline.planning.cell_planner import CellTargets
    from pipeline.planning.mpc import MPC

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".pts")
"""A scan path with one of these suffixes is a cloud file; any other path is a bag."""

CLOUD_FORMATS = ("ply", "pcd")
"""Formats of a scan sent as bytes (:func:`read_scan_bytes`)."""

MIN_EXTENT_MM = 2.0
"""A scan narrower than this in every direction is not a workpiece in mm (a scan saved in
metres is 1000 times smaller)."""

WARM_UP_SEED = 0
"""Seed of the scanner's noise in the warm-up scan."""


class NotACloud(InputError):
    """Bytes sent as a scan that are no PLY or PCD cloud at all."""


# -- the model -------------------------------------------------------------------------------


@contextlib.contextmanager
def _skops_without_torch() -> Iterator[None]:
    """Import ``skops.io`` without importing torch (about 2 s on 2 cores).

    skops builds its list of default trusted types from scikit-learn's ``all_estimators()``,
    which walks every package of scikit-learn with ``pkgutil.walk_packages``; walking imports
    each package, ``sklearn.externals.array_api_compat.torch`` included, and that one imports
    torch when it is installed. The CSDM's GP needs none of it. While skops is imported that
    package is an empty placeholder; it is removed afterwards, so a later import of it (scikit-
    learn's array API support on torch arrays) loads the real one.
    """
    name = "sklearn.externals.array_api_compat.torch"
    if "skops.io" in sys.modules or "torch" in sys.modules or name in sys.modules:
        yield
        return
    placeholder = sys.modules[name] = types.ModuleType(name)
    try:
        yield
    finally:
        del sys.modules[name]
        parent = sys.modules.get(name.rpartition(".")[0])
        if parent is not None and getattr(parent, "torch", None) is placeholder:
            delattr(parent, "torch")


def load_model(uri: str) -> CSDM:
    """A CSDM from ``models:/NAME@ALIAS`` or a model folder; a missing or corrupt one is one line."""
    with _skops_without_torch():
        import skops.io  # noqa: F401  (imported here, without torch; the readers below use it)
    if not uri.startswith("models:/"):
        from pipeline.io.csdm_files import read_csdm_folder

        if not (Path(uri) / "MLmodel").is_file():
            raise InputError(
                "no MLflow model here (expected a folder with an MLmodel file, or models:/NAME@ALIAS)", uri
            )
        return read_csdm_folder(uri)
    from pipeline.tracking import load_csdm

    try:
        return load_csdm(uri)
    except Exception as exc:  # MLflow and skops raise many types for a bad model
        raise InputError(
            f"the CSDM could not be loaded ({type(exc).__name__}: {str(exc)[:160]})", uri
        ) from None


# -- scans -----------------------------------------------------------------------------------


def check_scan_points(points: FloatArray, cfg: RecordingConfig, source: str | Path | None) -> FloatArray:
    """A scan read from a cloud file, checked: ``recording.min_scan_points`` points at least and
    an extent of a workpiece in mm (:data:`MIN_EXTENT_MM`); ``source`` names it in the error."""
    if len(points) < cfg.min_scan_points:
        raise InputError(
            f"the scan has only {len(points)} points (recording.min_scan_points: {cfg.min_scan_points})",
            source,
        )
    extent = float(np.ptp(points, axis=0).max())
    if extent < MIN_EXTENT_MM:
        raise InputError(
            f"the scan spans only {extent:.3g} mm: scans are read in mm (saved in metres?)", source
        )
    return points


def read_scan(path: Path, cfg: RecordingConfig) -> tuple[FloatArray, FloatArray]:
    """The scan's points ``(N, 3)`` mm and the planes commanded before it ``(M, 3)``.

    ``path``: a cloud file (:data:`CLOUD_SUFFIXES`; no commands before it) or a bag, whose last
    decodable scan it takes with the commands logged before that scan.
    """
    if path.suffix.lower() in CLOUD_SUFFIXES:
        from pipeline.io.clouds import read_cloud

        return check_scan_points(read_cloud(path), cfg, path), np.zeros((0, 3))
    session = cfg.read_session([path])  # RECORDING.md v2: the scan in workpiece through the bag's tf
    good = [s for s in session.scans if s.points_mm is not None and not s.problem]
    if not good:
        raise InputError("no decodable scan in the bag", path)
    last = good[-1]
    if last.frame_id != cfg.frame_id:
        raise InputError(f"the last scan is in frame '{last.frame_id}', expected '{cfg.frame_id}'", path)
    assert last.points_mm is not None
    if len(last.points_mm) < cfg.min_scan_points:
        raise InputError(f"the last scan has only {len(last.points_mm)} valid points", path)
    done = [c.action for c in session.commands if c.stamp_ns < last.stamp_ns and not c.problem]
    return last.points_mm, np.asarray(done, dtype=np.float64).reshape(-1, 3)


def sniff_cloud_format(data: bytes) -> str | None:
    """``"ply"`` or ``"pcd"`` from a file's first bytes (a PLY starts with ``ply``, a PCD header
    with ``#`` comments or its ``VERSION``/``FIELDS`` line), else None."""
    head = data[:512].lstrip()
    if head[:3] == b"ply" and head[3:4] in (b"\n", b"\r"):
        return "ply"
    lines = [line.strip() for line in head.splitlines() if line.strip()]
    first = next((line for line in lines if not line.startswith(b"#")), b"")
    if first.startswith((b"VERSION", b"FIELDS")) or head.startswith(b"# .PCD"):
        return "pcd"
    return None


def read_scan_bytes(data: bytes, fmt: str | None, cfg: RecordingConfig) -> FloatArray:
    """A scan sent as the bytes of a PLY or PCD file (``fmt``, or sniffed from the bytes when
    None), read and checked exactly as :func:`read_scan` reads the same file from disk."""
    from pipeline.io.clouds import read_cloud

    fmt = fmt.lower() if fmt else sniff_cloud_format(data)
    if fmt not in CLOUD_FORMATS:
        raise NotACloud(
            "the body is not a PLY or PCD cloud (send the file's bytes, with ?format=ply|pcd, "
            'or JSON {"bag": "path"})'
        )
    with tempfile.TemporaryDirectory(prefix="grind-scan-") as folder:
        path = Path(folder) / f"scan.{fmt}"
        path.write_bytes(data)
        try:
            points = read_cloud(path)
        except InputError as exc:
            message = str(exc).replace(f"{path}: ", "")
            unreadable = "no points could be read" in message
            raise (NotACloud if unreadable else InputError)(f"the {fmt.upper()} scan: {message}") from None
    return check_scan_points(points, cfg, None)


# -- the planner -----------------------------------------------------------------------------


@dataclass(frozen=True)
class ScanPlan:
    """One scan planned: the next cut, the registered scan it was planned from."""

    cut: NextCut
    seen: Observation

    def answer(self) -> dict[str, object]:
        """What ``grind plan --json`` prints, less ``seconds``."""
        answer = self.cut.as_json()
        answer["registration_rmse_mm"] = float(self.seen.registration.rmse_mm)
        return answer


@dataclass
class ScanPlanner:
    """Everything a plan of one object with one CSDM needs, built once (:meth:`load`).

    Plans one at a time (a lock): the evaluator's buffers are not meant for concurrent calls.
    """

    setup: CellSetup
    deviation: CSDM
    reference: ReferenceSurface
    mpc: MPC
    targets: CellTargets
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @classmethod
    def load(cls, params: Path, clouds_dir: Path, object_name: str, model: str) -> ScanPlanner:
        """The planner of ``object_name`` (params file, ``grind prepare``'s folder) with the CSDM
        at ``model`` (``models:/NAME@ALIAS`` or a folder)."""
        from pipeline.perception.registration import ReferenceSurface

        setup = CellSetup.load(params, clouds_dir, object_name)
        deviation = load_model(model)
        mpc, targets = setup.planner()
        return cls(setup, deviation, ReferenceSurface(setup.meshes.initial), mpc, targets)

    def plan(
        self, points: FloatArray, commanded: FloatArray, seed: int = 0, source: Path | None = None
    ) -> ScanPlan:
        """Register the scan ``points`` ``(N, 3)`` (``commanded``: the ``(M, 3)`` planes cut
        before it) and plan its next cut with ``default_rng(seed)``; ``source`` names the scan in
        the error of a scan that cannot be registered."""
        from pipeline.algorithms.next_cut import observe, plan_next_cut

        rec, meshes = self.setup.recording, self.setup.meshes
        with self._lock:
            try:
                seen = observe(points, self.reference, commanded, rec.state_points)
            except ValueError as exc:
                raise InputError(
                    f"the scan could not be registered onto {meshes.initial_path.name} ({exc})", source
                ) from None
            self.mpc.reset()
            cut = plan_next_cut(
                seen.state, self.mpc, self.deviation, self.targets.full,
                self.setup.planning.finish_improvement_mm2, np.random.default_rng(seed),
            )  # fmt: skip
        return ScanPlan(cut, seen)

    def warm_up(self) -> ScanPlan:
        """Plan a scan of the initial mesh by the configured scanner (noise and pose error
        seeded): the compiled kernels load or compile now, not in the first request."""
        from pipeline.sim.scanner import scan_mesh

        scan = scan_mesh(self.setup.meshes.initial, self.setup.scanner, np.random.default_rng(WARM_UP_SEED))
        return self.plan(scan.points, np.zeros((0, 3)))
