"""Tileable random textures for the sea and the clouds: fractal noise, a blur that keeps them tileable,
levels pre-filtered for a pixel's footprint ("mip" levels) stacked in an atlas, and lookups in it."""

from __future__ import annotations

import cv2
import numpy as np

# Wave texture: SEA_TEXELS x SEA_TEXELS texels of SEA_TEXEL_M metres each, tiled over the water.
SEA_TEXELS = 256
SEA_TEXEL_M = 0.35
CLOUD_TEXELS = (256, 512)  # (along the view, across)
CLOUD_TEXEL_M = 40.0
CLOUD_HEIGHT_M = 1500.0
# Textures are pre-filtered ("mip" levels) for a pixel's footprint along the view: level k is for a
# footprint of _LEVEL_BASE**k - 1 texels, so far water and cloud blur instead of aliasing.
_LEVEL_BASE = 3.0
_SEA_LEVELS = 7  # the last is blurred past the tile size: flat, for the water just below the horizon
_CLOUD_LEVELS = 4
_ATLAS_PAD = 2


def _periodic_noise(
    rng: np.random.Generator, shape: tuple[int, int], slope: float, stretch: tuple[float, float], low_cut: float
) -> np.ndarray:
    """Tileable fractal noise, (rows, cols) float32 with zero mean and unit std, whose amplitude falls as
    frequency**-slope; `stretch` (rows, cols) > 1 lengthens features along that axis."""
    fy = np.fft.fftfreq(shape[0])[:, None] * shape[0] * stretch[0]
    fx = np.fft.fftfreq(shape[1])[None, :] * shape[1] * stretch[1]
    radius = np.sqrt(fx * fx + fy * fy)
    gain = np.where(radius >= low_cut, np.maximum(radius, 1e-9) ** -slope, 0.0)
    noise = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal(shape)) * gain))
    noise -= noise.mean()
    return (noise / max(noise.std(), 1e-9)).astype(np.float32)


def _periodic_blur(texture: np.ndarray, sigma_x: float, sigma_y: float) -> np.ndarray:
    """Gaussian blur of a tileable (rows, cols) texture that keeps it tileable (in the Fourier domain)."""
    fy = np.fft.fftfreq(texture.shape[0])[:, None]
    fx = np.fft.fftfreq(texture.shape[1])[None, :]
    gain = np.exp(-2 * np.pi**2 * ((sigma_x * fx) ** 2 + (sigma_y * fy) ** 2))
    return np.real(np.fft.ifft2(np.fft.fft2(texture) * gain)).astype(np.float32)


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _levels(texture: np.ndarray, count: int) -> np.ndarray:
    """(count, rows, cols) float32: the tileable texture pre-filtered for footprints _LEVEL_BASE**k - 1
    texels along its rows (the view direction), and less across."""
    footprints = [_LEVEL_BASE**k - 1 for k in range(1, count)]
    blurred = [_periodic_blur(texture, 0.4 * footprint**0.65, 0.45 * footprint) for footprint in footprints]
    return np.stack([texture.astype(np.float32), *blurred])


def _mip_atlas(levels: np.ndarray | list[np.ndarray]) -> np.ndarray:
    """Pre-filtered copies of a tileable texture stacked vertically, each with a wrapped border of
    _ATLAS_PAD texels, so that one bilinear remap can read any level with wrap-around."""
    return np.concatenate([np.pad(level, _ATLAS_PAD, mode="wrap") for level in levels], axis=0)


def _sample_atlas(
    atlas: np.ndarray, shape: tuple[int, int], tx: np.ndarray, ty: np.ndarray, level: np.ndarray
) -> np.ndarray:
    """Trilinear lookup in an atlas of (rows, cols) = shape textures: column tx, row ty (any real
    numbers: the texture tiles) at a fractional level; all (rows, cols) float32 like the result."""
    stride = np.float32(shape[0] + 2 * _ATLAS_PAD)
    count = atlas.shape[0] // int(stride)
    # x mod n as x - floor(x / n) * n: numpy's float mod is much slower.
    map_x = tx - np.floor(tx * np.float32(1 / shape[1])) * np.float32(shape[1]) + np.float32(_ATLAS_PAD)
    base = ty - np.floor(ty * np.float32(1 / shape[0])) * np.float32(shape[0]) + np.float32(_ATLAS_PAD)
    lower = np.minimum(np.floor(level), count - 1)
    near = cv2.remap(atlas, map_x, base + lower * stride, cv2.INTER_LINEAR)
    far = cv2.remap(atlas, map_x, base + np.minimum(lower + 1, count - 1) * stride, cv2.INTER_LINEAR)
    return near + (far - near) * (level - lower)
