"""Binary cross-entropy on the target-area mask."""

from __future__ import annotations

from typing import Annotated

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dflow.config.schema import Range
from dflow.losses._reduce import Reduction, check_reduction, reduce
from dflow.registry import LOSSES


@LOSSES.register("bce")
class BCELoss(nn.Module):
    """-[w y log p + (1 - y) log(1 - p)] per pixel, w = pos_weight.

    forward(pred: (B, 1, H, W) logits or probabilities, target: (B, 1, H, W) in {0, 1}) -> loss
    """

    def __init__(
        self,
        from_logits: bool = True,
        reduction: Reduction = "mean",
        pos_weight: Annotated[float, Range(above=0)] | None = None,
    ):
        super().__init__()
        self.from_logits = from_logits
        self.reduction = check_reduction(reduction)
        self.pos_weight = pos_weight

    def forward(self, pred: Tensor, target: Tensor) -> Tensor:
        target = target.to(pred.dtype)
        if self.from_logits:
            weight = None if self.pos_weight is None else pred.new_tensor(self.pos_weight)
            loss = F.binary_cross_entropy_with_logits(pred, target, pos_weight=weight, reduction="none")
        else:
            loss = F.binary_cross_entropy(pred, target, reduction="none")
            if self.pos_weight is not None:
                loss = loss * torch.where(target > 0.5, self.pos_weight, 1.0)
        return reduce(loss, self.reduction)
