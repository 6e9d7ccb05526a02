"""StreamingQuality: at validation and test, every sequence streamed with the state carried, as
deployed; `<split>/dice_stream` picks the best checkpoint (docs/evaluation.md#the-metrics)."""

from __future__ import annotations

import logging
import math
from typing import Annotated

import lightning as L
from lightning.pytorch.callbacks import Callback

from dflow.config.schema import Note, Range
from dflow.evaluation.streaming import FrameCurves, StreamCounts, count_sequences, streamed

log = logging.getLogger(__name__)


class StreamingQuality(Callback):
    """Streams the split's sequences at the end of each validation and test epoch. Under DDP each
    process streams every `world_size`-th sequence and the counts are summed. A split of single
    images logs its window-mode Dice as `dice_stream`; sequences within `task.warmup` are left out."""

    def __init__(
        self,
        drift_frames: Annotated[int, Range(1), Note("frames at each end of a sequence")] = 10,
        window_drift: Annotated[bool, Note("also window-mode Dice on those frames")] = False,
        frame_curves: Annotated[bool, Note("keep the counts and state RMS by frame index")] = False,
    ):
        """window_drift: also the drift frames in window mode (`dice_window_first` / `_last`), the control
        for frames that are simply harder, at 2 * drift_frames windows a sequence. frame_curves: keep
        `curves[split]` by frame index (dflow.eval's drift figure); off in training, as the RMS costs a pass
        over the state every frame."""
        self.drift_frames = int(drift_frames)
        self.window_drift = bool(window_drift)
        self.frame_curves = bool(frame_curves)
        self.last: dict[str, float] = {}  # the figures of the last split streamed
        self.curves: dict[str, FrameCurves] = {}  # by split: the counts by frame index (one process)
        self.told: set[str] = set()  # the splits whose left-out sequences were logged
        # by split, per pass: 'no target' / 'only target' where the model predicted it everywhere
        self.verdicts: dict[str, list[str | None]] = {}

    def _stream(self, trainer: L.Trainer, pl_module: L.LightningModule, split: str) -> None:
        datamodule = trainer.datamodule
        if datamodule is None:
            log.warning("no data module: the %s split cannot be streamed, %s/dice_stream is not logged", split, split)
            return
        warmup = int(getattr(pl_module, "warmup", 0))
        sequences, short = streamed(datamodule.dataset(split).sequences, warmup)
        if short and split not in self.told:
            why = "one-frame" if warmup <= 1 else f"shorter than the warm-up + 1 (task.warmup={warmup})"
            log.info("streaming %s: %d %s sequence(s) left out: %s", split, len(short), why, ", ".join(short[:10]))
            self.told.add(split)
        rank, world_size = trainer.global_rank, trainer.world_size
        curves = FrameCurves() if self.frame_curves else None
        # a low-res epoch's validation streams at the training size too (SegmentationTask.eval_factor)
        factor = int(pl_module.eval_factor()) if split == "val" and hasattr(pl_module, "eval_factor") else 1
        window = int(datamodule.clip_len) if self.window_drift else 0
        net = pl_module.eval_net() if hasattr(pl_module, "eval_net") else pl_module.net
        counts = count_sequences(
            net, sequences[rank::world_size], pl_module.logit_threshold, self.drift_frames, curves, factor, window
        )
        if curves is not None:
            self.curves[split] = curves
        if world_size > 1:
            total = trainer.strategy.reduce(counts.to_tensor(pl_module.device), reduce_op="sum")
            counts = StreamCounts.from_tensor(total.cpu())
        found = counts.metrics()
        verdict = counts.degenerate()
        self.verdicts.setdefault(split, []).append(verdict)
        if verdict:
            log.warning(
                "%s: the model predicts %s on every labelled pixel of %d streamed frames (epoch %d): it is dead so far",
                split,
                verdict,
                int(counts.frames),
                trainer.current_epoch,
            )
        if not counts.sequences:
            window = float((pl_module.val_dice if split == "val" else pl_module.test_dice).compute())
            log.info("the %s split has no sequence to stream: %s/dice_stream is its window-mode Dice", split, split)
            found = {"dice_stream": window}
        self.last = {f"{split}/{k}": v for k, v in found.items()}
        for name, value in self.last.items():
            if not math.isnan(value):
                pl_module.log(name, float(value))  # every process logs the same sums

    @property
    def metrics(self) -> dict[str, str]:
        """{"degenerate": why} where the model of the run is dead: every validation, or the test of
        the chosen checkpoint, predicted no target (or only target) anywhere; else {}."""
        val, test = self.verdicts.get("val", []), self.verdicts.get("test", [])
        if val and all(val):
            return {"degenerate": f"predicts {val[-1]} on every val frame of all {len(val)} validation(s)"}
        if test and test[-1]:
            return {"degenerate": f"predicts {test[-1]} on every test frame with the chosen checkpoint"}
        return {}

    def state_dict(self) -> dict:
        return {"val": self.verdicts.get("val", [])}

    def load_state_dict(self, state_dict: dict) -> None:
        # a resume carries the earlier sessions' validations; the test of the best checkpoint restores its
        # state too, where this session's validations stand
        self.verdicts.setdefault("val", list(state_dict.get("val", [])))

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking:
            self._stream(trainer, pl_module, "val")

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        self._stream(trainer, pl_module, "test")
