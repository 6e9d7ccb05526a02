"""`python -m dflow.train` end to end: progress, TensorBoard, checkpoints, weights-only loading,
multirun, and the used-by command (on the smoke-sized synthetic set)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dflow import Segmenter
from dflow.errors import CheckpointError
from dflow.models.checkpoint import net_from_checkpoint
from dflow.training.task import SegmentationTask
from tests.conftest import REPO_ROOT, paths_under, run_module


def train_in(base, *overrides: str, env: dict[str, str] | None = None, fresh_data: bool = False):
    """`python -m dflow.train overrides...` with every path (logs, cache, data) under base; the
    cache starts with the smoke set already generated unless fresh_data."""
    return run_module("dflow.train", *overrides, *paths_under(base, fresh_data=fresh_data), cwd=base, env=env)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """One short training run of the used-by command, shrunk by debug=smoke, over 3 epochs that
    validate every 2nd epoch: the 2nd, and the last all the same; its training clips are longer
    than its 3-frame val windows, as the default run's are."""
    base = tmp_path_factory.mktemp("train")
    result = train_in(
        base,
        *("model=dflow_small", "data=spl", "loss=focal", "debug=smoke", "label=2024"),
        *("trainer.max_epochs=3", "trainer.check_val_every_n_epoch=2", "data.train_clip_len=5", "data.clip_stride=2"),
        fresh_data=True,  # its log shows the set's generation
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    runs = list((base / "logs" / "train" / "runs").iterdir())
    assert len(runs) == 1
    return result, runs[0], base


def test_run_says_it_uses_synthetic_data(smoke_run):
    result, _, base = smoke_run
    log = result.stdout + result.stderr
    assert "SYNTHETIC" in log and str(base / "cache") in log
    assert "synthetic spl: 20/20 sequences" in log  # its generation's progress, as a log shows it


def test_run_shows_progress(smoke_run):
    result, _, _ = smoke_run
    assert "Epoch 1" in result.stderr + result.stdout  # the progress bar's epoch counter


def test_val_dice_in_tensorboard(smoke_run):
    _, run_dir, _ = smoke_run
    events = EventAccumulator(str(run_dir / "tensorboard"))
    events.Reload()
    scalars = events.Tags()["scalars"]
    for tag in (
        "val/dice",
        "val/loss",
        "train/dice",
        "train/loss_epoch",
        "test/dice",
        "val/dice_stream",
        "test/dice_stream",
    ):
        assert tag in scalars, scalars
    dice = [e.value for e in events.Scalars("val/dice")]
    assert len(dice) == 2 and all(0.0 <= d <= 1.0 for d in dice)


def test_prediction_overlays_and_profile_in_tensorboard(smoke_run):
    _, run_dir, _ = smoke_run
    events = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    images = events.Images("val/predictions")
    assert [i.step for i in images] == [1, 2]  # one grid per validated epoch: the 2nd and the last
    grid = cv2.imdecode(np.frombuffer(images[0].encoded_image_string, np.uint8), cv2.IMREAD_COLOR)
    assert grid.shape == (4 * 48, 2 * 64, 3)  # four fixed val clips, frame and overlay side by side at 64x48
    assert "profile/ms_per_frame" in events.Tags()["scalars"]


def test_metrics_json_holds_quality_and_profile(smoke_run):
    _, run_dir, _ = smoke_run
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["profile/params"] > 0 and metrics["profile/width"] == 64
    assert metrics["profile/ms_per_frame_window"] > 0 and metrics["profile/ms_per_frame_streaming"] > 0
    assert metrics["profile/flops_per_frame"] > 0
    for key in ("test/iou", "test/silhouette", "test/dice_exact", "test/temporal_agreement"):
        assert key in metrics, key
    assert 0 <= metrics["test/iou"] <= metrics["test/dice"] <= 1


def test_metrics_json(smoke_run):
    _, run_dir, _ = smoke_run
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert 0.0 <= metrics["val/dice"] <= 1.0 and 0.0 <= metrics["test/dice"] <= 1.0
    assert Path(metrics["best_checkpoint"]).is_file()
    assert metrics["label"] == "2024"  # a label Hydra reads as a number names the run as text


def test_streaming_metrics_are_those_of_the_segmenter_run_frame_by_frame(smoke_run, compose_config):
    """test/dice_stream and its drift pair, as dflow.train wrote them for the best checkpoint, equal
    Dice counted here by hand over the masks `dflow.Segmenter` gives for each test sequence's
    frames, one at a time, reset at every sequence start."""
    from dflow.config import plain
    from dflow.data.datamodule import SegmentationDataModule

    _, run_dir, base = smoke_run
    metrics = json.loads((run_dir / "metrics.json").read_text())
    cfg = compose_config(
        ["model=dflow_small", "data=spl", "loss=focal", "debug=smoke", f"paths.cache_dir={base / 'cache'}"]
    )
    datamodule = SegmentationDataModule(**plain(cfg.data))
    datamodule.setup("test")
    sequences = [s for s in datamodule.dataset("test").sequences if len(s.frames) >= 2]
    segmenter = Segmenter.from_checkpoint(metrics["best_checkpoint"], device="cpu")
    counts = {part: np.zeros(3) for part in ("all", "first", "last")}  # |P & T|, |P|, |T|
    for sequence in sequences:
        segmenter.reset()
        edge = min(10, len(sequence.frames) // 2)
        for t, (frame, label) in enumerate(zip(sequence.frames, sequence.masks, strict=True)):
            mask = segmenter.segment(np.asarray(frame))[0]
            label = np.asarray(label, dtype=bool)
            row = np.array([(mask & label).sum(), mask.sum(), label.sum()], dtype=float)
            counts["all"] += row
            counts["first"] += row if t < edge else 0
            counts["last"] += row if t >= len(sequence.frames) - edge else 0
    for part, key in (
        ("all", "test/dice_stream"),
        ("first", "test/dice_stream_first"),
        ("last", "test/dice_stream_last"),
    ):
        both, predicted, target = counts[part]
        assert metrics[key] == pytest.approx(2 * both / (predicted + target), abs=1e-6), key
    assert metrics["test/stream_sequences"] == len(sequences) > 0
    assert metrics["test/stream_frames"] == sum(len(s.frames) for s in sequences)
    # the streaming Dice is the headline: it chose the best checkpoint
    assert "val/dice_stream" in metrics and "best_val_dice_stream" in metrics


def test_checkpoints_best_and_last(smoke_run):
    _, run_dir, _ = smoke_run
    names = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert "last.ckpt" in names
    (best,) = [n for n in names if n.startswith("epoch") and "val_dice_stream" in n]
    # last.ckpt holds the final epoch (of 3), whichever epoch was best
    last = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True, map_location="cpu")
    assert last["epoch"] == 2 and last["global_step"] > 0
    best_epoch = torch.load(run_dir / "checkpoints" / best, weights_only=True, map_location="cpu")["epoch"]
    assert best_epoch in (1, 2)  # a validated epoch: the first is skipped by check_val_every_n_epoch=2
    best_dice = json.loads((run_dir / "metrics.json").read_text())["best_val_dice_stream"]
    assert best == f"epoch{best_epoch:03d}-val_dice_stream{best_dice:.4f}.ckpt"


def test_checkpoint_loads_weights_only_and_without_hydra(smoke_run):
    _, run_dir, _ = smoke_run
    path = run_dir / "checkpoints" / "last.ckpt"
    checkpoint = torch.load(path, weights_only=True, map_location="cpu")
    hparams = checkpoint["hyper_parameters"]
    assert hparams["model"]["colours"] == ["rgb", "y"] and hparams["loss"]["name"] == "focal"
    task = SegmentationTask.load_from_checkpoint(path, map_location="cpu", weights_only=True).eval()
    clip = torch.rand(1, 3, 3, 48, 64)
    with torch.no_grad():
        a = task(clip)
        fresh = SegmentationTask(**hparams).eval()
        fresh.load_state_dict(checkpoint["state_dict"])
        torch.testing.assert_close(a, fresh(clip))
        net, _ = net_from_checkpoint(path)  # what deployment builds, without Lightning
        torch.testing.assert_close(net(clip), a)
    # a process that deploys the checkpoint never imports the training stack
    probe = (
        "import sys; from dflow import Segmenter; "
        f"s = Segmenter.from_checkpoint({str(path)!r}); "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'lightning', 'torchmetrics', 'hydra'}))"
    )
    ran = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=run_dir, timeout=300)
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert ran.stdout.strip().splitlines()[-1] == "[]"


def test_a_checkpoint_whose_weights_or_model_do_not_fit_is_named(smoke_run, tmp_path):
    _, run_dir, _ = smoke_run
    checkpoint = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True, map_location="cpu")
    wider = tmp_path / "wider.ckpt"  # its config says 24 hidden channels, its weights hold 20
    checkpoint["hyper_parameters"]["model"]["hidden_channels"] = [24, 24]
    torch.save(checkpoint, wider)
    foreign = tmp_path / "foreign.ckpt"  # a plugin's cell that is not installed here
    checkpoint["hyper_parameters"]["model"]["cell"] = {"name": "convrnn"}
    torch.save(checkpoint, foreign)
    nameless = tmp_path / "nameless.ckpt"
    checkpoint["hyper_parameters"]["model"] = None
    torch.save(checkpoint, nameless)
    for path, says in (
        (wider, "do not fit its own model config"),
        (foreign, "was trained with an item this installation lacks: unknown cell 'convrnn'"),
        (nameless, "names no model"),
    ):
        with pytest.raises(CheckpointError, match=says) as raised:
            Segmenter.from_checkpoint(path)
        assert str(path) in str(raised.value)


def test_bad_override_fails_with_the_known_options(tmp_path):
    result = run_module("dflow.train", "model=dflow_tiny", cwd=tmp_path)
    assert result.returncode != 0
    assert "dflow_small" in result.stderr and "model" in result.stderr


def test_help_lists_groups():
    result = run_module("dflow.train", "--help", cwd=REPO_ROOT)
    assert result.returncode == 0
    for group in ("model:", "cell:", "colour:", "loss:", "experiment:"):
        assert group in result.stdout


def test_smd_trains_on_its_synthetic_stand_in(tmp_path):
    result = train_in(tmp_path, "data=smd", "debug=smoke", "callbacks=none", "logger=csv")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "SYNTHETIC smd" in result.stderr + result.stdout
    (run,) = (tmp_path / "logs" / "train" / "runs").iterdir()
    metrics = json.loads((run / "metrics.json").read_text())
    assert 0.0 <= metrics["val/dice"] <= 1.0 and 0.0 <= metrics["test/dice"] <= 1.0
    assert list((tmp_path / "cache").glob("synthetic_smd_v*/VIS_Onboard/Videos/*.avi"))


def test_the_same_seed_trains_the_same_weights(tmp_path):
    """A multirun runs a job per swept value, in order, in one process, each with its own
    override and metrics. seed= fixes initialisation, data order and augmentation: the third job
    (seed 42 again, after a job of seed 43) ends bit-equal to the first, so nothing of one job
    leaks into the next; the other seed differs. (Separate processes end bit-equal too:
    tests/test_resume.py.)"""
    overrides = ["-m", "seed=42,43,42", "model=dflow_small", "debug=smoke", "test=false", "logger=csv"]
    result = train_in(tmp_path, *overrides, "trainer.deterministic=true", "callbacks.profiler=null")
    assert result.returncode == 0, result.stderr[-3000:]
    (sweep,) = (tmp_path / "logs" / "train" / "multiruns").iterdir()
    # a job per value, in order, each with its own override and its own metrics
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir() and p.name.isdigit()) == ["0", "1", "2"]
    for job, seed in enumerate((42, 43, 42)):
        assert f"seed={seed}" in yaml.safe_load((sweep / str(job) / ".hydra" / "overrides.yaml").read_text())
        assert 0.0 <= json.loads((sweep / str(job) / "metrics.json").read_text())["val/dice"] <= 1.0
    weights = [
        torch.load(sweep / str(job) / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"] for job in range(3)
    ]
    first, other, again = weights
    assert first.keys() == again.keys()
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert any(not torch.equal(first[k], other[k]) for k in first)


@pytest.mark.parametrize(
    ("monitor", "best", "logged", "score"),
    [
        # the kept checkpoint's epoch scored 0.8, the last validation 0.6: a sweep scores 0.8
        ("val/dice_stream", 0.8, {"val/dice_stream": 0.6, "val/dice": 0.7}, 0.8),
        # a resumed run with nothing left to train has no best score: the last validation's
        ("val/dice_stream", None, {"val/dice_stream": 0.6, "val/dice": 0.7}, 0.6),
        # nothing streams (callbacks.streaming left out), the checkpoint chosen by window Dice
        ("val/dice", 0.75, {"val/dice": 0.7}, 0.75),
        (None, None, {"val/dice": 0.7}, 0.7),
    ],
)
def test_a_sweep_scores_the_epoch_whose_checkpoint_it_keeps(monkeypatch, monitor, best, logged, score):
    """What hydra_main hands a sweeper (Optuna maximises it), from the metrics dflow.train writes
    after a fit (test=false, as in a search): a hand-built trainer whose checkpoint callback holds
    the best validation's score."""
    from types import SimpleNamespace

    from lightning.pytorch.callbacks import ModelCheckpoint

    import dflow.train as train_module

    chooser = ModelCheckpoint(monitor=monitor, mode="max")
    chooser.best_model_score = None if best is None else torch.tensor(best)
    callback_metrics = {k: torch.tensor(v) for k, v in logged.items()}
    trainer = SimpleNamespace(callback_metrics=callback_metrics, checkpoint_callbacks=[chooser], fast_dev_run=False)
    plan = SimpleNamespace(trainer=trainer, callbacks=[], task=SimpleNamespace(on_nonfinite="raise"))
    metrics = train_module.tested(plan, test=False)
    monkeypatch.setattr(train_module, "train", lambda cfg: metrics)
    assert train_module.hydra_main.__wrapped__(None) == pytest.approx(score)


def test_the_dead_model_warning_names_the_model_config_the_run_chose(monkeypatch, compose_config, caplog, tmp_path):
    """A dead run of model=dflow_small was told its recipes 'may train model.name=dflow': the builder
    every D-Flow config shares, not the config chosen."""
    from types import SimpleNamespace

    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    import dflow.train as train_module
    import dflow.training.plan as plan_module

    cfg = compose_config(["model=dflow_small", f"paths.output_dir={tmp_path}"])
    monkeypatch.setattr(HydraConfig.instance(), "cfg", None)  # put back after: other tests read no choices
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    plan = SimpleNamespace(trainer=SimpleNamespace(callback_metrics={}, is_global_zero=False), resume=None)
    monkeypatch.setattr(train_module, "check", lambda cfg: None)
    monkeypatch.setattr(plan_module, "plan_run", lambda cfg: plan)
    monkeypatch.setattr(train_module, "fit", lambda plan, restart: None)
    monkeypatch.setattr(train_module, "tested", lambda plan, test: {"degenerate": "predicts no target"})
    with caplog.at_level("WARNING", logger="dflow.train"):
        train_module.train(cfg)
    assert "may train model=dflow_small" in caplog.text, caplog.text
