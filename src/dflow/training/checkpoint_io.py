"""Lightning's checkpoint writer for dflow.train: atomic, and never with weights that are not finite."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from dflow.errors import CheckpointError
from dflow.training.checkpoints import atomic_write, non_finite_tensors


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
