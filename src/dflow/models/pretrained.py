"""Pretrained models that ship with dflow: `pretrained:<name>` wherever a checkpoint is taken, and
`init=pretrained:<name>` (or `init=<any .ckpt>`) in `dflow train` to fine-tune from one.

Each is `dflow/models/weights/<name>.ckpt`, a checkpoint less its optimiser's state (`weights_only`,
which `dflow export <ckpt> --weights-only <out>` writes); docs/results.md states the command that
trained each and its figures.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn

from dflow.errors import CheckpointError
from dflow.models.checkpoint import NET_PREFIX, PREFIX, names, net_from_checkpoint, resolve

__all__ = ["PREFIX", "check_init", "init_from", "names", "resolve", "weights_only"]


def weights_only(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """A dflow.train checkpoint less its optimiser, scheduler, loop and callback states: what
    Segmenter, dflow.eval (through Lightning) and a fine-tune's init= read."""
    kept = ("hyper_parameters", "epoch", "global_step", "pytorch-lightning_version", "dflow")
    out = {k: checkpoint[k] for k in kept if k in checkpoint}
    out["state_dict"] = {k: v for k, v in checkpoint["state_dict"].items() if k.startswith(NET_PREFIX)}
    return out


def init_from(net: nn.Module, spec: str, model: dict[str, Any]) -> Path:
    """Load the weights of checkpoint `spec` into `net`, whose config is `model`: the start of a
    fine-tune. A checkpoint of another model, or of this model with other settings, is refused."""
    path = resolve(spec)
    trained, checkpoint = net_from_checkpoint(path)
    check_init(spec, checkpoint, model)
    net.load_state_dict(trained.state_dict())
    return path


def check_init(spec: str, checkpoint: dict[str, Any], model: dict[str, Any]) -> None:
    """A CheckpointError naming `spec` unless `checkpoint` was trained with the model config `model`."""
    theirs = dict(checkpoint["hyper_parameters"]["model"])
    if theirs.get("name") != model.get("name"):
        raise CheckpointError(
            str(spec),
            f"is a {theirs.get('name')} model and this run trains a {model.get('name')}: choose the model config "
            "it was trained with (model=...)",
        )
    if theirs != model:
        differ = sorted(k for k in set(theirs) | set(model) if theirs.get(k) != model.get(k))
        shown = ", ".join(f"model.{k}={theirs.get(k)!r} (this run: {model.get(k)!r})" for k in differ[:4])
        raise CheckpointError(str(spec), f"was trained with {shown}; train with its settings to fine-tune it")
