"""A checkpoint written before the package was laid out in role folders still loads, deploys and
resumes. The file is written here in exactly the format dflow.train wrote then (Lightning 2.6,
dflow before `training/`, `callbacks/`, `deploy/`): the keys, parameter names and shapes, the
callbacks' state keys and the loops' progress below were read off such a checkpoint (a
D-Flow_small with one 4-channel ConvMGU per flow, `debug=smoke`, one epoch of 33 steps)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from dflow import Segmenter
from dflow.training.task import SegmentationTask
from tests.test_train import train_in

# (name, shape) of every tensor of the state dict, in the order the file lists them
STATE_DICT = [
    ("net.flows.0.cells.0.input_conv.weight", (8, 3, 3, 3)),
    ("net.flows.0.cells.0.input_conv.bias", (8,)),
    ("net.flows.0.cells.0.u_f.weight", (4, 4, 3, 3)),
    ("net.flows.0.cells.0.u_h.weight", (4, 4, 3, 3)),
    ("net.flows.1.cells.0.input_conv.weight", (8, 1, 3, 3)),
    ("net.flows.1.cells.0.input_conv.bias", (8,)),
    ("net.flows.1.cells.0.u_f.weight", (4, 4, 3, 3)),
    ("net.flows.1.cells.0.u_h.weight", (4, 4, 3, 3)),
    ("net.decoder.weight", (1, 4, 3, 3)),
    ("net.decoder.bias", (1,)),
]
HYPER_PARAMETERS = {
    "model": {
        "name": "dflow",
        "colours": ["rgb", "y"],
        "hidden_channels": [4],
        "kernel_size": 3,
        "decoder_kernel_size": 3,
        "cell": {"name": "convmgu"},
    },
    "loss": {"name": "bce", "from_logits": True, "reduction": "mean", "pos_weight": None},
    "optim": {"name": "adam", "lr": 0.003, "weight_decay": 0.0, "scheduler": "cosine"},
    "threshold": 0.5,
    "on_nonfinite": "stop",
    "seed": 42,
}
# the overrides of the run that wrote it (and that may resume it)
OVERRIDES = ["debug=smoke", "model=dflow_small", "model.hidden_channels=[4]", "test=false", "logger=csv"]
STEPS = 33
HISTORY_ROW = {"epoch": 0, "step": STEPS, "elapsed_s": 7.16, "train/loss": 0.689, "val/dice": 0.796, "val/loss": 0.665}


def progress(n: int, processed: bool = True, started: bool = True) -> dict[str, int]:
    counts = {"ready": n, "completed": n}
    if started:
        counts["started"] = n
    if processed:
        counts["processed"] = n
    return counts


def loops_state() -> dict:
    batches = {"total": progress(STEPS), "current": progress(STEPS), "is_last_batch": True}
    optimizer = {
        "step": {"total": progress(STEPS, processed=False, started=False), "current": progress(STEPS, False, False)},
        "zero_grad": {"total": progress(STEPS, processed=False), "current": progress(STEPS, processed=False)},
    }
    epoch = {"ready": 1, "completed": 0, "started": 1, "processed": 1}
    idle = {"total": progress(0), "current": progress(0), "is_last_batch": False}
    return {
        "fit_loop": {
            "state_dict": {"combined_loader": [{"epoch": 0, "batches_done": STEPS}]},
            "epoch_loop.state_dict": {"_batches_that_stepped": STEPS},
            "epoch_loop.batch_progress": batches,
            "epoch_loop.scheduler_progress": {"total": progress(1, False, False), "current": progress(1, False, False)},
            "epoch_loop.automatic_optimization.state_dict": {},
            "epoch_loop.automatic_optimization.optim_progress": {"optimizer": optimizer},
            "epoch_loop.manual_optimization.state_dict": {},
            "epoch_loop.manual_optimization.optim_step_progress": {
                "total": progress(0, False, False),
                "current": progress(0, False, False),
            },
            "epoch_loop.val_loop.state_dict": {},
            "epoch_loop.val_loop.batch_progress": {"total": progress(3), "current": progress(3), "is_last_batch": True},
            "epoch_progress": {"total": dict(epoch), "current": dict(epoch)},
        },
        "validate_loop": {"state_dict": {}, "batch_progress": idle},
        "test_loop": {"state_dict": {}, "batch_progress": idle},
        "predict_loop": {"state_dict": {}, "batch_progress": {"total": progress(0), "current": progress(0)}},
    }


def checkpoint_callbacks(folder: str, best: str) -> dict:
    def key(monitor, mode, every_n_epochs):
        return (
            f"ModelCheckpoint{{'monitor': {monitor!r}, 'mode': {mode!r}, 'every_n_train_steps': 0, "
            f"'every_n_epochs': {every_n_epochs}, 'train_time_interval': None}}"
        )

    def state(monitor, best_path, score):
        return {
            "monitor": monitor,
            "best_model_score": score,
            "best_model_path": best_path,
            "current_score": score,
            "dirpath": folder,
            "best_k_models": {best_path: score} if score is not None else {},
            "kth_best_model_path": best_path if score is not None else "",
            "kth_value": score if score is not None else torch.tensor(float("inf")),
            "last_model_path": "",
        }

    return {
        "EpochHistory": {"rows": [HISTORY_ROW]},
        key("val/dice", "max", 1): state("val/dice", best, torch.tensor(0.796)),
        key(None, "min", 1): state(None, f"{folder}/last.ckpt", None),
        key(None, "min", 0): state(None, "", None),
    }


def write_old_checkpoint(path, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    weights = {name: 0.3 * torch.randn(shape, generator=generator) for name, shape in STATE_DICT}
    adam_state = {
        i: {"step": torch.tensor(float(STEPS)), "exp_avg": torch.zeros(s), "exp_avg_sq": torch.zeros(s)}
        for i, (_, s) in enumerate(STATE_DICT)
    }
    param_group = {
        "lr": 0.0, "betas": (0.9, 0.999), "eps": 1e-08, "weight_decay": 0.0, "amsgrad": False, "maximize": False,
        "foreach": None, "capturable": False, "differentiable": False, "fused": None,
        "decoupled_weight_decay": False, "initial_lr": 0.003, "params": list(range(len(STATE_DICT))),
    }  # fmt: skip
    scheduler = {
        "T_max": 1, "eta_min": 0.0, "base_lrs": [0.003], "last_epoch": 1, "_step_count": 2, "_is_initial": False,
        "_get_lr_called_within_step": False, "_last_lr": [0.0],
    }  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "epoch": 0,
            "global_step": STEPS,
            "pytorch-lightning_version": "2.6.6",
            "state_dict": weights,
            "loops": loops_state(),
            "callbacks": checkpoint_callbacks(str(path.parent), str(path.parent / "epoch000-val_dice0.7963.ckpt")),
            "optimizer_states": [{"state": adam_state, "param_groups": [param_group]}],
            "lr_schedulers": [scheduler],
            "hparams_name": "kwargs",
            "hyper_parameters": HYPER_PARAMETERS,
            "dflow": {"skipped_steps": 0},
        },
        path,
    )
    return weights


@pytest.fixture
def old_checkpoint(tmp_path):
    path = tmp_path / "old_run" / "checkpoints" / "last.ckpt"
    return path, write_old_checkpoint(path)


def test_an_old_checkpoint_loads_with_its_weights(old_checkpoint):
    path, weights = old_checkpoint
    task = SegmentationTask.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    loaded = task.state_dict()
    assert list(loaded) == [name for name, _ in STATE_DICT]
    assert all(torch.equal(loaded[name], weights[name]) for name in weights)
    assert task.hparams["model"]["colours"] == ["rgb", "y"] and task.on_nonfinite == "stop"


def test_an_old_checkpoint_deploys_through_the_segmenter(old_checkpoint):
    path, weights = old_checkpoint
    seg = Segmenter.from_checkpoint(path, size=(16, 12))
    frame = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    _, prob = seg.segment(frame)
    # the decoder's bias alone, through a sigmoid, when every weight but the bias is zeroed
    with torch.no_grad():
        for name, parameter in seg.net.named_parameters():
            if name != "decoder.bias":
                parameter.zero_()
    seg.reset()
    _, flat = seg.segment(frame)
    assert prob.shape == (12, 16) and not np.allclose(prob, flat)
    assert np.allclose(flat, 1 / (1 + np.exp(-float(weights["net.decoder.bias"]))), atol=1e-6)


def test_an_old_checkpoint_resumes_training(tmp_path, old_checkpoint):
    path, _ = old_checkpoint
    # the second epoch cut to two batches: what is checked is that the old state is taken up
    short = ["+trainer.limit_train_batches=2", "+trainer.limit_val_batches=1"]
    result = train_in(tmp_path, *OVERRIDES, *short, "trainer.max_epochs=2", f"ckpt_path={path}", "run_name=resumed")
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "logs" / "train" / "runs" / "resumed"
    with (run / "history.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    # the first row is the one the old checkpoint's EpochHistory carried, the second is new
    assert [int(r["epoch"]) for r in rows] == [0, 1]
    assert float(rows[0]["val/dice"]) == HISTORY_ROW["val/dice"] and int(rows[1]["step"]) == STEPS + 2
