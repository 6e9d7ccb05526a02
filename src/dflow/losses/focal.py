"""Focal loss (Lin et al. 2017): cross-entropy that down-weights the pixels already right.

    FL(p_t) = -alpha_t (1 - p_t)^gamma log(p_t)
    p_t = p where y = 1, 1 - p where y = 0;  alpha_t = alpha where y = 1, 1 - alpha where y = 0

gamma = 0 and alpha = 0.5 give half the binary cross-entropy; alpha = None weighs both classes 1.
alpha = "balanced", 1 - the target's share of the training labels' pixels, is worked out by
`dflow.train` before training (`balanced_alpha`), so the loss itself always holds a number.
"""

from __future__ import annotations

from typing import Annotated, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dflow.config.schema import Range
from dflow.losses._reduce import Reduction, check_reduction, reduce
from dflow.registry import LOSSES


@LOSSES.register("focal")
class FocalLoss(nn.Module):
    """forward(pred: (B, 1, H, W) logits or probabilities, target: (B, 1, H, W) in {0, 1}) -> loss"""

    def __init__(
        self,
        alpha: Annotated[float, Range(0, 1)] | Literal["balanced"] | None = 0.25,
        gamma: Annotated[float, Range(0)] = 2.0,
        from_logits: bool = True,
        reduction: Reduction = "mean",
    ):
        super().__init__()
        if alpha == "balanced":
            raise ValueError(
                "focal loss alpha=balanced is worked out from the training labels by dflow.train; "
                "here give the number itself (1 - the target's share of the label pixels)"
            )
        if alpha is not None and not 0.0 <= alpha <= 1.0:
            raise ValueError(f"focal loss alpha must be in [0, 1] or null; got {alpha}")
        if gamma < 0:
            raise ValueError(f"focal loss gamma must be >= 0; got {gamma}")
        self.alpha = alpha
        self.gamma = gamma
        self.from_logits = from_logits
        self.reduction = check_reduction(reduction)

    def forward(self, pred: Tensor, target: Tensor) -> Tensor:
        target = target.to(pred.dtype)
        cross_entropy = F.binary_cross_entropy_with_logits if self.from_logits else F.binary_cross_entropy
        ce = cross_entropy(pred, target, reduction="none")  # -log(p_t); from logits, stable
        p_t = torch.exp(-ce)
        loss = (1 - p_t) ** self.gamma * ce
        if self.alpha is not None:
            loss = torch.where(target > 0.5, self.alpha, 1 - self.alpha) * loss
        return reduce(loss, self.reduction)


def balanced_alpha(target_fraction: float) -> float:
    """The class-balanced focal alpha for a target that covers `target_fraction` of the label
    pixels: each class weighted by the other's share, so both classes weigh the same in sum."""
    if not 0.0 < target_fraction < 1.0:
        raise ValueError(
            f"a class-balanced alpha needs both classes in the training labels; the target covers {target_fraction:.1%}"
        )
    return 1.0 - float(target_fraction)
