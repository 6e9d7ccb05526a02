"""Learning tests. `debug=overfit` drives D-Flow_small to Dice >= 0.95 on a few training clips, and
every one of its cells' weights moves away from the weights the run started from; the models with
their own recipe reach a live Dice on the same clips. A model that outputs a constant, or whose
gradients never reach its recurrent cells, fails there. That field is green, though, and a rule on
each pixel's own colour gets most of it; two tiny in-process tasks need more: a mask that only
spatial context gives (the cells' kernels: the decoder there is 1x1), and one that only the
recurrent state gives (what an earlier frame showed)."""

from __future__ import annotations

import csv

import lightning as L
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader, TensorDataset

from dflow.config import config_dir, plain
from dflow.training.task import SegmentationTask
from tests.conftest import WITH_TEST_HELPERS
from tests.helpers import quiet_trainer
from tests.test_train import train_in


def test_overfit_drives_dflow_small_above_095_dice_on_a_few_clips(tmp_path):
    start_path = tmp_path / "start.pt"  # the weights the fit started from, saved by the run itself
    start_weights = ["+callbacks.start._target_=tests.helpers.InitialWeights", f"+callbacks.start.path={start_path}"]
    overrides = ["debug=overfit", "model=dflow_small", "logger=csv", "run_name=overfit", *start_weights]
    result = train_in(tmp_path, *overrides, env=WITH_TEST_HELPERS)
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "logs" / "train" / "runs" / "overfit"
    with (run / "history.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 30
    assert float(rows[-1]["train/dice"]) >= 0.95, [round(float(r["train/dice"]), 3) for r in rows]
    assert float(rows[0]["train/dice"]) < 0.9  # it learned it: the first epoch is far from there
    saved = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True, map_location="cpu")["state_dict"]
    start = torch.load(start_path, weights_only=True, map_location="cpu")
    assert start.keys() == saved.keys()
    cells = [name for name in start if ".cells." in name]
    assert cells
    for name in cells:
        moved = float((saved[name] - start[name]).norm() / start[name].norm().clamp_min(1e-12))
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


# the tiny tasks below: D-Flow with one RGB flow of two 8-channel ConvMGUs at 16x16, whose 1x1
# decoder sees no neighbour, trained by SegmentationTask (Dice + BCE, conf/loss/dice_bce.yaml;
# Adam) on the last frame of each clip
SIZE = 16
TINY_DFLOW = {
    "name": "dflow",
    "colours": ["rgb"],
    "hidden_channels": [8, 8],
    "kernel_size": 3,
    "decoder_kernel_size": 1,
}


def dice(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """Dice pooled over every pixel, as train/dice counts it."""
    predicted, target = predicted.bool(), target.bool()
    return float(2 * (predicted & target).sum() / (predicted.sum() + target.sum()).clamp_min(1))


def fit(clips: torch.Tensor, masks: torch.Tensor, epochs: int, root) -> SegmentationTask:
    """A SegmentationTask of TINY_DFLOW (seeded) fitted to (clips, masks) in batches of 4."""
    L.seed_everything(0)
    loss = plain(OmegaConf.load(config_dir() / "loss" / "dice_bce.yaml"))
    optim = {"name": "adam", "lr": 0.01, "scheduler": "none"}
    task = SegmentationTask(model=TINY_DFLOW, loss=loss, optim=optim, supervise="last")
    trainer = quiet_trainer(max_epochs=epochs, devices=1, precision="32-true", default_root_dir=root)
    trainer.fit(task, DataLoader(TensorDataset(clips, masks), batch_size=4))
    return task.eval()


def predict(task: SegmentationTask, clips: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return task(clips) > 0


def dots_and_their_right_neighbours(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Single-frame clips (n, 1, 3, SIZE, SIZE) of grey dots, each pixel white with p = 0.3 else
    black, independently; the mask marks the pixels whose right-hand neighbour is white. A pixel's
    own colour is independent of its mask: only a look at its neighbour tells."""
    g = torch.Generator().manual_seed(seed)
    dots = (torch.rand(n, 1, 1, SIZE, SIZE, generator=g) < 0.3).float()
    masks = torch.zeros(n, 1, SIZE, SIZE)
    masks[..., :-1] = dots[:, 0, :, :, 1:]
    return dots.expand(-1, -1, 3, -1, -1).contiguous(), masks


def test_the_cells_learn_a_mask_only_spatial_context_gives(tmp_path):
    """The mask of each pixel is its right-hand neighbour's colour: the cells' 3x3 kernels fit it on
    clips they never saw; no rule on a pixel's own colour comes near (with 1x1 kernels this model is
    such a rule)."""
    clips, masks = dots_and_their_right_neighbours(8, seed=0)
    fresh_clips, fresh_masks = dots_and_their_right_neighbours(8, seed=1)
    white = fresh_clips[:, -1, :1] > 0.5
    # every rule on a pixel's own colour (two colours: mark none, the black, the white or all)
    by_colour = max(dice(rule, fresh_masks) for rule in (white & ~white, ~white, white, white | ~white))
    assert by_colour < 0.5, by_colour
    task = fit(clips, masks, epochs=30, root=tmp_path)
    learned = dice(predict(task, fresh_clips), fresh_masks)
    print(f"spatial context: Dice {learned:.3f} on fresh clips; the best per-pixel colour rule's {by_colour:.3f}")
    assert learned >= 0.95


def where_a_square_was_two_frames_ago(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """3-frame clips (n, 3, 3, SIZE, SIZE) of dim noise in [0, 0.2], the first frame with a white
    6x6 square at a random place; the mask (of the last frame) is that square. The last frame is
    noise drawn without regard to it: only what the state keeps from the first frame tells."""
    g = torch.Generator().manual_seed(seed)
    clips = 0.2 * torch.rand(n, 3, 3, SIZE, SIZE, generator=g)
    masks = torch.zeros(n, 1, SIZE, SIZE)
    for i, (y, x) in enumerate(torch.randint(0, SIZE - 5, (n, 2), generator=g).tolist()):
        clips[i, 0, :, y : y + 6, x : x + 6] = 1.0
        masks[i, 0, y : y + 6, x : x + 6] = 1.0
    return clips, masks


def test_the_state_learns_a_mask_only_an_earlier_frame_gives(tmp_path):
    """The mask is where a square was two frames before: the recurrent state carries it to the last
    frame, on clips the model never saw; the same model shown the last frame alone (a fresh state)
    finds nothing of it."""
    clips, masks = where_a_square_was_two_frames_ago(16, seed=0)
    fresh_clips, fresh_masks = where_a_square_was_two_frames_ago(8, seed=1)
    task = fit(clips, masks, epochs=30, root=tmp_path)
    learned = dice(predict(task, fresh_clips), fresh_masks)
    last_frame_only = dice(predict(task, fresh_clips[:, -1:]), fresh_masks)
    print(f"recurrent state: Dice {learned:.3f} on fresh clips; {last_frame_only:.3f} from their last frame alone")
    assert learned >= 0.95 and last_frame_only < 0.3
