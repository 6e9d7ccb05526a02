"""Colour transforms against OpenCV's float conversions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dflow.colour import build_colour
from dflow.registry import COLOURS


def random_rgb(seed: int = 0, height: int = 17, width: int = 23) -> np.ndarray:
    """(H, W, 3) float32 RGB in [0, 1], with greys, primaries and equal-max ties mixed in."""
    rng = np.random.default_rng(seed)
    image = rng.random((height, width, 3), dtype=np.float32)
    image[0, :6] = [[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    image[1, :4] = [[1, 1, 0], [0, 1, 1], [1, 0, 1], [0.3, 0.7, 0.7]]
    return image


def apply(name: str, image: np.ndarray) -> np.ndarray:
    """Run the registered transform on an (H, W, 3) image, batched as a (1, 1, 3, H, W) clip."""
    x = torch.from_numpy(image).permute(2, 0, 1)[None, None]
    return build_colour(name)(x)[0, 0].permute(1, 2, 0).numpy()


def test_registered_colour_spaces():
    assert {"rgb", "yuv", "hsv", "y"} <= set(COLOURS.names())
    assert [build_colour(n).channels for n in ("rgb", "yuv", "hsv", "y")] == [3, 3, 3, 1]


@pytest.mark.parametrize("seed", [0, 1])
def test_yuv_matches_opencv(seed):
    image = random_rgb(seed)
    np.testing.assert_allclose(apply("yuv", image), cv2.cvtColor(image, cv2.COLOR_RGB2YUV), atol=1e-5)


def test_luma_is_opencvs_y_channel():
    image = random_rgb(2)
    np.testing.assert_allclose(apply("y", image)[..., 0], cv2.cvtColor(image, cv2.COLOR_RGB2YUV)[..., 0], atol=1e-5)
    np.testing.assert_allclose(apply("y", image)[..., 0], cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), atol=1e-5)


@pytest.mark.parametrize("seed", [0, 3])
def test_hsv_matches_opencv(seed):
    image = random_rgb(seed)
    ours = apply("hsv", image)
    reference = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)  # H in degrees, S and V in [0, 1]
    np.testing.assert_allclose(ours[..., 1:], reference[..., 1:], atol=1e-5)
    hue_diff = np.abs(ours[..., 0] * 360 - reference[..., 0])
    hue_diff = np.minimum(hue_diff, 360 - hue_diff)  # hue is circular: 359.99 and 0 agree
    assert hue_diff.max() < 1e-3
    assert ours[..., 0].min() >= 0 and ours[..., 0].max() < 1


def test_rgb_is_identity_and_transforms_follow_dtype():
    image = random_rgb(4)
    np.testing.assert_array_equal(apply("rgb", image), image)
    x = torch.rand(2, 3, 5, 5, dtype=torch.float64)
    assert build_colour("yuv")(x).dtype == torch.float64
    assert build_colour("hsv")(x).shape == (2, 3, 5, 5)


def test_transforms_are_fixed():
    for name in ("rgb", "yuv", "hsv", "y"):
        assert not list(build_colour(name).parameters())
