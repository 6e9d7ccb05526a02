"""Scoring a model the way it is deployed: every sequence streamed from its first frame to its
last, one frame at a time, the state carried, as `dflow.Segmenter` streams it.

Counts are pooled over every labelled frame (an unlabelled one is streamed, not scored), as the
window-mode Dice is pooled over clips. `dice_window_first`/`_last` are the control for the drift
pair: a drifting state loses more against window mode at a sequence's end than at its start, and
frames that are simply harder lose at both. Metrics: docs/evaluation.md#the-metrics.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dflow.cells.base import has_channels_last_weights
from dflow.data.clips import DecodedSequence
from dflow.evaluation.profiling import model_device
from dflow.models.base import SegmentationModel
from dflow.models.resolution import block_mean, frame_tensor, logits_at


def dice(tp: float, fp: float, fn: float) -> float:
    """2 TP / (2 TP + FP + FN); NaN where no pixel is predicted or labelled."""
    return 2 * tp / (2 * tp + fp + fn) if 2 * tp + fp + fn else float("nan")


def confusion(pred: Tensor, target: Tensor) -> tuple[float, float, float]:
    """(TP, FP, FN) pixel counts of a predicted mask against a target mask (both bool)."""
    tp = float((pred & target).sum())
    return tp, float(pred.sum()) - tp, float(target.sum()) - tp


def streamed(sequences: Iterable[DecodedSequence], warmup: int = 0) -> tuple[list[DecodedSequence], list[str]]:
    """(the sequences a split's streaming scores count, the names of those left out): a sequence must
    reach past the task's warm-up (the frames training leaves unsupervised) and hold 2 frames."""
    fewest = max(2, int(warmup) + 1)
    sequences = list(sequences)
    return [s for s in sequences if len(s.frames) >= fewest], [s.name for s in sequences if len(s.frames) < fewest]


@dataclass
class StreamCounts:
    """Pixel counts of a streamed split, which add up over sequences and over processes."""

    tp: float = 0.0
    fp: float = 0.0
    fn: float = 0.0
    exact_tp: float = 0.0
    exact_fp: float = 0.0
    exact_fn: float = 0.0
    exact_sequences: float = 0.0
    agreement: float = 0.0  # sum over consecutive pairs of the fraction of pixels that agree
    pairs: float = 0.0
    first_tp: float = 0.0
    first_fp: float = 0.0
    first_fn: float = 0.0
    last_tp: float = 0.0
    last_fp: float = 0.0
    last_fn: float = 0.0
    window_first_tp: float = 0.0
    window_first_fp: float = 0.0
    window_first_fn: float = 0.0
    window_last_tp: float = 0.0
    window_last_fp: float = 0.0
    window_last_fn: float = 0.0
    frames: float = 0.0
    sequences: float = 0.0
    pixels: float = 0.0

    def to_tensor(self, device: torch.device | str = "cpu") -> Tensor:
        return torch.tensor([getattr(self, f.name) for f in fields(self)], dtype=torch.float64, device=device)

    @classmethod
    def from_tensor(cls, values: Tensor) -> StreamCounts:
        return cls(*(float(v) for v in values.tolist()))

    def degenerate(self) -> str | None:
        """'no target' or 'only target' where the model predicted that on every pixel of every
        labelled frame streamed (a dead model: its Dice says little of why), else None."""
        predicted = self.tp + self.fp
        if not self.pixels or 0 < predicted < self.pixels:
            return None
        return "no target" if predicted == 0 else "only target"

    def metrics(self) -> dict[str, float]:
        """The streaming figures (docs/evaluation.md#the-metrics); NaN where nothing was counted."""
        union = self.tp + self.fp + self.fn
        found = {
            "dice_stream": dice(self.tp, self.fp, self.fn),
            "iou_stream": self.tp / union if union else float("nan"),
            "dice_stream_first": dice(self.first_tp, self.first_fp, self.first_fn),
            "dice_stream_last": dice(self.last_tp, self.last_fp, self.last_fn),
            "stream_frames": self.frames,
            "stream_sequences": self.sequences,
        }
        if self.pixels:
            found["target_predicted_stream"] = (self.tp + self.fp) / self.pixels
        if self.window_first_tp + self.window_first_fp + self.window_first_fn:
            found["dice_window_first"] = dice(self.window_first_tp, self.window_first_fp, self.window_first_fn)
            found["dice_window_last"] = dice(self.window_last_tp, self.window_last_fp, self.window_last_fn)
        if self.pairs:
            found["temporal_agreement_stream"] = self.agreement / self.pairs
        if self.sequences and self.exact_sequences == self.sequences:
            found["dice_exact_stream"] = dice(self.exact_tp, self.exact_fp, self.exact_fn)
        return found


@dataclass
class FrameCurves:
    """Counts by frame index t over a split's sequences (every list grows to the longest sequence),
    and by sequence (`by_sequence`: which sequences a model fails on, and whether it under- or
    over-segments them)."""

    tp: list[float] = field(default_factory=list)
    fp: list[float] = field(default_factory=list)
    fn: list[float] = field(default_factory=list)
    sequences: list[int] = field(default_factory=list)  # how many sequences reach frame t
    state_rms: list[float] = field(default_factory=list)  # summed over those sequences
    # name -> [frames, labelled frames, their pixels, tp, fp, fn, exact tp, fp, fn, frames with an exact label]
    by_sequence: dict[str, list[float]] = field(default_factory=dict)

    def add_to_sequence(
        self, name: str, found: tuple[float, float, float] | None, exact: tuple[float, float, float] | None, pixels: int
    ) -> None:
        """One frame of sequence `name`: its counts against the label (None: unlabelled, streamed and not
        scored) and the exact label (or None)."""
        counts = self.by_sequence.setdefault(name, [0.0] * 10)
        counts[0] += 1
        if found is not None:
            exact_counts = (0.0, 0.0, 0.0, 0.0) if exact is None else (*exact, 1.0)
            for i, value in enumerate((1, pixels, *found, *exact_counts), 1):
                counts[i] += value

    def sequence_rows(self) -> list[dict[str, Any]]:
        """One row per sequence, in streaming order: sequence, frames (every frame streamed, as
        `stream_frames`), labelled_frames, dice, dice_exact (NaN where not every labelled frame has an
        exact label), field_predicted and field_labelled (fractions of the labelled frames' pixels)."""
        return [
            {
                "sequence": name,
                "frames": int(frames),
                "labelled_frames": int(labelled),
                "dice": dice(tp, fp, fn),
                "dice_exact": dice(etp, efp, efn) if exact == labelled else float("nan"),
                "field_predicted": (tp + fp) / pixels if pixels else float("nan"),
                "field_labelled": (tp + fn) / pixels if pixels else float("nan"),
            }
            for name, (frames, labelled, pixels, tp, fp, fn, etp, efp, efn, exact) in self.by_sequence.items()
        ]

    def add(self, t: int, found: tuple[float, float, float], rms: float) -> None:
        """Frame t of one sequence: its (TP, FP, FN) counts and its state's RMS value."""
        columns = (self.tp, self.fp, self.fn, self.sequences, self.state_rms)
        for values, value in zip(columns, (*found, 1, rms), strict=True):
            values.extend([0] * (t + 1 - len(values)))
            values[t] += value

    def rows(self) -> list[dict[str, float]]:
        """One row per frame index: frame, dice (NaN where no pixel is predicted or labelled, as where
        no sequence is labelled at that frame), sequences, state_rms (the mean over the sequences; NaN
        for a model without a state)."""
        rows = []
        for t, n in enumerate(self.sequences):
            rms = self.state_rms[t] / n if n else float("nan")  # a model without a state: NaN / n stays NaN
            rows.append(
                {"frame": t, "dice": dice(self.tp[t], self.fp[t], self.fn[t]), "sequences": n, "state_rms": rms}
            )
        return rows


def state_rms(state) -> float:
    """The root-mean-square value over every tensor of a (nested) state; NaN without one."""
    leaves = [t for t in torch.utils._pytree.tree_leaves(state) if isinstance(t, Tensor) and t.numel()]
    if not leaves:
        return float("nan")
    total = sum(float(t.double().pow(2).sum()) for t in leaves)
    return math.sqrt(total / sum(t.numel() for t in leaves))


@torch.no_grad()
def stream_masks(
    net: SegmentationModel,
    frames: Iterable[np.ndarray],
    logit_threshold: float = 0.0,
    states: list | None = None,
    factor: int = 1,
) -> Iterator[Tensor]:
    """The (H, W) bool mask of each frame of one sequence, the state carried from a fresh one.
    `states` collects the state's RMS after each frame (NaN without a state); factor > 1 runs the model
    on frames that many times smaller per side and scales its logits back (`dflow.models.resolution`)."""
    device = model_device(net)
    channels_last = has_channels_last_weights(net)
    state = None
    for frame in frames:
        x = frame_tensor(frame, device, channels_last)
        small = block_mean(x, factor)
        if net.recurrent:
            logits, state = net.step(small, state)
        else:
            logits = net.forward(small[:, None])  # forward, not __call__: a compiled module stays eager here
        logits = logits_at(logits, *x.shape[-2:])
        if states is not None:
            states.append(state_rms(state))
        yield (logits[0, 0].float() > logit_threshold).cpu()


@torch.no_grad()
def window_mask(
    net: SegmentationModel, frames: Sequence[np.ndarray], t: int, window: int, logit_threshold: float, factor: int = 1
) -> Tensor:
    """Frame t's window-mode mask, (H, W) bool: the model over the `window` frames up to t (fewer
    at a sequence's start) from a zero state, as `Segmenter(mode="window")` gives it."""
    device = model_device(net)
    clip = torch.cat([frame_tensor(frames[i], device) for i in range(max(0, t - window + 1), t + 1)])[None]
    logits = logits_at(net.forward(block_mean(clip, factor)), *clip.shape[-2:])
    return (logits[0, 0].float() > logit_threshold).cpu()


def _add(counts: StreamCounts, prefix: str, found: tuple[float, float, float]) -> None:
    for name, value in zip(("tp", "fp", "fn"), found, strict=True):
        setattr(counts, f"{prefix}{name}", getattr(counts, f"{prefix}{name}") + value)


def count_sequences(
    net: SegmentationModel,
    sequences: Sequence[DecodedSequence],
    logit_threshold: float = 0.0,
    drift_frames: int = 10,
    curves: FrameCurves | None = None,
    factor: int = 1,
    window: int = 0,
) -> StreamCounts:
    """Stream every sequence and add up its counts (the model is put in eval mode meanwhile);
    with `curves`, also by frame index; factor: as in `stream_masks`; window > 0: also the
    window-mode counts on the drift frames (windows of that many frames)."""
    counts = StreamCounts()
    training = net.training
    net.eval()
    try:
        for sequence in sequences:
            n = len(sequence.frames)
            edge = min(drift_frames, n // 2)  # frames that count as the sequence's start, and as its end
            previous = None
            states: list[float] | None = [] if curves is not None else None
            labelled = sequence.is_labelled
            for t, pred in enumerate(stream_masks(net, sequence.frames, logit_threshold, states, factor)):
                if previous is not None:  # agreement needs no label: every consecutive pair counts
                    counts.agreement += float((previous == pred).float().mean())
                    counts.pairs += 1
                previous = pred
                if not labelled[t]:  # streamed through, the state carried, and not scored
                    if curves is not None:  # the sequence reaches frame t all the same, and its state is measured
                        curves.add(t, (0.0, 0.0, 0.0), states[-1])
                        curves.add_to_sequence(sequence.name, None, None, 0)
                    continue
                target = torch.from_numpy(np.asarray(sequence.masks[t], dtype=bool))
                found = confusion(pred, target)  # counted once, added wherever frame t belongs
                _add(counts, "", found)
                found_exact = None
                if sequence.exact is not None:
                    exact = torch.from_numpy(np.asarray(sequence.exact[t], dtype=bool))
                    found_exact = confusion(pred, exact)
                    _add(counts, "exact_", found_exact)
                if curves is not None:
                    curves.add(t, found, states[-1])
                    curves.add_to_sequence(sequence.name, found, found_exact, pred.numel())
                for prefix, inside in (("first_", t < edge), ("last_", t >= n - edge)):
                    if inside:
                        _add(counts, prefix, found)
                        if window:
                            shown = window_mask(net, sequence.frames, t, window, logit_threshold, factor)
                            _add(counts, f"window_{prefix}", confusion(shown, target))
            counts.frames += n
            counts.pixels += int(labelled.sum()) * sequence.masks[0].size
            counts.sequences += 1
            counts.exact_sequences += sequence.exact is not None
    finally:
        net.train(training)
    return counts
