"""PredictionImages: the chosen clips' predictions as images in TensorBoard."""

from __future__ import annotations

from typing import Annotated

import lightning as L
import numpy as np
from lightning.pytorch.loggers import TensorBoardLogger

from dflow.callbacks.chosen_clips import ChosenClips
from dflow.config.schema import Range
from dflow.output.figures import overlay


def _loggers_of(trainer: L.Trainer, kind: type) -> list:
    return [logger for logger in trainer.loggers if isinstance(logger, kind)]


class PredictionImages(ChosenClips):
    """Logs prediction overlays for `clips` fixed validation clips to TensorBoard after every
    validation epoch: the frame, and the frame with the predicted target tinted magenta and the
    label's outline in yellow, one row per clip."""

    def __init__(self, clips: Annotated[int, Range(0)] = 4, tag: str = "val/predictions"):
        super().__init__(clips)
        self.tag = tag

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if _loggers_of(trainer, TensorBoardLogger):
            self.collect(trainer, pl_module, outputs, batch, batch_idx)

    def on_test_batch_end(self, *args, **kwargs) -> None:
        pass

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        self.gather(trainer)  # the clips of the other processes' shares, for rank 0's logger
        if not self.rows:
            return
        rows = [self.rows[i] for i in sorted(self.rows)]
        image = np.vstack([np.hstack([frame, overlay(frame, pred, label)]) for frame, pred, label in rows])
        for logger in _loggers_of(trainer, TensorBoardLogger):
            logger.experiment.add_image(self.tag, image, trainer.current_epoch, dataformats="HWC")
