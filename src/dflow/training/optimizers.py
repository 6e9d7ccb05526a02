"""The optimisers and learning-rate schedules `optim.name` and `optim.scheduler` choose from."""

from __future__ import annotations

import torch

OPTIMIZERS = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW, "sgd": torch.optim.SGD}
SCHEDULERS = ("cosine", "none")
