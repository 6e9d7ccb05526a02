"""What both generators share: rendering independent items in threads, and publishing the finished
set atomically (written into a staging folder beside root, then renamed)."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import TypeVar

from dflow.data.staging import METADATA_FILE, is_current, move_into_place, read_metadata

RENDER_THREADS = 2
T = TypeVar("T")


class Cancelled(Exception):
    """Raised in a render thread after another one failed."""


def render_in_threads(
    jobs: Sequence[Callable[[threading.Event], T]], finished: Callable[[int], None] | None = None
) -> list[T]:
    """Run the jobs in threads (numpy and OpenCV release the GIL); their results in order. Each job gets
    a stop event, set at the first failure, which is re-raised once every thread has finished (so
    nothing writes into staging after); `finished(k)` is called as job k ends."""
    stop = threading.Event()
    workers = max(1, min(RENDER_THREADS, os.cpu_count() or 1, len(jobs)))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(job, stop) for job in jobs]
        try:
            if finished is not None:
                index_of = {future: k for k, future in enumerate(futures)}
                for future in as_completed(futures):
                    finished(index_of[future])
            return [future.result() for future in futures]
        except BaseException:
            stop.set()
            for future in futures:
                future.cancel()
            raise


def publish(
    root: str | os.PathLike, generator: str, version: int, params: dict, render: Callable[[pathlib.Path], dict]
) -> pathlib.Path:
    """Root as is if it holds this version made with these params; otherwise render it there.
    render(staging) fills a temporary sibling folder and returns the metadata to save; the folder is
    then renamed to root, so root is never half-written and a failure leaves nothing behind. An outdated
    generated set at root is replaced; any other non-empty folder is refused (FileExistsError)."""
    root = pathlib.Path(root)
    if is_current(root, version, params):
        return root
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and read_metadata(root) is None:
        raise FileExistsError(f"{root} is a non-empty folder without {METADATA_FILE}; refusing to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.tmp-", dir=root.parent))
    try:
        metadata = {"generator": generator, "version": version, "params": params, **render(staging)}
        (staging / METADATA_FILE).write_text(json.dumps(metadata, indent=2) + "\n")
        move_into_place(staging, root, lambda r: is_current(r, version, params))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return root
