"""A NaN loss stops training before it reaches the weights (or skips the batch, by config), and
a checkpoint is never written with non-finite weights."""

from __future__ import annotations

import csv
import json
import math

import pytest
import torch
from torch.utils.data import DataLoader

from dflow.errors import CheckpointError
from dflow.training.checkpoint_io import AtomicCheckpointIO
from dflow.training.task import NonFiniteLossError, SegmentationTask
from tests.conftest import WITH_TEST_HELPERS
from tests.helpers import NaNBatch, WeightsAroundStep, quiet_trainer
from tests.test_train import train_in

RUN = [
    "model=dflow_small",
    "debug=smoke",
    "trainer.max_epochs=2",
    "+trainer.limit_train_batches=4",
    "+trainer.limit_val_batches=2",
    "callbacks.profiler=null",
    "callbacks.images=null",
    "logger=csv",
    "run_name=badloss",
    "+callbacks.nan._target_=tests.helpers.NaNBatch",
    "+callbacks.nan.step=6",  # the third batch of the second epoch
]


def train(base, *extra):
    return train_in(base, *RUN, *extra, env=WITH_TEST_HELPERS)


def test_a_nan_loss_stops_training_naming_the_step_and_keeps_the_good_checkpoints(tmp_path):
    # a run not named (its folder is its start time), as most first runs are
    result = train_in(tmp_path, *(o for o in RUN if not o.startswith("run_name=")), env=WITH_TEST_HELPERS)
    assert result.returncode == 2, result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("dflow.train: the training loss was not finite (loss nan) at step 6 (epoch 1, batch 2)")
    (run,) = (tmp_path / "logs" / "train" / "runs").iterdir()
    # what to do next: ckpt_path=last resumes the run that run_name names (docs/training.md), so the fix names it
    assert "on_nonfinite=skip" in line and f"resume with run_name={run.name} ckpt_path=last," in line
    folder = run / "checkpoints"
    assert "last.ckpt" in line and str(folder) in line
    last = torch.load(folder / "last.ckpt", weights_only=True)
    assert last["epoch"] == 0 and last["global_step"] == 4  # the first epoch's, the last good one
    assert all(torch.isfinite(v).all() for v in last["state_dict"].values())
    assert not (folder.parent / "metrics.json").exists()


def test_skip_drops_the_bad_batch_and_training_goes_on(tmp_path):
    result = train(tmp_path, "on_nonfinite=skip", "test=false")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "non-finite loss (loss nan) at step 6" in result.stderr + result.stdout
    run = tmp_path / "logs" / "train" / "runs" / "badloss"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["train/skipped_steps"] == 1.0
    assert math.isfinite(metrics["train/loss_epoch"])  # the skipped batch's NaN is not averaged in
    with (run / "history.csv").open() as handle:  # each epoch's row: the count at its own end
        assert [row["train/skipped_steps"] for row in csv.DictReader(handle)] == ["0.0", "1.0"]
    last = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert last["global_step"] == 8 and all(torch.isfinite(v).all() for v in last["state_dict"].values())


def test_in_a_sweep_a_diverged_job_is_logged_and_the_others_go_on(tmp_path):
    result = train_in(tmp_path, "-m", *RUN, "seed=1,2", "test=false", env=WITH_TEST_HELPERS)
    assert result.returncode == 0, result.stderr[-3000:]
    jobs = sorted((tmp_path / "logs" / "train" / "multiruns" / "badloss").iterdir())
    logs = [(job / "train.log").read_text() for job in jobs if job.is_dir() and (job / "train.log").exists()]
    assert len(logs) == 2  # the second job ran after the first one stopped
    assert all("dflow.train: the training loss was not finite (loss nan) at step 6" in log for log in logs)
    # ckpt_path=last finds a job's checkpoints only through the sweep's command: run_name alone names runs/<name>
    assert all("resume with the sweep's command (-m) and run_name=badloss ckpt_path=last," in log for log in logs)


def clips(n: int, frames: int = 2, size: int = 16):
    generator = torch.Generator().manual_seed(0)
    clip = torch.rand(n, frames, 3, size, size, generator=generator)
    mask = (clip[:, -1, :1] > 0.5).float()
    return list(zip(clip, mask, strict=True))


def tiny_task(on_nonfinite: str) -> SegmentationTask:
    return SegmentationTask(
        model={"name": "dflow", "colours": ["rgb"], "hidden_channels": [4], "cell": {"name": "convmgu"}},
        loss={"name": "bce"},
        optim={"name": "adam", "lr": 0.01, "scheduler": "none"},
        on_nonfinite=on_nonfinite,
    )


def test_a_skipped_step_leaves_every_weight_as_it_was():
    """In process: the weights after the poisoned batch are bit-equal to those before it, and
    the steps around it do change them."""
    task = tiny_task("skip")
    around_bad, around_good = WeightsAroundStep(2), WeightsAroundStep(1)
    trainer = quiet_trainer(NaNBatch(2), around_bad, around_good, max_steps=4)
    trainer.fit(task, DataLoader(clips(8), batch_size=2))
    assert task.skipped_steps == 1
    assert all(torch.equal(around_bad.before[k], around_bad.after[k]) for k in around_bad.before)
    assert any(not torch.equal(around_good.before[k], around_good.after[k]) for k in around_good.before)
    assert all(torch.isfinite(p).all() for p in task.parameters())


def test_stop_raises_before_the_optimiser_step():
    task = tiny_task("stop")
    trainer = quiet_trainer(NaNBatch(1), max_steps=4)
    before = None

    def keep(module, *_):
        nonlocal before
        if trainer.global_step == 1 and before is None:
            before = {k: v.detach().clone() for k, v in task.state_dict().items()}

    task.register_forward_pre_hook(keep)
    with pytest.raises(NonFiniteLossError, match="at step 1"):
        trainer.fit(task, DataLoader(clips(8), batch_size=2))
    assert before is not None
    assert all(torch.equal(before[k], v) for k, v in task.state_dict().items())


def test_non_finite_weights_are_never_written_over_a_checkpoint(tmp_path):
    path = tmp_path / "last.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"state_dict": {"w": torch.ones(3)}, "epoch": 0}, path)
    good = path.read_bytes()
    with pytest.raises(CheckpointError, match="w are not finite"):
        io.save_checkpoint({"state_dict": {"w": torch.tensor([1.0, float("nan"), 2.0])}, "epoch": 1}, path)
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]  # no partial file left behind
