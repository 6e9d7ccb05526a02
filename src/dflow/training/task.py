"""The LightningModule: a segmentation model, its loss, its optimiser and Dice per split.

It takes plain values only (dicts of names and numbers), so a checkpoint loads with
`torch.load(path, weights_only=True)` and `SegmentationTask.load_from_checkpoint(path)` needs
no Hydra.
"""

from __future__ import annotations

import logging
import math
import random
import warnings
from typing import Annotated, Any, Literal

import lightning as L
import numpy as np
import torch
from torch import Tensor, nn
from torch.utils._pytree import tree_map
from torchmetrics.segmentation import DiceScore

from dflow.cells.base import channels_last_copy, kept_state
from dflow.config.schema import Note, Range, check_arguments
from dflow.errors import DataError
from dflow.losses import build_loss
from dflow.models import build_model
from dflow.models.resolution import block_mean, logits_at, random_windows
from dflow.training.optimizers import OPTIMIZERS, SCHEDULERS
from dflow.training.precision import resolve_compile

log = logging.getLogger(__name__)

NonFinitePolicy = Literal["stop", "skip"]  # the top-level key on_nonfinite
Supervision = Literal["last", "every"]  # the frames of a training clip the loss is taken on
# how a low-res epoch makes its smaller batches: resize (block means of the whole frame) | crop
# (a random window of each clip at the data's own resolution)
LowResMode = Literal["resize", "crop"]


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


def _checked_optim(optim: dict[str, Any]) -> dict[str, Any]:
    optim = dict(optim)
    if optim.get("name") not in OPTIMIZERS:
        raise ValueError(f"unknown optimiser {optim.get('name')!r} in optim.name; known: {', '.join(OPTIMIZERS)}")
    if (optim.get("scheduler") or "none") not in SCHEDULERS:
        raise ValueError(f"unknown optim.scheduler {optim.get('scheduler')!r}; known: {', '.join(SCHEDULERS)}")
    return optim


def _last_mask(mask: Tensor) -> Tensor:
    """The last frame's mask, (B, 1, 1, H, W), of a batch's (B, 1, H, W) or every frame's (B, T, 1, H, W)."""
    return (mask[:, -1] if mask.dim() == 5 else mask)[:, None]


class SegmentationTask(L.LightningModule):
    """Trains any registered model on clips (B, T, 3, H, W) and scores its last-frame logits.

    The loss is on each clip's last frame (`supervise="last"`, the paper's one-step prediction) or
    on every frame (`"every"`, by `forward_clip`), either way not on each sequence's first `warmup`
    frames nor the unlabelled ones (items carry {"labelled"}; the state still runs through them). Stream batches
    (`data.train_batches=streams`, items with {"start", "first"}) continue their sequences: one
    batch's detached state starts the next, zeroed in the slots that start a sequence (truncated
    backpropagation through time).
    Validation and test score each window's last frame (the streaming callback, whole sequences).
    """

    def __init__(
        self,
        model: dict[str, Any],
        loss: dict[str, Any],
        optim: dict[str, Any],
        threshold: float = 0.5,
        on_nonfinite: NonFinitePolicy = "stop",
        seed: int | None = None,
        supervise: Supervision = "last",
        warmup: Annotated[int, Range(0), Note("unsupervised frames at each sequence's start")] = 0,
        low_res_epochs: Annotated[int, Range(0), Note("first epochs trained at a lower resolution")] = 0,
        low_res_factor: Annotated[int, Range(1), Note("how many times smaller each side is then")] = 2,
        low_res_val: Annotated[bool, Note("validate low-res epochs at their training size")] = False,
        low_res_mode: LowResMode = "resize",
    ):
        """on_nonfinite: `stop` raises NonFiniteLossError before the optimiser step, so the weights
        and checkpoints stay the last good ones; `skip` drops that batch's update and goes on.
        seed: re-seeds the global generators at every training batch (`seed_batch`); None leaves them.
        supervise: `last`, the default, is what older checkpoints trained with; dflow.train sets `every`.
        low_res_*: progressive resizing: the first `low_res_epochs` epochs train on batches
        `low_res_factor` times smaller per side (frames by area, masks by block majority). Test and
        the saved model are at the data's resolution; so is validation, unless `low_res_val` runs a
        low-res epoch's model at its training size, and the best checkpoint is then chosen over
        low-res and full-size epochs' val Dice as each ran."""
        super().__init__()
        self.save_hyperparameters()
        self.net: nn.Module = build_model(**model)
        self.loss_fn: nn.Module = build_loss(**loss)
        self.optim = _checked_optim(optim)
        check_arguments(SegmentationTask.__init__, on_nonfinite=on_nonfinite)
        check_arguments(
            SegmentationTask.__init__,
            "task.",
            supervise=supervise,
            warmup=warmup,
            low_res_epochs=low_res_epochs,
            low_res_factor=low_res_factor,
            low_res_val=low_res_val,
            low_res_mode=low_res_mode,
        )
        self.on_nonfinite, self.seed = on_nonfinite, seed
        self.supervise, self.warmup = supervise, int(warmup)
        self.low_res_epochs, self.low_res_factor = int(low_res_epochs), int(low_res_factor)
        self.low_res_val, self.low_res_mode = bool(low_res_val), low_res_mode
        self.logit_threshold = float(torch.logit(torch.tensor(threshold)))
        self.train_dice, self.val_dice, self.test_dice = dice_metric(), dice_metric(), dice_metric()
        # what a training step calls (compile_net compiles them): every frame's logits, the last frame's
        self.clip_fn, self.last_fn = self.net.forward_clip, self.__call__
        # (the compile setting, the accelerator), which dflow.train sets: decided at train start
        self.compile_plan: tuple[bool | str, str] | None = None
        self.carried: Any = None  # the detached state a stream batch hands the next one
        self.carried_for: tuple[int, ...] = ()  # (batch, height, width) of the clips it came from
        # val's and test's channels-last copy (eval_net), in a list: not a submodule, so neither in
        # the state dict nor in the parameters
        self._eval_copy: list[nn.Module] = []
        self.skipped_steps = 0  # batches whose update `skip` dropped, over the whole run
        self.deployed: dict[str, Any] = {}  # a loaded checkpoint's deploy settings: dflow.eval judges it by them
        self._epoch_skipped = 0
        self._loss: Tensor | None = None

    def forward(self, clip: Tensor) -> Tensor:
        """clip: (B, T, 3, H, W) RGB in [0, 1] -> logits of the last frame's mask: (B, 1, H, W)."""
        return self.net(clip)

    def compile_net(self) -> None:
        """torch.compile what a training step calls (forward_clip, and forward for last-frame
        training). The module is left as it is, so parameter names and checkpoints stay the plain
        model's; validation and test run eagerly, sparing a compile per batch size. Shapes are
        static, as inductor's dynamic-shape graph fails on a strided stem's sizes (TypeError:
        cannot determine truth value of Relational)."""
        self.clip_fn = torch.compile(self.net.forward_clip, dynamic=False)
        self.last_fn = torch.compile(self.net.forward, dynamic=False)

    def _carry(self, start: Tensor, clip: Tensor) -> Any:
        """The state a stream batch starts from: the last batch's, zeroed in slots that start a sequence."""
        batch, _, _, height, width = clip.shape
        # a state from a batch of other clips' size (a new epoch at another resolution) is not continued
        if self.carried is None or bool(start.all()) or self.carried_for != (batch, height, width):
            return self.net.init_state(batch, height, width, device=clip.device, dtype=torch.float32)
        return kept_state(~start.bool(), self.carried)

    def shrink(self, clip: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """The batch at 1/low_res_factor of its size in the first low_res_epochs, else as it is."""
        factor = self.low_res_factor
        if factor == 1 or self.current_epoch >= self.low_res_epochs:
            return clip, mask
        if self.low_res_mode == "crop":
            trainer = self._trainer
            share = (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)
            return random_windows(clip, mask, factor, *share)
        return block_mean(clip, factor), (block_mean(mask, factor) > 0.5).to(mask.dtype)

    def eval_factor(self) -> int:
        """How many times smaller per side validation runs the model: low_res_factor in fit's
        low-res epochs with low_res_val, else 1 (crop-mode epochs train at the data's own scale)."""
        if not self.low_res_val or self.low_res_factor == 1 or self.low_res_mode == "crop" or self._trainer is None:
            return 1
        fitting = self.trainer.state.fn == "fit"
        return self.low_res_factor if fitting and self.current_epoch < self.low_res_epochs else 1

    def _train_logits(self, batch: tuple[Tensor, ...]) -> tuple[Tensor, Tensor, Tensor | None]:
        """(logits (B, T', 1, H, W), masks of the same shape, the (B, T') frames the loss is taken on
        or None for all) of a training batch."""
        clip, mask = self.shrink(batch[0], batch[1])
        info = batch[2] if len(batch) > 2 else {}
        stream = "start" in info  # a stream batch: its slots continue their sequences
        supervised = self._supervised(info, clip)
        if not stream and self.supervise == "last":
            # the paper's: the last frame's prediction only (a window clip ends on a labelled frame)
            return self.last_fn(clip)[:, None], _last_mask(mask), supervised
        if self.supervise == "every" and mask.dim() != 5:
            raise DataError(
                "task.supervise=every needs every frame's mask, and the training items carry the last frame's "
                "only; a data set that overrides ClipDataset.__getitem__ must honour its clip_masks attribute, "
                "or set task.supervise=last"
            )
        if stream and self.net.recurrent:
            logits, state = self.clip_fn(clip, self._carry(info["start"], clip))
            self.carried = tree_map(lambda t: t.detach(), state)
            self.carried_for = (clip.shape[0], *clip.shape[-2:])
        else:
            logits, _ = self.clip_fn(clip, None)
        if self.supervise == "last":
            return logits[:, -1:], _last_mask(mask), supervised
        return logits, mask, supervised

    def _supervised(self, info: dict[str, Any], clip: Tensor) -> Tensor | None:
        """The (B, T') frames of a training batch the loss is taken on (T' = 1 with supervise=last),
        or None for all: the labelled ones at or past the warm-up, counted from each sequence's
        start in a stream batch and from each clip's first frame in a window one."""
        first = info.get("first", torch.zeros(clip.shape[0], dtype=torch.long))
        position = first.to(clip.device).view(-1, 1) + torch.arange(clip.shape[1], device=clip.device)
        if self.supervise == "last":
            position = position[:, -1:]
        supervised = position >= self.warmup if self.warmup else None
        labelled = info.get("labelled")  # sparse labels: (B, T) or (B, 1), the frames that carry one
        if labelled is not None:
            labelled = labelled.to(clip.device)
            supervised = labelled if supervised is None else supervised & labelled
        return supervised

    def training_step(self, batch, batch_idx):
        logits, mask, supervised = self._train_logits(batch)
        if supervised is not None:
            logits, mask = logits[supervised], mask[supervised]  # (N, 1, H, W): the labelled frames after the warm-up
        else:
            logits, mask = logits.flatten(0, 1), mask.flatten(0, 1)
        n_clips = batch[0].shape[0]
        # where no frame of the batch is supervised (warming up, or unlabelled): no loss, and a gradient of zeros
        loss = self.loss_fn(logits, mask) if logits.shape[0] else logits.sum() * 0.0
        self._loss = loss.detach()
        if self.on_nonfinite == "skip" and not bool(torch.isfinite(loss)):
            return loss  # a batch whose update is skipped counts in neither the epoch's loss nor its Dice
        if logits.shape[0]:
            self._update_dice(self.train_dice, logits, mask)
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True, batch_size=n_clips, sync_dist=True)
        self.log("train/dice", self.train_dice, on_step=False, on_epoch=True, prog_bar=True, batch_size=n_clips)
        return loss

    def _shared_step(self, batch: tuple[Tensor, ...], split: str) -> dict[str, Tensor]:
        clip, mask = batch[0], batch[1]  # val and test batches also carry an info dict
        factor = self.eval_factor() if split == "val" else 1
        # a low-res epoch's validation: the model at its training size, the logits scaled to the frame's
        logits = logits_at(self._window_logits(block_mean(clip, factor)), *clip.shape[-2:])
        loss = self.loss_fn(logits, mask)
        dice = getattr(self, f"{split}_dice")
        self._update_dice(dice, logits, mask)
        # sync_dist: under DDP the epoch's loss is the mean over every process's clips
        n_clips = clip.shape[0]
        self.log(f"{split}/loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=n_clips, sync_dist=True)
        self.log(f"{split}/dice", dice, on_step=False, on_epoch=True, prog_bar=True, batch_size=n_clips)
        # the logits go to callbacks (on_*_batch_end's outputs): quality metrics, image logging
        return {"loss": loss, "logits": logits.detach()}

    def _update_dice(self, dice: DiceScore, logits: Tensor, mask: Tensor) -> None:
        dice.update((logits.detach() > self.logit_threshold).long(), mask.long())

    def _window_logits(self, clip: Tensor) -> Tensor:
        """The last frame's logits of each val or test clip from a zero state: on the channels-last
        copy, its frames stepped one by one in that layout (the same sums as `forward`)."""
        net = self.eval_net()
        if net is self.net:
            return self(clip)
        state = None
        for frame in clip.unbind(dim=1):
            logits, state = net.step(frame.contiguous(memory_format=torch.channels_last), state)
        return logits

    def on_before_optimizer_step(self, optimizer) -> None:
        """After backward, before clipping and the step: a non-finite loss or gradient stops the
        run or drops the update. In DDP the decision is taken over all processes together, so they
        all stop or all skip."""
        checked = [self._loss.reshape(1).float()]
        # with a 16-bit grad scaler, infinite gradients are its own signal to lower the scale
        if getattr(self.trainer.precision_plugin, "scaler", None) is None:
            grads = [p.grad for p in self.parameters() if p.grad is not None]
            checked += [torch.stack(torch._foreach_norm(grads)).float()] if grads else []
        bad = not bool(torch.cat(checked).isfinite().all())  # one device sync per step
        if self.trainer.world_size > 1:
            bad = self.trainer.strategy.reduce_boolean_decision(bad, all=False)
        if not bad:
            return
        what = "gradient" if bool(torch.isfinite(self._loss)) else "loss"
        value = float(self._loss)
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

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        trainer = self.trainer
        steps = trainer.estimated_stepping_batches  # the run's: the first of the epoch and step limits
        if 0 < steps <= trainer.global_step and (trainer.check_val_every_n_epoch or 1) > 1:
            # trainer.check_val_every_n_epoch skips epochs; the last is validated all the same (Lightning
            # checks after this hook), so that the trained weights are always a candidate for the best checkpoint
            trainer.check_val_every_n_epoch = 1
        if self.on_nonfinite == "skip":
            # logged per batch (the epoch's max is its count at the end): history.csv's row is written before
            # on_train_epoch_end, where it showed the epoch before's count
            count = float(self.skipped_steps)
            self.log("train/skipped_steps", count, on_step=False, on_epoch=True, reduce_fx="max", batch_size=1)

    def on_train_epoch_start(self) -> None:
        self._epoch_skipped = 0
        trainer = self.trainer
        # this epoch's rate (at its first step), for the loggers and history.csv alike
        lr = float(trainer.optimizers[0].param_groups[0]["lr"])
        self.log("train/lr", lr, on_step=False, on_epoch=True, batch_size=1)

    def on_train_epoch_end(self) -> None:
        if self.on_nonfinite == "skip":
            batches = self.trainer.num_training_batches
            if self._epoch_skipped and self._epoch_skipped >= batches:
                raise NonFiniteLossError(
                    f"every update of epoch {self.current_epoch} ({batches} batches) was skipped for a non-finite "
                    "loss or gradient; the data or the model gives NaN on every batch",
                    step=self.global_step,
                    epoch=self.current_epoch,
                )

    def deploy_settings(self) -> dict[str, Any]:
        """What a deployment needs beside the weights, from the run's data module: the frame size
        and clip length the model was trained at, the channel order of its input frames and the
        label threshold. Saved in every checkpoint, so a checkpoint copied alone deploys alone."""
        settings: dict[str, Any] = {"frame_order": "rgb", "threshold": float(self.hparams.get("threshold", 0.5))}
        datamodule = getattr(self._trainer, "datamodule", None)
        for key in ("width", "height", "clip_len", "name"):
            value = getattr(datamodule, key, None)
            if value is not None:
                settings["data" if key == "name" else key] = value
        return settings

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["dflow"] = {"skipped_steps": self.skipped_steps, "deploy": self.deploy_settings()}
        # within an epoch of stream batches, the state the next batch continues from (an epoch
        # starts every slot afresh, so an end-of-epoch checkpoint needs none)
        done = int(self.trainer.fit_loop.epoch_loop.batch_progress.current.processed)
        if self.carried is not None and 0 < done < int(self.trainer.num_training_batches):
            checkpoint["dflow"].update(carried_state=self.carried, carried_for=list(self.carried_for))

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        saved = checkpoint.get("dflow") or {}
        self.skipped_steps = int(saved.get("skipped_steps", 0))
        self.deployed = dict(saved.get("deploy") or {})
        self.carried = saved.get("carried_state")
        self.carried_for = tuple(saved.get("carried_for", ()))

    def _refresh_eval_net(self) -> None:
        """On a CPU, val and test run a recurrent net as it is deployed (`dflow.Segmenter`):
        channels-last frames through a channels-last copy of the weights, made afresh for each
        pass (`eval_net`). The trained module keeps its own layout, so a compiled training step
        is not recompiled."""
        net = self.net
        fast = net.recurrent and next(net.parameters(), torch.empty(0)).device.type == "cpu"
        self._eval_copy = [channels_last_copy(net)] if fast else []

    def eval_net(self) -> nn.Module:
        """The net val and test run: the channels-last copy of this pass on a CPU, else `net`."""
        return self._eval_copy[0] if self._eval_copy else self.net

    def on_test_epoch_start(self) -> None:
        self._refresh_eval_net()

    def on_validation_epoch_start(self) -> None:
        self._refresh_eval_net()
        factor = self.eval_factor()
        if factor > 1 and self.current_epoch == 0 and not self.trainer.sanity_checking:
            log.info(
                "task.low_res_val: epochs 0-%d validate with the model at 1/%d of the data's size per side "
                "(their training size), the masks scaled back to the frame's; test runs at full size",
                self.low_res_epochs - 1,
                factor,
            )

    def validation_step(self, batch, batch_idx):
        return self._shared_step(batch, "val")

    def test_step(self, batch, batch_idx):
        return self._shared_step(batch, "test")

    def _unbounded(self) -> bool:
        return self.trainer.max_epochs in (None, -1) and self.trainer.max_steps <= 0

    def _cosine_length(self) -> tuple[int, str]:
        """How many scheduler steps the cosine anneals over, and what one counts: the run's optimiser
        steps where trainer.max_steps ends it first (Lightning's estimated_stepping_batches, the first of
        the epoch and step limits), else its epochs. At train start (see `_compile_as_planned`)."""
        trainer = self.trainer
        if trainer.max_steps > 0 and trainer.estimated_stepping_batches == trainer.max_steps:
            return trainer.max_steps, "step"
        return max(1, trainer.max_epochs), "epoch"

    def configure_optimizers(self):
        optim = dict(self.optim)
        name = optim.pop("name")
        scheduler = optim.pop("scheduler", None) or "none"
        optimizer = OPTIMIZERS[name](self.parameters(), **optim)
        if scheduler == "none":
            return optimizer
        if self._unbounded():
            log.warning(
                "optim.scheduler=cosine needs a run length (trainer.max_epochs or trainer.max_steps); "
                "with neither, the rate stays at optim.lr"
            )
            return optimizer
        # its length and unit are set at train start (on_train_start), once Lightning can count the steps
        cosine = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=1)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": cosine, "interval": "epoch"}}

    def _compile_as_planned(self) -> None:
        """compile_net where `resolve_compile` says so, weighing the optimiser steps Lightning will
        run (the first of the epoch and step limits, less the steps a resumed checkpoint took); at train
        start, once a resume has restored the loader's state (estimated_stepping_batches would set up a
        loader afresh before that)."""
        if self.compile_plan is None:
            return
        setting, accelerator = self.compile_plan
        left = self.trainer.estimated_stepping_batches - self.trainer.global_step
        if resolve_compile(setting, accelerator, self.net, left):
            # a sweep runs its jobs in one process: without a reset, the compiled graphs of earlier
            # jobs' models count against dynamo's recompile limit and the third job runs eagerly
            torch._dynamo.reset()
            self.compile_net()

    def on_train_start(self) -> None:
        """Compile as planned (`_compile_as_planned`) and set the cosine's length (`_cosine_length`).
        A resumed run given another length (trainer.max_epochs or max_steps raised) continues on a
        cosine over its own length: Lightning restores the checkpoint's, which would anneal to 0 at
        the old end and climb back."""
        self._compile_as_planned()
        configs = self.trainer.lr_scheduler_configs
        cosine = configs[0].scheduler if configs else None
        if not isinstance(cosine, torch.optim.lr_scheduler.CosineAnnealingLR) or self._unbounded():
            return
        length, unit = self._cosine_length()
        configs[0].interval = unit
        # the scheduler steps once per optimiser step or epoch, skipped updates included
        done = self.trainer.global_step if unit == "step" else self.current_epoch
        if (length, done) == (cosine.T_max, cosine.last_epoch):
            return
        if done == 0:  # a fresh run: its rate is optim.lr whatever the length
            cosine.T_max = length
            return
        # the closed form at `done`: a run of this length's rate there, which the next steps recur from
        rates = [
            cosine.eta_min + (base - cosine.eta_min) * (1 + math.cos(math.pi * min(done, length) / length)) / 2
            for base in cosine.base_lrs
        ]
        log.warning(
            "optim.scheduler=cosine: the checkpoint's schedule anneals over %d %ss, this run's over %d; "
            "the rate follows this run's from %s %d on (lr %.3g)",
            cosine.T_max,
            unit,
            length,
            unit,
            done,
            rates[0],
        )
        cosine.T_max, cosine.last_epoch = length, done  # done: in this run's unit, which the checkpoint's may not be
        for group, rate in zip(cosine.optimizer.param_groups, rates, strict=True):
            group["lr"] = rate
        cosine._last_lr = rates
