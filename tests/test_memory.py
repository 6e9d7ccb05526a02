"""allocator=reuse (dflow.training.memory): freed heap memory is kept for reuse, and bounded.

Each check runs in its own interpreter: the malloc settings are process-wide. The oracles are the
kernel's count of resident pages (/proc/self/statm) and glibc's own count of free heap bytes."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from dflow.training.memory import freed_bytes

pytestmark = pytest.mark.skipif(freed_bytes() is None, reason="needs glibc >= 2.33 (mallinfo2)")

MB = 1 << 20

PRELUDE = """
import ctypes, json, os
from dflow.training import memory

libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]

def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
"""


def run(body: str) -> dict:
    code = PRELUDE + textwrap.dedent(body)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_freed_block_is_kept_and_released_only_above_the_limit():
    """A 256 MB block freed below a live one stays resident (reuse), is counted as free heap, and
    its pages go back to the system only when the free bytes exceed the limit."""
    out = run(
        """
        assert memory.keep_freed_memory(every=3600)  # the guard thread sleeps: calls below only
        size = 256 << 20
        big = libc.malloc(size); libc.memset(big, 1, size)
        pin = libc.malloc(4096); libc.memset(pin, 1, 4096)   # keeps the hole off the heap's top
        before = rss()
        libc.free(big)
        kept = rss()
        free = memory.freed_bytes()
        under = memory.release_freed_memory(limit=512 << 20)
        after_under = rss()
        over = memory.release_freed_memory(limit=64 << 20)
        after_over = rss()
        again = libc.malloc(size); libc.memset(again, 1, size)   # the hole is still the heap's
        print(json.dumps(dict(before=before, kept=kept, free=free, under=under, after_under=after_under,
                              over=over, after_over=after_over, reused=rss(), free_again=memory.freed_bytes())))
        """
    )
    assert out["before"] - out["kept"] < 8 * MB  # freeing returned nothing: kept for reuse
    assert out["free"] >= 256 * MB
    assert out["under"] is False and out["kept"] - out["after_under"] < 8 * MB
    assert out["over"] is True and out["kept"] - out["after_over"] > 240 * MB
    assert out["free_again"] < 64 * MB  # the new block took the hole instead of growing the heap


def test_the_guard_bounds_a_heap_that_fragments():
    """The pattern that grew `dflow.eval` of the ConvMGU block to 20 GB: a 3D convolution in fp32
    (a 25 MB column buffer per call) on a fresh input each time, while a small tensor per call is
    kept. Without the guard the resident memory grows by about the buffer per call; with the guard
    thread's tick after each call, it stays within one and a half limits of the start."""
    loop = """
        import torch
        conv = torch.nn.Conv3d(3, 20, 3, padding=(0, 1, 1))
        kept, start = [], rss()
        guard = memory.HeapGuard(limit=LIMIT)
        with torch.inference_mode():
            for _ in range(80):
                conv(torch.randn(1, 3, 6, 120, 160))
                kept.append(torch.randn(1000))
                if GUARD:
                    guard.tick()
        print(json.dumps(dict(growth=rss() - start, trims=guard.trims)))
        """
    settings = "memory.keep_freed_memory(every=3600)\nLIMIT = 128 << 20\n"
    unguarded = run(settings + "GUARD = False\n" + textwrap.dedent(loop))
    guarded = run(settings + "GUARD = True\n" + textwrap.dedent(loop))
    assert unguarded["growth"] > 1000 * MB, unguarded  # the premise: this heap fragments
    assert guarded["growth"] < 192 * MB + 100 * MB and guarded["trims"] >= 1, guarded


def test_the_guard_keeps_a_working_set_that_is_freed_and_reused():
    """What a training step does: a large working set is allocated, freed and allocated again.
    The guard looks once, when the process grew, and trims nothing, although more than its limit
    lies free between the two; a tick with no growth does not look at the heap at all."""
    out = run(
        """
        memory.keep_freed_memory(every=3600)
        guard = memory.HeapGuard(limit=128 << 20)
        guard.tick()
        quiet = guard.looks
        size = 300 << 20
        step = libc.malloc(size); libc.memset(step, 1, size)
        pin = libc.malloc(4096); libc.memset(pin, 1, 4096)
        guard.tick()                     # grown by 300 MB: one look, in use, nothing to trim
        libc.free(step)                  # between two steps: 300 MB free, more than the limit
        between = [guard.tick(), memory.freed_bytes()]
        again = libc.malloc(size); libc.memset(again, 1, size)
        guard.tick()
        print(json.dumps(dict(quiet=quiet, looks=guard.looks, trims=guard.trims, between=between,
                              resident=rss())))
        """
    )
    assert out["quiet"] == 0
    assert out["looks"] == 1 and out["trims"] == 0
    assert out["between"][0] is False and out["between"][1] > 290 * MB  # kept while free


def test_the_guard_thread_runs_where_reuse_is_on():
    out = run(
        """
        import threading
        on = memory.keep_freed_memory()
        names = [t.name for t in threading.enumerate()]
        print(json.dumps(dict(on=on, guards=names.count("dflow-freed-memory"), again=memory.keep_freed_memory(),
                              after=[t.name for t in threading.enumerate()].count("dflow-freed-memory"))))
        """
    )
    assert out == {"on": True, "guards": 1, "again": True, "after": 1}
