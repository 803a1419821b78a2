"""Independent runs fanned out: local worker processes by default, a Dask cluster when named.

Every stage with independent work (method x run in ``evaluate``, ``generalize``, ``baselines``,
``planners`` and ``robot-evaluate``, the first-plane plannings) hands it to :func:`run_all` as a
list of :class:`Task`: a module-level function and its arguments. The runs go to a
``concurrent.futures`` executor, the standard library's ``ProcessPoolExecutor`` (spawned
processes) or a Dask cluster's (``distributed.Client.get_executor``), never a scheduler of our own;
with one worker they run in this process, one after another.

The numbers do not depend on who runs them: a task carries everything it needs (its seeds are
derived from the stage seed and its index by the caller, never from the order of completion),
and :func:`run_all` returns the results in task order. A worker sets its threads (numba, torch,
BLAS) to ``compute.threads_per_worker`` before the first task, so that workers x threads never
exceeds the cores; the numba kernels compile once, into their on-disk cache, under a file lock
(:func:`warm_kernels`), so that a second worker reads them instead of writing the cache beside the
first. Only the caller writes MLflow: a task returns its results and the stage records them.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.allocator import keep_freed_memory
from pipeline.console import one_line, progress
from pipeline.errors import InputError

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
"""The environment variable that names a Dask scheduler when ``compute.scheduler`` is empty."""

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Set in a worker before numpy or torch first loads there (numba's threads are set at run time:
its config reloads from the environment and refuses a new pool size once its threads run)."""


@dataclass(frozen=True)
class ComputeConfig:
    """params.yaml section ``compute``: who runs a stage's independent runs.

    Not a DVC param of any stage: the outputs are the same whoever runs them, so changing it
    reruns nothing.
    """

    workers: Any = "auto"
    """Local worker processes: a count, or ``auto`` for the cores this process may use. 1 runs
    everything in the stage's own process."""
    scheduler: str = ""
    """A Dask scheduler's address (``tcp://host:8786``): run on its cluster instead. Empty: the
    ``DASK_SCHEDULER_ADDRESS`` environment variable if set, else local processes."""
    threads_per_worker: Any = "auto"
    """numba, torch and BLAS threads in each worker: a count, or ``auto`` (cores / workers
    locally, 1 on a cluster, whose workers the lab sizes with ``dask worker --nthreads``)."""

    def validate(self) -> None:
        for name in ("workers", "threads_per_worker"):
            value = getattr(self, name)
            if value != "auto" and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"compute.{name} must be a positive integer or auto, got {value!r}")
        if self.scheduler and "://" not in self.scheduler:
            raise ValueError(
                f"compute.scheduler must be an address like tcp://host:8786, got {self.scheduler!r}"
            )

    def address(self) -> str:
        """The Dask scheduler to use, or ``""`` for local processes."""
        return self.scheduler or os.environ.get(SCHEDULER_ENV, "")

    def plan(self) -> tuple[int, int]:
        """``(workers, threads per worker)`` for local processes."""
        cores = available_cores()
        workers = cores if self.workers == "auto" else int(self.workers)
        threads = (
            max(1, cores // workers) if self.threads_per_worker == "auto" else int(self.threads_per_worker)
        )
        return workers, threads


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS and Windows
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Task:
    """One independent run: ``fn(*args)``, ``fn`` a module-level function (it is pickled by
    reference), ``name`` what a progress bar or an error calls it (``Proposed run 3``)."""

    name: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = field(default_factory=tuple)


class RunFailed(InputError):
    """A run raised or its worker died: one line naming the run, the stage exits non-zero."""


_WORKER: dict[str, Any] = {}
"""This process's worker state: its thread count, whether its kernels are warm, its start queue."""


def _init_worker(threads: int, started: Any, parent: int) -> None:
    """A local worker's first act: its thread count, before any numeric library loads, and a
    watch on the stage's process: a worker whose stage died (Ctrl-C, a kill) ends at once
    rather than finishing a run nobody will read."""
    import threading

    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    keep_freed_memory()
    _WORKER["started"] = started
    threading.Thread(target=_exit_with, args=(parent,), daemon=True).start()


def _exit_with(parent: int) -> None:
    """End this process once ``parent`` is gone (polled every second)."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def set_threads(threads: int) -> None:
    """Limit numba and the numeric libraries loaded here (BLAS, OpenMP, torch) to ``threads``."""
    import sys

    import numba
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    if "torch" in sys.modules:
        import torch

        torch.set_num_threads(threads)


def cache_lock_path() -> Path:
    """The lock every process takes to fill numba's on-disk cache (beside a ``NUMBA_CACHE_DIR``,
    else in the temporary folder: the processes of one machine share it)."""
    folder = os.environ.get("NUMBA_CACHE_DIR") or tempfile.gettempdir()
    return Path(folder) / "grind-numba-cache.lock"


def warm_once(warm: Callable[[], None] | None) -> None:
    """Run ``warm`` (it calls the compiled kernels once, so they compile or load from disk) the
    first time in this process, holding :func:`cache_lock_path`: no two processes write the cache
    at once, and a process that comes second finds the kernels there and compiles nothing."""
    if warm is None or _WORKER.get("warm"):
        return
    from filelock import FileLock

    path = cache_lock_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path)):
        warm()
    _WORKER["warm"] = True


def _call(i: int, fn: Callable[..., Any], args: tuple[Any, ...], threads: int, warm: Any) -> Any:
    """Run task ``i`` in a worker: threads set, kernels warm, then ``fn(*args)``."""
    keep_freed_memory()  # a Dask worker's process too
    started = _WORKER.get("started")
    if started is not None:
        started.put(i)
    if _WORKER.get("threads") != threads:
        set_threads(threads)
        _WORKER["threads"] = threads
    warm_once(warm)
    return fn(*args)


@dataclass
class _Pool:
    """An executor (None: run here), its threads per task, what it is, and (local processes) the
    queue on which workers announce the task they start."""

    executor: Executor | None
    threads: int
    description: str
    started: Any = None

    def in_flight(self, done: set[int]) -> list[int]:
        """The tasks started and not finished (those a dead worker may have been running)."""
        if self.started is None:
            return []
        seen = []
        while not self.started.empty():
            seen.append(self.started.get())
        return sorted(set(seen) - done)


@contextlib.contextmanager
def _pool(cfg: ComputeConfig, runs: int) -> Iterator[_Pool]:
    address = cfg.address()
    if address:
        from distributed import Client

        threads = 1 if cfg.threads_per_worker == "auto" else int(cfg.threads_per_worker)
        try:
            client = Client(address, set_as_default=False, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {address} ({one_line(str(exc))})") from None
        try:
            workers = len(client.scheduler_info().get("workers", {}))
            yield _Pool(
                client.get_executor(pure=False),
                threads,
                f"on the Dask cluster at {address} ({workers} workers)",
            )
        finally:
            client.close()
        return
    workers, threads = cfg.plan()
    workers = min(workers, max(1, runs))
    if workers == 1:
        yield _Pool(None, threads, "in this process")
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    context = multiprocessing.get_context("spawn")
    started = context.SimpleQueue()
    executor = ProcessPoolExecutor(workers, context, _init_worker, (threads, started, os.getpid()))
    try:
        yield _Pool(
            executor,
            threads,
            f"on {workers} worker processes of {threads} thread{'s' * (threads > 1)}",
            started,
        )
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def _failure(names: list[str], exc: BaseException) -> RunFailed:
    if isinstance(exc, BrokenProcessPool) or type(exc).__name__ == "KilledWorker":
        return RunFailed(
            f"{' or '.join(names)}: its worker process died (killed or crashed) while running it"
        )
    if isinstance(exc, InputError):
        return RunFailed(f"{names[0]}: {one_line(str(exc))}")
    return RunFailed(
        f"{names[0]} failed: {type(exc).__name__}: {one_line(str(exc))} (set compute.workers: 1 to see where)"
    )


def run_all(
    tasks: Sequence[Task],
    cfg: ComputeConfig | None = None,
    label: str = "runs",
    on_result: Callable[[int, Any], None] | None = None,
    warm: Callable[[], None] | None = None,
) -> list[Any]:
    """Every task's result, in task order, whoever ran it; a progress bar counts finished runs.

    ``on_result(i, result)`` is called in this process as each result arrives (in completion
    order). ``warm`` (a module-level function) fills numba's cache here before any worker starts,
    then loads it in each worker, under :func:`warm_once`'s lock. The first run to fail raises
    :class:`RunFailed` naming it, after the runs still queued are cancelled.
    """
    cfg = cfg or ComputeConfig()
    results: list[Any] = [None] * len(tasks)
    with _pool(cfg, len(tasks)) as pool, progress() as bar:
        bar.console.print(f"{label}: {len(tasks)} runs {pool.description}", soft_wrap=True)
        job = bar.add_task(label, total=len(tasks))
        if pool.executor is None:
            set_threads(pool.threads)
            warm_once(warm)
            for i, task in enumerate(tasks):
                bar.update(job, description=f"{label}: {task.name}")
                try:
                    results[i] = task.fn(*task.args)
                except InputError as exc:
                    raise _failure([task.name], exc) from None
                if on_result is not None:
                    on_result(i, results[i])
                bar.advance(job)
            return results
        warm_once(warm)  # the cache filled here first: the workers then only read it
        futures: dict[Future[Any], int] = {
            pool.executor.submit(_call, i, task.fn, task.args, pool.threads, warm): i
            for i, task in enumerate(tasks)
        }
        done: set[int] = set()
        for future in as_completed(futures):
            i = futures[future]
            error = future.exception()
            if error is not None:
                for other in futures:
                    other.cancel()
                died = isinstance(error, BrokenProcessPool)  # every queued run fails with it
                culprits = (pool.in_flight(done) if died else []) or [i]
                raise _failure([tasks[j].name for j in culprits], error) from None
            results[i] = future.result()
            done.add(i)
            if on_result is not None:
                on_result(i, results[i])
            bar.update(job, advance=1, description=f"{label}: {tasks[i].name} done")
    return results
