"""The LightningModule's metric and optimiser set-up."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.metrics import f1_score

from dflow.training.task import SegmentationTask, dice_metric

MODEL = {"name": "dflow", "colours": ["rgb"], "hidden_channels": [4]}
LOSS = {"name": "bce"}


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
