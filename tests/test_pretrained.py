"""The pretrained model that ships with dflow (`pretrained:<name>`), weights-only checkpoints, and
fine-tuning from one (`dflow train ... init=`)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from dflow.deploy.segmenter import Segmenter
from dflow.errors import CheckpointError
from dflow.models import pretrained
from dflow.models.checkpoint import net_from_checkpoint
from tests.conftest import paths_under, run_module

SHIPPED = "context_flow_spl"


def test_the_shipped_model_is_small_and_segments_at_once(tmp_path):
    assert SHIPPED in pretrained.names()
    path = pretrained.resolve(f"pretrained:{SHIPPED}")
    assert path.stat().st_size < 2_000_000
    seg = Segmenter.load(f"pretrained:{SHIPPED}", device="cpu")
    assert seg.size == (320, 240) and seg.recurrent
    frame = np.zeros((240, 320, 3), np.uint8)
    frame[120:] = (40, 150, 50)  # a green field below a grey wall
    frame[:120] = (120, 120, 130)
    for _ in range(3):
        mask, prob = seg.segment(frame)
    assert mask.shape == (240, 320) and mask[200:].mean() > 0.9 and mask[:60].mean() < 0.1
    (tmp_path / "frames").mkdir()
    for i in range(2):
        cv2.imwrite(str(tmp_path / "frames" / f"{i:03d}.png"), frame[..., ::-1])
    result = run_module("dflow.predict", f"pretrained:{SHIPPED}", "frames", "--out", "pred", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "pred" / "masks").iterdir()) == ["000.png", "001.png"]


def test_an_unknown_pretrained_name_lists_the_names_there_are():
    with pytest.raises(CheckpointError, match=f"pretrained:nope.*there are: pretrained:{SHIPPED}"):
        pretrained.resolve("pretrained:nope")


def test_a_weights_only_checkpoint_is_smaller_and_gives_the_same_network(trained, tmp_path):
    base, ckpt, _ = trained
    out = tmp_path / "slim.ckpt"
    result = run_module("dflow.export", str(ckpt), "--weights-only", str(out), cwd=base)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout.strip().splitlines()[-1])["bytes"] == out.stat().st_size < ckpt.stat().st_size
    full, _ = net_from_checkpoint(ckpt)
    slim, checkpoint = net_from_checkpoint(out)
    assert "optimizer_states" not in checkpoint
    for (name, a), (_, b) in zip(full.state_dict().items(), slim.state_dict().items(), strict=True):
        assert torch.equal(a, b), name


def test_a_fine_tune_starts_from_the_weights_it_is_given_and_refuses_another_model(trained, tmp_path):
    base, ckpt, _ = trained
    # a step at a vanishing learning rate: the run's weights stay those it started from
    args = [
        "model=dflow_small",
        "debug=smoke",
        f"init={ckpt}",
        "optim.lr=1e-30",
        "+trainer.max_steps=1",
        "test=false",
        "logger=csv",
        "callbacks.profiler=null",
        "run_name=tuned",
        *paths_under(tmp_path),
    ]
    result = run_module("dflow.train", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    (tuned,) = (tmp_path / "logs" / "train" / "runs" / "tuned" / "checkpoints").glob("last.ckpt")
    start, _ = net_from_checkpoint(ckpt)
    after, _ = net_from_checkpoint(tuned)
    for (name, a), (_, b) in zip(start.state_dict().items(), after.state_dict().items(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), name
    other = run_module(
        "dflow.train", "model=fastscnn", "debug=smoke", f"init={ckpt}", *paths_under(tmp_path), cwd=tmp_path
    )
    line = other.stderr.strip().splitlines()[-1]
    assert other.returncode == 2 and "is a dflow model and this run trains a fastscnn" in line and "model=" in line, (
        line
    )
