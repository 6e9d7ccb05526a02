"""The one reduction vocabulary every dflow loss shares."""

from __future__ import annotations

from typing import Literal

from torch import Tensor

from dflow.config.schema import check_value

Reduction = Literal["mean", "sum", "none"]
# one value per batch: what a training loss and each term of a combined loss reduce to
OneValue = Literal["mean", "sum"]


def check_reduction(reduction: str) -> str:
    check_value("loss.reduction", reduction, Reduction)
    return reduction


def reduce(values: Tensor, reduction: str) -> Tensor:
    if reduction == "mean":
        return values.mean()
    if reduction == "sum":
        return values.sum()
    return values
