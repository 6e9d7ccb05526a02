"""A kill costs nothing: a run killed with SIGKILL (mid-epoch, or halfway through writing a
checkpoint) and restarted with the same command plus `ckpt_path=last` ends with the weights of a
run that was never interrupted; damaged or foreign checkpoints get a one-line error."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
from pathlib import Path

import pytest
import torch

from dflow.errors import CheckpointError
from dflow.models.checkpoint import read_checkpoint
from dflow.training.checkpoints import check_resume
from dflow.training.plan import log_resume
from tests.conftest import WITH_TEST_HELPERS
from tests.test_train import train_in

# deterministic smoke runs of three short epochs, fp32 so that nothing but the code decides the bits
RUN = [
    "model=dflow_small",
    "debug=smoke",
    "trainer.max_epochs=3",
    "+trainer.limit_train_batches=6",
    "+trainer.limit_val_batches=2",
    "callbacks.profiler=null",
    "trainer.deterministic=true",
    "trainer.precision=32-true",
    "test=false",
    "logger=csv",
    "seed=7",
]


def run(base: Path, name: str, *extra: str):
    """The run named `name` under base, with this folder's test callbacks importable."""
    return train_in(base, *RUN, f"run_name={name}", *extra, env=WITH_TEST_HELPERS)


def checkpoints(base: Path, name: str) -> Path:
    return base / "logs" / "train" / "runs" / name / "checkpoints"


# the resumed process reports the global step of the first batch it trains (tests/helpers.py): a
# resume that silently started afresh would end with the same bits, the runs being deterministic
FIRST_STEP = "+callbacks.first._target_=tests.helpers.FirstStep"


def first_step(base: Path, name: str) -> int:
    return json.loads((base / "logs" / "train" / "runs" / name / "metrics.json").read_text())["probe/first_step"]


def weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["state_dict"]


def assert_equal_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"weights differ: {different[:5]}"


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    base = tmp_path_factory.mktemp("resume")
    result = run(base, "full")
    assert result.returncode == 0, result.stderr[-3000:]
    last = torch.load(checkpoints(base, "full") / "last.ckpt", weights_only=True)
    steps_per_epoch = last["global_step"] // 3
    assert last["epoch"] == 2 and steps_per_epoch >= 2, (last["epoch"], last["global_step"])
    return base, last["state_dict"], steps_per_epoch


def test_a_run_killed_mid_epoch_resumes_to_the_uninterrupted_weights(uninterrupted):
    base, full, steps_per_epoch = uninterrupted
    kill_at = steps_per_epoch + steps_per_epoch // 2  # in the middle of the second epoch
    killed = run(base, "killed", "+callbacks.kill._target_=tests.helpers.KillAtStep", f"+callbacks.kill.step={kill_at}")
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    folder = checkpoints(base, "killed")
    saved = torch.load(folder / "last.ckpt", weights_only=True)
    assert saved["epoch"] == 0 and saved["global_step"] == steps_per_epoch  # the first epoch's end
    assert not (base / "logs" / "train" / "runs" / "killed" / "metrics.json").exists()

    resumed = run(base, "killed", "ckpt_path=last", FIRST_STEP)  # the same command, plus ckpt_path=last
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    # the first epoch's checkpoint: one epoch done, as Lightning counts it (it trains on from the second)
    assert f"(step {steps_per_epoch}, 1 of 3 epochs done)" in resumed.stderr + resumed.stdout
    assert first_step(base, "killed") == steps_per_epoch  # it trained on from the second epoch
    assert_equal_weights(weights(folder / "last.ckpt"), full)
    history = (base / "logs" / "train" / "runs" / "killed" / "history.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in history[1:]] == ["0", "1", "2"]  # every epoch once, in one file


def test_a_finished_runs_checkpoint_is_said_to_hold_every_epoch(uninterrupted, caplog):
    """The last.ckpt of a run that trained its 3 epochs: a resume with trainer.max_epochs=3 trains
    nothing (Lightning's fit loop counts the epoch the checkpoint was written at the end of), and says so."""
    base, _, steps_per_epoch = uninterrupted
    path = checkpoints(base, "full") / "last.ckpt"
    with caplog.at_level(logging.INFO, logger="dflow.training.plan"):
        log_resume(path, read_checkpoint(path), 3)
    assert f"(step {3 * steps_per_epoch}, 3 of 3 epochs done)" in caplog.text
    assert f"{path} already holds all 3 epochs: nothing is left to train" in caplog.text


def test_a_finished_run_restarted_keeps_the_figures_it_recorded(uninterrupted):
    """A sweep's restart reruns its finished jobs with ckpt_path=last: nothing is left to train (nor
    logged), and metrics.json keeps the finished run's train, val, learning-rate and latency figures
    (and logger=csv its rows): the restart times the network again, and the run's own figure stands."""
    base, _, _ = uninterrupted
    runs = base / "logs" / "train" / "runs"
    shutil.copytree(runs / "full", runs / "finished")
    recorded = json.loads((runs / "finished" / "metrics.json").read_text())
    recorded["profile/ms_per_frame"] = -1.0  # a figure no timing gives
    (runs / "finished" / "metrics.json").write_text(json.dumps(recorded))
    rows = runs / "finished" / "csv" / "version_0" / "metrics.csv"
    logged = rows.read_text()
    profiler = "callbacks.profiler={_target_:dflow.callbacks.profiler.InferenceProfiler,frames:1,warmup:0}"
    rerun = run(base, "finished", "ckpt_path=last", profiler)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert "nothing is left to train" in rerun.stderr + rerun.stdout
    assert "val/dice_stream" in logged and rows.read_text() == logged  # Lightning's CSVLogger deleted it
    kept = json.loads((runs / "finished" / "metrics.json").read_text())
    fit = {k: v for k, v in recorded.items() if k.startswith(("train/", "val/", "lr-", "profile/"))}
    assert fit and "val/dice_stream" in fit
    assert {k: kept.get(k) for k in fit} == fit


def test_a_mid_epoch_checkpoint_resumes_with_the_rest_of_its_epoch(uninterrupted):
    """Checkpoints every 4 steps as well: the kill at step 10 falls after the one written at step
    8, in the middle of the second epoch; the resumed run trains that epoch's last batches only."""
    base, full, steps_per_epoch = uninterrupted
    every = ["callbacks.step_checkpoint.every_n_train_steps=4"]
    kill = ["+callbacks.kill._target_=tests.helpers.KillAtStep", f"+callbacks.kill.step={steps_per_epoch + 4}"]
    killed = run(base, "steps", *every, *kill)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    folder = checkpoints(base, "steps")
    saved = torch.load(folder / "last.ckpt", weights_only=True)
    assert saved["global_step"] == 8 and saved["global_step"] % steps_per_epoch != 0  # inside an epoch
    resumed = run(base, "steps", *every, "ckpt_path=last", FIRST_STEP)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "(step 8, 1 of 3 epochs done)" in resumed.stderr + resumed.stdout  # the second is under way
    assert first_step(base, "steps") == 8  # the first step the checkpoint had not taken
    assert "dataloader is not resumable" not in resumed.stderr  # Lightning's warning for a loader without state
    final = torch.load(folder / "last.ckpt", weights_only=True)
    assert final["global_step"] == 3 * steps_per_epoch
    assert_equal_weights(final["state_dict"], full)


def test_a_kill_while_writing_a_checkpoint_leaves_the_previous_one_whole(uninterrupted):
    base, full, steps_per_epoch = uninterrupted
    killed = run(
        base,
        "torn",
        "+callbacks.kill._target_=tests.helpers.KillDuringCheckpointWrite",
        "+callbacks.kill.name=last",
        "+callbacks.kill.nth=2",  # halfway through writing the second epoch's last.ckpt
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    folder = checkpoints(base, "torn")
    partial = folder / "last.ckpt.partial"
    assert partial.is_file() and partial.stat().st_size > 0  # the torn write is there, under its own name
    with pytest.raises(Exception):  # noqa: B017  and it is no checkpoint
        torch.load(partial, weights_only=True)
    saved = torch.load(folder / "last.ckpt", weights_only=True)  # the one before it is whole
    assert saved["epoch"] == 0 and saved["global_step"] == steps_per_epoch

    resumed = run(base, "torn", "ckpt_path=last", FIRST_STEP)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert first_step(base, "torn") == steps_per_epoch  # from the whole checkpoint, the first epoch's end
    assert_equal_weights(weights(folder / "last.ckpt"), full)
    assert not partial.exists()  # the next write of last.ckpt replaced it


def one_line_error(result) -> str:
    assert result.returncode not in (0, -signal.SIGKILL), result.stderr[-2000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("dflow.train: "), result.stderr[-2000:]
    return line


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_damaged_checkpoint_is_refused_in_one_line_and_left_as_it_is(uninterrupted, tmp_path):
    """dflow.train refuses a truncated last.ckpt in one line before any work; random bytes and an
    empty file get the same line from the same check (in this process: one run is enough)."""
    base, _, _ = uninterrupted
    good = (checkpoints(base, "full") / "last.ckpt").read_bytes()
    damaged = {"truncated": good[: len(good) // 3], "random bytes": os.urandom(5000), "empty": b""}
    folder = checkpoints(tmp_path, "damaged")
    folder.mkdir(parents=True)
    (folder / "last.ckpt").write_bytes(damaged["truncated"])
    before = snapshot(folder)
    line = one_line_error(run(tmp_path, "damaged", "ckpt_path=last"))
    assert line.startswith(f"dflow.train: {folder / 'last.ckpt'}: cannot be read as a checkpoint (")
    assert "ckpt_path=null" in line  # and what to do about it
    assert snapshot(folder) == before  # nothing removed, nothing written over it
    for damage, data in damaged.items():
        path = tmp_path / f"{damage}.ckpt"
        path.write_bytes(data)
        with pytest.raises(CheckpointError) as refused:
            check_resume(path, {})
        assert str(refused.value).startswith(f"{path}: cannot be read as a checkpoint ("), damage
        assert "ckpt_path=null" in str(refused.value) and path.read_bytes() == data


def run_folder(base: Path, name: str) -> Path:
    return base / "logs" / "train" / "runs" / name


@pytest.mark.parametrize(
    "key, said", [("ckpt_path", "was written by a different model ("), ("init", "was trained with")]
)
def test_a_checkpoint_of_another_model_is_refused(uninterrupted, key, said):
    """Refused by the command line's check, before Hydra makes the run's folder."""
    base, _, _ = uninterrupted
    other = checkpoints(base, "full") / "last.ckpt"
    line = one_line_error(run(base, f"other_{key}", "model=dflow", f"{key}={other}"))
    assert line.startswith(f"dflow.train: {other}: {said}")
    assert "model.hidden_channels=[20, 20]" in line  # what the checkpoint's model has
    assert not run_folder(base, f"other_{key}").exists()


def test_a_refused_resume_leaves_the_runs_folder_as_it_was(uninterrupted):
    """A named run resumed with another loss is refused before Hydra rewrites its .hydra/overrides.yaml
    (which dflow report labels the run by) or appends to its train.log."""
    base, _, _ = uninterrupted
    shutil.copytree(run_folder(base, "full"), run_folder(base, "kept"))
    folder = run_folder(base, "kept")
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    line = one_line_error(run(base, "kept", "loss=focal", "ckpt_path=last"))
    assert line.startswith(f"dflow.train: {folder / 'checkpoints' / 'last.ckpt'}: was written by a run with loss=bce")
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize(
    "changed, said",
    [
        ("loss=focal", "was written by a run with loss=bce, not loss=focal;"),
        ("optim.lr=0.1", "was trained with optim.lr=0.003, which a resume keeps (it restores the optimiser's state);"),
    ],
)
def test_a_checkpoint_of_another_loss_or_learning_rate_is_refused(uninterrupted, changed, said):
    """A sweep restarted with other values (loss=bce,focal, then loss=bce,dice) would resume one
    loss's job from another's checkpoint and report its figures; a resume with another optim.lr
    trained on at the checkpoint's rate without a word: each refused in one line."""
    base, _, _ = uninterrupted
    other = checkpoints(base, "full") / "last.ckpt"
    line = one_line_error(run(base, "other_" + changed.split("=")[0], changed, f"ckpt_path={other}"))
    assert line.startswith(f"dflow.train: {other}: {said}")
    assert not run_folder(base, "other_" + changed.split("=")[0]).exists()


@pytest.mark.parametrize("key, named", [("ckpt_path", "ckpt_path: {} does not exist"), ("init", "{}: does not exist")])
def test_a_missing_checkpoint_is_named(tmp_path, key, named):
    line = one_line_error(run(tmp_path, "missing", f"{key}={tmp_path / 'nope.ckpt'}"))
    assert line.startswith("dflow.train: " + named.format(tmp_path / "nope.ckpt"))
    assert not (tmp_path / "logs").exists()  # no run folder left behind


def test_ckpt_path_last_without_a_checkpoint_starts_afresh(tmp_path):
    """The first launch of a job a scheduler may requeue is the same command as its restarts."""
    result = run(tmp_path, "first", "ckpt_path=last", "trainer.max_epochs=1")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "starts from the beginning" in result.stderr + result.stdout
    metrics = json.loads((tmp_path / "logs" / "train" / "runs" / "first" / "metrics.json").read_text())
    assert 0 <= metrics["val/dice"] <= 1


def test_stream_batches_resume_mid_epoch_with_their_carried_state(tmp_path):
    """Stream batches carry the state from batch to batch: a checkpoint written mid-epoch keeps
    it, so a run killed after it and resumed ends with the uninterrupted run's weights."""
    streams = ["data.train_batches=streams", "callbacks.step_checkpoint.every_n_train_steps=4"]
    full = run(tmp_path, "full", *streams)
    assert full.returncode == 0, full.stderr[-3000:]
    reference = torch.load(checkpoints(tmp_path, "full") / "last.ckpt", weights_only=True)
    steps_per_epoch = reference["global_step"] // 3
    kill = ["+callbacks.kill._target_=tests.helpers.KillAtStep", f"+callbacks.kill.step={steps_per_epoch + 4}"]
    killed = run(tmp_path, "killed", *streams, *kill)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    saved = torch.load(checkpoints(tmp_path, "killed") / "last.ckpt", weights_only=True)
    assert saved["global_step"] % steps_per_epoch != 0  # inside an epoch
    assert "carried_state" in saved["dflow"]  # the state the next batch continues from
    resumed = run(tmp_path, "killed", *streams, "ckpt_path=last", FIRST_STEP)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert first_step(tmp_path, "killed") == saved["global_step"]  # on from the mid-epoch checkpoint
    assert_equal_weights(weights(checkpoints(tmp_path, "killed") / "last.ckpt"), reference["state_dict"])
    end = torch.load(checkpoints(tmp_path, "full") / "last.ckpt", weights_only=True)
    assert "carried_state" not in end["dflow"]  # an epoch's end needs none: the next starts afresh
