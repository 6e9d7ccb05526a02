"""One frame: the horizon line, the sky with clouds, sun and coast, the sea with waves and glint, the
boats, and the sensor. Colours are planar, (3, rows, cols) float32 RGB, so that per-pixel weights
(rows, cols) broadcast along contiguous memory; frames become (H, W, 3) uint8 only in the sensor."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dflow.data.synthetic.smd.scene import COAST_SAMPLES, FPS, _Boat, _Video
from dflow.data.synthetic.smd.textures import (
    _LEVEL_BASE,
    _SEA_LEVELS,
    CLOUD_HEIGHT_M,
    CLOUD_TEXEL_M,
    CLOUD_TEXELS,
    SEA_TEXEL_M,
    SEA_TEXELS,
    _mip_atlas,
    _sample_atlas,
    _smoothstep,
)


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
    half, freeboard = boat.length_m / 2, boat.freeboard_m
    astern = boat.speed_m_s < 0  # the bow leads: a boat moving left is drawn mirrored
    hull = np.array(
        [[x - half, freeboard], [x + half, freeboard * 1.15], [x + half * 0.88, 0.0], [x - half * 0.95, 0.0]]
    )
    start, end, tall = boat.cabin
    a, b = x - half + start * boat.length_m, x - half + end * boat.length_m
    if astern:
        hull[:, 0] = 2 * x - hull[:, 0]
        a, b = 2 * x - b, 2 * x - a
    cabin = np.array([[a, freeboard], [b, freeboard], [b - 0.1 * (b - a), tall], [a, tall]])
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

    def __call__(self, radiance: np.ndarray) -> np.ndarray:
        """(3, H, W) float32 RGB radiance -> (H, W, 3) uint8 RGB."""
        image = cv2.merge(list(radiance * self.gain))
        if self.blur > 0.3:
            image = cv2.GaussianBlur(image, (0, 0), self.blur)
        top, left = (int(o) for o in self.rng.integers(0, self._MARGIN_PX + 1, size=2))
        noise = self.bank[top : top + self.gain.shape[0], left : left + self.gain.shape[1]]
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
