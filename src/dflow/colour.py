"""Colour spaces: fixed (not learned) transforms from RGB in [0, 1], run inside the network.

Inside, so that an exported model has one RGB input whatever its flows' colour spaces. They follow
OpenCV's float conversions (`cv2.COLOR_RGB2YUV`, `cv2.COLOR_RGB2HSV`), but hue is scaled to [0, 1)
so that every channel has the same range.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dflow.registry import COLOURS

# BT.601 luma and the analogue U/V scales, as in OpenCV's RGB2YUV; U and V are offset by 0.5.
_RGB_TO_YUV = torch.tensor(
    [
        [0.299, 0.587, 0.114],
        [-0.492 * 0.299, -0.492 * 0.587, 0.492 * (1 - 0.114)],
        [0.877 * (1 - 0.299), -0.877 * 0.587, -0.877 * 0.114],
    ]
)
_YUV_OFFSET = torch.tensor([0.0, 0.5, 0.5])


class ColourSpace(nn.Module):
    """A fixed colour transform: (..., 3, H, W) RGB in [0, 1] -> (..., channels, H, W)."""

    channels: int = 3


@COLOURS.register("rgb")
class RGB(ColourSpace):
    """Identity: the network's input is already RGB."""

    def forward(self, rgb: Tensor) -> Tensor:
        return rgb


class _Linear(ColourSpace):
    """A linear colour transform plus offset, kept as buffers so it follows .to(device/dtype)."""

    def __init__(self, matrix: Tensor, offset: Tensor):
        super().__init__()
        self.channels = matrix.shape[0]
        self.register_buffer("matrix", matrix.clone(), persistent=False)
        self.register_buffer("offset", offset.clone(), persistent=False)

    def forward(self, rgb: Tensor) -> Tensor:
        out = torch.einsum("oc,...chw->...ohw", self.matrix.to(rgb.dtype), rgb)
        out = out + self.offset.to(rgb.dtype)[:, None, None]
        if rgb.dim() == 4 and rgb.is_contiguous(memory_format=torch.channels_last) and not rgb.is_contiguous():
            out = out.contiguous(memory_format=torch.channels_last)  # a channels-last frame stays so
        return out


@COLOURS.register("yuv")
class YUV(_Linear):
    """YUV as OpenCV's COLOR_RGB2YUV on floats: Y in [0, 1], U and V centred on 0.5."""

    def __init__(self):
        super().__init__(_RGB_TO_YUV, _YUV_OFFSET)


@COLOURS.register("y")
class Luma(_Linear):
    """The Y (luma) channel of YUV only: one channel."""

    def __init__(self):
        super().__init__(_RGB_TO_YUV[:1], _YUV_OFFSET[:1])


@COLOURS.register("hsv")
class HSV(ColourSpace):
    """HSV as OpenCV's COLOR_RGB2HSV on floats, with hue divided by 360 (so in [0, 1))."""

    def forward(self, rgb: Tensor) -> Tensor:
        r, g, b = rgb.unbind(dim=-3)
        value = rgb.max(dim=-3).values
        chroma = value - rgb.min(dim=-3).values
        safe_chroma = torch.where(chroma > 0, chroma, torch.ones_like(chroma))
        saturation = torch.where(value > 0, chroma / torch.where(value > 0, value, torch.ones_like(value)), 0.0)
        # OpenCV picks the sector by the first channel equal to the max, in R, G, B order.
        hue_r = (g - b) / safe_chroma
        hue_g = (b - r) / safe_chroma + 2
        hue_b = (r - g) / safe_chroma + 4
        hue = torch.where(r == value, hue_r, torch.where(g == value, hue_g, hue_b))
        hue = torch.where(chroma > 0, torch.remainder(hue / 6, 1.0), 0.0)
        return torch.stack([hue, saturation, value], dim=-3)


def build_colour(name: str) -> ColourSpace:
    """The registered colour transform `name` (rgb, yuv, hsv, y, or a plugin's)."""
    return COLOURS.build(name)
