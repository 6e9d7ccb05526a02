"""The LightningModule: a segmentation model, its loss, its optimiser and Dice per split.

It takes plain values only (dicts of names and numbers), so a checkpoint loads with
`torch.load(path, weights_only=True)` and `SegmentationTask.load_from_checkpoint(path)` needs
no Hydra.
"""

from __future__ import annotations

import logging
import random
import warnings
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from torch import Tensor, nn
from torchmetrics.segmentation import DiceScore

from dflow.config.schema import choices
from dflow.losses import build_loss
from dflow.models import build_model
from dflow.training.optimizers import OPTIMIZERS, SCHEDULERS

log = logging.getLogger(__name__)

# what a NaN or infinite loss or gradient does to training (the top-level key on_nonfinite)
NonFinitePolicy = Literal["stop", "skip"]
NONFINITE_POLICIES = choices(NonFinitePolicy)


class NonFiniteLossError(RuntimeError):
    """Training met a NaN or infinite loss or gradient and stopped before the optimiser step."""

    def __init__(self, message: str, step: int, epoch: int):
        super().__init__(message)
        self.step, self.epoch = step, epoch


def seed_batch(seed: int, epoch: int, batch_idx: int) -> None:
    """The global generators (torch, numpy, Python) at the start of a training batch, from
    (seed, epoch, batch) alone: what the model draws (dropout) is then the same in a resumed run
    as in one never stopped, however many draws the loaders made before."""
    value = ((int(seed) * 1_000_003 + int(epoch)) * 1_000_003 + int(batch_idx)) % 2**32
    torch.manual_seed(value)
    np.random.seed(value)
    random.seed(value)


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

    def __init__(
        self,
        model: dict[str, Any],
        loss: dict[str, Any],
        optim: dict[str, Any],
        threshold: float = 0.5,
        on_nonfinite: NonFinitePolicy = "stop",
        seed: int | None = None,
    ):
        """on_nonfinite: what a NaN or infinite loss or gradient does to training. `stop` raises
        NonFiniteLossError before the optimiser step, so the weights (and the checkpoints) stay the
        last good ones; `skip` drops that batch's update and goes on. seed: re-seeds the global
        generators at every training batch from (seed, epoch, batch) (see `seed_batch`); None leaves them."""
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
        if on_nonfinite not in NONFINITE_POLICIES:
            raise ValueError(f"on_nonfinite must be one of {', '.join(NONFINITE_POLICIES)}; got {on_nonfinite!r}")
        self.on_nonfinite = on_nonfinite
        self.skipped_steps = 0  # batches whose update `skip` dropped, over the whole run
        self._epoch_skipped = 0
        self._loss: Tensor | None = None
        self.seed = seed
        self.logit_threshold = float(torch.logit(torch.tensor(threshold)))
        self.train_dice, self.val_dice, self.test_dice = dice_metric(), dice_metric(), dice_metric()

    def forward(self, clip: Tensor) -> Tensor:
        """clip: (B, T, 3, H, W) RGB in [0, 1] -> logits of the last frame's mask: (B, 1, H, W)."""
        return self.net(clip)

    def _shared_step(self, batch: tuple[Tensor, ...], split: str) -> dict[str, Tensor]:
        clip, mask = batch[0], batch[1]  # val and test batches also carry an info dict
        logits = self(clip)
        loss = self.loss_fn(logits, mask)
        if split == "train" and self.on_nonfinite == "skip" and not bool(torch.isfinite(loss)):
            # a batch whose update is skipped counts in neither the epoch's loss nor its Dice
            return {"loss": loss, "logits": logits.detach()}
        dice = getattr(self, f"{split}_dice")
        dice.update((logits.detach() > self.logit_threshold).long(), mask.long())
        on_step = split == "train"
        # sync_dist: under DDP the epoch's loss is the mean over every process's clips
        n_clips = clip.shape[0]
        self.log(
            f"{split}/loss", loss, on_step=on_step, on_epoch=True, prog_bar=True, batch_size=n_clips, sync_dist=True
        )
        self.log(f"{split}/dice", dice, on_step=False, on_epoch=True, prog_bar=True, batch_size=n_clips)
        # the logits go to callbacks (on_*_batch_end's outputs): quality metrics, image logging
        return {"loss": loss, "logits": logits.detach()}

    def training_step(self, batch, batch_idx):
        loss = self._shared_step(batch, "train")["loss"]
        self._loss = loss.detach()
        return loss

    def on_before_optimizer_step(self, optimizer) -> None:
        """After backward, before clipping and the step: a non-finite loss or gradient stops the
        run or drops the update. In DDP the decision is taken over all processes together, so they
        all stop or all skip."""
        checked = [self._loss.reshape(1).float()] if self._loss is not None else []
        # with a 16-bit grad scaler, infinite gradients are its own signal to lower the scale
        if getattr(self.trainer.precision_plugin, "scaler", None) is None:
            grads = [p.grad for p in self.parameters() if p.grad is not None]
            checked += [torch.stack(torch._foreach_norm(grads)).float()] if grads else []
        bad = not bool(torch.cat(checked).isfinite().all()) if checked else False  # one device sync per step
        if self.trainer.world_size > 1:
            bad = self.trainer.strategy.reduce_boolean_decision(bad, all=False)
        if not bad:
            return
        loss_finite = self._loss is None or bool(torch.isfinite(self._loss))
        what = "loss" if not loss_finite else "gradient"
        value = float(self._loss) if self._loss is not None else float("nan")
        batch_idx = self.trainer.fit_loop.epoch_loop.batch_idx
        where = f"step {self.global_step} (epoch {self.current_epoch}, batch {batch_idx})"
        if self.on_nonfinite == "skip":
            optimizer.zero_grad(set_to_none=True)  # no gradient, no update: optimisers skip such parameters
            self.skipped_steps += 1
            self._epoch_skipped += 1
            log.warning("non-finite %s (loss %s) at %s: this batch's update is skipped", what, value, where)
            return
        raise NonFiniteLossError(
            f"the training {what} was not finite (loss {value}) at {where}; stopped before the optimiser step, "
            "so no weight was changed by it",
            step=self.global_step,
            epoch=self.current_epoch,
        )

    def on_train_batch_start(self, batch, batch_idx: int) -> None:
        if self.seed is not None:
            seed_batch(self.seed, self.current_epoch, batch_idx)

    def on_train_epoch_start(self) -> None:
        self._epoch_skipped = 0

    def on_train_epoch_end(self) -> None:
        if self.on_nonfinite == "skip":
            self.log("train/skipped_steps", float(self.skipped_steps), on_epoch=True, reduce_fx="max")
            batches = self.trainer.num_training_batches
            if self._epoch_skipped and self._epoch_skipped >= batches:
                raise NonFiniteLossError(
                    f"every update of epoch {self.current_epoch} ({batches} batches) was skipped for a non-finite "
                    "loss or gradient; the data or the model gives NaN on every batch",
                    step=self.global_step,
                    epoch=self.current_epoch,
                )

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["dflow"] = {"skipped_steps": self.skipped_steps}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.skipped_steps = int((checkpoint.get("dflow") or {}).get("skipped_steps", 0))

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
