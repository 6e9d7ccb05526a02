"""Atomic publication of a generated data set: render into a staging folder, then rename."""

from __future__ import annotations

import os
import pathlib
import shutil
import tempfile
from collections.abc import Callable


def move_into_place(staging: pathlib.Path, root: pathlib.Path, is_current: Callable[[pathlib.Path], bool]) -> None:
    """Rename the finished staging folder to root, replacing an outdated generated set there.

    If another process published a current set at root first (`is_current(root)`), keep theirs.
    """
    try:
        os.replace(staging, root)
        return
    except OSError:
        if not root.is_dir():
            raise
    if is_current(root):
        shutil.rmtree(staging, ignore_errors=True)
        return
    retired = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.old-", dir=root.parent))
    os.replace(root, retired / "data")
    os.replace(staging, root)
    shutil.rmtree(retired, ignore_errors=True)
