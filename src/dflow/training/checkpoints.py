"""Checkpoints that survive a kill: written atomically (`atomic_write`, which Lightning writes
through with `dflow.training.checkpoint_io.AtomicCheckpointIO`) and checked before a resume
(`resolve_resume`, `check_resume`, `check_fit`).

Nothing here imports Lightning, so dflow.train checks a resume before it imports the training
stack or builds the data module and the model.
"""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path
from typing import Any

import torch

from dflow.errors import CheckpointError
from dflow.models.checkpoint import read_checkpoint

log = logging.getLogger(__name__)

LAST = "last"
PARTIAL_SUFFIX = ".partial"


def non_finite_tensors(state_dict: dict[str, Any]) -> list[str]:
    """Names of the floating-point tensors of `state_dict` that hold a NaN or an infinity."""
    return [
        name
        for name, value in state_dict.items()
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(torch.isfinite(value).all())
    ]


def atomic_write(data: bytes, path: Path) -> None:
    """Write `data` to `path` so that a reader (or a kill) sees the old file or the new one, whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    with open(partial, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)
    with contextlib.suppress(OSError):  # the rename itself survives a power cut only once the folder is synced
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


def resolve_resume(ckpt_path: str | None, checkpoint_dir: Path) -> Path | None:
    """The checkpoint to resume from: `last` is `<checkpoint_dir>/last.ckpt` when there is one
    (None, a fresh start, when there is not: a first launch and a requeued one are the same
    command); any other value is a path that must exist."""
    if ckpt_path in (None, ""):
        return None
    if str(ckpt_path) == LAST:
        last = checkpoint_dir / f"{LAST}.ckpt"
        stale = last.with_name(last.name + PARTIAL_SUFFIX)
        if stale.exists():
            log.warning("%s is a checkpoint write that was interrupted; it is ignored", stale)
        if last.is_file():
            return last
        log.warning("ckpt_path=last: %s does not exist yet, so this run starts from the beginning", last)
        return None
    path = Path(str(ckpt_path)).expanduser()
    if not path.is_file():
        raise CheckpointError(
            "ckpt_path",
            f"{path} does not exist; give a .ckpt file, or ckpt_path=last to resume the run named by run_name",
        )
    return path


def check_resume(
    path: Path, model: dict[str, Any], loss: str | None = None, optim: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The checkpoint at `path` if it can resume a run of `model` (the run's model config) trained
    with the loss named `loss` and the optimiser settings `optim`: readable, written by the same
    model, loss and settings, with finite weights. Needs no built model, so dflow.train calls it
    before the training stack is imported; `check_fit` then compares the weights' shapes."""
    checkpoint = read_checkpoint(path)
    saved_loss = (checkpoint["hyper_parameters"].get("loss") or {}).get("name")
    if loss is not None and saved_loss not in (None, loss):
        # a sweep's restart with other values finds the checkpoints of other jobs under its job numbers
        raise CheckpointError(
            str(path),
            f"was written by a run with loss={saved_loss}, not loss={loss}; resume with loss={saved_loss}, "
            "or start a new run (another run_name; a sweep's jobs are numbered in the order of its values)",
        )
    saved_model = checkpoint["hyper_parameters"].get("model")
    if saved_model != model:
        saved = saved_model or {}
        shown = ", ".join(f"model.{k}={saved.get(k)!r}" for k in _differing(saved, model or {})[:4])
        raise CheckpointError(
            str(path),
            f"was written by a different model ({shown}); resume with the model config it was trained with, "
            "or start a new run (another run_name)",
        )
    saved_optim = checkpoint["hyper_parameters"].get("optim") or {}
    # the restored optimiser and schedule keep the checkpoint's rate; a key an older one lacks is not compared
    changed = [k for k in _differing(saved_optim, optim or {}) if k in saved_optim] if optim is not None else []
    if changed:
        shown = ", ".join(f"optim.{k}={saved_optim[k]!r}" for k in changed[:4])
        raise CheckpointError(
            str(path),
            f"was trained with {shown}, which a resume keeps (it restores the optimiser's state); resume with "
            "the same, or start a new run from its weights (init=<checkpoint> and another run_name)",
        )
    bad = non_finite_tensors(checkpoint["state_dict"])
    if bad:
        raise CheckpointError(
            str(path), f"holds non-finite weights ({', '.join(bad[:3])}); resume from another checkpoint"
        )
    return checkpoint


def _differing(saved: dict[str, Any], asked: dict[str, Any]) -> list[str]:
    """The keys whose values differ between two configs, sorted; a key only one has counts."""
    return sorted(k for k in set(saved) | set(asked) if saved.get(k) != asked.get(k))


def check_fit(path: Path, checkpoint: dict[str, Any], state_dict: dict[str, torch.Tensor]) -> None:
    """A CheckpointError unless the weights of `checkpoint` (read from `path` by `check_resume`)
    have the names and shapes of the task's `state_dict`."""
    saved = checkpoint["state_dict"]
    mismatched = [k for k, v in state_dict.items() if k not in saved or tuple(saved[k].shape) != tuple(v.shape)]
    unexpected = [k for k in saved if k not in state_dict]
    if mismatched or unexpected:
        names = ", ".join((mismatched + unexpected)[:4])
        raise CheckpointError(
            str(path), f"does not fit this model (weights {names} differ); resume with the config it was trained with"
        )
