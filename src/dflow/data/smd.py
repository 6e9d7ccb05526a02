"""The Singapore Maritime Dataset (SMD) on-board videos: the target is the sea below the horizon.

Read: VIS_Onboard/Videos/<stem>.avi with HorizonGT/<stem>_HorizonGT.mat (some lack the underscore)
and an optional splits.yaml; ObjectGT/ is not used. Each video is one sequence, split by video.

Ground truth: `loadmat(path)["structXML"]` is a (1, N) struct array, one entry per frame, with 1x1
fields X, Y, Nx, Ny: a point on the horizon and its normal, in MATLAB's 1-based pixels of the
1920x1080 frame; the sea is every pixel on or below the line, whichever way the normal points.
Here pixel (i, j) has its centre at (j + 0.5, i + 0.5) and MATLAB's pixel k at k, so a MATLAB
coordinate c is c - 0.5; resizing by (sx, sy) then maps a point p to (sx px, sy py), as cv2.resize
samples, and the normal to (Nx / sx, Ny / sy): masks are computed at the network's resolution,
never rasterised at full size and downscaled.

The distributed data has known faults: a video whose frame count is not its N, that does not decode
through the used frames, or without a well-formed .mat is left out; a frame whose entry has an
empty, non-finite or non-scalar field, or no usable normal, is left out and its video split there.
Nothing is ever written into the data folder.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import pickle
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from numbers import Integral
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np
import scipy.io

from dflow.config.schema import Note, Range, check_arguments
from dflow.data.clips import (
    BadSampleError,
    BadSamplePolicy,
    BadSamples,
    CacheMode,
    ClipDataset,
    DecodedSequence,
    Fraction,
    MissingDataError,
    Split,
    cached_arrays,
    decode_cache_folder,
    file_signature,
    good_parts,
)
from dflow.data.folder import list_frames, split_sequences
from dflow.data.frame_size import upsized
from dflow.registry import DATASETS

log = logging.getLogger(__name__)

VIS_FOLDER = "VIS_Onboard"
VIDEO_DIR = "Videos"
HORIZON_DIR = "HorizonGT"
VIDEO_SUFFIX = ".avi"
# Longest first: "MVI_0788_VIS_OB_HorizonGT" must lose "_HorizonGT", not just "HorizonGT".
HORIZON_SUFFIXES = ("_HorizonGT", "HorizonGT")
STRUCT_NAME = "structXML"
FIELDS = ("X", "Y", "Nx", "Ny")
# A struct entry with 4 fields takes at least 4 * 8 bytes in a MAT file, and zlib compresses at most
# 1032:1, so a file of n bytes holds at most n * 1032 // 32 entries: a header claiming more is damaged.
MIN_ENTRY_BYTES, MAX_ZLIB_RATIO = 4 * 8, 1032


def horizon_mask(
    X: float, Y: float, Nx: float, Ny: float, *, src_width: int, src_height: int, width: int, height: int
) -> np.ndarray:
    """The sea of a src_width x src_height frame resized to width x height: (height, width) bool,
    True on or below the horizon given in MATLAB pixels (module docstring). ValueError when a value
    is not finite or the line is vertical (Ny = 0: no side is below it)."""
    for name, value in (("src_width", src_width), ("src_height", src_height), ("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
            raise ValueError(f"{name} must be a positive integer; got {value!r}")
    values = np.array([X, Y, Nx, Ny], dtype=np.float64)
    if not np.isfinite(values).all():
        raise ValueError(f"the horizon (X, Y, Nx, Ny) = {tuple(values.tolist())} has a value that is not finite")
    if Ny == 0:
        raise ValueError(
            f"the horizon's normal (Nx, Ny) = ({Nx}, {Ny}) makes it vertical (or is zero): no side is below it"
        )
    sx, sy = width / src_width, height / src_height
    x0, y0 = (float(X) - 0.5) * sx, (float(Y) - 0.5) * sy
    nx, ny = float(Nx) / sx, float(Ny) / sy  # a normal scales by the inverse of its line's scale
    xs = np.arange(width, dtype=np.float64) + 0.5
    ys = np.arange(height, dtype=np.float64) + 0.5
    side = nx * (xs - x0)[None, :] + ny * (ys - y0)[:, None]  # (height, width), grows downwards when ny > 0
    return side * np.sign(ny) >= 0


# horizon: the sea below the exact horizon line | rectangle: the paper's weak mask
Label = Literal["horizon", "rectangle"]


def rectangle_mask(sea: np.ndarray) -> np.ndarray:
    """The paper's weak SMD label ("we only put a rectangular mask as the target"), (H, W) bool: the
    full width below the rounded mean of each column's first sea row (H where a column has none),
    so a tilted horizon takes sky for sea on one side and leaves sea out on the other."""
    height = sea.shape[0]
    first = np.where(sea.any(axis=0), sea.argmax(axis=0), height)
    rectangle = np.zeros_like(sea, dtype=bool)
    rectangle[int(np.round(first.mean())) :] = True
    return rectangle


def find_smd_folder(root: str | Path) -> Path | None:
    """The folder holding Videos/ and HorizonGT/: root, root/VIS_Onboard or root/VIS_Onboard/VIS_Onboard."""
    root = Path(root)
    for candidate in (root, root / VIS_FOLDER, root / VIS_FOLDER / VIS_FOLDER):
        if (candidate / VIDEO_DIR).is_dir() and (candidate / HORIZON_DIR).is_dir():
            return candidate
    return None


def _video_stem_of(mat: Path) -> str | None:
    for suffix in HORIZON_SUFFIXES:
        if mat.stem.endswith(suffix) and len(mat.stem) > len(suffix):
            return mat.stem[: -len(suffix)]
    return None


def find_videos(folder: str | Path) -> tuple[dict[str, tuple[Path, Path]], list[BadSampleError]]:
    """Video stem -> (video, horizon ground truth) in natural order, and what could not be matched:
    a video without ground truth or with both naming variants, a ground truth without video, a .mat
    not named <stem>[_]HorizonGT.mat. `folder` holds Videos/ and HorizonGT/ (see find_smd_folder)."""
    folder = Path(folder)
    problems: list[str] = []
    truths: dict[str, list[Path]] = {}
    for mat in list_frames(folder / HORIZON_DIR, (".mat",)):  # the suffix in any case, as the videos'
        stem = _video_stem_of(mat)
        if stem is None:
            problems.append(
                f"horizon ground truth {mat} is not named <video stem>_HorizonGT.mat or "
                "<video stem>HorizonGT.mat, so it matches no video; rename or remove it"
            )
        else:
            truths.setdefault(stem, []).append(mat)
    videos = {video.stem: video for video in list_frames(folder / VIDEO_DIR, (VIDEO_SUFFIX,))}
    pairs: dict[str, tuple[Path, Path]] = {}
    for stem, video in videos.items():
        mats = truths.get(stem, [])
        if len(mats) == 1:
            pairs[stem] = (video, mats[0])
        elif not mats:
            problems.append(
                f"video {video} has no horizon ground truth: expected {folder / HORIZON_DIR / stem}_HorizonGT.mat "
                "(or without the underscore); the video is left out"
            )
        else:
            problems.append(
                f"video {video} has {len(mats)} horizon ground truths ({', '.join(str(m) for m in mats)}); "
                "keep one; the video is left out"
            )
    problems += [
        f"horizon ground truth {mat} has no video: expected {folder / VIDEO_DIR / stem}{VIDEO_SUFFIX}"
        for stem, mats in truths.items()
        if stem not in videos
        for mat in mats
    ]
    return pairs, [BadSampleError(problem) for problem in problems]


@dataclass(frozen=True)
class HorizonGT:
    """One video's horizon ground truth: lines (N, 4) float64 rows (X, Y, Nx, Ny) in MATLAB 1-based
    pixels, NaN where the entry is bad; problems, per entry, None or why it cannot be used."""

    path: Path
    lines: np.ndarray
    problems: tuple[str | None, ...]

    def __len__(self) -> int:
        return len(self.problems)

    @property
    def good(self) -> np.ndarray:
        """(N,) bool: True where the entry is usable."""
        return np.array([p is None for p in self.problems], dtype=bool)


def _scalar_field(entry: np.void, field: str) -> tuple[float, str | None]:
    """One field of one struct entry as a float, or NaN and why it cannot be used."""
    value = np.asarray(entry[field])
    if value.dtype == object and value.size == 1:  # a field that scipy left nested one level deeper
        value = np.asarray(value.item())
    if value.size == 0:
        return np.nan, f"field {field} is empty"
    if value.dtype.kind not in "fiu":
        return np.nan, f"field {field} is not a number (it holds {value.dtype} data)"
    if value.size != 1:
        return np.nan, f"field {field} holds {value.size} values, not one"
    number = float(value.reshape(-1)[0])
    if not np.isfinite(number):
        return np.nan, f"field {field} is {number}"
    return number, None


def _read_mat(path: Path, read: Callable):
    """read(path) with scipy's errors on a file it cannot read turned into a BadSampleError naming it."""
    try:
        return read(path)
    except NotImplementedError:  # scipy's answer to MATLAB's HDF5-based format
        raise BadSampleError(
            f"horizon ground truth {path} is a MATLAB v7.3 (HDF5) file, which scipy cannot read; "
            "save it again with save(..., '-v7')"
        ) from None
    except Exception as err:  # scipy raises ValueError, MatReadError, OSError, ... on a damaged file
        raise BadSampleError(
            f"horizon ground truth {path} is not a MAT file scipy can read ({type(err).__name__}: {err}); replace it"
        ) from None


def _read_struct(path: Path) -> np.ndarray:
    """scipy's reading of the file's structXML, its header first: scipy allocates what a header
    claims before it reads the data."""
    shapes = {name: shape for name, shape, _ in _read_mat(path, scipy.io.whosmat)}
    if STRUCT_NAME not in shapes:
        raise BadSampleError(
            f"horizon ground truth {path} has no variable {STRUCT_NAME} (found: {', '.join(shapes) or 'nothing'})"
        )
    size = path.stat().st_size
    if np.prod(shapes[STRUCT_NAME], dtype=np.float64) > size * MAX_ZLIB_RATIO // MIN_ENTRY_BYTES:
        raise BadSampleError(
            f"horizon ground truth {path}: {STRUCT_NAME} claims {' x '.join(map(str, shapes[STRUCT_NAME]))} "
            f"entries, more than a file of {size} bytes can hold; the file is damaged, replace it"
        )
    return _read_mat(path, lambda p: scipy.io.loadmat(p, variable_names=[STRUCT_NAME]))[STRUCT_NAME]


class _ChildDied(Exception):
    """The child process of `_in_child` ended without a result; the message says how."""


def _in_child(function: Callable, *args):
    """function(*args) in a forked child process: its result, or its exception raised here; _ChildDied
    when the child dies without either. In this process where the platform cannot fork. scipy's MAT
    reader is not hardened against damaged files: it indexes a table with a type code read from the file
    unchecked (scipy/scipy#25349), so one wrong byte can kill the interpreter."""
    if not hasattr(os, "fork"):
        return function(*args)
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report, then leave without the parent's exit handlers
        code = 1
        try:
            os.close(read_end)
            faulthandler.disable()  # write nothing to the stderr it shares with the parent
            warnings.simplefilter("ignore")
            try:
                outcome = pickle.dumps((True, function(*args)))
            except Exception as err:
                outcome = pickle.dumps((False, err))
            with os.fdopen(write_end, "wb") as pipe:
                pipe.write(outcome)
            code = 0
        finally:
            os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        report = pipe.read()
    code = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    if not report:
        raise _ChildDied(f"signal {-code}" if code < 0 else f"exit status {code}")
    ok, value = pickle.loads(report)  # written by the child above, not read from the file
    if not ok:
        raise value
    return value


def read_horizon_gt(path: str | Path) -> HorizonGT:
    """Parse a HorizonGT .mat; BadSampleError (naming the file) when the file as a whole is unusable."""
    path = Path(path)
    try:
        struct = _in_child(_read_struct, path)
    except _ChildDied as died:
        raise BadSampleError(
            f"horizon ground truth {path} crashes scipy's MAT reader (it died of {died}): the file is damaged; "
            "replace it"
        ) from None
    names = getattr(getattr(struct, "dtype", None), "names", None)
    if not isinstance(struct, np.ndarray) or names is None:
        raise BadSampleError(
            f"horizon ground truth {path}: {STRUCT_NAME} is not a struct array with fields {', '.join(FIELDS)}"
        )
    missing = [f for f in FIELDS if f not in names]
    if missing:
        raise BadSampleError(
            f"horizon ground truth {path}: {STRUCT_NAME} lacks field(s) {', '.join(missing)} "
            f"(has {', '.join(names)}); it needs {', '.join(FIELDS)}"
        )
    if struct.ndim != 2 or min(struct.shape) != 1:
        shape = " x ".join(str(n) for n in struct.shape)
        raise BadSampleError(
            f"horizon ground truth {path}: {STRUCT_NAME} is a {shape} struct array; expected 1 x N, one entry per frame"
        )
    entries = struct.reshape(-1)
    lines = np.full((len(entries), 4), np.nan)
    problems: list[str | None] = []
    for i, entry in enumerate(entries):
        fields = [_scalar_field(entry, field) for field in FIELDS]
        lines[i] = [value for value, _ in fields]
        reasons = [reason for _, reason in fields if reason]
        if not reasons and lines[i, 3] == 0:
            reasons.append(f"the normal (Nx, Ny) = ({lines[i, 2]:g}, {lines[i, 3]:g}) leaves no side below the line")
        if reasons:
            lines[i] = np.nan
        problems.append("; ".join(reasons) or None)
    return HorizonGT(path, lines, tuple(problems))


@dataclass(frozen=True)
class VideoInfo:
    frame_count: int
    width: int
    height: int


def probe_video(path: Path) -> VideoInfo:
    """Frame count and size from the container, without decoding; BadSampleError if OpenCV cannot open it."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise BadSampleError(
                f"cannot open video {path}: OpenCV has no decoder for it or the file is damaged; "
                "re-encode it (e.g. ffmpeg -i in.avi -c:v mjpeg -q:v 2 out.avi) or remove it"
            )
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        width, height = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if count <= 0:  # no count in the container: count by demuxing (no colour conversion)
            count = sum(1 for _ in iter(capture.grab, False))
    finally:
        capture.release()
    if count == 0 or width <= 0 or height <= 0:
        raise BadSampleError(f"cannot read video {path}: OpenCV opens it but finds no frame; re-encode or remove it")
    return VideoInfo(count, width, height)


def _read_video(path: Path, num_frames: int, width: int, height: int) -> np.ndarray:
    """The first num_frames frames of a video resized to width x height: (num_frames, height, width, 3)
    uint8 RGB. BadSampleError when the video ends early."""
    frames = np.empty((num_frames, height, width, 3), np.uint8)
    capture = cv2.VideoCapture(str(path))
    try:
        for i in range(num_frames):
            ok, bgr = capture.read() if capture.isOpened() else (False, None)
            if not ok:
                raise BadSampleError(
                    f"cannot read video {path} to the end: frame {i + 1} of the {num_frames} used fails to "
                    "decode; re-encode or remove it"
                )
            if bgr.shape[:2] != (height, width):
                bgr = cv2.resize(bgr, (width, height), interpolation=cv2.INTER_AREA)
            cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB, dst=frames[i])
    finally:
        capture.release()
    return frames


def _decode_video(
    video: Path, truth: HorizonGT, info: VideoInfo, num_frames: int, width: int, height: int
) -> dict[str, np.ndarray]:
    """frames (n, H, W, 3) uint8 RGB and masks (n, H, W) bool (all False where the entry is bad)."""
    frames = _read_video(video, num_frames, width, height)
    masks = np.zeros((num_frames, height, width), bool)
    for i in np.flatnonzero(truth.good[:num_frames]):
        X, Y, Nx, Ny = truth.lines[i]
        masks[i] = horizon_mask(X, Y, Nx, Ny, src_width=info.width, src_height=info.height, width=width, height=height)
    return {"frames": frames, "masks": masks}


@DATASETS.register("smd")
class SMDVideos(ClipDataset):
    """Clips of the first `max_frames` frames of each video (None: all; the paper uses 300), as
    `ClipDataset`'s items. on_bad_sample="skip" is the default, for the distributed data's faults.
    label="rectangle" trains on `rectangle_mask` and keeps the exact sea as the exact label, which
    the evaluation scores as well; "horizon" trains on the exact sea."""

    layout = (
        f"<root>[/{VIS_FOLDER}]/{VIDEO_DIR}/*{VIDEO_SUFFIX} with {HORIZON_DIR}/<stem>_HorizonGT.mat beside {VIDEO_DIR}/"
    )

    def __init__(
        self,
        root: str | Path,
        split: Split = "train",
        clip_len: int = 4,
        width: Annotated[int, Range(1), Note("pixels")] = 320,
        height: Annotated[int, Range(1), Note("pixels")] = 240,
        clip_stride: int = 1,
        val_fraction: Fraction = 0.1,
        test_fraction: Fraction = 0.2,
        split_seed: Annotated[int, Range(0)] = 0,
        augment: bool | dict | None = False,
        max_frames: Annotated[int, Range(1)] | None = 300,
        label: Label = "horizon",
        on_bad_sample: BadSamplePolicy = "skip",
        cache: CacheMode = "memory",
        cache_dir: str | Path | None = None,
    ):
        super().__init__(clip_len, clip_stride, augment)
        check_arguments(SMDVideos.__init__, split=split)
        check_arguments(
            SMDVideos.__init__,
            "data.",
            width=width,
            height=height,
            max_frames=max_frames,
            label=label,
            on_bad_sample=on_bad_sample,
            cache=cache,
        )
        self.root, self.split = Path(root), split
        self.max_frames, self.label = max_frames, label
        self.folder = self._find_folder()
        self.bad_samples = BadSamples(on_bad_sample)
        pairs, problems = find_videos(self.folder)
        for problem in problems:
            self.bad_samples(problem)
        if not pairs:
            raise MissingDataError(
                f"no video in {self.folder / VIDEO_DIR} has a horizon ground truth in {self.folder / HORIZON_DIR}"
            )
        decode_cache = decode_cache_folder(cache, cache_dir)
        sizes = set()
        for name in split_sequences(self.folder, list(pairs), val_fraction, test_fraction, split_seed)[split]:
            sizes |= self._add_video(name, *pairs[name], width, height, decode_cache)
        self.bad_samples.report(f"{self.folder} ({split})")
        if small := upsized(sizes, (width, height)):  # warned, not refused, as the folder data set does
            log.warning("%s (%s): %s", self.folder, split, small)

    def _find_folder(self) -> Path:
        if not self.root.is_dir():
            raise MissingDataError(
                f"data.root={self.root} does not exist; point data.root at the SMD folder holding {VIS_FOLDER}"
            )
        folder = find_smd_folder(self.root)
        if folder is None:
            raise MissingDataError(
                f"no SMD on-board data under {self.root}: expected {VIDEO_DIR}/*.avi and {HORIZON_DIR}/*.mat in "
                f"{self.root}, {self.root / VIS_FOLDER} or {self.root / VIS_FOLDER / VIS_FOLDER}"
            )
        return folder

    def _add_video(
        self, name: str, video: Path, mat: Path, width: int, height: int, decode_cache: Path | None
    ) -> set[tuple[int, int]]:
        """Add a video's runs of good frames; returns its own (width, height), none where it is left out."""
        try:
            truth = read_horizon_gt(mat)
            info = probe_video(video)
            if info.frame_count != len(truth):
                raise BadSampleError(
                    f"video {video} has {info.frame_count} frames but its horizon ground truth {mat} has "
                    f"{len(truth)} entries (one per frame): they cannot be matched; the video is left out"
                )
        except BadSampleError as err:
            self.bad_samples(err)
            return set()
        used = len(truth) if self.max_frames is None else min(len(truth), self.max_frames)
        good = truth.good[:used]
        for i in np.flatnonzero(~good):
            self.bad_samples(
                BadSampleError(
                    f"horizon ground truth {mat}, frame {i + 1} (1-based): {truth.problems[i]}; "
                    f"the frame is left out and video {name} split there"
                )
            )
        key = f"smd_{file_signature([video, mat])}_{width}x{height}_f{self.max_frames or 'all'}"
        try:
            decoded = cached_arrays(key, lambda: _decode_video(video, truth, info, used, width, height), decode_cache)
        except BadSampleError as err:
            self.bad_samples(err)
            return set()
        masks, exact = decoded["masks"], None
        if self.label == "rectangle":  # the exact sea stays as the exact label
            masks, exact = np.stack([rectangle_mask(m) for m in masks]), masks
        for part in good_parts(DecodedSequence(name, decoded["frames"], masks, exact), good):
            self.add_sequence(part, self.bad_samples)
        return {(info.width, info.height)}

    @staticmethod
    def holds_data(root: str | Path) -> bool:
        folder = find_smd_folder(root) if root else None
        return folder is not None and bool(list_frames(folder / VIDEO_DIR, (VIDEO_SUFFIX,)))

    @staticmethod
    def synthesize(target: Path, **params) -> Path:
        from dflow.data.synthetic.smd import generate_synthetic_smd

        return generate_synthetic_smd(target, **params)

    @staticmethod
    def synthetic_version() -> int:
        from dflow.data.synthetic.smd import SYNTHETIC_SMD_VERSION

        return SYNTHETIC_SMD_VERSION
