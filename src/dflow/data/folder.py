"""The SPL folder layout: sequences of frames with one 8-bit mask per frame.

    <root>/<sequence>/frames/<stem>.png|jpg
    <root>/<sequence>/labels/<stem>.png        8-bit, nonzero = target
    <root>/splits.yaml                         optional: {train: [...], val: [...], test: [...]}

Without splits.yaml the sequences are split deterministically, by sequence and never by frame,
so no test frame has a near-duplicate neighbour in training. A sample is a clip of `clip_len`
consecutive frames labelled by the mask of its last frame, resized to the network's input.
"""

from __future__ import annotations

import logging
import random
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from dflow.data.clips import (
    BadSampleError,
    BadSamples,
    ClipDataset,
    DecodedSequence,
    cached_arrays,
    file_signature,
    good_runs,
)
from dflow.registry import DATASETS

log = logging.getLogger(__name__)

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Sequence:
    name: str
    frames: tuple[Path, ...]
    labels: tuple[Path, ...]


def natural_key(text: str) -> list:
    """Sort key that orders frame2 before frame10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def find_sequences(root: str | Path, label_dir: str = "labels") -> dict[str, Sequence]:
    """Every `<root>/<sequence>/frames` folder with its labels (from `label_dir`), frames in natural order."""
    root = Path(root)
    sequences: dict[str, Sequence] = {}
    if not root.is_dir():
        return sequences
    for seq_dir in sorted(root.iterdir(), key=lambda p: natural_key(p.name)):
        frames_dir = seq_dir / "frames"
        if not frames_dir.is_dir():
            continue
        frames = sorted(
            (p for p in frames_dir.iterdir() if p.suffix.lower() in FRAME_SUFFIXES),
            key=lambda p: natural_key(p.stem),
        )
        labels = []
        for frame in frames:
            label = seq_dir / label_dir / f"{frame.stem}.png"
            if not label.is_file():
                raise FileNotFoundError(
                    f"frame {frame} has no label: expected {label} (an 8-bit PNG, nonzero = target); "
                    "add it or remove the frame"
                )
            labels.append(label)
        stems = {p.stem for p in frames}
        orphans = sorted(p for p in (seq_dir / label_dir).glob("*.png") if p.stem not in stems)
        if orphans:
            raise FileNotFoundError(
                f"label {orphans[0]} has no frame in {frames_dir} ({len(orphans)} label(s) without a frame); "
                "add the frames or remove the labels"
            )
        if frames:
            sequences[seq_dir.name] = Sequence(seq_dir.name, tuple(frames), tuple(labels))
    return sequences


def split_sequences(
    root: str | Path, names: list[str], val_fraction: float = 0.2, test_fraction: float = 0.2, seed: int = 0
) -> dict[str, list[str]]:
    """Sequence names per split: from `<root>/splits.yaml` if present, else a seeded split by sequence."""
    splits_file = Path(root) / "splits.yaml"
    if splits_file.is_file():
        return _read_splits(splits_file, names)
    if len(names) < 3:
        raise ValueError(
            f"{root} has {len(names)} sequence(s); splitting by sequence needs at least 3 "
            f"(train, val, test), or write {splits_file} with keys train, val, test"
        )
    order = sorted(names, key=natural_key)
    random.Random(seed).shuffle(order)
    n_val = max(1, round(val_fraction * len(order)))
    n_test = max(1, round(test_fraction * len(order)))
    if n_val + n_test >= len(order):
        raise ValueError(
            f"val_fraction={val_fraction} and test_fraction={test_fraction} leave no training sequence "
            f"out of {len(order)} in {root}; lower them or write {splits_file}"
        )
    return {
        "val": sorted(order[:n_val], key=natural_key),
        "test": sorted(order[n_val : n_val + n_test], key=natural_key),
        "train": sorted(order[n_val + n_test :], key=natural_key),
    }


def _read_splits(path: Path, names: list[str]) -> dict[str, list[str]]:
    try:
        content = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{path} is not valid YAML: {err}") from None
    if not isinstance(content, dict):
        raise ValueError(f"{path} must be a mapping with keys {', '.join(SPLITS)}; got {type(content).__name__}")
    unknown_keys = set(content) - set(SPLITS)
    if unknown_keys:
        raise ValueError(f"{path}: unknown key(s) {sorted(unknown_keys)}; allowed: {', '.join(SPLITS)}")
    splits: dict[str, list[str]] = {}
    seen: dict[str, str] = {}
    for key in SPLITS:
        listed = content.get(key) or []
        if not isinstance(listed, list) or not all(isinstance(n, str) for n in listed):
            raise ValueError(f"{path}: key '{key}' must be a list of sequence names")
        for name in listed:
            if name not in names:
                raise ValueError(
                    f"{path}: '{key}' lists sequence '{name}', which {path.parent} does not have; "
                    f"known: {', '.join(names)}"
                )
            if name in seen:
                raise ValueError(
                    f"{path}: sequence '{name}' is in both '{seen[name]}' and '{key}'; a sequence belongs to one split"
                )
            seen[name] = key
        splits[key] = list(listed)
    return splits


def read_frame(path: Path, width: int, height: int) -> np.ndarray:
    """An image file -> (height, width, 3) uint8 RGB."""
    return _resize(_read_rgb(path), width, height, cv2.INTER_AREA)


def read_label(path: Path, width: int, height: int) -> np.ndarray:
    """An 8-bit mask file -> (height, width) bool, nonzero = target."""
    return _resize(_read_mask(path), width, height, cv2.INTER_NEAREST) > 0


def _resize(image: np.ndarray, width: int, height: int, interpolation: int) -> np.ndarray:
    if image.shape[:2] == (height, width):
        return image
    return cv2.resize(image, (width, height), interpolation=interpolation)


def _decode(path: Path, flags: int, what: str) -> np.ndarray:
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise BadSampleError(
            f"cannot read {what} {path}: empty, truncated or not an image OpenCV can decode; replace or remove it"
        )
    # OpenCV decodes a cut-off PNG or JPEG with at most a warning, filling the missing rows
    suffix = path.suffix.lower()
    if suffix == ".png" and not data[-12:].tobytes().endswith(b"IEND\xaeB`\x82"):
        raise BadSampleError(f"{what} {path} is truncated (the PNG has no end chunk); replace it")
    if suffix in (".jpg", ".jpeg") and b"\xff\xd9" not in data[-16:].tobytes():
        raise BadSampleError(f"{what} {path} is truncated (the JPEG has no end marker); replace it")
    return image


def _read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB at the file's own size."""
    return cv2.cvtColor(_decode(path, cv2.IMREAD_COLOR, "frame"), cv2.COLOR_BGR2RGB)


def _read_mask(path: Path) -> np.ndarray:
    """(H, W) uint8 at the file's own size; refuses anything that is not a one-channel 8-bit mask."""
    label = _decode(path, cv2.IMREAD_UNCHANGED, "label")
    if label.dtype != np.uint8:
        raise BadSampleError(f"label {path} is {label.dtype}; a label must be an 8-bit mask (nonzero = target)")
    if label.ndim == 3:
        if label.shape[2] == 4:
            label = label[..., :3]
        if not (label == label[..., :1]).all():
            raise BadSampleError(
                f"label {path} is a colour image, not a mask; save it as one 8-bit channel (nonzero = target)"
            )
        label = label[..., 0]
    return label


def _decode_pair(frame: Path, label: Path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """-> ((height, width, 3) uint8 RGB, (height, width) bool); BadSampleError names what is wrong."""
    rgb, mask = _read_rgb(frame), _read_mask(label)
    if rgb.shape[:2] != mask.shape:
        raise BadSampleError(
            f"label {label} is {mask.shape[1]}x{mask.shape[0]} but its frame {frame} is "
            f"{rgb.shape[1]}x{rgb.shape[0]}; a label must have its frame's size"
        )
    return _resize(rgb, width, height, cv2.INTER_AREA), _resize(mask, width, height, cv2.INTER_NEAREST) > 0


def exact_labels(seq: Sequence, exact_dir: str | None) -> tuple[Path, ...] | None:
    """The exact label of every frame of `seq` in `<sequence>/<exact_dir>/`, or None unless all exist."""
    if not exact_dir:
        return None
    paths = tuple(p.parent.parent / exact_dir / p.name for p in seq.labels)
    if paths == seq.labels or not all(p.is_file() for p in paths):
        return None
    return paths


def _decode_sequence(
    seq: Sequence, width: int, height: int, exact: tuple[Path, ...] | None = None
) -> dict[str, np.ndarray]:
    """Every frame and label of a sequence, decoded once: frames (N, H, W, 3) uint8, masks (N, H, W)
    bool, good (N,) bool (False where the pair could not be used; its pixels are zeros), and with
    `exact` label paths, exact (N, H, W) bool."""
    n = len(seq.frames)
    frames = np.zeros((n, height, width, 3), np.uint8)
    masks = np.zeros((n, height, width), bool)
    exact_masks = np.zeros((n, height, width), bool)
    good = np.zeros(n, bool)
    for i, (frame, label) in enumerate(zip(seq.frames, seq.labels, strict=True)):
        try:
            frames[i], masks[i] = _decode_pair(frame, label, width, height)
            if exact is not None:
                exact_masks[i] = _decode_pair(frame, exact[i], width, height)[1]
            good[i] = True
        except BadSampleError:
            pass
    arrays = {"frames": frames, "masks": masks, "good": good}
    if exact is not None:
        arrays["exact"] = exact_masks
    return arrays


@DATASETS.register("spl")
class SPLFolder(ClipDataset):
    """Clips from the SPL folder layout.

    item -> (clip: (T, 3, H, W) float RGB in [0, 1], mask: (1, H, W) float in {0, 1})

    `label_dir="exact"` trains on the exact labels the synthetic set writes beside the weak ones;
    otherwise, where every sequence of the split has them in `<sequence>/<exact_dir>/`, they are
    read too and the evaluation scores Dice against them as well.
    With `on_bad_sample="skip"` a bad frame is left out and its sequence split there, so no clip
    spans the gap.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        clip_len: int = 4,
        width: int = 320,
        height: int = 240,
        clip_stride: int = 1,
        val_fraction: float = 0.2,
        test_fraction: float = 0.2,
        split_seed: int = 0,
        augment: bool | dict | None = False,
        label_dir: str = "labels",
        exact_dir: str | None = "exact",
        on_bad_sample: str = "error",
        cache: str = "memory",
        cache_dir: str | Path | None = None,
    ):
        super().__init__(clip_len, clip_stride, augment)
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}; got {split!r}")
        if cache not in ("memory", "disk"):
            raise ValueError(f"data.cache must be 'memory' or 'disk'; got {cache!r}")
        self.root = Path(root)
        self.split = split
        if not self.root.is_dir():
            raise FileNotFoundError(f"data.root={self.root} does not exist; point data.root at a folder of sequences")
        sequences = find_sequences(self.root, label_dir)
        if not sequences:
            raise FileNotFoundError(
                f"no sequences under {self.root}: expected <root>/<sequence>/frames/*.png|jpg with labels in "
                f"<root>/<sequence>/{label_dir}/"
            )
        self.bad_samples = BadSamples(on_bad_sample)
        decode_cache = Path(cache_dir).expanduser() / "decoded" if cache == "disk" and cache_dir else None
        names = split_sequences(self.root, list(sequences), val_fraction, test_fraction, split_seed)[split]
        exact = {name: exact_labels(sequences[name], exact_dir) for name in names}
        if not all(paths is not None for paths in exact.values()):
            exact = dict.fromkeys(names)
        for name in names:
            seq = sequences[name]
            sources = seq.frames + seq.labels + (exact[name] or ())
            key = f"spl_{file_signature(sources)}_{width}x{height}"
            decoded = cached_arrays(
                key, lambda s=seq, e=exact[name]: _decode_sequence(s, width, height, e), decode_cache
            )
            for i in np.flatnonzero(~np.asarray(decoded["good"])):
                try:  # decode the bad pair again for its message: raises or counts it
                    _decode_pair(seq.frames[i], seq.labels[i], width, height)
                    if exact[name] is not None:
                        _decode_pair(seq.frames[i], exact[name][i], width, height)
                except BadSampleError as err:
                    self.bad_samples(err)
            runs = good_runs(np.asarray(decoded["good"]))
            for start, stop in runs:
                label = name if (start, stop) == (0, len(seq.frames)) else f"{name}[{start}:{stop}]"
                frames, masks = decoded["frames"][start:stop], decoded["masks"][start:stop]
                exact_masks = decoded["exact"][start:stop] if "exact" in decoded else None
                self.add_sequence(DecodedSequence(label, frames, masks, exact_masks), self.bad_samples)
        self.bad_samples.report(f"{self.root} ({split})")

    @staticmethod
    def holds_data(root: str | Path) -> bool:
        return bool(root) and bool(find_sequences(root))

    @staticmethod
    def synthesize(target: Path, **params) -> Path:
        from dflow.data.synthetic import generate_synthetic_spl

        return generate_synthetic_spl(target, **params)

    @staticmethod
    def synthetic_version() -> int:
        from dflow.data.synthetic import SYNTHETIC_VERSION

        return SYNTHETIC_VERSION
