"""Losses on the target-area mask, one per file, all with `from_logits` and `reduction`."""

from dflow.losses.bce import BCELoss
from dflow.losses.combined import CombinedLoss
from dflow.losses.dice import DiceLoss
from dflow.losses.focal import FocalLoss
from dflow.registry import LOSSES


def build_loss(name: str, **kwargs):
    """The registered loss `name` built with keyword arguments from the loss config."""
    return LOSSES.build(name, **kwargs)


__all__ = ["BCELoss", "CombinedLoss", "DiceLoss", "FocalLoss", "build_loss"]
