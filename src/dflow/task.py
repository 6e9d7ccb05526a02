"""The LightningModule: a segmentation model, its loss, its optimiser and Dice per split.

It takes plain values only (dicts of names and numbers), so a checkpoint loads with
`torch.load(path, weights_only=True)` and `SegmentationTask.load_from_checkpoint(path)` needs
no Hydra.
"""

from __future__ import annotations

import warnings
from typing import Any

import lightning as L
import torch
from torch import Tensor, nn
from torchmetrics.segmentation import DiceScore

from dflow.losses import build_loss
from dflow.models import build_model

OPTIMIZERS = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "sgd": torch.optim.SGD}
SCHEDULERS = ("cosine", "none")


def dice_metric() -> DiceScore:
    """Dice of the binary target mask over all pixels of a split: 2 |P & T| / (|P| + |T|).

    Pooled over pixels rather than averaged over images: a frame that looks away from the
    target has an empty label, where a per-image Dice is 0 for a single false pixel and
    undefined otherwise, and a few such frames would swing a per-image mean."""
    with warnings.catch_warnings():
        # average is set explicitly; torchmetrics warns about its default changing regardless
        warnings.filterwarnings("ignore", message="DiceScore metric currently defaults")
        return DiceScore(num_classes=1, average="micro", aggregation_level="global", input_format="one-hot")


class SegmentationTask(L.LightningModule):
    """Trains any registered model on clips (B, T, 3, H, W) -> last-frame mask logits (B, 1, H, W)."""

    def __init__(self, model: dict[str, Any], loss: dict[str, Any], optim: dict[str, Any], threshold: float = 0.5):
        super().__init__()
        self.save_hyperparameters()
        model_kwargs = dict(model)
        self.net: nn.Module = build_model(model_kwargs.pop("name"), **model_kwargs)
        loss_kwargs = dict(loss)
        self.loss_fn: nn.Module = build_loss(loss_kwargs.pop("name"), **loss_kwargs)
        optim = dict(optim)
        if optim.get("name") not in OPTIMIZERS:
            raise ValueError(f"unknown optimiser {optim.get('name')!r} in optim.name; known: {', '.join(OPTIMIZERS)}")
        if (optim.get("scheduler") or "none") not in SCHEDULERS:
            raise ValueError(f"unknown optim.scheduler {optim.get('scheduler')!r}; known: {', '.join(SCHEDULERS)}")
        self.optim = optim
        self.logit_threshold = float(torch.logit(torch.tensor(threshold)))
        self.train_dice, self.val_dice, self.test_dice = dice_metric(), dice_metric(), dice_metric()

    def forward(self, clip: Tensor) -> Tensor:
        """clip: (B, T, 3, H, W) RGB in [0, 1] -> logits of the last frame's mask: (B, 1, H, W)."""
        return self.net(clip)

    def _shared_step(self, batch: tuple[Tensor, ...], split: str) -> dict[str, Tensor]:
        clip, mask = batch[0], batch[1]  # val and test batches also carry an info dict
        logits = self(clip)
        loss = self.loss_fn(logits, mask)
        dice = getattr(self, f"{split}_dice")
        dice.update((logits.detach() > self.logit_threshold).long(), mask.long())
        on_step = split == "train"
        self.log(f"{split}/loss", loss, on_step=on_step, on_epoch=True, prog_bar=True, batch_size=clip.shape[0])
        self.log(f"{split}/dice", dice, on_step=False, on_epoch=True, prog_bar=True, batch_size=clip.shape[0])
        # the logits go to callbacks (on_*_batch_end's outputs): quality metrics, image logging
        return {"loss": loss, "logits": logits.detach()}

    def training_step(self, batch, batch_idx):
        return self._shared_step(batch, "train")["loss"]

    def validation_step(self, batch, batch_idx):
        return self._shared_step(batch, "val")

    def test_step(self, batch, batch_idx):
        return self._shared_step(batch, "test")

    def configure_optimizers(self):
        optim = dict(self.optim)
        name = optim.pop("name")
        scheduler = optim.pop("scheduler", None) or "none"
        optimizer = OPTIMIZERS[name](self.parameters(), **optim)
        if scheduler == "none":
            return optimizer
        max_epochs = max(1, self.trainer.max_epochs or 1)
        cosine = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max_epochs)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": cosine, "interval": "epoch"}}
