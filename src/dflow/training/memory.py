"""How the C allocator treats the large, short-lived tensors of a CPU training step.

A D-Flow training step at 320x240 allocates and frees activations of tens to hundreds of MB
(the input projections of 16 frames at 40 channels are 196 MB in fp32). glibc's malloc serves
every block above its mmap threshold (at most 32 MB) with a fresh `mmap` and returns it with
`munmap` when freed, so each step faults the same memory in again, page by page: system time,
not compute. `keep_freed_memory()` tells glibc to serve those blocks from its heap too and to keep
what is freed for the next step (`mallopt`: no mmap, a trim threshold of 1 GiB), which is what a
caching allocator (jemalloc, tcmalloc) would do, without a library to install or preload.

`dflow.train` calls it when `allocator=reuse` (the default on Linux with glibc). The figures it
was chosen by are in the README ("The default run, measured"); `allocator=system` keeps glibc's
own behaviour.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import sys
from typing import Literal

from dflow.config.schema import choices

log = logging.getLogger(__name__)

Allocator = Literal["reuse", "system"]
ALLOCATORS = choices(Allocator)

# mallopt parameters, from glibc's malloc.h
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
KEEP_BYTES = 1 << 30  # freed memory at the top of the heap kept up to this much


def keep_freed_memory() -> bool:
    """Make glibc keep large freed blocks for reuse (see the module docstring); False (and
    nothing changed) where the C library is not glibc."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_MAX, 0)) and bool(mallopt(M_TRIM_THRESHOLD, KEEP_BYTES))


def use_allocator(setting: str) -> None:
    """Apply the top-level `allocator` setting (see the module docstring)."""
    if setting not in ALLOCATORS:
        raise ValueError(f"allocator must be one of {', '.join(ALLOCATORS)}; got {setting!r}")
    if setting == "reuse" and not keep_freed_memory():
        log.info("allocator=reuse needs glibc's mallopt; the C library's own settings are kept")
