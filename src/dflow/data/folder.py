"""The SPL folder layout: sequences of frames with one 8-bit mask per frame.

    <root>/<sequence>/frames/<stem>.png|jpg
    <root>/<sequence>/labels/<stem>.png        8-bit, nonzero = target; may be left out for some frames
    <root>/splits.yaml                         optional: {train: [...], val: [...], test: [...]}

Without splits.yaml the sequences are split by sequence, never by frame, so no test frame has a
near-duplicate neighbour in training. An unlabelled frame is streamed through (the state carries
over it) and never scored.
"""

from __future__ import annotations

import contextlib
import logging
import random
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
import yaml

from dflow.config.schema import Range, check_arguments
from dflow.data.clips import (
    SPLITS,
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
from dflow.data.frame_size import upsized
from dflow.data.progress import StepProgress
from dflow.errors import DataError
from dflow.registry import DATASETS

log = logging.getLogger(__name__)

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"  # the IEND chunk's type and CRC: the last bytes of every complete PNG
JPEG_SIGNATURE = b"\xff\xd8\xff"
JPEG_END = b"\xff\xd9"
MASK_VALUES = ({0, 255}, {0, 1})  # what a label holds: either pair, or one of its values


Labels = tuple[Path | None, ...]  # a sequence's label files, None where a frame is unlabelled


@dataclass(frozen=True)
class Sequence:
    name: str
    frames: tuple[Path, ...]
    labels: Labels


def natural_key(text: str) -> list:
    """Sort key that orders frame2 before frame10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def list_frames(frames_dir: Path, suffixes: tuple[str, ...] = FRAME_SUFFIXES) -> list[Path]:
    """A folder's files with one of `suffixes` (any case) in natural order; by default a frames/ folder's frames."""
    frames = (p for p in frames_dir.iterdir() if p.suffix.lower() in suffixes and p.is_file())
    return sorted(frames, key=lambda p: natural_key(p.stem))


def sequence_folders(root: str | Path) -> list[Path]:
    """Every `<root>/<sequence>` folder that has a frames/ folder, in natural order."""
    root = Path(root)
    if not root.is_dir():
        return []
    return [p for p in sorted(root.iterdir(), key=lambda p: natural_key(p.name)) if (p / "frames").is_dir()]


def find_sequences(root: str | Path, label_dir: str = "labels") -> dict[str, Sequence]:
    """Every `<root>/<sequence>/frames` folder that holds frames, with its labels from `label_dir`."""
    sequences = (_read_sequence(seq_dir, label_dir) for seq_dir in sequence_folders(root))
    return {sequence.name: sequence for sequence in sequences if sequence.frames}


def _read_sequence(seq_dir: Path, label_dir: str) -> Sequence:
    """One sequence folder's frames and labels; a sequence with frames needs one labelled frame."""
    frames = list_frames(seq_dir / "frames")
    labels_dir = seq_dir / label_dir
    refuse_shared_stems(frames, labels_dir)
    found = label_files(labels_dir)
    labels = tuple(found.get(p.stem) for p in frames)
    stems = {p.stem for p in frames}
    # any .png entry names a frame, a folder too: one without its frame is refused, not skipped
    entries = labels_dir.iterdir() if labels_dir.is_dir() else ()
    orphans = sorted(p for p in entries if p.suffix.lower() == ".png" and p.stem not in stems)
    if orphans:
        raise MissingDataError(
            f"label {orphans[0]} has no frame in {seq_dir / 'frames'} ({len(orphans)} label(s) without a frame); "
            "add the frames or remove the labels"
        )
    if frames and not any(labels):
        raise MissingDataError(
            f"sequence {seq_dir} has no labelled frame: expected {labels_dir}/<frame stem>.png (an 8-bit "
            "PNG, nonzero = target) for some of its frames; label some, or move the sequence out of the root"
        )
    return Sequence(seq_dir.name, tuple(frames), labels)


def label_files(labels_dir: Path) -> dict[str, Path]:
    """Stem -> label file of a labels/ folder: its .png files, the suffix in any case as frames'."""
    found: dict[str, Path] = {}
    for label in list_frames(labels_dir, (".png",)) if labels_dir.is_dir() else ():
        if found.setdefault(label.stem, label) is not label:  # 0.png beside 0.PNG: which one is meant
            raise DataError(f"labels {found[label.stem]} and {label} share the stem '{label.stem}'; keep one of them")
    return found


def refuse_shared_stems(frames: list[Path], labels_dir: Path, what: str = "label") -> None:
    """DataError naming two frames of one sequence with the same stem, as both would take one label
    (`what`: "mask" for dflow predict's masks, named alike)."""
    seen: dict[str, Path] = {}
    for frame in frames:
        first = seen.setdefault(frame.stem, frame)
        if first is not frame:
            raise DataError(
                f"frames {first} and {frame} share the stem '{frame.stem}', so both would take the {what} "
                f"{labels_dir / frame.stem}.png; keep one of them"
            )


def split_sequences(
    root: str | Path, names: list[str], val_fraction: float = 0.2, test_fraction: float = 0.2, seed: int = 0
) -> dict[str, list[str]]:
    """Sequence names per split: from `<root>/splits.yaml` if present, else a seeded split by sequence."""
    splits_file = Path(root) / "splits.yaml"
    if splits_file.is_file():
        return _read_splits(splits_file, names)
    if len(names) < 3:
        raise DataError(
            f"{root} has {len(names)} sequence(s); splitting by sequence needs at least 3 "
            f"(train, val, test), or write {splits_file} with keys train, val, test"
        )
    order = sorted(names, key=natural_key)
    random.Random(seed).shuffle(order)
    n_val = max(1, round(val_fraction * len(order)))
    n_test = max(1, round(test_fraction * len(order)))
    if n_val + n_test >= len(order):
        raise DataError(
            f"val_fraction={val_fraction} and test_fraction={test_fraction} leave no training sequence "
            f"out of {len(order)} in {root}; lower them or write {splits_file}"
        )
    parts = {"val": order[:n_val], "test": order[n_val : n_val + n_test], "train": order[n_val + n_test :]}
    return {split: sorted(part, key=natural_key) for split, part in parts.items()}


def _read_splits(path: Path, names: list[str]) -> dict[str, list[str]]:
    """{train, val, test} -> sequence names from a splits.yaml; DataError naming the file and what is wrong."""
    example = "e.g. 'train: [seq_a, seq_b]' on one line, 'val: [seq_c]' and 'test: [seq_d]' on the next"
    try:
        content = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise DataError(f"cannot read {path}: {err.strerror}; make it readable or remove it") from None
    except UnicodeDecodeError as err:
        raise DataError(f"{path} is not UTF-8 text ({err.reason} at byte {err.start}); save it as UTF-8") from None
    except yaml.YAMLError as err:
        raise DataError(f"{path} is not valid YAML: {err}") from None
    except RecursionError:  # PyYAML composes nested collections recursively
        raise DataError(f"{path} nests lists or mappings too deeply to be a splits file; {example}") from None
    if not isinstance(content, dict):
        held = "nothing" if content is None else f"a {type(content).__name__}"
        raise DataError(f"{path} must be a mapping with keys {', '.join(SPLITS)}, {example}; it holds {held}")
    unknown_keys = sorted(repr(k) for k in content if k not in SPLITS)
    if unknown_keys:
        raise DataError(f"{path}: unknown key(s) [{', '.join(unknown_keys)}]; allowed: {', '.join(SPLITS)}")
    splits: dict[str, list[str]] = {}
    seen: dict[str, str] = {}
    for key in SPLITS:
        listed = [] if content.get(key) is None else content[key]  # absent, or the key with nothing after it
        if not isinstance(listed, list):
            raise DataError(
                f"{path}: '{key}' must be a list of sequence names, {example}; it is a {type(listed).__name__}"
            )
        for name in listed:
            if not isinstance(name, str):
                raise DataError(
                    f"{path}: '{key}' lists {name!r}, a {type(name).__name__}, not a sequence name; "
                    "quote it if it is one (YAML reads 1, yes, null and 2020-01-01 as other types)"
                )
            if name not in names:
                raise DataError(
                    f"{path}: '{key}' lists sequence '{name}', which {path.parent} does not have; "
                    f"known: {', '.join(names)}"
                )
            if name in seen:
                where = f"listed twice in '{key}'" if seen[name] == key else f"in both '{seen[name]}' and '{key}'"
                raise DataError(f"{path}: sequence '{name}' is {where}; a sequence belongs to one split, once")
            seen[name] = key
        splits[key] = list(listed)
    return splits


def _resize(image: np.ndarray, width: int, height: int, interpolation: int) -> np.ndarray:
    if image.shape[:2] == (height, width):
        return image
    return cv2.resize(image, (width, height), interpolation=interpolation)


def _decode(path: Path, flags: int, what: str, formats: tuple[str, ...]) -> np.ndarray:
    """An image file of one of `formats` ("PNG", "JPEG") decoded by OpenCV with `flags`;
    BadSampleError naming the file when it cannot be read, is another format or is incomplete."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise BadSampleError(f"cannot read {what} {path}: {err.strerror}; make it readable or remove it") from None
    raw = data.tobytes()
    kind = "PNG" if raw.startswith(PNG_SIGNATURE) else "JPEG" if raw.startswith(JPEG_SIGNATURE) else None
    if kind not in formats:
        found = "it is empty" if not raw else f"it is a {kind} file" if kind else f"it starts with {raw[:8]!r}"
        raise BadSampleError(
            f"cannot read {what} {path}: {what}s must be {' or '.join(formats)} files and {found}; "
            f"replace it with a {formats[0]} or remove it"
        )
    # OpenCV decodes a cut-off PNG or JPEG with at most a warning, filling the missing rows. The end
    # marker is looked for at the end only: a JPEG's EXIF thumbnail has one of its own.
    if not (raw.endswith(PNG_END) if kind == "PNG" else JPEG_END in raw[-16:]):
        end = "the PNG does not end with its IEND chunk" if kind == "PNG" else "no JPEG end marker in its last 16 bytes"
        raise BadSampleError(f"{what} {path} is truncated, or has other data after its end ({end}); replace it")
    try:
        image = cv2.imdecode(data, flags)
    except cv2.error as err:  # OpenCV asserts on a header it refuses, e.g. more than 2**30 pixels
        raise BadSampleError(
            f"cannot read {what} {path}: OpenCV refuses its {kind} header ({err.err}); the file is damaged "
            "or its image too large; replace it"
        ) from None
    if image is None:
        raise BadSampleError(
            f"cannot read {what} {path}: its {kind} data is damaged and OpenCV cannot decode it; replace or remove it"
        )
    return image


def read_bgr(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR, OpenCV's order, of a PNG or JPEG frame at the file's own size."""
    return _decode(path, cv2.IMREAD_COLOR, "frame", ("PNG", "JPEG"))


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB at the file's own size."""
    return cv2.cvtColor(read_bgr(path), cv2.COLOR_BGR2RGB)


def read_mask(path: Path) -> np.ndarray:
    """(H, W) uint8 at the file's own size; refuses anything that is not a one-channel 8-bit mask."""
    # PNG only: JPEG's compression noise would turn background pixels near edges into target
    label = _decode(path, cv2.IMREAD_UNCHANGED, "label", ("PNG",))
    if label.dtype != np.uint8:
        raise BadSampleError(f"label {path} is {label.dtype}; a label must be an 8-bit mask (nonzero = target)")
    if label.ndim == 3:
        if label.shape[2] == 4:  # a transparent pixel is background; any other keeps its value (a 0/1 mask too)
            label = np.where(label[..., 3:] > 0, label[..., :3], 0).astype(np.uint8)
        if not (label == label[..., :1]).all():
            raise BadSampleError(
                f"label {path} is a colour image, not a mask; save it as one 8-bit channel (nonzero = target)"
            )
        label = label[..., 0]
    return label


def is_soft(values: set[int]) -> bool:
    """Whether a label holding `values` is soft: values beside 0 and 255, or 0 and 1, as an
    anti-aliased mask holds (each label by itself: one may hold 0 and 1, another 0 and 255)."""
    return not any(values <= allowed for allowed in MASK_VALUES)


def _decode_pair(
    frame: Path, label: Path, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, bool, tuple[int, int]]:
    """-> ((height, width, 3) uint8 RGB, (height, width) bool, whether the label is soft (it holds
    values beside 0 and 255, or 0 and 1, as an anti-aliased mask does), the frame's own (width, height))."""
    rgb, mask = read_rgb(frame), read_mask(label)
    soft = is_soft(set(np.unique(mask).tolist()))
    if rgb.shape[:2] != mask.shape:
        raise BadSampleError(
            f"label {label} is {mask.shape[1]}x{mask.shape[0]} but its frame {frame} is "
            f"{rgb.shape[1]}x{rgb.shape[0]}; a label must have its frame's size"
        )
    resized = _resize(rgb, width, height, cv2.INTER_AREA), _resize(mask, width, height, cv2.INTER_NEAREST) > 0
    return *resized, soft, rgb.shape[1::-1]


def _decode_frame(
    frame: Path, label: Path | None, exact: Path | None, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray, tuple[int, int]]:
    """-> (RGB, mask, soft, exact mask, frame size) as `_decode_pair`, a mask zeros where its label is None."""
    no_label = np.zeros((height, width), bool)
    if label is None:
        rgb = read_rgb(frame)
        return _resize(rgb, width, height, cv2.INTER_AREA), no_label, False, no_label, rgb.shape[1::-1]
    rgb, mask, soft, size = _decode_pair(frame, label, width, height)
    return rgb, mask, soft, no_label if exact is None else _decode_pair(frame, exact, width, height)[1], size


def exact_labels(seq: Sequence, exact_dir: str | None) -> Labels | None:
    """The exact label of every labelled frame of `seq` in `<sequence>/<exact_dir>/` (None for an
    unlabelled frame), or None unless all exist."""
    if not exact_dir:
        return None
    found = label_files(seq.frames[0].parent.parent / exact_dir)  # by stem, as labels/ is read
    paths = tuple(None if p is None else found.get(p.stem) for p in seq.labels)
    if paths == seq.labels or paths.count(None) > seq.labels.count(None):  # a labelled frame without its exact
        return None
    return paths


def _decode_sequence(seq: Sequence, width: int, height: int, exact: Labels | None = None) -> dict[str, np.ndarray]:
    """Every frame and label of a sequence, decoded once: frames (N, H, W, 3) uint8, masks (N, H, W)
    bool, labelled (N,) bool, good (N,) bool (False where the frame could not be used), soft (N,)
    bool, sizes (N, 2) int (each frame's own width and height), and with `exact` label paths, exact
    (N, H, W) bool. What a frame lacks is zeros."""
    n = len(seq.frames)
    frames = np.zeros((n, height, width, 3), np.uint8)
    masks, exact_masks = np.zeros((n, height, width), bool), np.zeros((n, height, width), bool)
    good, soft, sizes = np.zeros(n, bool), np.zeros(n, bool), np.zeros((n, 2), np.int64)
    for i, paths in enumerate(zip(seq.frames, seq.labels, exact or (None,) * n, strict=True)):
        with contextlib.suppress(BadSampleError):
            frames[i], masks[i], soft[i], exact_masks[i], sizes[i] = _decode_frame(*paths, width, height)
            good[i] = True
    labelled = np.array([label is not None for label in seq.labels], bool)
    arrays = {"frames": frames, "masks": masks, "labelled": labelled, "good": good, "soft": soft, "sizes": sizes}
    if exact is not None:
        arrays["exact"] = exact_masks
    return arrays


@DATASETS.register("spl")
class SPLFolder(ClipDataset):
    """Clips from the SPL folder layout, as `ClipDataset`'s items. label_dir="exact" trains on the
    exact labels the synthetic set writes beside the weak ones; otherwise, where every sequence of
    the split has them in `<sequence>/<exact_dir>/`, they are read too and scored against as well.
    With on_bad_sample="skip" a bad frame is left out and its sequence split there (no clip spans it)."""

    layout = "<root>/<sequence>/frames/*.png|jpg with <root>/<sequence>/labels/<stem>.png"

    def __init__(
        self,
        root: str | Path,
        split: Split = "train",
        clip_len: int = 4,
        width: int = 320,
        height: int = 240,
        clip_stride: int = 1,
        val_fraction: Fraction = 0.2,
        test_fraction: Fraction = 0.2,
        split_seed: Annotated[int, Range(0)] = 0,
        augment: bool | dict | None = False,
        label_dir: str = "labels",
        exact_dir: str | None = "exact",
        on_bad_sample: BadSamplePolicy = "error",
        cache: CacheMode = "memory",
        cache_dir: str | Path | None = None,
    ):
        super().__init__(clip_len, clip_stride, augment)
        check_arguments(SPLFolder.__init__, split=split)
        check_arguments(
            SPLFolder.__init__,
            "data.",
            val_fraction=val_fraction,
            test_fraction=test_fraction,
            split_seed=split_seed,
            on_bad_sample=on_bad_sample,
            cache=cache,
        )
        self.root, self.split = Path(root), split
        self.bad_samples = BadSamples(on_bad_sample)
        sequences = self._find_sequences(label_dir)
        names = split_sequences(self.root, list(sequences), val_fraction, test_fraction, split_seed)[split]
        exact = {name: exact_labels(sequences[name], exact_dir) for name in names}
        if None in exact.values():  # exact labels for all, or for none
            exact = dict.fromkeys(names)
        decode_cache = decode_cache_folder(cache, cache_dir)
        progress = StepProgress(f"decoding {self.root.name} ({split})", len(names), "sequences")
        soft: list[Path] = []
        sizes: set[tuple[int, int]] = set()
        for name in names:
            found = self._add_decoded(sequences[name], exact[name], width, height, decode_cache, progress)
            soft, sizes = soft + found[0], sizes | found[1]
        progress.close()
        self.bad_samples.report(f"{self.root} ({split})")
        if small := upsized(sizes, (width, height)):  # warned, not refused: roots that trained so keep training
            log.warning("%s (%s): %s (dflow data check lists them)", self.root, split, small)
        if soft:
            log.warning(
                "%s (%s): %d label(s) hold values beside 0 and 255 (or 0 and 1), the first %s; any nonzero value "
                "is read as target, so save the masks without anti-aliasing (dflow data check lists them)",
                self.root,
                split,
                len(soft),
                soft[0],
            )

    def _find_sequences(self, label_dir: str) -> dict[str, Sequence]:
        if not self.root.is_dir():
            raise MissingDataError(f"data.root={self.root} does not exist; point data.root at a folder of sequences")
        sequences = find_sequences(self.root, label_dir)
        if not sequences:
            raise MissingDataError(
                f"no sequences under {self.root}: expected <root>/<sequence>/frames/*.png|jpg with labels in "
                f"<root>/<sequence>/{label_dir}/"
            )
        return sequences

    def _add_decoded(
        self, seq: Sequence, exact: Labels | None, width: int, height: int, cache: Path | None, progress: StepProgress
    ) -> tuple[list[Path], set[tuple[int, int]]]:
        """Add a sequence's runs of good frames; returns its soft labels and its good frames' own sizes."""
        sources = [p for p in seq.frames + seq.labels + (exact or ()) if p is not None]
        key = f"spl_{file_signature(sources)}_{width}x{height}"

        def decode() -> dict[str, np.ndarray]:  # progress counts the sequences not taken from the cache
            return progress.after(_decode_sequence(seq, width, height, exact), seq.name)

        decoded = cached_arrays(key, decode, cache)
        good = np.asarray(decoded["good"])
        for i in np.flatnonzero(~good):
            try:  # decode the bad frame again for its message: raises or counts it
                _decode_frame(seq.frames[i], seq.labels[i], exact and exact[i], width, height)
            except BadSampleError as err:
                self.bad_samples(err)
        # an entry cached before sparse labels has neither labelled nor soft
        arrays = decoded["frames"], decoded["masks"], decoded.get("exact"), decoded.get("labelled")
        for part in good_parts(DecodedSequence(seq.name, *arrays), good):
            self.add_sequence(part, self.bad_samples)
        soft = [seq.labels[i] for i in np.flatnonzero(np.asarray(decoded.get("soft", [])))]
        sizes = np.asarray(decoded["sizes"])[good] if "sizes" in decoded else ()  # none in an older cache entry
        return soft, {(int(w), int(h)) for w, h in sizes}

    @staticmethod
    def holds_data(root: str | Path) -> bool:
        # the layout only: the labels are read from data.label_dir, which the data set is built with
        return bool(root) and any(list_frames(folder / "frames") for folder in sequence_folders(root))

    @staticmethod
    def synthesize(target: Path, **params) -> Path:
        from dflow.data.synthetic.spl import generate_synthetic_spl

        return generate_synthetic_spl(target, **params)

    @staticmethod
    def synthetic_version() -> int:
        from dflow.data.synthetic.spl import SYNTHETIC_VERSION

        return SYNTHETIC_VERSION
