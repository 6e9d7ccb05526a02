"""One's own recordings in the SPL folder layout (`dflow.data.folder`): `dflow data import` writes
a video's or a folder's frames as a sequence, leaving `labels/` empty for a labelling tool or
`dflow predict --as-labels` to fill, and `dflow data check` reports a root's sequences and every
problem with its fix before anything trains.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dflow.data.clips import BadSampleError, ClipMasks, clip_ends, labels_every, too_short
from dflow.data.datamodule import no_clip_error, training_clip_len
from dflow.data.folder import (
    is_soft,
    label_files,
    list_frames,
    natural_key,
    read_mask,
    read_rgb,
    refuse_shared_stems,
    split_sequences,
)
from dflow.data.frame_size import upsized
from dflow.data.sources import open_source
from dflow.data.staging import staged_files, write_image
from dflow.errors import DataError


def import_recording(
    source: str, out: str | Path, *, every: int = 1, size: tuple[int, int] | None = None, max_frames: int | None = None
) -> dict[str, Any]:
    """Every `every`-th frame of a video or image folder as `<out>/frames/<index>.png` (its index in
    the source), resized with INTER_AREA to `size` when given; `<out>/labels/` made empty. The
    frames are written to a staging folder first, so a failure leaves nothing behind."""
    out = Path(out).expanduser()
    frames_dir = out / "frames"
    if every < 1:
        raise DataError(f"--every takes a whole number of frames, 1 or more; got {every}")
    if frames_dir.is_dir() and any(frames_dir.iterdir()):
        raise DataError(
            f"{frames_dir} already holds frames; import into a new sequence folder so nothing is overwritten"
        )
    frames, _, fps = open_source(source)
    written, shape = 0, None
    with staged_files(frames_dir) as staging:
        for index, (_, bgr) in itertools.islice(enumerate(frames), 0, None, every):
            if size is not None:
                bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
            write_image(staging / f"{index:06d}.png", bgr)
            shape, written = bgr.shape, written + 1
            if max_frames and written >= max_frames:
                break
        if written == 0:
            raise DataError(f"{source} gave no frames; check that it plays")
    (out / "labels").mkdir(exist_ok=True)
    return {
        "source": str(source),
        "sequence": str(out),
        "frames": written,
        "every": every,
        "size": [int(shape[1]), int(shape[0])],
        "source_fps": fps,
    }


@dataclass
class SequenceReport:
    name: str
    frames: int = 0
    labelled: int = 0
    split: str = ""
    sizes: set[tuple[int, int]] = field(default_factory=set)
    values: set[int] = field(default_factory=set)
    problems: list[str] = field(default_factory=list)  # each: what is wrong, and what fixes it
    labelled_mask: list[bool] = field(default_factory=list)  # per frame, whether the loader pairs a label with it

    def summary(self) -> dict[str, Any]:
        """What `dflow data check` prints as JSON: the fields but the per-frame mask, sets as sorted lists."""
        found = {k: v for k, v in asdict(self).items() if k != "labelled_mask"}
        return {**found, "sizes": sorted(self.sizes), "values": sorted(self.values)}


def check_sequence(folder: Path, label_dir: str, clip_len: int) -> SequenceReport:
    """One sequence folder's frames and labels, and every problem found in them."""
    report = SequenceReport(folder.name)
    frames_dir, labels_dir = folder / "frames", folder / label_dir
    if not frames_dir.is_dir():
        inside = ", ".join(sorted(p.name for p in folder.iterdir())) or "nothing"
        report.problems.append(f"no frames/ folder (it holds {inside}): put the frames in {frames_dir}")
        return report
    frames = list_frames(frames_dir)
    report.frames = len(frames)
    if not frames:
        report.problems.append(f"{frames_dir} holds no .png or .jpg frames: import some (dflow data import)")
        return report
    try:
        refuse_shared_stems(frames, labels_dir)
    except DataError as err:
        report.problems.append(str(err))
    labels = label_files(labels_dir)
    report.labelled_mask = [frame.stem in labels for frame in frames]
    _check_files(report, frames, labels)
    if not any(frame.stem in labels for frame in frames):  # some unlabelled frames are fine: streamed through
        report.problems.append(
            f"none of its {len(frames)} frames has a label in {labels_dir}: label some (every 5th or 10th frame is "
            "enough to start), or draft them with dflow predict <ckpt> <frames> --as-labels"
        )
    orphans = sorted(set(labels) - {p.stem for p in frames})
    if orphans:
        report.problems.append(f"{len(orphans)} label(s) without a frame (first: {orphans[0]}.png): remove them")
    if report.frames < clip_len:
        report.problems.append(str(too_short(report.name, report.frames, clip_len)))  # in the loader's words
    return report


def _check_files(report: SequenceReport, frames: list[Path], labels: dict[str, Path]) -> None:
    """Decode every frame and label as the loader does: their sizes, label values and the files it refuses."""
    resized: list[str] = []
    soft: list[tuple[Path, list[int]]] = []  # the labels the loader warns of, with their values
    for frame in frames:
        try:
            image = read_rgb(frame)
        except BadSampleError as err:
            report.problems.append(str(err))
            continue
        report.sizes.add((image.shape[1], image.shape[0]))
        label_path = labels.get(frame.stem)
        if label_path is None:
            continue
        report.labelled += 1
        try:
            label = read_mask(label_path)
        except BadSampleError as err:
            report.problems.append(str(err))
            continue
        if label.shape != image.shape[:2]:
            resized.append(
                f"{label_path} is {label.shape[1]}x{label.shape[0]}, its frame {image.shape[1]}x{image.shape[0]}"
            )
        values = {int(v) for v in np.unique(label)}
        report.values.update(values)
        if is_soft(values):
            soft.append((label_path, sorted(values)))
    if soft:
        (first, values), more = soft[0], ", ..." if len(soft[0][1]) > 6 else ""
        report.problems.append(
            f"{len(soft)} label(s) hold values beside 0 and 255 (or 0 and 1), the first {first} (the values "
            f"{', '.join(map(str, values[:6]))}{more}); any nonzero value is read as target, so save the masks "
            "without anti-aliasing"
        )
    if resized:
        report.problems.append(
            f"{len(resized)} label(s) of another size than their frames (first: {resized[0]}): save each label at "
            "its frame's size"
        )


def check_root(
    root: str | Path,
    *,
    width: int,
    height: int,
    label_dir: str = "labels",
    clip_len: int = 4,
    train_clip_len: int | None = None,
    val_fraction: float = 0.2,
    test_fraction: float = 0.2,
    split_seed: int = 0,
    clip_stride: int = 1,
    train_masks: ClipMasks = "every",
    train_streams: bool = False,
    train_label_every: int = 1,
) -> tuple[list[SequenceReport], list[str]]:
    """Every sequence folder under `root` with its split (splits.yaml, or the seeded split a run
    makes; a frame below the model's `width` x `height` is a problem), and the problems of the root
    as a whole (a split it cannot make, a split without a clip the loader keeps: train as
    `train_masks` (task.supervise), `train_streams` and `train_label_every` say, val and test ending
    on a labelled frame)."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise DataError(f"{root} is not a folder; give the root that holds one folder per sequence")
    folders = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name))
    if not folders:
        raise DataError(f"{root} holds no sequence folder: import one (dflow data import <video> --out {root}/<name>)")
    reports = [check_sequence(folder, label_dir, clip_len) for folder in folders]
    usable = [r.name for r in reports if r.frames]
    problems = []
    try:
        splits = split_sequences(root, usable, val_fraction, test_fraction, split_seed) if usable else {}
    except DataError as err:  # too few sequences, or a splits.yaml naming others: the run would stop on it
        problems.append(str(err))
        splits = {}
    key, train_len = training_clip_len(clip_len, train_clip_len)
    for r in reports:
        if small := upsized(r.sizes, (width, height)):
            r.problems.append(small)
        r.split = next((split for split, names in splits.items() if r.name in names), "")
        if r.split == "train" and clip_len <= r.frames < train_len:
            r.problems.append(
                f"{r.frames} frames, fewer than {key}={train_len}: it gives no training clip; lower {key} or add frames"
            )
    for split, names in splits.items():
        held = [r for r in reports if r.name in names and r.frames >= clip_len]  # shorter: a bad sample
        # the loader's clips: training ones as task.supervise and data.train_batches say, val and test
        # ones ending on a labelled frame
        train = split == "train"
        (split_key, length), masks, streamed = (
            ((key, train_len), train_masks, train_streams) if train else (("data.clip_len", clip_len), "last", False)
        )
        labelled = [labels_every(np.array(r.labelled_mask, bool), train_label_every if train else 1) for r in held]
        if not any(clip_ends(frames, length, clip_stride, masks, streamed) for frames in labelled):
            sparse = not streamed and not all(frames.all() for frames in labelled)
            skip = " (a run with test=false does not read it)" if split == "test" else ""
            problems.append(f"{no_clip_error(split, root, split_key, length, masks if sparse else None)}{skip}")
    return reports, problems


CHECK_HEAD = ("sequence", "frames", "labelled", "size", "label values", "split", "problems")


def check_rows(reports: list[SequenceReport]) -> list[list[Any]]:
    """One row per sequence under CHECK_HEAD."""
    return [
        [
            r.name,
            r.frames,
            r.labelled,
            ", ".join(f"{w}x{h}" for w, h in sorted(r.sizes)) or "-",
            " ".join(map(str, sorted(r.values))) or "-",
            r.split or "-",
            len(r.problems),
        ]
        for r in reports
    ]
