"""Clip-consistent augmentation: one draw of random parameters per clip, applied to every frame,
since a spatio-temporal model learns from how frames change and per-frame jitter is flicker.

The lighting change is global (gain, contrast, gamma, white balance) and, with `illumination`,
local: a smooth random gain field, the lamp pools and shadows of an unevenly lit hall, in which a
colour model must still see the turf as field.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

# luma weights (ITU-R BT.601, OpenCV's RGB2GRAY) and RGB <-> YIQ, in which a hue turn keeps the luma
LUMA = (0.299, 0.587, 0.114)
_RGB_TO_YIQ = torch.tensor([LUMA, (0.596, -0.274, -0.322), (0.211, -0.523, 0.312)], dtype=torch.float64)
_YIQ_TO_RGB = torch.linalg.inv(_RGB_TO_YIQ)

# The local gain field is drawn on this many control points per side and interpolated bicubically:
# bright and dark regions about a quarter to a third of the frame across.
ILLUMINATION_GRID = 4


def _range(name: str, value: Sequence[float], low: float, high: float) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not low <= lo <= hi <= high:
        raise ValueError(f"augment.{name} must be [min, max] with {low} <= min <= max <= {high}; got {list(value)}")
    return lo, hi


def _amount(name: str, value: float, high: float) -> float:
    if not 0.0 <= float(value) <= high:
        raise ValueError(f"augment.{name} must be in [0, {high}]; got {value}")
    return float(value)


class ClipAugment:
    """Random flip, crop-and-resize, local illumination, brightness, contrast, gamma, colour
    temperature, saturation and hue, drawn once per clip: __call__(clip (T, 3, H, W) in [0, 1],
    mask (1, H, W) or (T, 1, H, W)) -> the same shapes.

    saturation scales the chroma from its grey by [1 - s, 1 + s] and hue turns it about the luma
    axis by up to this fraction of a turn (0.1: 36 degrees), both keeping the luma. illumination is
    the standard deviation of the local log-gain f, bicubic over ILLUMINATION_GRID^2 normal draws:
    light times exp(f) (0.3: 0.55-1.8 at two standard deviations). At 0 each of the three draws nothing.
    """

    def __init__(
        self,
        hflip: float = 0.5,
        scale: Sequence[float] = (0.8, 1.0),
        brightness: float = 0.3,
        contrast: float = 0.3,
        gamma: Sequence[float] = (0.7, 1.4),
        colour_temperature: float = 0.1,
        illumination: float = 0.0,
        saturation: float = 0.0,
        hue: float = 0.0,
    ):
        self.hflip = _amount("hflip", hflip, 1.0)
        self.scale = _range("scale", scale, 0.05, 1.0)
        self.brightness = _amount("brightness", brightness, 1.0)
        self.contrast = _amount("contrast", contrast, 1.0)
        self.gamma = _range("gamma", gamma, 0.05, 20.0)
        self.colour_temperature = _amount("colour_temperature", colour_temperature, 1.0)
        self.illumination = _amount("illumination", illumination, 2.0)
        self.saturation = _amount("saturation", saturation, 1.0)
        self.hue = _amount("hue", hue, 0.5)

    def __call__(self, clip: Tensor, mask: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """`generator`: where the clip's random draws come from (the global one when None)."""

        def uniform(lo: float, hi: float) -> float:
            return lo + (hi - lo) * float(torch.rand((), generator=generator))

        height, width = clip.shape[-2:]
        if float(torch.rand((), generator=generator)) < self.hflip:
            clip, mask = clip.flip(-1), mask.flip(-1)
        side = uniform(*self.scale)
        if side < 1.0:
            crop_h, crop_w = max(1, round(side * height)), max(1, round(side * width))
            top = int(torch.randint(0, height - crop_h + 1, (), generator=generator))
            left = int(torch.randint(0, width - crop_w + 1, (), generator=generator))
            clip = clip[..., top : top + crop_h, left : left + crop_w]
            mask = mask[..., top : top + crop_h, left : left + crop_w]
            clip = F.interpolate(clip, size=(height, width), mode="bilinear", align_corners=False)
            masks = F.interpolate(mask if mask.dim() == 4 else mask[None], size=(height, width), mode="nearest-exact")
            mask = masks if mask.dim() == 4 else masks[0]
        gain = uniform(1 - self.brightness, 1 + self.brightness)
        contrast = uniform(1 - self.contrast, 1 + self.contrast)
        gamma = uniform(*self.gamma)
        # warmer (more red, less blue) or cooler light, a white-balance error
        shift = uniform(-self.colour_temperature, self.colour_temperature)
        tint = torch.tensor([1 + shift, 1.0, 1 - shift], dtype=clip.dtype).view(3, 1, 1)
        if self.illumination > 0:
            clip = clip * self.local_gain(height, width, generator).to(clip.dtype)
        if self.saturation > 0 or self.hue > 0:
            saturation = uniform(1 - self.saturation, 1 + self.saturation) if self.saturation > 0 else 1.0
            turn = uniform(-self.hue, self.hue) if self.hue > 0 else 0.0
            clip = colour_turn(clip, saturation, turn)
        mean = clip.mean(dim=(-3, -2, -1), keepdim=True)
        clip = (clip - mean) * contrast + mean
        clip = (clip * gain * tint).clamp(0, 1) ** gamma
        return clip.clamp_(0, 1), mask

    def local_gain(self, height: int, width: int, generator: torch.Generator | None = None) -> Tensor:
        """One draw of the local illumination's gain field, (1, H, W), the same for every frame and channel."""
        points = torch.randn(1, 1, ILLUMINATION_GRID, ILLUMINATION_GRID, generator=generator) * self.illumination
        field = F.interpolate(points, size=(height, width), mode="bicubic", align_corners=True)
        return field[0].exp()


def colour_turn(clip: Tensor, saturation: float, turn: float) -> Tensor:
    """Each pixel's chroma (its YIQ I and Q) scaled by `saturation` and turned by `turn` of a full
    turn, its luma kept; clip: (..., 3, H, W) RGB."""
    angle = 2 * math.pi * turn
    cos, sin = saturation * math.cos(angle), saturation * math.sin(angle)
    rotate = torch.tensor([[1, 0, 0], [0, cos, -sin], [0, sin, cos]], dtype=torch.float64)
    matrix = (_YIQ_TO_RGB @ rotate @ _RGB_TO_YIQ).to(clip.dtype)
    return torch.einsum("ij,...jhw->...ihw", matrix, clip)


def build_augment(augment: bool | dict | None) -> ClipAugment | None:
    """`data.augment`: false/None (off), true (the defaults), or a dict of ClipAugment's arguments
    with an optional `enabled` key."""
    if not augment:
        return None
    if augment is True:
        return ClipAugment()
    params = dict(augment)
    if not params.pop("enabled", True):
        return None
    try:
        return ClipAugment(**params)
    except TypeError as err:
        allowed = ", ".join(["enabled", *inspect.signature(ClipAugment).parameters])
        raise ValueError(f"data.augment: {err}; allowed keys: {allowed}") from None
