"""The camera's sensor: light level, white balance, light gradient, vignetting, auto-exposure,
optical and motion blur, noise and the Nao's YUV422 chroma subsampling."""

from __future__ import annotations

import math

import cv2
import numpy as np

from dflow.data.synthetic.spl.camera import _PinholeCamera
from dflow.data.synthetic.spl.scene import _Scene
from dflow.data.synthetic.spl.textures import _planes

# Auto-exposure: the gain that would bring the metered mean to the target, raised to STRENGTH < 1
# because the Nao's AE (and the recordings) leave dark venues dark, approached at RATE per frame.
_AE_TARGET = 0.4
_AE_STRENGTH = 0.5
_AE_RATE = 0.35
_AE_GAIN_LIMITS = (0.55, 2.0)


def _motion_blur(image: np.ndarray, motion_px: tuple[float, float]) -> np.ndarray:
    """Smear image (H, W, 3) along a straight path of motion_px = (du, dv) pixels (centred, anti-aliased)."""
    du, dv = motion_px
    length = math.hypot(du, dv)
    if length < 1.0:
        return image
    size = 2 * int(math.ceil(length / 2)) + 3
    centre = size // 2
    steps = np.linspace(-0.5, 0.5, int(math.ceil(2 * length)) + 1)
    xs, ys = centre + steps * du, centre + steps * dv
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    kernel = np.zeros((size, size), dtype=np.float32)
    for oy, ox, weight in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + oy, x0 + ox), weight)
    return cv2.filter2D(image, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)


class _Sensor:
    """The camera of one sequence: its auto-exposure, which adapts from frame to frame (so expose them in
    order), and a bank of unit Gaussian noise whose random crops are far cheaper than fresh draws."""

    _MARGIN_PX = 32

    def __init__(self, rng: np.random.Generator, height_px: int, width_px: int):
        self._rng = rng
        self._shape = (height_px, width_px)
        self._bank = rng.standard_normal((height_px + self._MARGIN_PX, width_px + self._MARGIN_PX, 3), dtype=np.float32)
        self._gain: float | None = None

    def _noise(self) -> tuple[np.ndarray, float]:
        """A fresh crop (H, W, 3) float32 of the bank, and a random sign to apply to it."""
        top, left = (int(offset) for offset in self._rng.integers(0, self._MARGIN_PX + 1, size=2))
        sign = 1.0 if self._rng.random() < 0.5 else -1.0
        return self._bank[top : top + self._shape[0], left : left + self._shape[1]], sign

    def _auto_exposure(self, image: np.ndarray) -> float:
        """Meter the image (H, W, 3) before gain and move the gain part of the way to the target."""
        # The sensor clips, so over-exposed sky or glare counts only so much.
        red, green, blue, _ = cv2.mean(np.minimum(image, 2.0))
        metered = max(0.299 * red + 0.587 * green + 0.114 * blue, 1e-4)
        desired = float(np.clip((_AE_TARGET / metered) ** _AE_STRENGTH, *_AE_GAIN_LIMITS))
        self._gain = desired if self._gain is None else self._gain * (desired / self._gain) ** _AE_RATE
        return self._gain

    def expose(self, scene: _Scene, frame: int, camera: _PinholeCamera, radiance: np.ndarray) -> np.ndarray:
        """Radiance (H, W, 3) -> RGB (H, W, 3) uint8: light level, white balance, gradient, vignette,
        auto-exposure, optical and motion blur, noise, YUV422 chroma."""
        exposure = scene.exposure
        grad_u, grad_v = (float(g) for g in exposure.gradient_uv[frame])
        radius_sq = (camera.image_u * camera.image_u + camera.image_v * camera.image_v) * 0.5
        falloff = (1 + grad_u * camera.image_u + grad_v * camera.image_v) * (1 - exposure.vignette_strength * radius_sq)
        falloff *= float(exposure.light_level[frame])
        image = cv2.multiply(radiance, cv2.merge([falloff * float(c) for c in exposure.white_balance_rgb[frame]]))
        gain = self._auto_exposure(image)
        image *= np.float32(gain)
        image = cv2.GaussianBlur(image, (0, 0), exposure.blur_sigma_px_at_320 * (camera.width_px / 320))
        # Motion blur: the view moves during the exposure, along the head's image motion.
        motion_u, motion_v = scene.image_motion[frame] * exposure.exposure_fraction
        image = _motion_blur(image, (float(motion_u) * camera.fx_px, float(motion_v) * camera.fy_px))
        # Shot noise grows with the signal, read noise does not; the gain that brightens a dark
        # scene amplifies both.
        amplification = max(gain / math.sqrt(exposure.base_level), 0.5)
        sigma = np.sqrt(
            (exposure.shot_noise * amplification) * np.maximum(image, 0.0) + (exposure.read_noise * amplification) ** 2
        )
        unit_noise, sign = self._noise()
        sigma *= unit_noise
        image = image + sigma if sign > 0 else image - sigma
        np.clip(image, 0.0, 1.0, out=image)
        # The Nao delivers YUV422: horizontal pixel pairs share their chroma.
        luma, red_diff, blue_diff = _planes(cv2.cvtColor(image, cv2.COLOR_RGB2YCrCb))
        pair_size = (max(camera.width_px // 2, 1), camera.height_px)
        full_size = (camera.width_px, camera.height_px)
        halved = [cv2.resize(diff, pair_size, interpolation=cv2.INTER_AREA) for diff in (red_diff, blue_diff)]
        shared = [cv2.resize(diff, full_size, interpolation=cv2.INTER_NEAREST) for diff in halved]
        image = cv2.cvtColor(cv2.merge([luma, *shared]), cv2.COLOR_YCrCb2RGB)
        np.clip(image, 0.0, 1.0, out=image)
        return cv2.convertScaleAbs(image, alpha=255.0)
