"""Generated data sets: argument checks, their metadata file, and atomic publication (render
into a staging folder, then rename); `staged_files`, the same for files written into a folder;
`output_folder` and `output_file`, a command's output made or refused before its work; `write_image`,
one image written or a `UserError` naming it."""

from __future__ import annotations

import errno
import json
import os
import pathlib
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from numbers import Integral

import numpy as np

from dflow.errors import ConfigError, DataError, UserError

METADATA_FILE = "dflow_synthetic.json"


def check_int(name: str, value, minimum: int, maximum: int | None = None) -> int:
    """A generator argument as int; a ConfigError naming it (as the data config's
    `data.synthetic.<name>`) unless minimum <= value (<= maximum)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(f"data.synthetic.{name}", f"must be an integer, got {value!r}")
    if value < minimum or (maximum is not None and value > maximum):
        bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ConfigError(f"data.synthetic.{name}", f"must be {bound}, got {value!r}")
    return int(value)


def read_metadata(root: pathlib.Path) -> dict | None:
    """The generator's metadata at root, or None when there is none (or it is unreadable)."""
    try:
        metadata = json.loads((root / METADATA_FILE).read_text())
    except (OSError, ValueError):
        return None
    return metadata if isinstance(metadata, dict) else None


def is_current(root: pathlib.Path, version: int, params: dict) -> bool:
    """Whether root holds a set made by this generator version with these parameters."""
    metadata = read_metadata(root)
    return metadata is not None and metadata.get("version") == version and metadata.get("params") == params


def move_into_place(staging: pathlib.Path, root: pathlib.Path, is_current: Callable[[pathlib.Path], bool]) -> None:
    """Rename the finished staging folder to root, replacing an outdated generated set there. If another
    process published a current set at root first (`is_current(root)`), keep theirs."""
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


def output_folder(folder: pathlib.Path, error: type[UserError] = DataError) -> pathlib.Path:
    """`folder`, made if need be: a command checks it before its work, so a file in the way or a
    folder it cannot write is `error` naming it, not a traceback after the work is done."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    except OSError as err:
        raise error(
            f"cannot write into {folder} ({err.strerror}): it or a folder above it is a file or not writable; "
            "choose another --out"
        ) from None
    return folder


def output_file(path: pathlib.Path, error: type[UserError] = DataError) -> pathlib.Path:
    """`path`, a command's output file, its folder made: checked before the work, as `output_folder`."""
    output_folder(path.parent, error)
    if path.is_dir():
        raise error(f"--out {path} is a folder; give the path of a file to write")
    return path


def write_image(path: pathlib.Path, image: np.ndarray, error: type[UserError] = DataError) -> None:
    """`cv2.imwrite`, whose False (a full disk, a folder it cannot write) would otherwise pass silently."""
    import cv2  # here: the commands that only check an output path need no OpenCV

    if not cv2.imwrite(str(path), image):
        raise error(f"could not write {path}; check the disk and the folder")


@contextmanager
def staged_files(folder: pathlib.Path) -> Iterator[pathlib.Path]:
    """A staging folder beside `folder` to write files into: when the block ends they move into
    `folder` (made if need be; its files of other names stay), and when it raises they are removed,
    so a failure part-way leaves `folder` as it was."""
    staging = output_folder(folder.parent) / (folder.name + ".partial")
    if staging.exists():  # left by a run that was killed
        shutil.rmtree(staging)
    staging.mkdir()
    try:
        yield staging
        folder.mkdir(exist_ok=True)
        for path in staging.iterdir():
            os.replace(path, folder / path.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
