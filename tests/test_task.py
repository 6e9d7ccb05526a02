"""The LightningModule's metric and optimiser set-up."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from lightning.pytorch.callbacks import Callback
from sklearn.metrics import f1_score
from torch.utils.data import DataLoader, TensorDataset

from dflow.training.task import SegmentationTask, dice_metric
from tests.helpers import quiet_trainer

MODEL = {"name": "dflow", "colours": ["rgb"], "hidden_channels": [4]}
LOSS = {"name": "bce"}
COSINE = {"name": "adam", "lr": 0.1, "scheduler": "cosine"}


def test_dice_is_pooled_over_pixels_and_equals_f1():
    rng = np.random.default_rng(0)
    target = rng.random((3, 1, 8, 8)) < 0.4
    pred = rng.random((3, 1, 8, 8)) < 0.5
    target[2] = False  # a frame looking away from the field: empty label
    metric = dice_metric()
    metric.update(torch.from_numpy(pred).long(), torch.from_numpy(target).long())
    # binary Dice over all pixels is the F1 score of the flattened masks
    expected = f1_score(target.ravel(), pred.ravel())
    assert metric.compute().item() == pytest.approx(expected, abs=1e-6)
    hand = 2 * (pred & target).sum() / (pred.sum() + target.sum())
    assert metric.compute().item() == pytest.approx(hand, abs=1e-6)


def test_unknown_optimiser_and_scheduler_are_named():
    with pytest.raises(ValueError, match="unknown optimiser 'adamax'.*adam, adamw, sgd"):
        SegmentationTask(model=MODEL, loss=LOSS, optim={"name": "adamax", "lr": 0.1})
    with pytest.raises(ValueError, match="unknown optim.scheduler 'step'"):
        SegmentationTask(model=MODEL, loss=LOSS, optim={"name": "adam", "lr": 0.1, "scheduler": "step"})


def test_forward_predicts_the_last_frame():
    task = SegmentationTask(model=MODEL, loss=LOSS, optim={"name": "adam", "lr": 0.1})
    clip = torch.rand(2, 3, 3, 12, 16)
    logits = task(clip)
    assert logits.shape == (2, 1, 12, 16)
    per_frame, _ = task.net.forward_clip(clip)
    torch.testing.assert_close(per_frame[:, -1], logits)


class RateAtEachStep(Callback):
    """The optimiser's rate as each training batch begins."""

    def __init__(self):
        self.rates: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.rates.append(trainer.optimizers[0].param_groups[0]["lr"])


def fit_rates(task: SegmentationTask, ckpt_path: str | None = None, **limits) -> list[float]:
    """The rate of each step of a fit over 2 batches an epoch (4 clips of 2 frames, 8x8)."""
    clips, masks = torch.rand(4, 2, 3, 8, 8, generator=torch.Generator().manual_seed(0)), torch.ones(4, 1, 8, 8)
    rates = RateAtEachStep()
    trainer = quiet_trainer(rates, limit_val_batches=0, **limits)
    trainer.fit(task, DataLoader(TensorDataset(clips, masks), batch_size=2), ckpt_path=ckpt_path)
    return rates.rates


def cosine_rate(lr: float, done: int, length: int) -> float:
    return lr * (1 + math.cos(math.pi * done / length)) / 2


def test_cosine_anneals_over_the_epochs_or_over_the_steps_that_bound_the_run():
    by_epochs = fit_rates(SegmentationTask(MODEL, LOSS, COSINE), max_epochs=3)
    # per epoch: 1, (1 + cos(pi/3)) / 2 = 3/4, (1 + cos(2 pi/3)) / 2 = 1/4 of the rate, each for both batches
    assert by_epochs == pytest.approx([0.1, 0.1, 0.075, 0.075, 0.025, 0.025])
    by_steps = fit_rates(SegmentationTask(MODEL, LOSS, COSINE), max_epochs=-1, max_steps=6)
    # per step over 6 steps (3 epochs): (1 + cos(pi k/6)) / 2, never 0 before the end
    halves = [1, (1 + 3**0.5 / 2) / 2, 0.75, 0.5, 0.25, (1 - 3**0.5 / 2) / 2]
    assert by_steps == pytest.approx([0.1 * h for h in halves])
    # trainer.max_steps=4 ends the run in epoch 2 of 10: the cosine anneals over those 4 steps
    by_first_limit = fit_rates(SegmentationTask(MODEL, LOSS, COSINE), max_epochs=10, max_steps=4)
    assert by_first_limit == pytest.approx([cosine_rate(0.1, k, 4) for k in range(4)])


class ValidatedEpochs(Callback):
    def __init__(self):
        self.epochs: list[int] = []

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        self.epochs.append(trainer.current_epoch)


@pytest.mark.parametrize("limits", [{"max_epochs": 3}, {"max_epochs": 10, "max_steps": 6}])
def test_the_last_epoch_is_validated_whichever_limit_ends_the_run(limits):
    """check_val_every_n_epoch=2 over 3 epochs of 2 batches validates the 2nd epoch, and the last."""
    loader = DataLoader(TensorDataset(torch.rand(4, 2, 3, 8, 8), torch.ones(4, 1, 8, 8)), batch_size=2)
    seen = ValidatedEpochs()
    trainer = quiet_trainer(seen, num_sanity_val_steps=0, check_val_every_n_epoch=2, **limits)
    trainer.fit(SegmentationTask(MODEL, LOSS, {"name": "adam", "lr": 0.1}), loader, loader)
    assert seen.epochs == [1, 2]


def test_a_resumed_run_given_more_epochs_follows_the_longer_cosine(tmp_path, caplog):
    first = SegmentationTask(MODEL, LOSS, COSINE)
    fit_rates(first, max_epochs=2)
    first.trainer.save_checkpoint(tmp_path / "last.ckpt")
    with caplog.at_level(logging.WARNING, logger="dflow.training.task"):
        rates = fit_rates(SegmentationTask(MODEL, LOSS, COSINE), str(tmp_path / "last.ckpt"), max_epochs=4)
    # epochs 2 and 3 of a 4-epoch cosine, not the 2-epoch one's 0 and its climb back
    assert rates == pytest.approx([cosine_rate(0.1, 2, 4)] * 2 + [cosine_rate(0.1, 3, 4)] * 2)
    assert "anneals over 2 epochs, this run's over 4" in caplog.text


def test_last_frame_supervision_skips_the_warm_up_too():
    """supervise=last scores a clip's last frame only where it is past the warm-up, as every does."""
    task = SegmentationTask(MODEL, LOSS, COSINE, supervise="last", warmup=4)
    clip, mask = torch.rand(2, 3, 3, 8, 8), torch.ones(2, 1, 8, 8)
    # stream slots at frames 3-5 and 0-2 of their sequences: last frames 5 (>= 4) and 2 (< 4)
    info = {"start": torch.tensor([False, True]), "first": torch.tensor([3, 0])}
    with torch.no_grad():
        _, _, supervised = task._train_logits((clip, mask, info))
        assert supervised.tolist() == [[True], [False]]
        info["labelled"] = torch.tensor([[False], [True]])  # and only where labelled
        assert task._train_logits((clip, mask, info))[2].tolist() == [[False], [False]]
    # window clips count from their own first frame: a 4-frame clip's last frame is frame 3
    task.log = lambda *a, **k: None  # no trainer to log to
    clip, mask = torch.rand(2, 4, 3, 8, 8), (torch.rand(2, 1, 8, 8) > 0.5).float()
    for warmup, expected in ((3, F.binary_cross_entropy_with_logits(task(clip), mask)), (4, torch.tensor(0.0))):
        task.warmup = warmup
        torch.testing.assert_close(task.training_step((clip, mask), 0), expected)
