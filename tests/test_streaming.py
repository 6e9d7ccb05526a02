"""Streaming metrics on sequences built by hand, whose Dice, drift and agreement are worked out
here: toy models with known outputs, a split of single images, sequences too short to stream."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from dflow.callbacks.streaming import StreamingQuality
from dflow.data.clips import DecodedSequence
from dflow.evaluation.streaming import count_sequences
from dflow.models.base import RecurrentModel, SegmentationModel
from tests.helpers import quiet_trainer

H, W = 4, 6


class AllTarget(SegmentationModel):
    """Predicts the target everywhere."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(()))  # a device to run on

    def forward(self, clip):
        return torch.full((clip.shape[0], 1, *clip.shape[-2:]), 10.0)


class NoTarget(AllTarget):
    """Predicts the target nowhere: a dead model."""

    def forward(self, clip):
        return -super().forward(clip)


class Alternating(RecurrentModel):
    """Target everywhere on the sequence's even frames, nowhere on its odd ones: the state counts."""

    def __init__(self):
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(()))

    def init_state(self, batch_size, height, width, *, device=None, dtype=None):
        return torch.zeros(batch_size)

    def step(self, x_t, state=None):
        state = self.init_state(x_t.shape[0], *x_t.shape[-2:]) if state is None else state
        sign = 1.0 if int(state[0]) % 2 == 0 else -1.0
        return torch.full((x_t.shape[0], 1, *x_t.shape[-2:]), 10.0 * sign), state + 1

    def forward(self, clip, state=None):
        logits = None
        for t in range(clip.shape[1]):
            logits, state = self.step(clip[:, t], state)
        return logits


def sequence(name: str, label_fractions: list[float]) -> DecodedSequence:
    """Frames of noise; frame t's label covers the first label_fractions[t] of its pixels."""
    n = len(label_fractions)
    masks = np.zeros((n, H, W), bool)
    for t, fraction in enumerate(label_fractions):
        masks[t].flat[: round(fraction * H * W)] = True
    frames = np.random.default_rng(0).integers(0, 256, (n, H, W, 3), dtype=np.uint8)
    return DecodedSequence(name, frames, masks)


def dice(tp: float, predicted: float, target: float) -> float:
    return 2 * tp / (predicted + target)


def test_dice_and_drift_of_a_model_that_predicts_the_target_everywhere():
    # 6 frames: the first three half labelled, the last three a quarter; drift_frames=2 -> 2 each end
    seq = sequence("s", [0.5, 0.5, 0.5, 0.25, 0.25, 0.25])
    found = count_sequences(AllTarget(), [seq], drift_frames=2).metrics()
    pixels = H * W
    assert found["dice_stream"] == pytest.approx(dice(4.5 * pixels / 2, 6 * pixels, 4.5 * pixels / 2))
    assert found["dice_stream_first"] == pytest.approx(dice(pixels, 2 * pixels, pixels))  # 2/3
    assert found["dice_stream_last"] == pytest.approx(dice(pixels / 2, 2 * pixels, pixels / 2))  # 2/5
    assert found["temporal_agreement_stream"] == 1.0
    assert found["stream_frames"] == 6 and "dice_exact_stream" not in found


def test_the_state_is_carried_within_a_sequence_and_fresh_at_the_next():
    """The alternating model predicts frames 0, 2, 4 of each sequence: a state carried across a
    sequence start would shift the second sequence's pattern."""
    first, second = sequence("a", [1.0] * 3), sequence("b", [1.0] * 3)
    found = count_sequences(Alternating(), [first, second], drift_frames=1).metrics()
    # per sequence: frames 0 and 2 right (all pixels), frame 1 missed
    pixels = H * W
    assert found["dice_stream"] == pytest.approx(dice(4 * pixels, 4 * pixels, 6 * pixels))
    assert found["dice_stream_first"] == pytest.approx(1.0)  # frame 0 of each: predicted
    assert found["dice_stream_last"] == pytest.approx(1.0)  # frame 2 of each: predicted
    assert found["temporal_agreement_stream"] == 0.0  # every consecutive pair disagrees everywhere


def test_the_drift_frames_scored_in_window_mode_too():
    """window=2: each drift frame's mask from the two frames up to it (one at frame 0), from a
    zero state. The alternating model then predicts frame 0 only (a one-frame window) and misses
    every two-frame window; streamed, it predicts frames 0, 2, 4. Worked out for 5 fully labelled
    frames with drift_frames=2: first frames 0, 1 and last frames 3, 4."""
    found = count_sequences(Alternating(), [sequence("a", [1.0] * 5)], drift_frames=2, window=2).metrics()
    assert found["dice_stream_first"] == pytest.approx(2 / 3)  # frame 0 hit, frame 1 missed
    assert found["dice_stream_last"] == pytest.approx(2 / 3)  # frame 3 missed, frame 4 hit
    assert found["dice_window_first"] == pytest.approx(2 / 3)  # frame 0's one-frame window hit
    assert found["dice_window_last"] == 0.0  # two-frame windows: always missed
    assert "dice_window_first" not in count_sequences(Alternating(), [sequence("a", [1.0] * 5)]).metrics()


class Logged:
    """What a LightningModule gives the callback: its net, threshold, window Dice and log()."""

    def __init__(self, net, window_dice: float):
        self.net, self.logit_threshold, self.device = net, 0.0, torch.device("cpu")
        self.val_dice = SimpleNamespace(compute=lambda: torch.tensor(window_dice))
        self.logged: dict[str, float] = {}

    def log(self, name, value):
        self.logged[name] = value


def trainer_over(sequences):
    dataset = SimpleNamespace(sequences=sequences)
    return SimpleNamespace(
        datamodule=SimpleNamespace(dataset=lambda split: dataset),
        global_rank=0,
        world_size=1,
        sanity_checking=False,
        current_epoch=0,
    )


def test_a_split_of_single_images_falls_back_to_window_dice_and_says_so(caplog):
    module = Logged(AllTarget(), window_dice=0.7)
    singles = [sequence(f"image{i}", [0.5]) for i in range(3)]
    with caplog.at_level(logging.INFO, logger="dflow.callbacks.streaming"):
        StreamingQuality().on_validation_epoch_end(trainer_over(singles), module)
    assert module.logged == {"val/dice_stream": pytest.approx(0.7)}
    assert "no sequence to stream" in caplog.text and "window-mode Dice" in caplog.text
    assert "image0, image1, image2" in caplog.text  # the left-out sequences are named


def test_short_sequences_are_named_and_left_out(caplog):
    module = Logged(AllTarget(), window_dice=0.1)
    split = [sequence("long", [0.5] * 4), sequence("lonely", [0.5])]
    with caplog.at_level(logging.INFO, logger="dflow.callbacks.streaming"):
        StreamingQuality().on_validation_epoch_end(trainer_over(split), module)
    assert module.logged["val/stream_sequences"] == 1 and module.logged["val/stream_frames"] == 4
    assert module.logged["val/dice_stream"] == pytest.approx(dice(2, 4, 2))
    assert "1 one-frame sequence(s) left out: lonely" in caplog.text


def test_sequences_that_end_within_the_warm_up_are_named_and_left_out(caplog):
    module = Logged(AllTarget(), window_dice=0.1)
    module.warmup = 3  # task.warmup: a sequence must reach past its first 3 frames
    split = [sequence("long", [0.5] * 4), sequence("short", [0.5] * 3)]
    with caplog.at_level(logging.INFO, logger="dflow.callbacks.streaming"):
        StreamingQuality().on_validation_epoch_end(trainer_over(split), module)
    assert module.logged["val/stream_sequences"] == 1 and module.logged["val/stream_frames"] == 4
    assert "shorter than the warm-up + 1 (task.warmup=3)" in caplog.text and "short" in caplog.text


def test_a_model_that_predicts_one_class_on_every_pixel_is_called_dead():
    """The fraction of pixels predicted as the target, by hand: 1 for AllTarget, 0 for NoTarget,
    half the frames for Alternating; only the first two are dead."""
    split = [sequence("a", [0.5] * 4), sequence("b", [0.25] * 3)]
    counted = {m: count_sequences(m(), split) for m in (AllTarget, NoTarget, Alternating)}
    assert counted[AllTarget].metrics()["target_predicted_stream"] == 1.0
    assert counted[NoTarget].metrics()["target_predicted_stream"] == 0.0
    assert counted[Alternating].metrics()["target_predicted_stream"] == pytest.approx((2 + 2) / 7)
    assert counted[AllTarget].degenerate() == "only target" and counted[NoTarget].degenerate() == "no target"
    assert counted[Alternating].degenerate() is None


def test_a_run_whose_every_validation_is_dead_is_named_so_and_one_live_validation_clears_it(caplog):
    """Every validation of NoTarget is dead: the log says so at each, and the callback's verdict
    (what dflow.train writes to metrics.json) names it; a live validation or test clears it."""
    split = [sequence("a", [0.5] * 4)]
    dead = StreamingQuality()
    with caplog.at_level(logging.WARNING, logger="dflow.callbacks.streaming"):
        for _ in range(2):
            dead.on_validation_epoch_end(trainer_over(split), Logged(NoTarget(), window_dice=0.0))
    assert "val: the model predicts no target on every labelled pixel of 4 streamed frames" in caplog.text
    assert dead.metrics == {"degenerate": "predicts no target on every val frame of all 2 validation(s)"}
    revived = StreamingQuality()
    revived.on_validation_epoch_end(trainer_over(split), Logged(NoTarget(), window_dice=0.0))
    revived.on_validation_epoch_end(trainer_over(split), Logged(Alternating(), window_dice=0.5))
    assert revived.metrics == {}
    revived.on_test_epoch_end(trainer_over(split), Logged(AllTarget(), window_dice=0.5))
    assert revived.metrics == {"degenerate": "predicts only target on every test frame with the chosen checkpoint"}


class Streamed(L.LightningModule):
    """A toy net in a real fit: what the callback reads (net, threshold, log) and a step to train."""

    def __init__(self, net):
        super().__init__()
        self.net, self.logit_threshold = net, 0.0

    def training_step(self, batch, batch_idx):
        return (self.net.anchor - 1) ** 2

    def validation_step(self, batch, batch_idx):
        pass

    test_step = validation_step

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


class OneSequence(L.LightningDataModule):
    """Every split: one 4-frame sequence to stream, one batch a loop."""

    def dataset(self, split):
        return SimpleNamespace(sequences=[sequence("a", [0.5] * 4)])

    def train_dataloader(self):
        return DataLoader(TensorDataset(torch.zeros(1)))

    val_dataloader = test_dataloader = train_dataloader


def test_the_dead_verdict_counts_every_validation_across_a_resume(tmp_path):
    """Lightning fits, checkpoints and resumes: a run whose net is live in the first session and dead after
    is not dead (one live validation clears it); one dead in all 3 epochs of 2 sessions is, over 3
    validations, still after the test of its first checkpoint (which restores the callbacks' state)."""

    def fit(net, epochs: int, resume=None) -> tuple[L.Trainer, StreamingQuality]:
        streaming = StreamingQuality()
        trainer = quiet_trainer(streaming, max_epochs=epochs, num_sanity_val_steps=0)
        trainer.fit(Streamed(net), datamodule=OneSequence(), ckpt_path=resume)
        return trainer, streaming

    for first, then in ((Alternating, NoTarget), (NoTarget, NoTarget)):
        trainer, _ = fit(first(), 1)
        trainer.save_checkpoint(tmp_path / "epoch0.ckpt")
        trainer, streaming = fit(then(), 3, tmp_path / "epoch0.ckpt")
        if first is Alternating:
            assert streaming.metrics == {}
    trainer.test(datamodule=OneSequence(), ckpt_path=tmp_path / "epoch0.ckpt", weights_only=True)
    assert streaming.metrics == {"degenerate": "predicts no target on every val frame of all 3 validation(s)"}
