"""The learning rate by optimiser step in the loggers, every trainer.log_every_n_steps (TensorBoard's `lr-Adam` curve):
Lightning's LearningRateMonitor, which a run without a logger (~logger) skips instead of
failing on. history.csv keeps the rate per epoch (`train/lr`, logged by the task)."""

from __future__ import annotations

import logging
from typing import Any

from lightning.pytorch.callbacks import LearningRateMonitor

log = logging.getLogger(__name__)


class LearningRate(LearningRateMonitor):
    """LearningRateMonitor(logging_interval, log_momentum), silent in a run with no logger."""

    def __init__(self, logging_interval: str | None = "step", log_momentum: bool = False):
        super().__init__(logging_interval=logging_interval, log_momentum=log_momentum)
        self.active = True

    def on_train_start(self, trainer, *args: Any, **kwargs: Any) -> None:
        self.active = bool(trainer.loggers)
        if not self.active:
            log.info("no logger: the learning-rate monitor logs nothing (history.csv keeps train/lr)")
            return
        super().on_train_start(trainer, *args, **kwargs)

    def on_train_batch_start(self, trainer, *args: Any, **kwargs: Any) -> None:
        if self.active:
            super().on_train_batch_start(trainer, *args, **kwargs)

    def on_train_epoch_start(self, trainer, *args: Any, **kwargs: Any) -> None:
        if self.active:
            super().on_train_epoch_start(trainer, *args, **kwargs)
