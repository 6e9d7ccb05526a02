"""`trainer=ddp` with 2 CPU processes (gloo): the same training as one process with the whole
batch, and metrics over the whole split, nothing counted twice or left out."""

from __future__ import annotations

import json
import math
import socket
from types import SimpleNamespace
from unittest import mock

import numpy as np
import pytest
import torch
from lightning.pytorch.loggers import TensorBoardLogger

from dflow.callbacks.prediction_images import PredictionImages
from dflow.data.datamodule import EpochSampler, ShardSampler
from tests.conftest import WITH_TEST_HELPERS, paths_under, run_module
from tests.test_train import train_in

RUN = [
    "model=dflow_small",
    "debug=smoke",
    "trainer.max_epochs=1",
    "trainer.deterministic=true",
    "trainer.precision=32-true",
    "logger=csv",
    "seed=3",
    "data.batch_size=4",
    "callbacks.images=null",
    "callbacks.profiler=null",
]
DDP = ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2"]
# plain SGD, unclipped: its step is proportional to the gradient, so gradients summed over the
# processes instead of averaged (twice the step) change the weights; Adam's step and a clipped
# gradient's would not show it
SGD = ["optim=sgd", "trainer.gradient_clip_val=null"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("ddp")
    done = {}
    start = ["+callbacks.start._target_=tests.helpers.InitialWeights", f"+callbacks.start.path={base / 'start.pt'}"]
    for name, extra in (("two", DDP), ("one", start)):
        result = train_in(base, *RUN, *SGD, *extra, f"run_name={name}", env=WITH_TEST_HELPERS)
        assert result.returncode == 0, result.stderr[-4000:]
        folder = base / "logs" / "train" / "runs" / name
        done[name] = (result, folder)
    done["start"] = torch.load(base / "start.pt", weights_only=True)
    return done


def test_two_processes_ran(runs):
    result, folder = runs["two"]
    log = result.stdout + result.stderr
    assert "MEMBER: 1/2" in log and "MEMBER: 2/2" in log
    assert (folder / "train_ddp_process_1.log").is_file()  # the second process logged beside the first


def test_the_batch_is_shared_so_training_matches_one_process(runs):
    """batch_size 4 is 2 clips per process: as many optimiser steps as one process with 4, and
    the same batches, so the weights agree to float rounding (the gradient all-reduce sums in
    another order). SGD: a gradient scaled by the number of processes would show."""
    two = torch.load(runs["two"][1] / "checkpoints" / "last.ckpt", weights_only=True)
    one = torch.load(runs["one"][1] / "checkpoints" / "last.ckpt", weights_only=True)
    assert two["global_step"] == one["global_step"] > 5
    worst = max(float((two["state_dict"][k] - one["state_dict"][k]).abs().max()) for k in one["state_dict"])
    assert worst < 1e-4, worst
    # and a real difference would show: training moved the weights from where they started by far
    # more than the tolerance, so twice the step (a sum for a mean) would land far outside it
    moved = max(float((one["state_dict"][k] - runs["start"][k]).abs().max()) for k in one["state_dict"])
    assert moved > 100 * 1e-4, moved


def test_metrics_cover_the_whole_split_once(runs):
    two = json.loads((runs["two"][1] / "metrics.json").read_text())
    one = json.loads((runs["one"][1] / "metrics.json").read_text())
    for split in ("val", "test"):
        # every clip of the split is scored exactly once over the two processes
        counted = two[f"{split}/silhouette_images"] + two[f"{split}/silhouette_one_class"]
        assert counted == one[f"{split}/silhouette_images"] + one[f"{split}/silhouette_one_class"]
        streamed = ("dice_stream", "iou_stream", "dice_exact_stream", "temporal_agreement_stream", "stream_frames")
        for name in ("dice", "iou", "silhouette", "dice_exact", "temporal_agreement", "loss", *streamed):
            a, b = two[f"{split}/{name}"], one[f"{split}/{name}"]
            assert math.isclose(a, b, rel_tol=0, abs_tol=1e-4), (split, name, a, b)


def test_a_batch_the_processes_cannot_share_is_refused(tmp_path):
    result = train_in(tmp_path, *RUN, *DDP, "data.batch_size=3")
    assert result.returncode != 0 and "Traceback" not in result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("dflow.train: data.batch_size: 3 clips per step cannot be shared among 2 processes")


@pytest.mark.parametrize("world_size", [1, 2, 3, 4])
def test_evaluation_shares_partition_the_split(world_size):
    for size in range(0, 12):
        shares = [list(ShardSampler(size, rank, world_size)) for rank in range(world_size)]
        assert sorted(i for share in shares for i in share) == list(range(size))  # each clip once
        assert [i for share in shares for i in share] == list(range(size))  # in order, share after share
        assert max(map(len, shares)) - min(map(len, shares)) <= 1


@pytest.mark.parametrize("world_size", [2, 4])
def test_training_shares_make_up_the_one_process_batches(world_size):
    size, batch_size, seed, epoch = 23, 4, 5, 3
    one = EpochSampler(size, seed)
    one.set_epoch(epoch)
    order = list(one)
    assert sorted(order) == list(range(size))
    ranks = []
    for rank in range(world_size):
        sampler = EpochSampler(size, seed, rank, world_size)
        sampler.set_epoch(epoch)
        ranks.append(list(sampler))
        assert len(ranks[-1]) == len(sampler) == size // world_size
    share = batch_size // world_size
    for k in range(size // batch_size):  # full batches: what drop_last keeps
        together = sorted(i for r in ranks for i in r[k * share : (k + 1) * share])
        assert together == sorted(order[k * batch_size : (k + 1) * batch_size])
    other = EpochSampler(size, seed)
    other.set_epoch(epoch + 1)
    assert list(other) != order  # a new order every epoch


def test_draw_seeds_depend_on_seed_epoch_and_clip_only():
    a, b = EpochSampler(10, 1, draw_seeds=True), EpochSampler(10, 1, draw_seeds=True)
    a.set_epoch(2)
    b.set_epoch(2)
    assert list(a) == list(b)
    seeds = dict(list(a))
    assert len(set(seeds.values())) == 10
    b.set_epoch(3)
    assert all(seeds[i] != s for i, s in b)


def test_torchrun_processes_on_stream_batches_train_like_one_process(tmp_path):
    """Processes started by torchrun (Lightning's torchelastic environment) instead of by Lightning
    itself, on stream batches: each process carries the state of its own slots, and the two
    processes' steps are those of one process with every slot, so the weights agree to rounding."""
    torchrun = ["torch.distributed.run", "--nnodes=1", "--nproc-per-node=2", "-m", "dflow.train"]
    streams = [*RUN, "data.train_batches=streams"]
    result = run_module(*torchrun, *streams, *DDP, "run_name=two", *paths_under(tmp_path), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-4000:]
    result = train_in(tmp_path, *streams, "run_name=one")
    assert result.returncode == 0, result.stderr[-4000:]
    two, one = (
        torch.load(tmp_path / "logs" / "train" / "runs" / name / "checkpoints" / "last.ckpt", weights_only=True)
        for name in ("two", "one")
    )
    assert two["global_step"] == one["global_step"] > 3
    worst = max(float((two["state_dict"][k] - one["state_dict"][k]).abs().max()) for k in one["state_dict"])
    assert worst < 1e-4, worst


def _log_images(rank: int, port: int, out: str) -> None:
    """One of 2 gloo processes at the end of a validation: it holds the chosen clips of its own
    share of a 10-clip split (0 and 3 in the first, 6 and 9 in the second)."""
    torch.distributed.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    images = PredictionImages(clips=4)
    frame, mask = np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), bool)
    images.rows = {index: (frame, mask, mask) for index in ((0, 3), (6, 9))[rank]}
    logger = mock.Mock(spec=TensorBoardLogger)
    images.on_validation_epoch_end(SimpleNamespace(world_size=2, loggers=[logger], current_epoch=0), None)
    if rank == 0:  # the process whose logger writes
        torch.save(logger.experiment.add_image.call_args.args[1].shape, out)
    torch.distributed.destroy_process_group()


def test_prediction_images_show_every_process_s_clips(tmp_path):
    """Rank 0's TensorBoard image has a row for each of the 4 chosen clips, not only those of its share."""
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    torch.multiprocessing.spawn(_log_images, args=(port, str(tmp_path / "shape.pt")), nprocs=2)
    assert torch.load(tmp_path / "shape.pt")[0] == 4 * 4  # 4 rows of 4-pixel frames
