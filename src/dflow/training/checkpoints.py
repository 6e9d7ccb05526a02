"""Checkpoints that survive a kill: written atomically, checked before a resume.

- `AtomicCheckpointIO` writes `<name>.ckpt.partial` beside the target, syncs it to disk and
  renames it over the target, so a kill at any moment leaves either the old checkpoint or the new
  one, never half of one; and it refuses to write weights that are not finite.
- `resolve_resume(ckpt_path, checkpoint_dir)` turns `ckpt_path=last` into the run's own
  `last.ckpt` (or None when the run has none yet: a first launch and a requeued one are the same
  command), and `check_resume(path, hparams)` reads the checkpoint once to say, before any work,
  whether it is readable and was written by a run of the same model.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from dflow.errors import CheckpointError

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
    try:  # the rename itself survives a power cut only once the folder is synced
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder)
    except OSError:
        pass
    finally:
        os.close(folder)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's torch checkpoint IO with a temporary-file-then-rename write and a finite check."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        bad = non_finite_tensors(checkpoint.get("state_dict", {}))
        if bad:
            raise CheckpointError(
                str(path),
                f"not written: the weights {', '.join(bad[:3])}{' ...' if len(bad) > 3 else ''} are not finite; "
                "the checkpoint already there is kept",
            )
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        atomic_write(buffer.getvalue(), Path(path))


def resolve_resume(ckpt_path: str | None, checkpoint_dir: Path) -> Path | None:
    """The checkpoint to resume from: `last` is `<checkpoint_dir>/last.ckpt` when there is one
    (None, a fresh start, when there is not); any other value is a path that must exist."""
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


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint at `path` as a dict, or a CheckpointError that says what is wrong with it."""
    try:
        # memory-mapped: Lightning reads the file again to resume, this check need not hold a copy
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        reason = str(err).strip().splitlines()[0].split(". ")[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            str(path),
            f"cannot be read as a checkpoint ({reason[:160]}); it is damaged or not a .ckpt written by dflow.train: "
            "move it away and pass another checkpoint, or ckpt_path=null to start afresh",
        ) from None
    missing = [k for k in ("state_dict", "hyper_parameters", "epoch", "global_step") if k not in checkpoint]
    if not isinstance(checkpoint, dict) or missing:
        raise CheckpointError(
            str(path),
            f"is not a dflow training checkpoint (it lacks {', '.join(missing) or 'a dict'}); "
            "pass a .ckpt written by dflow.train",
        )
    return checkpoint


def check_resume(path: Path, hparams: dict[str, Any], state_dict: dict[str, torch.Tensor]) -> dict[str, Any]:
    """Check that the checkpoint at `path` can resume a run of the task with `hparams` whose
    weights are `state_dict`: readable, the same model and weights of the same shapes."""
    checkpoint = read_checkpoint(path)
    saved_model = checkpoint["hyper_parameters"].get("model")
    if saved_model != hparams.get("model"):
        differing = sorted(
            key
            for key in set(saved_model or {}) | set(hparams.get("model") or {})
            if (saved_model or {}).get(key) != (hparams.get("model") or {}).get(key)
        )
        shown = ", ".join(f"model.{k}={(saved_model or {}).get(k)!r}" for k in differing[:4])
        raise CheckpointError(
            str(path),
            f"was written by a different model ({shown}); resume with the model config it was trained with, "
            "or start a new run (another run_name)",
        )
    saved = checkpoint["state_dict"]
    mismatched = [k for k, v in state_dict.items() if k not in saved or tuple(saved[k].shape) != tuple(v.shape)]
    unexpected = [k for k in saved if k not in state_dict]
    if mismatched or unexpected:
        names = ", ".join((mismatched + unexpected)[:4])
        raise CheckpointError(
            str(path), f"does not fit this model (weights {names} differ); resume with the config it was trained with"
        )
    bad = non_finite_tensors(saved)
    if bad:
        raise CheckpointError(
            str(path), f"holds non-finite weights ({', '.join(bad[:3])}); resume from another checkpoint"
        )
    return checkpoint
