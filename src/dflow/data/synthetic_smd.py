"""A procedural stand-in for the Singapore Maritime Dataset's on-board videos, in its exact layout.

    <root>/VIS_Onboard/Videos/MVI_0788_VIS_OB.avi               MJPG, width x height, FPS frames/s
    <root>/VIS_Onboard/HorizonGT/MVI_0788_VIS_OB_HorizonGT.mat  odd videos: MVI_0789_VIS_OBHorizonGT.mat
    <root>/dflow_synthetic.json                                 parameters, version, per-video notes

Each video is a camera on a moving vessel looking out to sea:

* Camera. A pinhole (per video a horizontal field of view and a height above the water) whose
  roll and pitch follow a few slow sinusoids (the vessel rolling and pitching in a swell) and whose
  heading drifts, so the horizon tilts, rises and falls smoothly. With the small angles involved the
  horizon is a straight line: pixels are described by u, the distance along it, and v, the signed
  distance from it (v > 0 below, the sea). The .mat holds that line for every frame: the point
  where it crosses the middle column and its normal, which points into the sea, both in MATLAB's
  1-based pixel coordinates (a 0-based pixel centre j + 0.5 is MATLAB's j + 1).
* Sky. A gradient from a hazy horizon colour to the zenith, the sun's glow and disc, and clouds on
  a plane overhead drifting with the wind, in perspective (bands flatten towards the horizon).
* Sea. An animated, tileable wave height field (two layers of filtered noise travelling at their
  own speeds) laid on the water plane in perspective and pre-filtered along the view direction
  by the pixel's footprint, so far water turns into fine streaks instead of aliasing. Its colour
  goes from a deep tone near the vessel to the reflected sky near the horizon, plus sun glint
  (sparkles on the wave crests in a path below the sun) and haze.
* Coast. On some videos a distant coastline or city skyline sits on the horizon, washed out by haze.
* Boats. A few hulls with superstructure on the water, each at its own range, bearing and drift;
  those taller than the camera height rise above the horizon, as they do at sea.
* Weather. Per video 'bright', 'overcast' or 'dusk' light with jittered colours, cloud cover, haze
  and sea state; then vignetting, slight optical blur and sensor noise.

The ground truth is the rendered horizon itself: the boundary between sky (or coast) and sea is
drawn antialiased exactly along the line the .mat describes. Boats do not change it (as in SMD).
Everything is vectorised numpy/OpenCV and deterministic: video i depends only on (seed, i) and the
frame size, not on how many videos are generated.
"""

from __future__ import annotations

import io
import json
import math
import os
import pathlib
import shutil
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.io

from dflow.data.staging import METADATA_FILE, check_int, is_current, move_into_place, read_metadata

SYNTHETIC_SMD_VERSION = 1

VIS_FOLDER = "VIS_Onboard"
FPS = 15.0
FIRST_VIDEO_NUMBER = 788  # MVI_0788, as the on-board videos of SMD start
MAX_VIDEOS = 10000 - FIRST_VIDEO_NUMBER  # names keep four digits
WEATHERS = ("bright", "overcast", "dusk")
_RENDER_THREADS = 2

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
_MAT_HEADER_TEXT_BYTES = 116


# ---------------------------------------------------------------------------------------------
# Random textures


def _periodic_noise(
    rng: np.random.Generator, shape: tuple[int, int], slope: float, stretch: tuple[float, float], low_cut: float = 1.0
) -> np.ndarray:
    """Tileable fractal noise, (rows, cols) float32 with zero mean and unit std.

    Amplitude falls as frequency**-slope; `stretch` (rows, cols) > 1 lengthens features along that axis.
    """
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


# ---------------------------------------------------------------------------------------------
# Per-video scene


@dataclass
class _Boat:
    x_m: float  # lateral position (right of the initial heading) at t = 0
    z_m: float  # range ahead
    speed_m_s: float  # lateral drift
    length_m: float
    freeboard_m: float
    cabin: tuple[float, float, float]  # (start, end) as fractions of the length, height in metres
    mast_m: float
    hull_rgb: tuple[float, float, float]
    cabin_rgb: tuple[float, float, float]


@dataclass
class _Video:
    name: str
    gt_name: str
    weather: str
    hfov_deg: float
    camera_height_m: float
    horizon_row_fraction: float
    roll_deg: np.ndarray  # (frames,)
    pitch_deg: np.ndarray
    yaw_rad: np.ndarray
    zenith_rgb: np.ndarray
    horizon_rgb: np.ndarray
    haze_rgb: np.ndarray
    sea_deep_rgb: np.ndarray
    sea_far_rgb: np.ndarray
    cloud_rgb: np.ndarray
    cloud_shadow_rgb: np.ndarray
    sun_rgb: np.ndarray
    sun_azimuth_rad: float
    sun_elevation_rad: float
    sun_strength: float
    glint_strength: float
    cloud_cover: float
    haze_elevation_rad: float
    wave_contrast: float
    wind_m_s: tuple[float, float]
    wave_velocity_texels: tuple[tuple[float, float], tuple[float, float]]
    exposure: float
    noise_sigma: float
    blur_px_at_640: float
    vignette: float
    coast: np.ndarray | None  # (COAST_SAMPLES,) elevation of the land's top in radians, by azimuth
    coast_rgb: np.ndarray
    boats: list[_Boat] = field(default_factory=list)
    coast_haze: float = 0.5
    swell_levels: np.ndarray | None = None  # (_SEA_LEVELS, SEA_TEXELS, SEA_TEXELS) wave height, per level
    chop_levels: np.ndarray | None = None  # the same for the chop, which moves on its own
    cloud_atlas: np.ndarray | None = None  # cloud density in [0, 1], every level (see _mip_atlas)


COAST_SAMPLES = 4096


def _jitter(rng: np.random.Generator, rgb, amount: float) -> np.ndarray:
    """A colour varied by up to +-amount per channel, (3, 1, 1) float32 RGB (planar, see Rendering)."""
    colour = np.asarray(rgb, np.float32) * (1 + rng.uniform(-amount, amount, 3).astype(np.float32))
    return np.clip(colour, 0.0, 1.0).reshape(3, 1, 1)


def _motion(rng: np.random.Generator, frames: int, amplitude: float, periods_s: tuple[float, float]) -> np.ndarray:
    """A smooth (frames,) signal of about +-amplitude: two sinusoids with random periods and phases."""
    t = np.arange(frames) / FPS
    signal = np.zeros(frames)
    for share in (0.75, 0.25):
        period = rng.uniform(*periods_s)
        signal += share * amplitude * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
    return signal


def _coast_profile(rng: np.random.Generator, hfov_rad: float) -> np.ndarray:
    """Elevation (radians) of the coast's top by azimuth over the full circle; 0 where there is open sea."""
    hills = _periodic_noise(rng, (1, COAST_SAMPLES), 1.6, (1.0, 1.0), low_cut=2.0)[0]
    hills = (hills - hills.min()) / max(float(np.ptp(hills)), 1e-6)
    profile = (
        rng.uniform(0.004, 0.012) * (0.35 + hills)
        + 0.0015 * _periodic_noise(rng, (1, COAST_SAMPLES), 0.6, (1, 1), 40)[0]
    )
    azimuth = np.linspace(-np.pi, np.pi, COAST_SAMPLES, endpoint=False)
    # The land spans one stretch of the horizon, starting somewhere near the view.
    start = rng.uniform(-0.8, 0.2) * hfov_rad
    span = rng.uniform(0.6, 1.6) * hfov_rad
    ramp = 0.04 * hfov_rad
    inside = _smoothstep(start, start + ramp, azimuth) * (1 - _smoothstep(start + span - ramp, start + span, azimuth))
    profile = profile * inside
    if rng.random() < 0.5:  # a city: blocks of buildings on part of the coast
        x = start + rng.uniform(0.1, 0.5) * span
        end = x + rng.uniform(0.15, 0.4) * span
        while x < end:
            width = rng.uniform(0.004, 0.02) * hfov_rad
            tall = rng.uniform(0.004, 0.02) * (2.5 if rng.random() < 0.15 else 1.0)
            block = (azimuth >= x) & (azimuth < x + width)
            profile[block] = np.maximum(profile[block], tall)
            x += width * rng.uniform(0.8, 1.5)
    return np.maximum(profile, 0).astype(np.float32)


def _sample_boats(rng: np.random.Generator, hfov_rad: float, camera_height_m: float, frames: int) -> list[_Boat]:
    boats = []
    duration = frames / FPS
    for k in range(int(rng.integers(2, 6))):
        big = k == 0 or rng.random() < 0.4  # at least one ship that rises above the horizon
        z_m = float(rng.uniform(400, 2500) if big else rng.uniform(120, 900))
        length = float(rng.uniform(60, 180) if big else rng.uniform(6, 25))
        bearing = rng.uniform(-0.45, 0.45) * hfov_rad
        speed = float(rng.uniform(-1, 1) * (8 if big else 5))
        x_m = math.tan(bearing) * z_m - speed * duration / 2  # in view around mid-video
        if big:
            height = float(rng.uniform(1.3, 3.0) * camera_height_m)
            start = rng.uniform(0.0, 0.65)
            cabin = (start, start + rng.uniform(0.12, 0.3), height)
            freeboard = float(rng.uniform(0.06, 0.12) * length)
        else:
            start = rng.uniform(0.2, 0.5)
            cabin = (start, start + rng.uniform(0.2, 0.4), float(rng.uniform(0.1, 0.2) * length))
            freeboard = float(rng.uniform(0.06, 0.1) * length)
        hull = (rng.uniform(0.05, 0.2),) * 3 if rng.random() < 0.6 else tuple(rng.uniform(0.1, 0.5, 3) * [1, 0.5, 0.4])
        cabin_rgb = tuple(rng.uniform(0.75, 0.95, 3)) if rng.random() < 0.7 else tuple(rng.uniform(0.3, 0.7, 3))
        mast = float(cabin[2] * rng.uniform(1.2, 1.6)) if rng.random() < 0.6 else 0.0
        boats.append(
            _Boat(
                x_m, z_m, speed, length, freeboard, cabin, mast, tuple(map(float, hull)), tuple(map(float, cabin_rgb))
            )
        )
    return boats


def _sample_video(seed: int, index: int, frames: int) -> _Video:
    """Everything random about video `index`, independent of the frame size and of other videos."""
    rng = np.random.default_rng([seed, index, 0])
    weather = WEATHERS[int(rng.integers(len(WEATHERS)))] if index >= len(WEATHERS) else WEATHERS[index]
    hfov_deg = float(rng.uniform(45, 65))
    hfov_rad = math.radians(hfov_deg)
    camera_height_m = float(rng.uniform(6, 16))
    sea_state = float(rng.uniform(0.4, 1.0))
    if weather == "bright":
        zenith, horizon, haze = (0.16, 0.36, 0.72), (0.62, 0.76, 0.9), (0.8, 0.85, 0.9)
        sea_deep, sea_far = (0.03, 0.12, 0.22), (0.35, 0.5, 0.62)
        cloud, shadow = (0.97, 0.97, 0.97), (0.62, 0.66, 0.74)
        sun, sun_elev, sun_strength, glint = (1.0, 0.97, 0.88), rng.uniform(0.08, 0.35), 1.0, rng.uniform(0.5, 1.0)
        cover, haze_elev, exposure = rng.uniform(0.1, 0.45), rng.uniform(0.02, 0.05), rng.uniform(0.95, 1.1)
    elif weather == "overcast":
        grey = rng.uniform(0.55, 0.75)
        zenith, horizon, haze = (grey * 0.85, grey * 0.88, grey * 0.92), (grey, grey * 1.02, grey * 1.04), (grey,) * 3
        sea_deep, sea_far = (0.12, 0.16, 0.17), (grey * 0.7, grey * 0.75, grey * 0.76)
        cloud, shadow = (grey * 1.1,) * 3, (grey * 0.7,) * 3
        sun, sun_elev, sun_strength, glint = (1.0, 1.0, 1.0), rng.uniform(0.1, 0.4), 0.15, rng.uniform(0.0, 0.15)
        cover, haze_elev, exposure = rng.uniform(0.6, 0.9), rng.uniform(0.04, 0.09), rng.uniform(0.9, 1.05)
    else:  # dusk
        zenith, horizon, haze = (0.12, 0.16, 0.34), (0.95, 0.58, 0.34), (0.85, 0.56, 0.42)
        sea_deep, sea_far = (0.03, 0.04, 0.09), (0.5, 0.32, 0.26)
        cloud, shadow = (0.9, 0.55, 0.45), (0.3, 0.22, 0.3)
        sun, sun_elev, sun_strength, glint = (1.0, 0.75, 0.4), rng.uniform(0.01, 0.06), 1.0, rng.uniform(0.7, 1.0)
        cover, haze_elev, exposure = rng.uniform(0.2, 0.6), rng.uniform(0.02, 0.05), rng.uniform(0.85, 1.0)
    roll = rng.uniform(1.0, 4.5) * sea_state * _motion(rng, frames, 1.0, (6.0, 12.0)) + rng.uniform(-1.5, 1.5)
    pitch = rng.uniform(0.3, 1.2) * sea_state * _motion(rng, frames, 1.0, (4.0, 8.0))
    yaw = rng.uniform(-0.3, 0.3) + rng.uniform(-0.01, 0.01) * np.arange(frames) / FPS
    yaw = yaw + math.radians(rng.uniform(0.3, 1.5)) * _motion(rng, frames, 1.0, (8.0, 16.0))
    wave_speed = 0.6 + 1.6 * sea_state  # texels per frame
    angle = rng.uniform(0, 2 * np.pi)
    layer_velocity = (
        (wave_speed * math.cos(angle), wave_speed * math.sin(angle)),
        (0.6 * wave_speed * math.cos(angle + 0.8), 0.6 * wave_speed * math.sin(angle + 0.8)),
    )
    video = _Video(
        name=f"MVI_{FIRST_VIDEO_NUMBER + index:04d}_VIS_OB",
        gt_name=f"MVI_{FIRST_VIDEO_NUMBER + index:04d}_VIS_OB{'_' if index % 2 == 0 else ''}HorizonGT",
        weather=weather,
        hfov_deg=hfov_deg,
        camera_height_m=camera_height_m,
        horizon_row_fraction=float(rng.uniform(0.35, 0.6)),
        roll_deg=roll,
        pitch_deg=pitch,
        yaw_rad=yaw,
        zenith_rgb=_jitter(rng, zenith, 0.08),
        horizon_rgb=_jitter(rng, horizon, 0.06),
        haze_rgb=_jitter(rng, haze, 0.05),
        sea_deep_rgb=_jitter(rng, sea_deep, 0.2),
        sea_far_rgb=_jitter(rng, sea_far, 0.1),
        cloud_rgb=_jitter(rng, cloud, 0.03),
        cloud_shadow_rgb=_jitter(rng, shadow, 0.08),
        sun_rgb=np.asarray(sun, np.float32).reshape(3, 1, 1),
        sun_azimuth_rad=float(rng.uniform(-0.4, 0.4) * hfov_rad),
        sun_elevation_rad=float(sun_elev),
        sun_strength=float(sun_strength),
        glint_strength=float(glint),
        cloud_cover=float(cover),
        haze_elevation_rad=float(haze_elev),
        wave_contrast=float(0.25 + 0.35 * sea_state),
        wind_m_s=(float(rng.uniform(-15, 15)), float(rng.uniform(-5, 5))),
        wave_velocity_texels=layer_velocity,
        exposure=float(exposure),
        noise_sigma=float(rng.uniform(0.008, 0.02) * (1.6 if weather == "dusk" else 1.0)),
        blur_px_at_640=float(rng.uniform(0.4, 0.9)),
        vignette=float(rng.uniform(0.1, 0.3)),
        coast=_coast_profile(rng, hfov_rad) if rng.random() < 0.5 else None,
        coast_rgb=_jitter(rng, (0.22, 0.26, 0.24) if weather != "dusk" else (0.12, 0.1, 0.14), 0.2),
    )
    video.boats = _sample_boats(rng, hfov_rad, camera_height_m, frames)
    video.coast_haze = float(rng.uniform(0.35, 0.65))
    # Swell (long crests across the view) and chop; both tile, so the water can scroll forever.
    swell = _periodic_noise(rng, (SEA_TEXELS, SEA_TEXELS), 1.4, (1.0, 2.5), low_cut=3.0)
    chop = _periodic_noise(rng, (SEA_TEXELS, SEA_TEXELS), 0.9, (1.0, 1.5), low_cut=10.0)
    video.swell_levels = _levels(swell, _SEA_LEVELS)
    video.chop_levels = _levels(0.6 * chop, _SEA_LEVELS)
    density = _periodic_noise(rng, CLOUD_TEXELS, 1.6, (1.0, 1.8), low_cut=1.5)
    density += 0.25 * _periodic_noise(rng, CLOUD_TEXELS, 0.8, (1.0, 1.0), low_cut=20.0)
    # Cover c leaves the cloud-free fraction 1 - c of the sky, with soft edges.
    threshold = float(np.quantile(density, 1 - video.cloud_cover))
    clouds = _smoothstep(threshold - 0.4, threshold + 0.9, density)
    video.cloud_atlas = _mip_atlas(list(_levels(clouds, _CLOUD_LEVELS)))
    return video


def _levels(texture: np.ndarray, count: int) -> np.ndarray:
    """(count, rows, cols) float32: the tileable texture pre-filtered for footprints _LEVEL_BASE**k - 1
    texels along its rows (the view direction), and less across."""
    levels = [texture.astype(np.float32)]
    for k in range(1, count):
        footprint = _LEVEL_BASE**k - 1
        levels.append(_periodic_blur(texture, 0.4 * footprint**0.65, 0.45 * footprint))
    return np.stack(levels)


# ---------------------------------------------------------------------------------------------
# Rendering. Colours are planar, (3, rows, cols) float32 RGB, so that per-pixel weights (rows, cols)
# broadcast along contiguous memory; frames become (H, W, 3) uint8 only in the sensor.


@dataclass(frozen=True)
class _Horizon:
    """One frame's horizon in 0-based continuous pixel coordinates (pixel centres at k + 0.5)."""

    x0: float  # a point on it: the middle column
    y0: float
    cos: float  # direction (cos, sin) along it, rolled clockwise by the camera's roll
    sin: float

    @property
    def normal(self) -> tuple[float, float]:
        """Unit normal pointing into the sea (downwards in the image)."""
        return -self.sin, self.cos

    def to_image(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Horizon coordinates (u along, v below) -> image (x, y)."""
        return self.x0 + u * self.cos - v * self.sin, self.y0 + u * self.sin + v * self.cos


def _horizon(video: _Video, frame: int, width: int, height: int, focal_px: float) -> _Horizon:
    roll = math.radians(float(video.roll_deg[frame]))
    pitch = math.radians(float(video.pitch_deg[frame]))
    # Pitching the bow up (pitch > 0) lowers the horizon in the image; the clip keeps it inside the frame.
    y0 = float(np.clip(video.horizon_row_fraction * height + focal_px * math.tan(pitch), 0.15 * height, 0.85 * height))
    return _Horizon(width / 2, y0, math.cos(roll), math.sin(roll))


def _mip_atlas(levels: list[np.ndarray]) -> np.ndarray:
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
    # x mod n as x - floor(x / n) * n: numpy's float mod is an order of magnitude slower.
    map_x = tx - np.floor(tx * np.float32(1 / shape[1])) * np.float32(shape[1]) + np.float32(_ATLAS_PAD)
    base = ty - np.floor(ty * np.float32(1 / shape[0])) * np.float32(shape[0]) + np.float32(_ATLAS_PAD)
    lower = np.minimum(np.floor(level), count - 1)
    frac = (level - lower).astype(np.float32)
    near = cv2.remap(atlas, map_x, base + lower.astype(np.float32) * stride, cv2.INTER_LINEAR)
    upper = np.minimum(lower + 1, count - 1).astype(np.float32)
    far = cv2.remap(atlas, map_x, base + upper * stride, cv2.INTER_LINEAR)
    return near + (far - near) * frac


def _blend(a: np.ndarray, b: np.ndarray, t) -> np.ndarray:
    """a + (b - a) * t for planar colours (3, rows, cols) or (3, 1, 1) and weights (rows, cols)."""
    return a + (b - a) * t


def _render_sky(video: _Video, frame: int, u: np.ndarray, v: np.ndarray, focal_px: float) -> np.ndarray:
    """Sky and coast, (3, rows, cols) float32 RGB for horizon coordinates u, v (rows, cols)."""
    elevation = np.maximum(-v, 0.0) / focal_px  # radians (small-angle)
    azimuth = u / focal_px + np.float32(video.yaw_rad[frame])
    sky = _blend(video.horizon_rgb, video.zenith_rgb, 1.0 - np.exp(-elevation / 0.25))
    # Clouds on a plane overhead: depth grows as 1/elevation, so they flatten towards the horizon.
    depth_texels = (CLOUD_HEIGHT_M / CLOUD_TEXEL_M) / np.maximum(elevation, 0.015)
    t = frame / FPS
    ty = depth_texels + video.wind_m_s[1] * t / CLOUD_TEXEL_M
    tx = azimuth * depth_texels + video.wind_m_s[0] * t / CLOUD_TEXEL_M
    # One pixel spans depth_texels**2 / (cloud height in texels * focal) texels of depth: the level.
    footprint = depth_texels * depth_texels / ((CLOUD_HEIGHT_M / CLOUD_TEXEL_M) * focal_px)
    level = np.log1p(footprint) / np.float32(math.log(_LEVEL_BASE))
    density = _sample_atlas(video.cloud_atlas, CLOUD_TEXELS, tx, ty, level)
    density *= 1 - 0.7 * _smoothstep(0.04, 0.0, elevation)  # dissolve into the haze near the horizon
    np.clip(density, 0.0, 1.0, out=density)  # the pre-filtered levels ring slightly outside [0, 1]
    # Thick cloud is darker underneath; the sun's side is lit.
    shade = _blend(video.cloud_rgb, video.cloud_shadow_rgb, density * density * 0.85)
    sky = _blend(sky, shade, density)
    d_azimuth, d_elevation = azimuth - video.sun_azimuth_rad, elevation - video.sun_elevation_rad
    distance = np.sqrt(d_azimuth * d_azimuth + d_elevation * d_elevation)
    glow = video.sun_strength * (0.5 * np.exp(-distance / 0.04) + 0.3 * np.exp(-distance / 0.35))
    glow *= 1 - 0.75 * density
    disc = video.sun_strength * _smoothstep(0.0055, 0.0045, distance) * (1 - 0.9 * density)
    sky += video.sun_rgb * (glow + disc)
    sky = _blend(sky, video.haze_rgb, 0.85 * np.exp(-elevation / video.haze_elevation_rad))
    if video.coast is not None:
        # COAST_SAMPLES is a power of two: the bit mask wraps negative indices too.
        index = ((azimuth / np.float32(2 * np.pi) + 0.5) * COAST_SAMPLES).astype(np.int32) & (COAST_SAMPLES - 1)
        top = video.coast[index] * focal_px  # the land's height above the horizon, in pixels
        land = np.clip(top + v + 0.5, 0.0, 1.0)
        # Lit at the top, darker at the waterline, washed out by haze (it is far away).
        tone = 0.7 + 0.3 * np.clip(-v / np.maximum(top, 1.0), 0.0, 1.0)
        land_rgb = _blend(video.coast_rgb * tone, video.haze_rgb, np.float32(video.coast_haze))
        sky = _blend(sky, land_rgb, land)
    return sky


def _render_sea(video: _Video, frame: int, u: np.ndarray, v: np.ndarray, focal_px: float) -> np.ndarray:
    """The water, (3, rows, cols) float32 RGB for horizon coordinates u, v (rows, cols)."""
    depression = np.maximum(v, 0.25) / focal_px  # radians; clamped so the horizon row stays finite
    range_texels = (video.camera_height_m / SEA_TEXEL_M) / depression
    lateral_texels = (u / focal_px) * range_texels
    # How many texels one pixel spans along the view picks the pre-filtered level.
    footprint = range_texels * range_texels / ((video.camera_height_m / SEA_TEXEL_M) * focal_px)
    level = np.log1p(footprint) / np.float32(math.log(_LEVEL_BASE))
    (vx, vy), (cx, cy) = video.wave_velocity_texels
    # The chop travels relative to the swell: shift it in texture space (cheap), then one lookup.
    shift = np.float32([[1, 0, (cx - vx) * frame], [0, 1, (cy - vy) * frame]])
    atlas = _mip_atlas(
        [
            swell + cv2.warpAffine(chop, shift, chop.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            for swell, chop in zip(video.swell_levels, video.chop_levels, strict=True)
        ]
    )
    size = (SEA_TEXELS, SEA_TEXELS)
    waves = _sample_atlas(atlas, size, lateral_texels + vx * frame, range_texels + vy * frame, level)
    # Towards the horizon a pixel spans more water across than the levels filter (they are tuned
    # along the view): fade the texture there instead of letting it alias into a fan of streaks.
    waves *= np.clip(1.25 - level / np.float32(_SEA_LEVELS - 1), 0.0, 1.0)
    # Fresnel: grazing rays near the horizon reflect the sky, steep ones near the vessel see deep water.
    reflect = np.exp(-depression / 0.05)
    sea = _blend(video.sea_deep_rgb, video.sea_far_rgb, reflect)
    sea *= 1 + video.wave_contrast * (1 - 0.5 * reflect) * waves
    if video.glint_strength > 0:
        # Sun glint: sparkles on wave crests in a path below the sun, wider near the vessel.
        azimuth = u / focal_px + np.float32(video.yaw_rad[frame])
        across = (azimuth - video.sun_azimuth_rad) / (0.025 + 0.35 * depression)
        along = (depression - video.sun_elevation_rad) / (0.05 + 0.9 * video.sun_elevation_rad)
        path = np.exp(-0.5 * (across * across + along * along))
        sparkle = np.clip(waves - 0.5, 0.0, None) ** 2 + 0.4 * reflect  # crests, and a sheen far out
        sea += video.sun_rgb * (video.glint_strength * path * sparkle)
    return _blend(sea, video.haze_rgb, 0.7 * np.exp(-depression / (0.5 * video.haze_elevation_rad)))


def _boat_polygons(boat: _Boat, t: float) -> list[tuple[np.ndarray, str]]:
    """The boat's parts in metres (lateral x right, height up) at time t: (points (k, 2), part)."""
    x = boat.x_m + boat.speed_m_s * t
    half = boat.length_m / 2
    bow = 1 if boat.speed_m_s >= 0 else -1  # the bow leads
    hull = np.array(
        [
            [x - half, boat.freeboard_m],
            [x + half, boat.freeboard_m * 1.15],
            [x + half * 0.88, 0.0],
            [x - half * 0.95, 0.0],
        ]
    )
    if bow < 0:
        hull[:, 0] = 2 * x - hull[:, 0]
    start, end, tall = boat.cabin
    a, b = x - half + start * boat.length_m, x - half + end * boat.length_m
    if bow < 0:
        a, b = 2 * x - b, 2 * x - a
    cabin = np.array([[a, boat.freeboard_m], [b, boat.freeboard_m], [b - 0.1 * (b - a), tall], [a, tall]])
    parts = [(hull, "hull"), (cabin, "cabin")]
    if boat.mast_m > 0:
        m = (a + b) / 2
        w = max(0.15, 0.02 * boat.length_m)
        parts.append((np.array([[m - w, tall], [m + w, tall], [m + w, boat.mast_m], [m - w, boat.mast_m]]), "hull"))
    return parts


def _draw_boats(radiance: np.ndarray, video: _Video, frame: int, horizon: _Horizon, focal_px: float) -> None:
    """Paint the boats into radiance, (3, H, W) float32 RGB, far ones first (so near ones cover them)."""
    height, width = radiance.shape[1:]
    t = frame / FPS
    yaw = float(video.yaw_rad[frame])
    for boat in sorted(video.boats, key=lambda b: -b.z_m):
        scale = focal_px / boat.z_m  # pixels per metre at the boat's range
        if boat.length_m * scale < 1.5:
            continue
        waterline_v = video.camera_height_m * scale  # below the horizon by the camera height's angle
        haze = 0.85 * (1 - math.exp(-boat.z_m / 1800.0))
        for points, part in _boat_polygons(boat, t):
            u = (np.arctan2(points[:, 0], boat.z_m) - yaw) * focal_px
            v = waterline_v - points[:, 1] * scale
            x, y = horizon.to_image(u, v)
            left, top = max(int(math.floor(x.min())) - 1, 0), max(int(math.floor(y.min())) - 1, 0)
            right, bottom = min(int(math.ceil(x.max())) + 2, width), min(int(math.ceil(y.max())) + 2, height)
            if right <= left or bottom <= top:
                continue
            # Coverage drawn antialiased at 1/16 px into a small 8-bit patch; OpenCV puts pixel centres
            # at integers, our continuous coordinates at k + 0.5.
            patch = np.zeros((bottom - top, right - left), np.uint8)
            polygon = np.round((np.stack([x - left, y - top], axis=1) - 0.5) * 16).astype(np.int32)
            cv2.fillPoly(patch, [polygon], 255, lineType=cv2.LINE_AA, shift=4)
            rgb = np.asarray(boat.hull_rgb if part == "hull" else boat.cabin_rgb, np.float32).reshape(3, 1, 1)
            rgb = rgb + (video.haze_rgb - rgb) * haze
            region = radiance[:, top:bottom, left:right]
            region += (rgb - region) * (patch.astype(np.float32) / 255)


class _Sensor:
    """Exposure, vignetting, optical blur and noise for one video at one frame size."""

    _MARGIN_PX = 24

    def __init__(self, video: _Video, rng: np.random.Generator, width: int, height: int):
        xs = (np.arange(width, dtype=np.float32) + 0.5) / width * 2 - 1
        ys = (np.arange(height, dtype=np.float32) + 0.5) / height * 2 - 1
        radius_sq = xs[None, :] ** 2 + (ys[:, None] * height / width) ** 2
        self.gain = (video.exposure * (1 - video.vignette * radius_sq)).astype(np.float32)  # (H, W)
        self.blur = video.blur_px_at_640 * width / 640
        self.sigma = np.float32(video.noise_sigma)
        self.rng = rng
        self.bank = rng.standard_normal((height + self._MARGIN_PX, width + self._MARGIN_PX, 3), dtype=np.float32)
        self.shape = (height, width)

    def __call__(self, radiance: np.ndarray) -> np.ndarray:
        """(3, H, W) float32 RGB radiance -> (H, W, 3) uint8 RGB."""
        image = cv2.merge(list(radiance * self.gain))
        if self.blur > 0.3:
            image = cv2.GaussianBlur(image, (0, 0), self.blur)
        top, left = (int(o) for o in self.rng.integers(0, self._MARGIN_PX + 1, size=2))
        noise = self.bank[top : top + self.shape[0], left : left + self.shape[1]]
        # Shot noise grows with the signal, read noise does not.
        np.clip(image, 0.0, 1.0, out=image)
        image += noise * (self.sigma * (0.4 + np.sqrt(image)))
        return cv2.convertScaleAbs(image, alpha=255.0)  # rounds and saturates to [0, 255]


def _render_frames(video: _Video, width: int, height: int, seed: int, index: int):
    """Yields (frame (H, W, 3) uint8 RGB, horizon) for every frame of the video."""
    focal_px = (width / 2) / math.tan(math.radians(video.hfov_deg) / 2)
    sensor = _Sensor(video, np.random.default_rng([seed, index, 1]), width, height)
    xs = np.arange(width, dtype=np.float32)[None, :] + 0.5
    ys = np.arange(height, dtype=np.float32)[:, None] + 0.5
    radiance = np.empty((3, height, width), np.float32)
    for frame in range(len(video.roll_deg)):
        horizon = _horizon(video, frame, width, height, focal_px)
        dx, dy = xs - horizon.x0, ys - horizon.y0
        u = dx * horizon.cos + dy * horizon.sin  # (H, W) along the horizon
        v = dy * horizon.cos - dx * horizon.sin  # (H, W) below it
        # Rows [0, sky_rows) see only sky, rows [sea_from, H) only sea; between them the horizon
        # crosses and both are rendered and mixed by each pixel's coverage of the sea half-plane,
        # so the boundary lies exactly on the ground-truth line.
        edges = np.stack([v[:, 0], v[:, -1]])
        sky_rows = int(np.count_nonzero(edges.max(axis=0) <= -0.5))
        sea_from = height - int(np.count_nonzero(edges.min(axis=0) >= 0.5))
        sky = _render_sky(video, frame, u[:sea_from], v[:sea_from], focal_px)
        sea = _render_sea(video, frame, u[sky_rows:], v[sky_rows:], focal_px)
        radiance[:, :sky_rows] = sky[:, :sky_rows]
        radiance[:, sea_from:] = sea[:, sea_from - sky_rows :]
        coverage = np.clip(v[sky_rows:sea_from] + 0.5, 0.0, 1.0)
        radiance[:, sky_rows:sea_from] = _blend(sky[:, sky_rows:], sea[:, : sea_from - sky_rows], coverage)
        _draw_boats(radiance, video, frame, horizon, focal_px)
        yield sensor(radiance), horizon


def _struct_xml(horizons: list[_Horizon]) -> np.ndarray:
    """A (1, N) struct array as MATLAB saves one: fields X, Y, Nx, Ny of 1x1 doubles, 1-based pixels."""
    struct = np.zeros((1, len(horizons)), dtype=[(name, object) for name in ("X", "Y", "Nx", "Ny")])
    for i, h in enumerate(horizons):
        nx, ny = h.normal
        struct[0, i] = tuple(np.array([[value]], dtype=np.float64) for value in (h.x0 + 0.5, h.y0 + 0.5, nx, ny))
    return struct


def _write_mat(path: pathlib.Path, struct: np.ndarray) -> None:
    """savemat, but with a fixed header text: scipy's names the creation time, which would make the
    files differ from run to run. (A MAT 5 file starts with 116 bytes of free text.)"""
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"structXML": struct})
    data = bytearray(buffer.getvalue())
    data[:_MAT_HEADER_TEXT_BYTES] = f"MATLAB 5.0 MAT-file, written by {__name__}".encode().ljust(_MAT_HEADER_TEXT_BYTES)
    path.write_bytes(bytes(data))


class _Cancelled(Exception):
    """Raised in a render thread after another one failed."""


def _write_video(
    seed: int, index: int, frames: int, width: int, height: int, folder: pathlib.Path, stop: threading.Event
) -> dict:
    """Render video `index` into folder/Videos and its ground truth into folder/HorizonGT."""
    video = _sample_video(seed, index, frames)
    path = folder / "Videos" / f"{video.name}.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (width, height))
    if not writer.isOpened():
        raise OSError(
            f"OpenCV cannot write an MJPG AVI at {path} ({width}x{height}); this OpenCV build lacks a video writer"
        )
    horizons = []
    try:
        for image, horizon in _render_frames(video, width, height, seed, index):
            if stop.is_set():
                raise _Cancelled
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            horizons.append(horizon)
    finally:
        writer.release()
    capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else -1
    capture.release()
    if count != frames:
        raise OSError(f"OpenCV wrote {path} but reads back {count} frames instead of {frames}")
    _write_mat(folder / "HorizonGT" / f"{video.gt_name}.mat", _struct_xml(horizons))
    roll = np.asarray(video.roll_deg)
    return {
        "name": video.name,
        "horizon_gt": f"{video.gt_name}.mat",
        "weather": video.weather,
        "hfov_deg": round(video.hfov_deg, 2),
        "camera_height_m": round(video.camera_height_m, 2),
        "roll_deg": [round(float(roll.min()), 2), round(float(roll.max()), 2)],
        "coast": video.coast is not None,
        "boats": len(video.boats),
    }


def _render_all(params: dict, folder: pathlib.Path) -> list[dict]:
    """Render every video into folder in parallel threads; the first failure stops the others."""
    (folder / "Videos").mkdir(parents=True)
    (folder / "HorizonGT").mkdir()
    stop = threading.Event()
    workers = max(1, min(_RENDER_THREADS, os.cpu_count() or 1, params["num_videos"]))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [
            pool.submit(
                _write_video,
                params["seed"],
                index,
                params["frames_per_video"],
                params["width"],
                params["height"],
                folder,
                stop,
            )
            for index in range(params["num_videos"])
        ]
        try:
            return [future.result() for future in futures]
        except BaseException:
            stop.set()
            for future in futures:
                future.cancel()
            raise


# ---------------------------------------------------------------------------------------------
# Public API


def _parameters(num_videos, frames_per_video, width, height, seed) -> dict:
    return {
        "num_videos": check_int("num_videos", num_videos, 1, MAX_VIDEOS),
        "frames_per_video": check_int("frames_per_video", frames_per_video, 1),
        "width": check_int("width", width, 16, 8192),
        "height": check_int("height", height, 16, 8192),
        "seed": check_int("seed", seed, 0),
    }


def generate_synthetic_smd(
    root: str | os.PathLike,
    *,
    num_videos: int = 11,
    frames_per_video: int = 60,
    width: int = 640,
    height: int = 360,
    seed: int = 0,
) -> pathlib.Path:
    """Write the synthetic SMD under root and return root.

    A root already holding this version with the same parameters is returned as is. Otherwise
    everything is rendered into a temporary sibling folder that is then renamed to root, so root is
    never half-written and a failure leaves nothing behind; an outdated synthetic set at root is
    replaced, any other non-empty folder is refused with FileExistsError.

    Raises ValueError naming the argument when a count is not a positive integer (num_videos at most
    MAX_VIDEOS, so names keep four digits), width or height is below 16, or seed is negative; OSError
    when this OpenCV cannot write an MJPG AVI.
    """
    params = _parameters(num_videos, frames_per_video, width, height, seed)
    root = pathlib.Path(root)
    if is_current(root, SYNTHETIC_SMD_VERSION, params):
        return root
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and read_metadata(root) is None:
        raise FileExistsError(f"{root} is a non-empty folder without {METADATA_FILE}; refusing to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.tmp-", dir=root.parent))
    try:
        videos = _render_all(params, staging / VIS_FOLDER)
        metadata = {
            "generator": "dflow.data.synthetic_smd.generate_synthetic_smd",
            "version": SYNTHETIC_SMD_VERSION,
            "params": params,
            "fps": FPS,
            "horizon_gt": (
                "structXML (1 x N): X, Y = the horizon at the middle column, Nx, Ny = its unit normal "
                "(pointing into the sea), MATLAB 1-based pixels; the sea is on or below the line"
            ),
            "videos": videos,
        }
        (staging / METADATA_FILE).write_text(json.dumps(metadata, indent=2) + "\n")
        move_into_place(staging, root, lambda r: is_current(r, SYNTHETIC_SMD_VERSION, params))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return root


__all__ = ["SYNTHETIC_SMD_VERSION", "generate_synthetic_smd"]
