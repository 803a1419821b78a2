"""The C allocator's settings for a process of the pipeline: freed memory kept for reuse.

glibc's ``malloc`` serves a block larger than its mmap threshold (128 KiB at first, raised
as blocks are freed) with a fresh ``mmap`` and gives it back to the system on ``free``, and it
trims the top of its heap back to the system past a trim threshold. numpy and scikit-learn make
and drop many temporaries of a few MB on the planner's path: a GP prediction for K = 1000
candidates builds about six ``(K, N)`` arrays in its kernel alone. Each then costs its page
faults again on every call, which on a 2-core virtual machine cost more than the arithmetic:
the GP prediction of ``grind bench`` took 9.3 ms, and 1.4 ms with the memory kept (measured by
setting glibc's ``MALLOC_*`` variables, which do what :func:`keep_freed_memory` does).

Nothing numeric changes: the same operations run on the same values, only their memory is
reused. The cost is memory held back from the system, at most :data:`TRIM_THRESHOLD` above
what the process uses at its peak. Other C libraries (musl, macOS) are left as they are.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameters (``malloc.h``)."""

MMAP_THRESHOLD = 32 * 2**20
"""Blocks up to 32 MiB (glibc's largest mmap threshold on 64-bit) come from the heap."""

TRIM_THRESHOLD = 512 * 2**20
"""Free memory at the top of the heap is given back only past 512 MiB."""

TOP_PAD = 64 * 2**20
"""The heap grows by at least 64 MiB at a time."""

_STATE: dict[str, bool] = {}


def keep_freed_memory() -> bool:
    """Have glibc keep freed blocks of up to :data:`MMAP_THRESHOLD` for reuse in this process.

    Returns whether the settings took (False on a C library without ``mallopt``). Calling it
    again does nothing more.
    """
    if "kept" not in _STATE:
        _STATE["kept"] = _set_glibc_options(
            ((M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD))
        )
    return _STATE["kept"]


def _set_glibc_options(options: tuple[tuple[int, int], ...]) -> bool:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in options)
