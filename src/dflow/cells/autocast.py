"""Keeping single layers out of CPU bf16 autocast where torch 2.13's CPU kernels fail them."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn


def fp32_on_cpu(module: nn.Module | Callable[[Tensor], Tensor], x: Tensor) -> Tensor:
    """module(x) (a layer, or a function of one tensor), run in fp32 when CPU autocast is on; as it
    is otherwise (CUDA, or no autocast).

    Used for the layers whose bf16 CPU kernels are broken or pathologically slow:
    - Conv3d (the conv3d cell, the ConvMGU block's shortcut): its bf16 CPU kernels make a training
      step orders of magnitude slower than in fp32;
    - FCN's 4096 -> 1 scoring conv: its bf16 backward (oneDNN) corrupts the heap when fewer than
      16 output channels read 4096 input channels.
    """
    if x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
        with torch.autocast("cpu", enabled=False):
            return module(x.float())
    return module(x)
