"""Handcrafted field detectors the paper compares with: eval-only models, no parameters, no training.

    adaptive_mean       a pixel is field when its luma is dark against the mean of a square
                        window around it (rUNSWift's thresholding: window 51, ~20% below the mean)
    adaptive_gaussian   the same against a Gaussian-weighted window mean
    distance_transform  the distance-transform threshold step of watershed background extraction:
                        Otsu threshold, opening, distance transform, keep pixels farther than
                        `fraction` of the largest distance from the background

Each runs OpenCV on the CPU on the last frame of a clip (luma is OpenCV's RGB -> YUV Y, like
rUNSWift's native YUV camera) and returns logits of +/-`LOGIT` for its binary mask, so the same
evaluation applies. OpenCV's adaptive threshold subtracts a constant `offset` from the window
mean; rUNSWift's is `relative_offset` (20%) below it, and `relative_offset: 0` calls
`cv2.adaptiveThreshold` as it is.
"""

from __future__ import annotations

from typing import Annotated

import cv2
import numpy as np
import torch
from torch import Tensor

from dflow.config.schema import Note, Odd, Range, check_arguments
from dflow.models.base import SegmentationModel
from dflow.registry import MODELS

LOGIT = 10.0


def luma(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) uint8 Y, OpenCV's conversion."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)[..., 0]


def to_uint8_frames(x: Tensor) -> np.ndarray:
    """x: (B, T, 3, H, W) or (B, 3, H, W) RGB in [0, 1] -> the last frames: (B, H, W, 3) uint8."""
    frame = x[:, -1] if x.dim() == 5 else x
    array = frame.detach().float().clamp(0, 1).mul(255).round().to(torch.uint8).permute(0, 2, 3, 1)
    return array.cpu().numpy()


class Handcrafted(SegmentationModel):
    """forward(x: (B, T, 3, H, W) RGB in [0, 1]) -> logits of the last frame: (B, 1, H, W)."""

    trainable = False

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) bool target mask."""
        raise NotImplementedError

    def forward(self, x: Tensor) -> Tensor:
        masks = np.stack([self.mask(frame) for frame in to_uint8_frames(x)])
        logits = torch.from_numpy(masks.astype(np.float32) * (2 * LOGIT) - LOGIT).unsqueeze(1)
        return logits.to(device=x.device, dtype=x.dtype if x.is_floating_point() else torch.float32)


class AdaptiveThreshold(Handcrafted):
    method: int

    def __init__(
        self,
        block_size: Annotated[int, Odd(), Range(3), Note("the window's side")] = 51,
        offset: float = 0.0,
        relative_offset: Annotated[float, Range(0, below=1), Note("a share of the window mean")] = 0.2,
    ):
        super().__init__()
        check_arguments(AdaptiveThreshold.__init__, "model.", block_size=block_size, relative_offset=relative_offset)
        self.block_size, self.offset, self.relative_offset = int(block_size), float(offset), float(relative_offset)

    def window_mean(self, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        y = luma(rgb)
        if self.relative_offset == 0:
            dark = cv2.adaptiveThreshold(y, 255, self.method, cv2.THRESH_BINARY_INV, self.block_size, self.offset)
            return dark > 0
        threshold = self.window_mean(y) * (1 - self.relative_offset) - self.offset
        return y.astype(np.float32) <= threshold


@MODELS.register("adaptive_mean")
class AdaptiveMean(AdaptiveThreshold):
    method = cv2.ADAPTIVE_THRESH_MEAN_C

    def window_mean(self, y: np.ndarray) -> np.ndarray:
        size = (self.block_size, self.block_size)
        return cv2.boxFilter(y.astype(np.float32), -1, size, normalize=True, borderType=cv2.BORDER_REPLICATE)


@MODELS.register("adaptive_gaussian")
class AdaptiveGaussian(AdaptiveThreshold):
    method = cv2.ADAPTIVE_THRESH_GAUSSIAN_C

    def window_mean(self, y: np.ndarray) -> np.ndarray:
        size = (self.block_size, self.block_size)
        return cv2.GaussianBlur(y.astype(np.float32), size, 0, borderType=cv2.BORDER_REPLICATE)


@MODELS.register("distance_transform")
class DistanceTransform(Handcrafted):
    def __init__(
        self,
        fraction: Annotated[float, Range(0, below=1), Note("of the largest distance")] = 0.7,
        opening_iterations: Annotated[int, Range(0)] = 2,
        invert: bool = True,
    ):
        super().__init__()
        check_arguments(DistanceTransform.__init__, "model.", fraction=fraction, opening_iterations=opening_iterations)
        self.fraction, self.opening_iterations, self.invert = float(fraction), int(opening_iterations), bool(invert)

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        mode = (cv2.THRESH_BINARY_INV if self.invert else cv2.THRESH_BINARY) | cv2.THRESH_OTSU
        _, binary = cv2.threshold(luma(rgb), 0, 255, mode)
        opened = cv2.morphologyEx(binary, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8), iterations=self.opening_iterations)
        distance = cv2.distanceTransform(opened, cv2.DIST_L2, 5)
        return distance > self.fraction * distance.max()  # all False where nothing is left after the opening
