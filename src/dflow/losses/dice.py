"""Soft Dice loss: one minus the soft Dice coefficient of each image.

Dice = (2 sum(p y) + smooth) / (sum(p) + sum(y) + smooth)
"""

from __future__ import annotations

from typing import Annotated

import torch
from torch import Tensor, nn

from dflow.config.schema import Range
from dflow.losses._reduce import Reduction, check_reduction, reduce
from dflow.registry import LOSSES


@LOSSES.register("dice")
class DiceLoss(nn.Module):
    """forward(pred: (B, 1, H, W) logits or probabilities, target: (B, 1, H, W) in {0, 1}) -> loss

    reduction="none" gives one value per image: (B,).
    """

    def __init__(
        self, from_logits: bool = True, reduction: Reduction = "mean", smooth: Annotated[float, Range(0)] = 1.0
    ):
        super().__init__()
        if smooth < 0:
            raise ValueError(f"dice loss smooth must be >= 0; got {smooth}")
        self.from_logits = from_logits
        self.reduction = check_reduction(reduction)
        self.smooth = smooth

    def forward(self, pred: Tensor, target: Tensor) -> Tensor:
        prob = (torch.sigmoid(pred) if self.from_logits else pred).flatten(1)
        target = target.to(prob.dtype).flatten(1)
        intersection = (prob * target).sum(dim=1)
        dice = (2 * intersection + self.smooth) / (prob.sum(dim=1) + target.sum(dim=1) + self.smooth)
        return reduce(1 - dice, self.reduction)
