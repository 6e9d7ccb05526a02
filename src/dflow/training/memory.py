"""`allocator=reuse`: glibc keeps the large freed blocks of a CPU training step for the next one.

By default glibc serves blocks above its mmap threshold with `mmap` and unmaps them on free, so
every step faults its activations in again (system time). `keep_freed_memory()` turns that off
(`mallopt`) and starts a thread (`HeapGuard`) that trims the heap back when it outgrows the most
memory seen in use by `KEEP_BYTES`: small long-lived blocks left in the holes of freed large ones
would otherwise grow it on every batch. Kept hand-written because no allocator pip can install
holds the same; a preloaded tcmalloc does (figures: docs/results.md#the-config-check-and-the-allocator).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging
import os
import sys
import threading
import time
from typing import Literal

from dflow.config.schema import check_value

log = logging.getLogger(__name__)

Allocator = Literal["reuse", "system"]

# mallopt parameters, from glibc's malloc.h
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
KEEP_BYTES = 1 << 30  # freed memory kept for reuse up to this much
_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
CHECK_SECONDS = 0.5  # how often the guard thread reads the resident size


class _Mallinfo2(ctypes.Structure):
    """glibc's `struct mallinfo2` (glibc >= 2.33): byte counts as size_t."""

    _fields_ = [
        (name, ctypes.c_size_t)
        for name in "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()
    ]


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    """The C library when it is glibc with `mallopt`, `mallinfo2` and `malloc_trim`; else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        libc.mallinfo2.argtypes, libc.mallinfo2.restype = [], _Mallinfo2
        libc.malloc_trim.argtypes, libc.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


def freed_bytes() -> int | None:
    """Bytes that lie free inside the malloc heap (kept, not returned to the system); None
    where the C library is not glibc >= 2.33."""
    libc = _glibc()
    return None if libc is None else int(libc.mallinfo2().fordblks)


def release_freed_memory(limit: int = KEEP_BYTES) -> bool:
    """Return the pages of free heap blocks to the system when more than `limit` bytes lie free;
    True when it did. The blocks stay the heap's, so a later allocation can still use them."""
    libc = _glibc()
    if libc is None or libc.mallinfo2().fordblks <= limit:
        return False
    libc.malloc_trim(0)
    return True


_guard: threading.Thread | None = None


def resident_bytes() -> int:
    """The process's resident memory in bytes (the kernel's count, /proc/self/statm)."""
    with open("/proc/self/statm", "rb") as statm:
        return int(statm.read().split()[1]) * _PAGE_BYTES


class HeapGuard:
    """The guard thread's rule, one `tick` at a time: when the resident size grew by half the
    limit, trim (`malloc_trim`) a heap larger than the most memory seen in use plus the limit. A
    training step's free blocks (the next step's activations) never pass that; a fragmenting heap
    does."""

    def __init__(self, limit: int = KEEP_BYTES):
        self.limit = int(limit)
        self.floor = resident_bytes()  # the resident size at the last look
        self.most_used = 0  # the most heap bytes in use at a look
        self.looks = self.trims = 0

    def tick(self) -> bool:
        """One check; True when it trimmed."""
        resident = resident_bytes()
        if resident - self.floor <= self.limit // 2:
            self.floor = min(self.floor, resident)
            return False
        libc = _glibc()
        if libc is None:
            return False
        info = libc.mallinfo2()
        self.looks += 1
        self.most_used = max(self.most_used, int(info.uordblks))
        trim = int(info.uordblks) + int(info.fordblks) > self.most_used + self.limit
        if trim:
            libc.malloc_trim(0)
            self.trims += 1
        self.floor = resident_bytes()
        return trim


def _guard_loop(limit: int, every: float) -> None:
    guard = HeapGuard(limit)
    while True:  # a daemon thread: it ends with the process
        time.sleep(every)
        guard.tick()


def keep_freed_memory(limit: int = KEEP_BYTES, every: float = CHECK_SECONDS) -> bool:
    """Make glibc keep large freed blocks for reuse, and start the thread that bounds what is kept
    (see the module docstring); False (and nothing changed) where the C library is not glibc >= 2.33."""
    global _guard
    libc = _glibc()
    if libc is None or not (libc.mallopt(M_MMAP_MAX, 0) and libc.mallopt(M_TRIM_THRESHOLD, KEEP_BYTES)):
        return False
    if _guard is None:
        _guard = threading.Thread(target=_guard_loop, args=(limit, every), name="dflow-freed-memory", daemon=True)
        _guard.start()
    return True


def use_allocator(setting: str) -> None:
    """Apply the top-level `allocator` setting (see the module docstring)."""
    check_value("allocator", setting, Allocator)
    if setting == "reuse" and not keep_freed_memory():
        log.info("allocator=reuse needs glibc >= 2.33 (mallopt, mallinfo2); the C library's own settings are kept")
