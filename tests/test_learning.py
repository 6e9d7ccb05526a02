"""Learning tests: `debug=overfit` drives D-Flow_small to Dice >= 0.95 on a few training clips,
and every one of its cells' weights moves on the way; the models with their own recipe to a live
Dice on the same clips. A model that outputs a constant, or whose gradients never reach its recurrent
cells, fails here."""

from __future__ import annotations

import csv

import lightning as L
import torch

from dflow.training.task import SegmentationTask
from tests.test_train import train_in


def test_overfit_drives_dflow_small_above_095_dice_on_a_few_clips(tmp_path):
    result = train_in(tmp_path, "debug=overfit", "model=dflow_small", "logger=csv", "run_name=overfit")
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "logs" / "train" / "runs" / "overfit"
    with (run / "history.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 30
    assert float(rows[-1]["train/dice"]) >= 0.95, [round(float(r["train/dice"]), 3) for r in rows]
    assert float(rows[0]["train/dice"]) < 0.9  # it learned it: the first epoch is far from there
    saved = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True, map_location="cpu")
    # the weights the run started from: dflow.train seeds (seed=42) and then builds the task
    L.seed_everything(42)
    start = SegmentationTask(**saved["hyper_parameters"]).state_dict()
    cells = [name for name in start if ".cells." in name]
    assert cells
    for name in cells:
        moved = float((saved["state_dict"][name] - start[name]).norm() / start[name].norm().clamp_min(1e-12))
        assert moved > 1e-2, (name, moved)


# the models whose configs carry their own recipe (D-Flow_small is held to more above), with the
# Dice their tenth epoch must reach on the same few clips
LEARNERS = {"context_flow": 0.9, "dflow_cpu": 0.9, "fastscnn": 0.9}


def test_overfit_drives_each_recipe_model_to_a_live_dice_on_a_few_clips(tmp_path):
    """One sweep, one process: each model's Dice over the same 4 training batches rises from its
    first epoch to at least its bar in 10 epochs, and none ends dead (one class everywhere)."""
    models = ",".join(LEARNERS)
    result = train_in(
        tmp_path,
        "-m",
        f"model={models}",
        "debug=overfit",
        "trainer.max_epochs=10",
        "logger=csv",
        "callbacks.profiler=null",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (sweep,) = (tmp_path / "logs" / "train" / "multiruns").iterdir()
    for job, (model, bar) in enumerate(LEARNERS.items()):
        with (sweep / str(job) / "history.csv").open() as handle:
            dice = [float(r["train/dice"]) for r in csv.DictReader(handle)]
        assert len(dice) == 10 and dice[-1] >= bar and dice[0] < dice[-1], (model, [round(d, 3) for d in dice])
        assert "degenerate" not in (sweep / str(job) / "metrics.json").read_text(), model
