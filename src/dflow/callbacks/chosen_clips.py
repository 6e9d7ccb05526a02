"""ChosenClips: a few evenly spaced validation or test clips, kept with their predictions."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from dflow.config.schema import Range
from dflow.output.figures import frame_to_uint8


class ChosenClips(Callback):
    """Collects frame, prediction and label of `clips` fixed clips of the evaluated split (evenly
    spaced over it) from the evaluation pass's own outputs: `self.rows[index] = (frame uint8,
    pred bool, label bool)`."""

    def __init__(self, clips: Annotated[int, Range(0)] = 4):
        self.clips = int(clips)
        self.rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @staticmethod
    def evenly_spaced(total: int, count: int) -> list[int]:
        count = min(count, total)
        return sorted({round(i * (total - 1) / max(count - 1, 1)) for i in range(count)})

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self.rows = {}

    on_test_epoch_start = on_validation_epoch_start

    @torch.no_grad()
    def collect(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.sanity_checking or not isinstance(outputs, dict) or "logits" not in outputs:
            return
        loader = trainer.test_dataloaders if trainer.testing else trainer.val_dataloaders
        # under DDP this process's batches start at its share of the split
        first = getattr(loader.sampler, "start", 0) + batch_idx * loader.batch_size
        for index in self.evenly_spaced(len(loader.dataset), self.clips):
            j = index - first
            if 0 <= j < len(batch[0]):
                frame = frame_to_uint8(batch[0][j, -1])
                pred = (outputs["logits"][j, 0].float() > pl_module.logit_threshold).cpu().numpy()
                self.rows[index] = (frame, pred, batch[1][j, 0].bool().cpu().numpy())

    def gather(self, trainer) -> None:
        """Every process's rows in each process (under DDP each holds those of its own share); every
        process must call it."""
        if trainer is not None and trainer.world_size > 1:
            shares: list = [None] * trainer.world_size
            torch.distributed.all_gather_object(shares, self.rows)
            self.rows = {index: row for share in shares for index, row in share.items()}

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        self.collect(trainer, pl_module, outputs, batch, batch_idx)

    on_test_batch_end = on_validation_batch_end
