"""Frame sources for streaming: a video file, a folder of images or a camera, read frame by frame,
and the `WIDTHxHEIGHT` sizes the commands take."""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from dflow.data.clips import BadSampleError
from dflow.data.folder import FRAME_SUFFIXES, list_frames, read_bgr
from dflow.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class SourceError(UserError, ValueError):
    """A frame source or size that cannot be read; the message names it and what would fix it."""


def open_source(source: str) -> tuple[Iterator[tuple[str, np.ndarray]], int | None, float]:
    """(frames as (name, BGR uint8 image), frame count or None, frames per second) of a video file,
    an image folder (its images, in the loader's order) or a camera index."""
    path = Path(source).expanduser()
    if (index := camera_index(source)) is not None:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # our message says it, once
        return _capture(cv2.VideoCapture(index), f"camera {index}")
    if path.is_dir():
        # the loader's listing: the state streams its frames in its order
        return open_images(path, list_frames(path, IMAGE_SUFFIXES), IMAGE_SUFFIXES)
    if path.is_file():
        return _capture(cv2.VideoCapture(str(path)), str(path))
    raise SourceError(f"{source} is neither a video file, an image folder nor a camera index (0, 1, ...)")


def open_images(folder: Path, images: list[Path], suffixes: tuple[str, ...]):
    """open_source of a folder's `images` as listed with `suffixes`: none is an error naming them."""
    if not images:
        raise SourceError(f"{folder} holds no images ({', '.join(sorted(suffixes))}); give a folder of frames")
    return _images(images), len(images), 30.0


def camera_index(source: str) -> int | None:
    """The camera a source names: digits, unless a file or folder of that name exists (it is read)."""
    return int(source) if source.isdigit() and not Path(source).expanduser().exists() else None


def _images(images: list[Path]) -> Iterator[tuple[str, np.ndarray]]:
    for image in images:
        if image.suffix.lower() in FRAME_SUFFIXES:  # as the loader reads them: a cut-off file is refused, not filled
            try:
                yield image.stem, read_bgr(image)
            except BadSampleError as err:
                raise SourceError(str(err)) from None
            continue
        frame = cv2.imread(str(image), cv2.IMREAD_COLOR)
        if frame is None:
            raise SourceError(f"cannot decode image {image}; remove it or replace it with a readable file")
        yield image.stem, frame


def _capture(capture: cv2.VideoCapture, what: str):
    if not capture.isOpened():
        raise SourceError(f"{what} could not be opened; check the path (or the camera index) and its codec")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0

    def frames() -> Iterator[tuple[str, np.ndarray]]:
        try:
            for index in itertools.count():
                ok, frame = capture.read()
                if not ok:
                    return
                yield f"frame{index:06d}", frame
        finally:
            capture.release()

    return frames(), (count if count > 0 else None), float(fps)


SIDE_MAX = 2**31 - 1  # the C++ runtime reads a side into an int (dflow_stream.cpp)


def parse_size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    match = re.fullmatch(r"(\d+)x(\d+)", text)
    size = (int(match.group(1)), int(match.group(2))) if match else (0, 0)
    if min(size) < 1 or max(size) > SIDE_MAX:
        raise SourceError(
            f"--size must be WIDTHxHEIGHT of at least 1x1 and at most {SIDE_MAX} a side, e.g. 320x240; got {text!r}"
        )
    return size
