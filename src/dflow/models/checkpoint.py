"""A trained network from a `dflow.train` checkpoint, without the training stack.

A checkpoint holds the model's config (`hyper_parameters["model"]`) and its weights (`state_dict`,
under `net.`), so deploying, exporting or timing a checkpoint imports neither Lightning nor
torchmetrics, whose import alone would take longer than a robot's whole start-up should.
`SegmentationTask.load_from_checkpoint` builds the same network (`tests/test_train.py`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from dflow.errors import CheckpointError
from dflow.models.build import build_model
from dflow.registry import UnknownNameError

# the task's attribute the network is, so the prefix of its weights in the state dict
NET_PREFIX = "net."
# pretrained:<name> names dflow/models/weights/<name>.ckpt (dflow.models.pretrained)
PREFIX = "pretrained:"
FOLDER = Path(__file__).parent / "weights"


def names() -> list[str]:
    return sorted(p.stem for p in FOLDER.glob("*.ckpt"))


def resolve(spec: str | Path) -> Path:
    """The file of `pretrained:<name>`; any other checkpoint path as it is."""
    text = str(spec)
    if not text.startswith(PREFIX):
        return Path(text).expanduser()
    path = FOLDER / f"{text[len(PREFIX) :]}.ckpt"
    if not path.is_file():
        shown = ", ".join(f"{PREFIX}{n}" for n in names()) or "none"
        raise CheckpointError(text, f"is not a pretrained model of this installation; there are: {shown}")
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
    keys = ("state_dict", "hyper_parameters", "epoch", "global_step")
    missing = [k for k in keys if k not in checkpoint] if isinstance(checkpoint, dict) else ["a dict"]
    if missing:
        raise CheckpointError(
            str(path),
            f"is not a dflow training checkpoint (it lacks {', '.join(missing)}); pass a .ckpt written by dflow.train",
        )
    return checkpoint


def checkpoint_at(spec: str | Path) -> tuple[Path, dict[str, Any]]:
    """The file `spec` names (`resolve`) and the checkpoint in it, which names its model; a CheckpointError
    names the file when it is missing, damaged or foreign. Builds nothing."""
    path = resolve(spec)
    if not path.is_file():
        raise CheckpointError(str(path), "does not exist; give a .ckpt file written by dflow.train")
    checkpoint = read_checkpoint(path)
    config = checkpoint["hyper_parameters"].get("model")
    if not isinstance(config, dict) or "name" not in config:
        raise CheckpointError(str(path), "names no model in its hyper_parameters; pass a .ckpt written by dflow.train")
    return path, checkpoint


def net_from_checkpoint(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """The trained network of the checkpoint at `path`, in eval mode on the CPU, and the
    checkpoint itself; a CheckpointError names the file when it is damaged, foreign, or was
    trained with a model or cell this installation lacks."""
    path, checkpoint = checkpoint_at(path)
    config = checkpoint["hyper_parameters"]["model"]
    try:
        net = build_model(**config)
    except UnknownNameError as err:  # a plugin's model or cell that is not installed here
        raise CheckpointError(str(path), f"was trained with an item this installation lacks: {err}") from None
    weights = {k[len(NET_PREFIX) :]: v for k, v in checkpoint["state_dict"].items() if k.startswith(NET_PREFIX)}
    try:
        net.load_state_dict(weights)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(
            str(path), f"holds weights that do not fit its own model config ({first[:160]}); it is damaged"
        ) from None
    return net.eval(), checkpoint


def run_data_config(run_dir: Path) -> dict:
    """The `data` section of the config a dflow.train run composed (`.hydra/config.yaml`), or {}."""
    import yaml

    path = Path(run_dir) / ".hydra" / "config.yaml"
    if not path.is_file():
        return {}
    return (yaml.safe_load(path.read_text()) or {}).get("data") or {}
