"""The model argument of predict, export and bench, read one way: a dflow.train checkpoint or
`pretrained:<name>` (its trained weights); space-separated Hydra overrides of the training config
("model=dflow cell=convlstm"), the model they compose freshly initialised (seeded by `seed`) at
the composed data size; or, for bench, a model config name (conf/model/<name>.yaml, a plugin's
too). An overrides model is untrained: for timing, or trying a runtime or an export contract on
the robot before a model is trained, never for masks that mean anything.
"""

from __future__ import annotations

import logging
from typing import Any

import torch
from omegaconf import OmegaConf

from dflow.config import plain
from dflow.errors import ConfigError
from dflow.models import build_model
from dflow.models.base import SegmentationModel

log = logging.getLogger(__name__)


def is_overrides(spec: str) -> bool:
    """Whether a model argument is Hydra overrides rather than a path or a name."""
    return "=" in str(spec)


def split_models(text: str) -> list[str]:
    """Model arguments listed (bench's and runtime bench's --models), split at the commas outside
    brackets: "dflow_small,model=dflow model.hidden_channels=[8,8]"."""
    items, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            items.append(current)
            current = ""
        else:
            current += char
    return [item.strip() for item in [*items, current] if item.strip()]


def compose_overrides(spec: str) -> Any:
    """The training config the space-separated overrides in `spec` compose (ConfigError in one
    line, naming the override, when Hydra cannot compose it)."""
    from dflow.config.overrides import compose_or_explain

    return compose_or_explain("train", str(spec).split(), prefix=f"{spec!r}: ")


def model_from_overrides(spec: str) -> tuple[SegmentationModel, dict[str, Any]]:
    """(the model the overrides compose, initialised with the config's seed; its data settings:
    width, height, clip_len)."""
    cfg = compose_overrides(spec)
    torch.manual_seed(int(cfg.get("seed", 0)))
    net = build_model(**plain(cfg.model))
    return net, {k: int(cfg.data[k]) for k in ("width", "height", "clip_len")}


def model_config(name: str) -> dict[str, Any] | None:
    """conf/model/<name>.yaml (dflow's own, else a plugin's) as plain values, without its defaults
    list (the training recipe it composes); None where there is no such config."""
    from dflow.plugins import find_config

    path = find_config("model", name)
    if path is None:
        return None
    values = plain(OmegaConf.load(path))
    values.pop("defaults", None)
    return values


def model_from_config(name: str) -> SegmentationModel:
    """conf/model/<name>.yaml (dflow's own, else a plugin's), freshly initialised."""
    from dflow.plugins import config_options

    config = model_config(name)
    if config is None:
        raise ConfigError("model", f"no model config {name!r}; known: {', '.join(config_options('model'))}")
    return build_model(**config)


def model_from_spec(spec: str) -> SegmentationModel:
    """Any of the three (see the module docstring), as dflow.bench times it."""
    from dflow.models.checkpoint import PREFIX, net_from_checkpoint

    if spec.endswith(".ckpt") or spec.startswith(PREFIX):  # pretrained:<name> goes wherever a checkpoint does
        return net_from_checkpoint(spec)[0]  # a missing, damaged or foreign file: one line that says so
    if is_overrides(spec):
        return model_from_overrides(spec)[0]
    return model_from_config(spec)
