"""How the C allocator treats the large, short-lived tensors of a CPU training step.

A D-Flow training step at full size allocates and frees activations far larger than glibc's
mmap threshold. glibc's malloc serves every block above it with a fresh `mmap` and returns it with
`munmap` when freed, so each step faults the same memory in again, page by page: system time,
not compute. `keep_freed_memory()` tells glibc to serve those blocks from its heap too and to keep
what is freed for the next step (`mallopt`: no mmap, a trim threshold of `KEEP_BYTES`), which is
what a caching allocator (jemalloc, tcmalloc) would do, without a library to install or preload.

Kept memory is bounded. glibc puts small long-lived blocks (a metric's running sums, the next
batch's tensors) into the hole a large freed block leaves, so that the next large block of the
same size no longer fits and the heap grows by it again, on every batch, while the holes sit
free (a test pass of the ConvMGU block, whose 3D convolution allocates a large column buffer per
clip, grew far past its working set this way). So `keep_freed_memory()` also starts a daemon
thread that reads the process's resident size every `CHECK_SECONDS` (`/proc/self/statm`, cheap)
and, when it has grown, looks at the heap (`HeapGuard`): a heap larger than the most memory seen
in use plus `KEEP_BYTES` has its free pages handed back (`malloc_trim`). A pass where the holes
are reused never trims; one where they are not stays within about one and a half `KEEP_BYTES` of
its working set. The free blocks of a training step are not trimmed, however many: a step may
leave more than `KEEP_BYTES` free before the next, and trimming those would fault them in again
every step.

`dflow.train` and `dflow.eval` call it when `allocator=reuse` (the default on Linux with glibc);
`allocator=system` keeps glibc's own behaviour. Figures: docs/training.md ("The allocator").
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
    """The guard thread's rule, one `tick` at a time.

    A tick reads the resident size. Only when it has grown by more than half the limit since the
    last look does the guard look at the heap (`mallinfo2`): it remembers the most memory it has
    seen in use, and hands the free blocks' pages back (`malloc_trim`) when the heap holds more
    than that plus the limit. A training step's heap, whose free blocks are the next step's
    activations, stops growing and is left alone; a heap that fragments grows past any working
    set and is trimmed back."""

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
    if libc is None:
        return False
    if not (libc.mallopt(M_MMAP_MAX, 0) and libc.mallopt(M_TRIM_THRESHOLD, KEEP_BYTES)):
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
