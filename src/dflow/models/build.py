"""Building a registered model from its config."""

from __future__ import annotations

import inspect
from typing import Any

from torch import nn

from dflow.registry import MODELS

# the cell train.yaml's defaults list composes into every model config
DEFAULT_CELL = "convmgu"


def takes_argument(builder: Any, name: str) -> bool:
    parameters = inspect.signature(builder).parameters
    return name in parameters or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())


def build_model(name: str, **kwargs: Any) -> nn.Module:
    """The registered model `name` built with keyword arguments from the model config.

    Models without recurrent cells (the single-frame baselines, the handcrafted methods) take no
    `cell`: the default one the config composes is dropped, any other is an error."""
    builder = MODELS.get(name)
    if "cell" in kwargs and not takes_argument(builder, "cell"):
        cell = kwargs.pop("cell") or {}
        if cell.get("name", DEFAULT_CELL) != DEFAULT_CELL:
            raise ValueError(
                f"model={name} has no recurrent cell, so cell={cell['name']} does not apply; "
                "drop the cell override or choose a D-Flow model (model=dflow, model=dflow_small)"
            )
    unknown = [key for key in kwargs if not takes_argument(builder, key)]
    if unknown:
        known = [k for k in inspect.signature(builder).parameters if k != "self"]
        raise ValueError(
            f"model={name} takes no {', '.join(f'model.{k}' for k in unknown)}; its keys: {', '.join(known)}"
        )
    return builder(**kwargs)
