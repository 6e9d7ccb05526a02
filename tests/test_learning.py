"""A learning test: `debug=overfit` drives D-Flow_small to Dice >= 0.95 on a few training clips,
and every one of its cells' weights moves on the way. A model that outputs a constant, or whose
gradients never reach its recurrent cells, fails here."""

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
