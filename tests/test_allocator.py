"""The C allocator's settings: taken on glibc, harmless where there is no ``mallopt``."""

from __future__ import annotations

import ctypes
import platform

import pytest

from pipeline import allocator


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_glibc_takes_the_settings_and_a_second_call_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(allocator, "_STATE", {})
    calls: list[tuple[tuple[int, int], ...]] = []
    real = allocator._set_glibc_options

    def counted(options: tuple[tuple[int, int], ...]) -> bool:
        calls.append(options)
        return real(options)

    monkeypatch.setattr(allocator, "_set_glibc_options", counted)
    assert allocator.keep_freed_memory() is True
    assert allocator.keep_freed_memory() is True
    assert len(calls) == 1
    assert dict(calls[0]) == {
        allocator.M_MMAP_THRESHOLD: allocator.MMAP_THRESHOLD,
        allocator.M_TRIM_THRESHOLD: allocator.TRIM_THRESHOLD,
        allocator.M_TOP_PAD: allocator.TOP_PAD,
    }


def test_a_c_library_without_mallopt_is_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_library(name: str | None) -> ctypes.CDLL:
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(allocator, "_STATE", {})
    monkeypatch.setattr(allocator.ctypes, "CDLL", no_library)
    assert allocator.keep_freed_memory() is False


def test_grind_and_its_workers_keep_freed_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    """The console script and a local worker's initializer both take the setting."""
    import os
    import queue

    from pipeline import cli, executor

    calls: list[str] = []
    monkeypatch.setattr(cli, "keep_freed_memory", lambda: calls.append("cli") or True)
    monkeypatch.setattr(executor, "keep_freed_memory", lambda: calls.append("worker") or True)
    monkeypatch.setattr(cli, "app", lambda: calls.append("app"))
    cli.main()
    for name in executor.THREAD_VARIABLES:
        monkeypatch.setenv(name, os.environ.get(name, "1"))  # restored after the test
    monkeypatch.setattr(executor, "_WORKER", {})
    monkeypatch.setattr(executor, "_exit_with", lambda parent: None)
    executor._init_worker(1, queue.Queue(), os.getpid())
    assert calls == ["cli", "app", "worker"]
