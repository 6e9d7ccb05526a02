"""What every data set shares: decoded sequences, clips over them, decode-once caching, and the
policy for bad samples.

A data set decodes each sequence once into arrays at the network's resolution,

    frames: (N, H, W, 3) uint8 RGB      masks: (N, H, W) bool, True = target

and `ClipDataset` serves clips of `clip_len` consecutive frames labelled by the last frame's mask.
With `cache="disk"` the decoded arrays are also written under a cache folder (keyed by the source
files, their sizes and times, and the resolution) and memory-mapped, so later runs skip decoding.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from dflow.data.augment import build_augment

log = logging.getLogger(__name__)

BAD_SAMPLE_POLICIES = ("error", "skip")
CACHE_MODES = ("memory", "disk")


class BadSampleError(ValueError):
    """A file of a data set cannot be used as it is; the message names the file and the fix."""


class BadSamples:
    """Applies `data.on_bad_sample`: raise at the first bad file, or skip it and count it."""

    def __init__(self, policy: str = "error"):
        if policy not in BAD_SAMPLE_POLICIES:
            raise ValueError(f"data.on_bad_sample must be one of {', '.join(BAD_SAMPLE_POLICIES)}; got {policy!r}")
        self.policy = policy
        self.skipped: list[str] = []

    def __call__(self, error: BadSampleError) -> None:
        if self.policy == "error":
            raise error
        self.skipped.append(str(error))
        log.warning("skipped (data.on_bad_sample=skip): %s", error)

    def report(self, what: str) -> None:
        if self.skipped:
            log.warning("%s: %d bad sample(s) skipped", what, len(self.skipped))


@dataclass
class DecodedSequence:
    name: str
    frames: np.ndarray  # (N, H, W, 3) uint8 RGB
    masks: np.ndarray  # (N, H, W) bool
    exact: np.ndarray | None = None  # (N, H, W) bool: exact labels, where the data set has them


def file_signature(paths: Iterable[Path]) -> str:
    """A key that changes when any of the files changes (path, size, modification time)."""
    digest = hashlib.sha1()
    for path in paths:
        stat = Path(path).stat()
        digest.update(f"{Path(path).resolve()}|{stat.st_size}|{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


def cached_arrays(
    key: str, decode: Callable[[], dict[str, np.ndarray]], cache_dir: Path | None
) -> dict[str, np.ndarray]:
    """decode() once; with a cache_dir, keep each array as `<cache_dir>/<key>.<name>.npy`
    (memory-mapped on later loads) and a `<key>.done` marker written last."""
    if cache_dir is None:
        return decode()
    folder = Path(cache_dir).expanduser()
    done = folder / f"{key}.done"
    if done.is_file():
        try:
            names = done.read_text().split()
            return {name: np.load(folder / f"{key}.{name}.npy", mmap_mode="r") for name in names}
        except (ValueError, OSError):
            log.warning("decode cache %s is unreadable: decoding again", done)
    arrays = decode()
    folder.mkdir(parents=True, exist_ok=True)
    for name, array in arrays.items():
        # write then rename, so a killed run never leaves a truncated cache file behind
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npy.tmp")
        try:
            with os.fdopen(fd, "wb") as handle:
                np.save(handle, array)
            os.replace(tmp, folder / f"{key}.{name}.npy")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    done.write_text(" ".join(arrays))
    return {name: np.load(folder / f"{key}.{name}.npy", mmap_mode="r") for name in arrays}


def good_runs(good: np.ndarray) -> list[tuple[int, int]]:
    """The runs [start, stop) of consecutive True entries of a (N,) bool array."""
    runs, start = [], None
    for i, ok in enumerate(list(good) + [False]):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            runs.append((start, i))
            start = None
    return runs


class ClipDataset(Dataset):
    """Clips over decoded sequences.

    item -> (clip: (T, 3, H, W) float RGB in [0, 1], mask: (1, H, W) float in {0, 1})

    With `return_info` (the data module sets it for val and test) an item is (clip, mask, info),
    info = {"sequence": index, "end": index of the clip's last frame in it, "exact": (1, H, W)
    exact label where every sequence has one}: what the evaluation callbacks need to score
    exact labels and agreement between consecutive frames.
    """

    def __init__(self, clip_len: int, clip_stride: int = 1, augment: bool | dict | None = False):
        if clip_len < 1 or clip_stride < 1:
            raise ValueError(f"data.clip_len and data.clip_stride must be >= 1; got {clip_len} and {clip_stride}")
        self.clip_len = clip_len
        self.clip_stride = clip_stride
        self.augment = build_augment(augment)
        self.sequences: list[DecodedSequence] = []
        self.clips: list[tuple[int, int]] = []  # (sequence index, index of the clip's last frame)
        self.return_info = False

    @property
    def sequence_names(self) -> list[str]:
        return [s.name for s in self.sequences]

    @property
    def has_exact(self) -> bool:
        """Whether every sequence carries exact labels."""
        return bool(self.sequences) and all(s.exact is not None for s in self.sequences)

    def add_sequence(self, sequence: DecodedSequence, bad: BadSamples | None = None) -> None:
        """Add a decoded sequence's clips; one shorter than clip_len is a bad sample (raised or
        skipped and counted by `bad`)."""
        n = len(sequence.frames)
        if len(sequence.masks) != n:
            raise BadSampleError(
                f"sequence {sequence.name} has {n} frames but {len(sequence.masks)} masks; each frame needs one"
            )
        if n < self.clip_len:
            error = BadSampleError(
                f"sequence {sequence.name} has {n} frames, fewer than data.clip_len={self.clip_len}, so it gives "
                "no clip; lower data.clip_len, or set data.on_bad_sample=skip to leave it out"
            )
            (bad or BadSamples("skip"))(error)
            return
        index = len(self.sequences)
        self.sequences.append(sequence)
        self.clips.extend((index, end) for end in range(self.clip_len - 1, n, self.clip_stride))

    def __len__(self) -> int:
        return len(self.clips)

    def __getitem__(self, i: int) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, dict[str, Tensor | int]]:
        seq_index, end = self.clips[i]
        sequence = self.sequences[seq_index]
        # np.array copies: the frames may be a read-only memory map
        frames = torch.from_numpy(np.array(sequence.frames[end - self.clip_len + 1 : end + 1]))
        clip = frames.permute(0, 3, 1, 2).float().div_(255)
        mask = torch.from_numpy(np.asarray(sequence.masks[end], dtype=np.float32)).unsqueeze(0)
        if self.augment is not None:
            clip, mask = self.augment(clip, mask)
        if not self.return_info:
            return clip, mask
        info: dict[str, Tensor | int] = {"sequence": seq_index, "end": end}
        if self.has_exact:
            info["exact"] = torch.from_numpy(np.asarray(sequence.exact[end], dtype=np.float32)).unsqueeze(0)
        return clip, mask, info
