"""The one reduction vocabulary every dflow loss shares."""

from __future__ import annotations

from typing import Literal

from torch import Tensor

from dflow.config.schema import choices

Reduction = Literal["mean", "sum", "none"]
REDUCTIONS = choices(Reduction)


def check_reduction(reduction: str) -> str:
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {', '.join(REDUCTIONS)}; got {reduction!r}")
    return reduction


def reduce(values: Tensor, reduction: str) -> Tensor:
    if reduction == "mean":
        return values.mean()
    if reduction == "sum":
        return values.sum()
    return values
