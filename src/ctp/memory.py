"""The C allocator's handling of freed memory, for the CPU paths' many short-lived tensors.

By default glibc's malloc serves blocks above a threshold (128 KiB at first, rising with use)
with fresh mmap pages and hands freed memory back to the kernel soon, so a decision whose
activations are a few MiB each (50 candidates x 32 states x 384 features) may fault its pages
in again on every call (the reading that fits the timings; page faults were not counted). `keep_freed_memory` raises both thresholds once per process, so freed
blocks stay in the heap for the next call. It changes no number a network computes, only how
long the calls take: 1.24-1.37x faster decisions of one planner on the AMD machine, CTP and
diffusion alike (benchmarks/malloc.py; docs/choices.md, "Decision latency on the CPU,
measured"). The command line sets it for every command (`CTP_KEEP_FREED_MEMORY=0` leaves the C library's
defaults); a program using the library calls it itself. Only glibc has these settings; the
process keeps up to `TRIM_BYTES` of freed memory.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (glibc's malloc.h)
MMAP_BYTES = 32 * 1024 * 1024  # glibc's largest mmap threshold on 64-bit machines
TRIM_BYTES = 1024 * 1024 * 1024

_kept = False


def keep_freed_memory() -> bool:
    """Serve blocks below MMAP_BYTES from the heap and keep up to TRIM_BYTES of freed heap
    memory. Returns whether the settings hold (False where the C library has no mallopt)."""
    global _kept
    if _kept:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _kept = bool(mallopt(M_MMAP_THRESHOLD, MMAP_BYTES)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_BYTES)
    )
    return _kept


def freed_memory_kept() -> bool:
    """Whether `keep_freed_memory` has set the allocator in this process."""
    return _kept
