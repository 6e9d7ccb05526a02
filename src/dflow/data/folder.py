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
import torch
import yaml
from torch import Tensor
from torch.utils.data import Dataset

from dflow.registry import DATASETS

log = logging.getLogger(__name__)

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Sequence:
    name: str
    frames: tuple[Path, ...]
    labels: tuple[Path, ...]


def _natural_key(text: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def find_sequences(root: str | Path) -> dict[str, Sequence]:
    """Every `<root>/<sequence>/frames` folder with its labels, frames in natural order."""
    root = Path(root)
    sequences: dict[str, Sequence] = {}
    if not root.is_dir():
        return sequences
    for seq_dir in sorted(root.iterdir(), key=lambda p: _natural_key(p.name)):
        frames_dir = seq_dir / "frames"
        if not frames_dir.is_dir():
            continue
        frames = sorted(
            (p for p in frames_dir.iterdir() if p.suffix.lower() in FRAME_SUFFIXES),
            key=lambda p: _natural_key(p.stem),
        )
        labels = []
        for frame in frames:
            label = seq_dir / "labels" / f"{frame.stem}.png"
            if not label.is_file():
                raise FileNotFoundError(
                    f"frame {frame} has no label: expected {label} (an 8-bit PNG, nonzero = target); "
                    "add it or remove the frame"
                )
            labels.append(label)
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
    order = sorted(names, key=_natural_key)
    random.Random(seed).shuffle(order)
    n_val = max(1, round(val_fraction * len(order)))
    n_test = max(1, round(test_fraction * len(order)))
    if n_val + n_test >= len(order):
        raise ValueError(
            f"val_fraction={val_fraction} and test_fraction={test_fraction} leave no training sequence "
            f"out of {len(order)} in {root}; lower them or write {splits_file}"
        )
    return {
        "val": sorted(order[:n_val], key=_natural_key),
        "test": sorted(order[n_val : n_val + n_test], key=_natural_key),
        "train": sorted(order[n_val + n_test :], key=_natural_key),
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
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"cannot read frame {path}: not an image OpenCV can decode; replace or remove it")
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.shape[:2] != (height, width):
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    return image


def read_label(path: Path, width: int, height: int) -> np.ndarray:
    """An 8-bit mask file -> (height, width) bool, nonzero = target."""
    label = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if label is None:
        raise ValueError(f"cannot read label {path}: not an image OpenCV can decode; replace or remove it")
    if label.dtype != np.uint8:
        raise ValueError(f"label {path} is {label.dtype}; labels must be 8-bit (nonzero = target)")
    if label.ndim == 3:
        label = label.max(axis=2)
    if label.shape != (height, width):
        label = cv2.resize(label, (width, height), interpolation=cv2.INTER_NEAREST)
    return label > 0


@DATASETS.register("spl")
class SPLFolder(Dataset):
    """Clips from the SPL folder layout.

    item -> (clip: (T, 3, H, W) float RGB in [0, 1], mask: (1, H, W) float in {0, 1})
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
        augment: bool = False,
    ):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}; got {split!r}")
        if clip_len < 1 or clip_stride < 1:
            raise ValueError(f"clip_len and clip_stride must be >= 1; got {clip_len} and {clip_stride}")
        self.root = Path(root)
        self.split = split
        self.clip_len = clip_len
        self.augment = augment
        sequences = find_sequences(self.root)
        if not sequences:
            raise FileNotFoundError(f"no sequences under {self.root}: expected <root>/<sequence>/frames/*.png|jpg")
        names = split_sequences(self.root, list(sequences), val_fraction, test_fraction, split_seed)[split]
        self.sequence_names = names
        self.frames: list[np.ndarray] = []  # per sequence: (N, H, W, 3) uint8
        self.labels: list[np.ndarray] = []  # per sequence: (N, H, W) bool
        self.clips: list[tuple[int, int]] = []  # (sequence index, index of the clip's last frame)
        for name in names:
            seq = sequences[name]
            if len(seq.frames) < clip_len:
                log.warning(
                    "sequence %s has %d frames, fewer than clip_len=%d: skipped", seq.name, len(seq.frames), clip_len
                )
                continue
            index = len(self.frames)
            self.frames.append(np.stack([read_frame(p, width, height) for p in seq.frames]))
            self.labels.append(np.stack([read_label(p, width, height) for p in seq.labels]))
            self.clips.extend((index, end) for end in range(clip_len - 1, len(seq.frames), clip_stride))

    def __len__(self) -> int:
        return len(self.clips)

    def __getitem__(self, i: int) -> tuple[Tensor, Tensor]:
        seq, end = self.clips[i]
        frames = torch.from_numpy(self.frames[seq][end - self.clip_len + 1 : end + 1])
        clip = frames.permute(0, 3, 1, 2).float().div_(255)
        mask = torch.from_numpy(self.labels[seq][end]).unsqueeze(0).float()
        if self.augment:
            clip, mask = augment_clip(clip, mask)
        return clip, mask


def augment_clip(clip: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """One random flip and lighting change for the whole clip, so it stays temporally coherent.

    clip: (T, 3, H, W) in [0, 1], mask: (1, H, W) -> the same shapes.
    """
    if torch.rand(()) < 0.5:
        clip, mask = clip.flip(-1), mask.flip(-1)
    gain = 0.7 + 0.6 * torch.rand(())
    colour_cast = 1 + 0.1 * (torch.rand(3, 1, 1) - 0.5)
    return (clip * gain * colour_cast).clamp_(0, 1), mask
