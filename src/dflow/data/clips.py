"""What every data set shares: sequences decoded once at the network's resolution, clips over
them, the decode cache and the policy for bad samples. `ClipDataset` is also the contract of every
data set registered in `DATASETS`, the built-in ones and plugins'.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, ClassVar, Literal

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from dflow.config.schema import Note, Range, check_value, choices
from dflow.data.augment import build_augment
from dflow.errors import ConfigError, DataError

log = logging.getLogger(__name__)

# the splits a data set is built for, and those dflow.eval scores (the held-out ones)
Split = Literal["train", "val", "test"]
EvalSplit = Literal["val", "test"]
SPLITS, EVAL_SPLITS = choices(Split), choices(EvalSplit)
# what a data set's keys allow, declared once for every data set's signature
BadSamplePolicy = Literal["error", "skip"]
LabelEvery = Annotated[int, Range(1), Note("keep every N-th frame's training label")]  # data.train_label_every
CacheMode = Literal["memory", "disk"]
Fraction = Annotated[float, Range(0, below=1)]  # of a data set's sequences (val_fraction, test_fraction)
# which frames of a clip an item carries masks for: the last (the paper's one-step prediction) or
# every frame (training on every frame, task.supervise=every)
ClipMasks = Literal["last", "every"]


class BadSampleError(DataError):
    """A file of a data set cannot be used as it is; the message names the file and the fix."""


def too_short(name: str, frames: int, clip_len: int) -> BadSampleError:
    """A sequence of fewer frames than one clip: a bad sample to the loader, a problem to `dflow data check`."""
    return BadSampleError(
        f"sequence {name} has {frames} frames, fewer than data.clip_len={clip_len}, so it gives "
        "no clip; lower data.clip_len, or set data.on_bad_sample=skip to leave it out"
    )


class MissingDataError(DataError, FileNotFoundError):
    """A data folder or file that is not where data.root and the layout say it is."""


class BadSamples:
    """Applies `data.on_bad_sample`: raise at the first bad file, or skip it and count it."""

    def __init__(self, policy: str = "error"):
        check_value("data.on_bad_sample", policy, BadSamplePolicy)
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
    labelled: np.ndarray | None = None  # (N,) bool: frames that carry a label (None: every frame)

    @property
    def is_labelled(self) -> np.ndarray:
        """(N,) bool: which frames carry a label (their masks and exact labels count)."""
        return np.ones(len(self.frames), bool) if self.labelled is None else np.asarray(self.labelled, bool)


def target_fraction(sequences: Iterable[DecodedSequence]) -> float:
    """The target's share of the labelled frames' pixels over these sequences (0 where they hold none)."""
    target = pixels = 0
    for sequence in sequences:
        labelled = sequence.is_labelled
        masks = sequence.masks if labelled.all() else np.asarray(sequence.masks)[labelled]
        target += int(np.count_nonzero(masks))
        pixels += int(labelled.sum()) * sequence.masks[0].size
    return target / pixels if pixels else 0.0


def file_signature(paths: Iterable[Path]) -> str:
    """A key that changes when any of the files changes (path, size, modification time)."""
    digest = hashlib.sha1()
    for path in paths:
        stat = Path(path).stat()
        digest.update(f"{Path(path).resolve()}|{stat.st_size}|{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


def decode_cache_folder(cache: CacheMode, cache_dir: str | Path | None) -> Path | None:
    """Where `data.cache=disk` keeps decoded arrays: `<cache_dir>/decoded`; None keeps them in memory."""
    return Path(cache_dir).expanduser() / "decoded" if cache == "disk" and cache_dir else None


def cached_arrays(
    key: str, decode: Callable[[], dict[str, np.ndarray]], cache_dir: Path | None
) -> dict[str, np.ndarray]:
    """decode() once; with a cache_dir, keep each array as `<cache_dir>/<key>.<name>.npy`
    (memory-mapped on later loads) and a `<key>.done` marker, written last, that lists each
    array's name, shape and dtype. An entry that does not match its marker is decoded again."""
    if cache_dir is None:
        return decode()
    folder = Path(cache_dir).expanduser()
    done = folder / f"{key}.done"
    if done.is_file():
        try:
            return _load_entry(folder, key, json.loads(done.read_text()))
        except Exception:  # a damaged entry fails in many ways, and decoding again is always safe
            log.warning("decode cache %s is unreadable: decoding again", done)
    arrays = decode()
    marker = {name: {"shape": list(a.shape), "dtype": a.dtype.str} for name, a in arrays.items()}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for name, array in arrays.items():
            _write_atomically(folder / f"{key}.{name}.npy", lambda handle, a=array: np.save(handle, a))
        _write_atomically(done, lambda handle: handle.write(json.dumps(marker).encode()))
    except BaseException as err:  # a full disk, or Ctrl-C: leave no half-written entry behind
        for path in [done, *(folder / f"{key}.{name}.npy" for name in arrays)]:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise DataError(
                f"cannot write the decode cache in {folder}: {err.strerror or err}; free space there, point "
                "paths.cache_dir elsewhere, or set data.cache=memory"
            ) from None
        raise
    return _load_entry(folder, key, marker)


def _write_atomically(path: Path, write: Callable) -> None:
    # write then rename, so a killed run never leaves a truncated cache file behind
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load_entry(folder: Path, key: str, marker: dict) -> dict[str, np.ndarray]:
    """The arrays a `.done` marker lists, memory-mapped; ValueError unless each has its listed shape and dtype."""
    arrays = {}
    for name, meta in marker.items():
        array = np.load(folder / f"{key}.{name}.npy", mmap_mode="r")
        if list(array.shape) != meta["shape"] or array.dtype.str != meta["dtype"]:
            raise ValueError(f"{key}.{name}.npy is not the array its marker lists")
        arrays[name] = array
    return arrays


def good_parts(sequence: DecodedSequence, good: np.ndarray) -> list[DecodedSequence]:
    """The runs of good frames ((N,) bool) of a sequence as sequences of their own, named
    `<name>[start:stop]` unless a run is the whole: no clip spans a bad frame."""
    edges = np.flatnonzero(np.diff(np.concatenate([[False], np.asarray(good, bool), [False]]).astype(np.int8)))
    parts = []
    for start, stop in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        name = sequence.name if (start, stop) == (0, len(good)) else f"{sequence.name}[{start}:{stop}]"
        arrays = (sequence.frames, sequence.masks, sequence.exact, sequence.labelled)
        parts.append(DecodedSequence(name, *(None if a is None else a[start:stop] for a in arrays)))
    return parts


def labels_every(labelled: np.ndarray, every: int) -> np.ndarray:
    """`labelled` (N,) bool with the labels of every `every`-th frame kept only, from the first."""
    return labelled & (np.arange(len(labelled)) % every == 0)


def clip_ends(
    labelled: np.ndarray, clip_len: int, clip_stride: int = 1, masks: ClipMasks = "last", streamed: bool = False
) -> list[int]:
    """The last frames of a sequence's clips, its frames labelled as `labelled` (N,) bool: one every
    clip_stride frames from the first full clip, those of them that can be scored where frames are
    unlabelled (see ClipDataset's docstring); streamed clips are all kept."""
    labelled = np.asarray(labelled, bool)
    ends = range(clip_len - 1, len(labelled), clip_stride)
    if streamed or labelled.all():
        return list(ends)
    if masks == "every":
        return [end for end in ends if labelled[end - clip_len + 1 : end + 1].any()]
    kept: list[int] = []  # labelled ends, at least clip_stride frames apart
    for end in np.flatnonzero(labelled[clip_len - 1 :]) + clip_len - 1:
        if not kept or end - kept[-1] >= clip_stride:
            kept.append(int(end))
    return kept


def _check_clip_shape(len_key: str, clip_len: int, clip_stride: int) -> None:
    for key, value in ((len_key, clip_len), ("data.clip_stride", clip_stride)):
        if value < 1:
            raise ConfigError(key, f"must be >= 1; got {value}")


class ClipDataset(Dataset):
    """Clips over decoded sequences, and the contract of a registered data set.

    item -> (clip (T, 3, H, W) float RGB in [0, 1], mask (1, H, W) float in {0, 1}, or every
    frame's (T, 1, H, W) with clip_masks="every"). A registered data set subclasses it: its
    `__init__(root, split, *, clip_len, width, height, clip_stride, augment, cache_dir, ...)` takes
    what the data module passes and the data config's other keys, calls `add_sequence` for each
    decoded sequence of the split, implements the static methods below and counts skips in `bad_samples`.

    Items add a dict: with `return_info` (val, test) {"sequence": index, "end": the clip's last
    frame, "exact": (1, H, W) where every sequence has exact labels}; asked for as (index, draw
    seed, starts), as `dflow.data.streams` does, {"start": the clip begins its sequence (the state
    is reset), "first": its first frame (for the warm-up)}. Sparse labels: a clip scored by its last
    frame ends on a labelled frame; a training clip with every frame's mask needs one labelled
    frame, a streamed one none; training items then carry {"labelled": (T,) or (1,) bool}, the
    frames the loss may be taken on.
    """

    def __init__(self, clip_len: int, clip_stride: int = 1, augment: bool | dict | None = False):
        _check_clip_shape("data.clip_len", clip_len, clip_stride)
        self.clip_len = clip_len
        self.clip_stride = clip_stride
        self.augment = build_augment(augment)
        self.sequences: list[DecodedSequence] = []
        self.clips: list[tuple[int, int]] = []  # (sequence index, index of the clip's last frame)
        self.return_info = False
        self._clip_masks: ClipMasks = "last"
        self._streamed = False
        self.sparse = False  # whether some frame of some sequence has no label
        self.bad_samples = BadSamples("error")

    layout: ClassVar[str] = "the data set's files"  # what `holds_data` looks for, for the error without them

    @staticmethod
    def holds_data(root: str | Path) -> bool:
        """Whether the folder `root` holds this data set's files."""
        raise NotImplementedError

    @staticmethod
    def synthesize(target: Path, **params) -> Path:
        """Write the synthetic stand-in with `params` (the data config's `synthetic`) under `target`."""
        raise NotImplementedError

    @staticmethod
    def synthetic_version() -> int:
        """The version of the synthetic stand-in's generator (a new one renders a new cache folder)."""
        raise NotImplementedError

    @property
    def sequence_names(self) -> list[str]:
        return [s.name for s in self.sequences]

    @property
    def has_exact(self) -> bool:
        """Whether every sequence carries exact labels."""
        return bool(self.sequences) and all(s.exact is not None for s in self.sequences)

    @property
    def clip_masks(self) -> ClipMasks:
        return self._clip_masks

    @clip_masks.setter
    def clip_masks(self, value: ClipMasks) -> None:
        self._clip_masks = value
        self._build_clips()

    @property
    def streamed(self) -> bool:
        """Whether the clips are served as stream batches (every clip kept, labelled or not)."""
        return self._streamed

    @streamed.setter
    def streamed(self, value: bool) -> None:
        self._streamed = bool(value)
        self._build_clips()

    def keep_labels_every(self, every: int) -> None:
        """Keep the labels of every `every`-th frame of each sequence only (from its first), as a
        recording labelled that sparsely would have them."""
        check_value("data.train_label_every", every, LabelEvery)
        for sequence in self.sequences:
            sequence.labelled = labels_every(sequence.is_labelled, every)
        self._build_clips()

    def add_sequence(self, sequence: DecodedSequence, bad: BadSamples | None = None) -> None:
        """Add a decoded sequence's clips; one shorter than clip_len is a bad sample (raised or
        skipped and counted by `bad`)."""
        n = len(sequence.frames)
        if len(sequence.masks) != n:
            raise BadSampleError(
                f"sequence {sequence.name} has {n} frames but {len(sequence.masks)} masks; each frame needs one"
            )
        if n < self.clip_len:
            (bad or BadSamples("skip"))(too_short(sequence.name, n, self.clip_len))
            return
        index = len(self.sequences)
        self.sequences.append(sequence)
        self.clips.extend((index, end) for end in self._clip_ends(sequence))
        self.sparse = self.sparse or not sequence.is_labelled.all()

    def _clip_ends(self, sequence: DecodedSequence) -> list[int]:
        return clip_ends(sequence.is_labelled, self.clip_len, self.clip_stride, self._clip_masks, self._streamed)

    def _build_clips(self) -> None:
        self.sparse = any(not s.is_labelled.all() for s in self.sequences)
        self.clips = [(i, end) for i, s in enumerate(self.sequences) for end in self._clip_ends(s)]

    def lengthen_clips(self, clip_len: int, clip_stride: int) -> list[str]:
        """Serve clips of clip_len frames, clip_stride apart, from the sequences added so far (the
        data module's `data.train_clip_len` for training); returns the names of the sequences now too
        short to give one."""
        _check_clip_shape("data.train_clip_len", clip_len, clip_stride)
        self.clip_len, self.clip_stride = clip_len, clip_stride
        self._build_clips()
        return [s.name for s in self.sequences if len(s.frames) < clip_len]

    def __len__(self) -> int:
        return len(self.clips)

    # the training sampler may give (index, draw seed): the clip's augmentation then depends on
    # that seed alone, not on what else drew random numbers before (a resumed run, a worker)
    takes_draw_seeds: ClassVar[bool] = True

    def __getitem__(
        self, item: int | tuple[int, int] | tuple[int, int, bool]
    ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, dict[str, Tensor | int | bool]]:
        item = item if isinstance(item, tuple) else (item,)
        i, draw_seed, starts = (*item, None, None)[:3]
        seq_index, end = self.clips[i]
        sequence = self.sequences[seq_index]
        first = end - self.clip_len + 1
        # np.array copies: the frames may be a read-only memory map
        frames = torch.from_numpy(np.array(sequence.frames[first : end + 1]))
        clip = frames.permute(0, 3, 1, 2).float().div_(255)
        every = self.clip_masks == "every"
        scored = slice(first, end + 1) if every else slice(end, end + 1)  # the frames `mask` holds
        mask = _float(sequence.masks[scored]).unsqueeze(1) if every else _float(sequence.masks[scored])
        if self.augment is not None:
            generator = None if draw_seed is None else torch.Generator().manual_seed(draw_seed)
            clip, mask = self.augment(clip, mask, generator)
        if self.return_info and starts is None:
            info: dict[str, Tensor | int | bool] = {"sequence": seq_index, "end": end}
            if self.has_exact:
                info["exact"] = _float(sequence.exact[end : end + 1])
            return clip, mask, info
        info = {} if starts is None else {"start": bool(starts), "first": first}
        if self.sparse and not self.return_info:  # which frames of `mask` the loss may be taken on
            info["labelled"] = torch.from_numpy(np.array(sequence.is_labelled[scored], dtype=bool))
        return (clip, mask, info) if info else (clip, mask)


def _float(masks: np.ndarray) -> Tensor:
    return torch.from_numpy(np.asarray(masks, dtype=np.float32))
