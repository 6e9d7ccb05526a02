"""The optimisers and learning-rate schedules `optim.name` and `optim.scheduler` choose from, and
what their keys allow (torch's optimisers declare types only)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import torch

from dflow.config.schema import Note, Range, choices

OPTIMIZERS = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "sgd": torch.optim.SGD}
Scheduler = Literal["cosine", "none"]
SCHEDULERS = choices(Scheduler)
# the keys of an optim config beside its name; each optimiser's own signature says which it takes
OPTIM_KEYS: dict[str, Any] = {
    "lr": Annotated[float, Range(above=0), Note("the learning rate")],
    "weight_decay": Annotated[float, Range(0)],
    "momentum": Annotated[float, Range(0, 1)],
    "scheduler": Scheduler | None,
}
