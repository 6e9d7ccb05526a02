"""A procedural RoboCup SPL benchmark: a Nao's head-camera view of a soccer field, with weak labels.

The real task (segmenting the field carpet in a walking robot's camera stream) has no freely
redistributable data set, so this module renders a stand-in that exercises the same difficulties:

* Geometry. A pinhole camera with the Nao V6 top camera's field of view (56.3 x 43.7 deg) sits
  about 0.5 m above the ground. Per sequence the robot starts somewhere on the carpet; per frame it
  walks slowly (drift, bob and sway) while the head pans and tilts, or tracks the ball, so
  consecutive frames differ a little and a sequence sweeps from mostly-field to mostly-background
  views. Every pixel's ray is cast into a closed room: floor, four walls and a ceiling.
* Field. The SPL carpet (9 m x 6 m field plus a 0.7 m border strip) carries 5 cm white lines drawn
  in ground coordinates, so they are perspective-correct, and box-filtered by each pixel's ground
  footprint, so far lines fade instead of aliasing. The carpet has grain, low-frequency mottling,
  a per-sequence green and the pools of light of the hall's floodlights.
* Objects. Nao-sized robots in team jerseys, people, benches and tables are vertical boxes, the
  ball a patterned sphere, the goals posts, bars and translucent nets; all are ray-cast and
  z-buffered, so they occlude the field and each other. Robots and people cast soft shadows.
* Distractors. The surroundings are a different floor (sometimes green-ish, with sports-hall
  lines), walls with doors, windows, posters, banners and audience, some of them green, so colour
  alone does not separate field from background.
* Sensor. Per sequence a base brightness and colour cast (from dim 'night' halls to over-exposed
  daylight); per frame a smoothly drifting gain with occasional flicker steps, a light gradient
  that turns with the head, vignetting, optical and motion blur, shot and read noise and the
  Nao's YUV422 chroma subsampling.

The label is deliberately weak, as in the paper: 255 wherever a pixel's ray meets the carpet
rectangle on the ground plane, i.e. the carpet polygon as the camera sees it, including the lines
and the robots, ball and goal parts standing in front of carpet, and 0 elsewhere.

Everything is vectorised numpy/OpenCV and deterministic given the seed: sequence `i` depends only
on `(seed, i)`, not on how many sequences are generated or at which resolution.
"""

from __future__ import annotations

import colorsys
import json
import math
import os
import pathlib
import shutil
import tempfile
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from numbers import Integral

import cv2
import numpy as np

SYNTHETIC_VERSION = 1

METADATA_FILE = "dflow_synthetic.json"
TARGET_VALUE = 255
BACKGROUND_VALUE = 0

# Nao V6 top camera.
HFOV_DEG = 56.3
VFOV_DEG = 43.7
CAMERA_HEIGHT_M = 0.5

# SPL field (rules 2020+); lengths along x, widths along y, measured to the line centres.
FIELD_LENGTH_M = 9.0
FIELD_WIDTH_M = 6.0
BORDER_STRIP_M = 0.7
CARPET_HALF_LENGTH_M = FIELD_LENGTH_M / 2 + BORDER_STRIP_M
CARPET_HALF_WIDTH_M = FIELD_WIDTH_M / 2 + BORDER_STRIP_M
LINE_WIDTH_M = 0.05
CENTRE_CIRCLE_RADIUS_M = 0.75
PENALTY_AREA_LENGTH_M = 1.65
PENALTY_AREA_WIDTH_M = 4.0
GOAL_AREA_LENGTH_M = 0.6
GOAL_AREA_WIDTH_M = 2.2
PENALTY_MARK_DISTANCE_M = 1.3
MARK_SIZE_M = 0.1
GOAL_INNER_WIDTH_M = 1.5
GOAL_HEIGHT_M = 0.8
GOAL_DEPTH_M = 0.5
GOAL_POST_DIAMETER_M = 0.1

ROBOT_WIDTH_M = 0.3
ROBOT_DEPTH_M = 0.2
ROBOT_HEIGHT_M = 0.58
BALL_RADIUS_M = 0.05

LINE_TEXEL_M = 0.02
CARPET_TEXEL_M = 0.02
FLOOR_TEXEL_M = 0.04
WALL_TEXEL_M = 0.03
_LINE_FIELD_CAP_M = 1.0
_CARPET_TEXTURE_ORIGIN_M = (-CARPET_HALF_LENGTH_M - CARPET_TEXEL_M, -CARPET_HALF_WIDTH_M - CARPET_TEXEL_M)

# Sequences are re-drawn until their views mix field and background; judged on a coarse raster
# so that the accepted scene does not depend on the requested resolution.
_PLAN_WIDTH_PX = 64
_PLAN_HEIGHT_PX = 48
_MAX_PLAN_ATTEMPTS = 200
_RENDER_THREADS = 2


# ---------------------------------------------------------------------------------------------
# Camera


@dataclass(frozen=True)
class _PinholeCamera:
    """Intrinsics and the per-pixel unit rays in the camera frame (x right, y down, z forward).

    ray_x, ray_y, ray_z, ray_norm, image_u, image_v are (height_px, width_px) float32; ray_norm is
    the length of the unnormalised ray (x/f_x, y/f_y, 1); image_u/v are pixel centres in [-1, 1].
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    ray_x: np.ndarray
    ray_y: np.ndarray
    ray_z: np.ndarray
    ray_norm: np.ndarray
    image_u: np.ndarray
    image_v: np.ndarray


@lru_cache(maxsize=8)
def _pinhole_camera(width_px: int, height_px: int) -> _PinholeCamera:
    fx_px = (width_px / 2) / math.tan(math.radians(HFOV_DEG) / 2)
    fy_px = (height_px / 2) / math.tan(math.radians(VFOV_DEG) / 2)
    u = ((np.arange(width_px, dtype=np.float32) + 0.5) - width_px / 2) / fx_px
    v = ((np.arange(height_px, dtype=np.float32) + 0.5) - height_px / 2) / fy_px
    xn, yn = np.meshgrid(u, v)
    norm = np.sqrt(1.0 + xn * xn + yn * yn).astype(np.float32)
    image_u, image_v = np.meshgrid(
        np.linspace(-1, 1, width_px, dtype=np.float32), np.linspace(-1, 1, height_px, dtype=np.float32)
    )
    return _PinholeCamera(width_px, height_px, fx_px, fy_px, xn / norm, yn / norm, 1.0 / norm, norm, image_u, image_v)


def _camera_rotation(yaw_rad: float, pitch_down_rad: float, roll_rad: float) -> np.ndarray:
    """(3, 3) camera-to-world rotation; its columns are the camera's right, down and forward axes."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    forward = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    return np.stack([cr * right + sr * down, -sr * right + cr * down, forward], axis=1)


def _world_rays(camera: _PinholeCamera, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions in the world frame: three (height_px, width_px) float32 arrays."""
    r = rotation.astype(np.float32)
    return tuple(r[i, 0] * camera.ray_x + r[i, 1] * camera.ray_y + r[i, 2] * camera.ray_z for i in range(3))


def _ground_hit_m(position_m: np.ndarray, ray_z: np.ndarray) -> np.ndarray:
    """Distance along each unit ray to the plane z=0, inf for rays that do not descend; (H, W)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ray_z < -1e-6, -position_m[2] / ray_z, np.inf).astype(np.float32)


def _carpet_mask(position_m: np.ndarray, rays: tuple[np.ndarray, ...]) -> np.ndarray:
    """The weak label: rays whose ground hit lies on the carpet rectangle; (H, W) bool."""
    t_m = _ground_hit_m(position_m, rays[2])
    finite = np.isfinite(t_m)
    t_m = np.where(finite, t_m, 0.0)
    ground_x = position_m[0] + t_m * rays[0]
    ground_y = position_m[1] + t_m * rays[1]
    return finite & (np.abs(ground_x) <= CARPET_HALF_LENGTH_M) & (np.abs(ground_y) <= CARPET_HALF_WIDTH_M)


# ---------------------------------------------------------------------------------------------
# Field lines


def _field_line_segments_m() -> np.ndarray:
    """Axis-aligned line centre segments of the SPL field, (S, 4) as x0, y0, x1, y1 in metres."""
    half_l, half_w = FIELD_LENGTH_M / 2, FIELD_WIDTH_M / 2
    half_mark = MARK_SIZE_M / 2
    segments = [
        (-half_l, -half_w, half_l, -half_w),
        (-half_l, half_w, half_l, half_w),
        (-half_l, -half_w, -half_l, half_w),
        (half_l, -half_w, half_l, half_w),
        (0.0, -half_w, 0.0, half_w),
        (-half_mark, 0.0, half_mark, 0.0),
    ]
    for side in (-1.0, 1.0):
        for depth_m, width_m in (
            (PENALTY_AREA_LENGTH_M, PENALTY_AREA_WIDTH_M),
            (GOAL_AREA_LENGTH_M, GOAL_AREA_WIDTH_M),
        ):
            front_x = side * (half_l - depth_m)
            segments.append((front_x, -width_m / 2, front_x, width_m / 2))
            for y in (-width_m / 2, width_m / 2):
                segments.append((min(front_x, side * half_l), y, max(front_x, side * half_l), y))
        mark_x = side * (half_l - PENALTY_MARK_DISTANCE_M)
        segments.append((mark_x - half_mark, 0.0, mark_x + half_mark, 0.0))
        segments.append((mark_x, -half_mark, mark_x, half_mark))
    return np.array(segments, dtype=np.float64)


@lru_cache(maxsize=1)
def _field_line_texture() -> np.ndarray:
    """Distance field of the line centres over the carpet, (H_t, W_t, 4) float32.

    Channel 0 is the distance in metres to the nearest line centre, capped at _LINE_FIELD_CAP_M;
    channels 1..3 are n_x^2, n_y^2 and n_x*n_y of the unit normal towards that line: a sign-free
    form that survives bilinear interpolation across a line, which is all the footprint needs.
    """
    cols = int(round(2 * CARPET_HALF_LENGTH_M / LINE_TEXEL_M))
    rows = int(round(2 * CARPET_HALF_WIDTH_M / LINE_TEXEL_M))
    xs = ((np.arange(cols) + 0.5) * LINE_TEXEL_M - CARPET_HALF_LENGTH_M).astype(np.float32)
    ys = ((np.arange(rows) + 0.5) * LINE_TEXEL_M - CARPET_HALF_WIDTH_M).astype(np.float32)
    best = np.full((rows, cols), _LINE_FIELD_CAP_M, dtype=np.float32)
    normal_x = np.ones((rows, cols), dtype=np.float32)
    normal_y = np.zeros((rows, cols), dtype=np.float32)

    def window(x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
        # Only texels within the cap of a line can have it as their nearest line.
        c0, c1 = np.searchsorted(xs, [x0 - _LINE_FIELD_CAP_M, x1 + _LINE_FIELD_CAP_M])
        r0, r1 = np.searchsorted(ys, [y0 - _LINE_FIELD_CAP_M, y1 + _LINE_FIELD_CAP_M])
        return slice(r0, r1), slice(c0, c1)

    def keep_closer(rs: slice, cs: slice, dist: np.ndarray, nx: np.ndarray, ny: np.ndarray) -> None:
        closer = dist < best[rs, cs]
        best[rs, cs] = np.where(closer, dist, best[rs, cs])
        normal_x[rs, cs] = np.where(closer, nx, normal_x[rs, cs])
        normal_y[rs, cs] = np.where(closer, ny, normal_y[rs, cs])

    for x0, y0, x1, y1 in _field_line_segments_m():
        rs, cs = window(x0, y0, x1, y1)
        # Separable offsets to the nearest point of an axis-aligned segment.
        off_x = (xs[cs] - np.clip(xs[cs], x0, x1))[None, :]
        off_y = (ys[rs] - np.clip(ys[rs], y0, y1))[:, None]
        dist = np.sqrt(off_x * off_x + off_y * off_y)
        # Inside the span the nearest point is on the centre line and the normal is across it.
        across_x, across_y = (1.0, 0.0) if x0 == x1 else (0.0, 1.0)
        safe = np.maximum(dist, 1e-6)
        keep_closer(
            rs, cs, dist, np.where(dist > 1e-6, off_x / safe, across_x), np.where(dist > 1e-6, off_y / safe, across_y)
        )
    outer = CENTRE_CIRCLE_RADIUS_M
    rs, cs = window(-outer, -outer, outer, outer)
    gx, gy = xs[cs][None, :], ys[rs][:, None]
    radius = np.sqrt(gx * gx + gy * gy)
    safe_radius = np.maximum(radius, 1e-6)
    keep_closer(rs, cs, np.abs(radius - CENTRE_CIRCLE_RADIUS_M), gx / safe_radius, gy / safe_radius)
    return np.dstack([best, normal_x**2, normal_y**2, normal_x * normal_y]).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Textures


def _smooth_noise(rng: np.random.Generator, rows: int, cols: int, cell_px: float) -> np.ndarray:
    """Low-frequency noise of unit standard deviation, (rows, cols) float32."""
    coarse = rng.standard_normal((max(2, int(rows / cell_px) + 2), max(2, int(cols / cell_px) + 2)))
    noise = cv2.resize(coarse.astype(np.float32), (cols, rows), interpolation=cv2.INTER_CUBIC)
    return (noise - noise.mean()) / max(float(noise.std()), 1e-6)


def _hsv_rgb(hue_deg: float, saturation: float, value: float) -> np.ndarray:
    """RGB in [0, 1] of a colour given as hue in degrees (0..360), saturation and value; (3,)."""
    return np.array(colorsys.hsv_to_rgb((hue_deg % 360) / 360, saturation, value), dtype=np.float32)


def _grey(value: float) -> np.ndarray:
    return np.full(3, value, dtype=np.float32)


def _random_colour(rng: np.random.Generator, *, greenish: bool = False) -> np.ndarray:
    """A plausible paint/cloth colour, (3,) in [0, 1]; `greenish` gives a carpet-like distractor."""
    if greenish:
        return _hsv_rgb(rng.uniform(85, 160), rng.uniform(0.35, 0.8), rng.uniform(0.3, 0.7))
    if rng.random() < 0.4:
        return _grey(rng.uniform(0.1, 0.9)) * _hsv_rgb(rng.uniform(0, 360), 0.08, 1.0)
    return _hsv_rgb(rng.uniform(0, 360), rng.uniform(0.3, 0.95), rng.uniform(0.25, 0.95))


def _texel_grid_m(half_length_m: float, half_width_m: float, texel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """World x and y of the texel centres of a texture over [-L, L] x [-W, W]: two (rows, cols) arrays."""
    cols = int(math.ceil(2 * half_length_m / texel_m - 1e-9))
    rows = int(math.ceil(2 * half_width_m / texel_m - 1e-9))
    xs = ((np.arange(cols) + 0.5) * texel_m - half_length_m).astype(np.float32)
    ys = ((np.arange(rows) + 0.5) * texel_m - half_width_m).astype(np.float32)
    return np.meshgrid(xs, ys)


@dataclass(frozen=True)
class _Floodlights:
    """Illuminance of the floor: a base level plus Gaussian pools under the lamps, mean ~1 on the carpet.

    centres_xy_m (K, 2), radii_m (K,), strengths (K,).
    """

    base: float
    centres_xy_m: np.ndarray
    radii_m: np.ndarray
    strengths: np.ndarray

    @staticmethod
    def sample(rng: np.random.Generator) -> _Floodlights:
        count = int(rng.integers(2, 7))
        centres = rng.uniform(-1, 1, size=(count, 2)) * (CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M)
        lights = _Floodlights(
            rng.uniform(0.55, 0.8), centres, rng.uniform(1.5, 4.0, count), rng.uniform(0.15, 0.5, count)
        )
        grid_x, grid_y = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, 0.25)
        scale = 1.0 / float(lights.at(grid_x, grid_y).mean())
        return _Floodlights(lights.base * scale, centres, lights.radii_m, lights.strengths * scale)

    def at(self, x_m, y_m) -> np.ndarray:
        """Illuminance at floor points; x_m and y_m broadcast, the result has their shape (float32)."""
        x_m, y_m = np.asarray(x_m, dtype=np.float32), np.asarray(y_m, dtype=np.float32)
        light = np.full(np.broadcast_shapes(x_m.shape, y_m.shape), self.base, dtype=np.float32)
        for (cx, cy), radius, strength in zip(self.centres_xy_m, self.radii_m, self.strengths, strict=True):
            dist_sq = (x_m - float(cx)) ** 2 + (y_m - float(cy)) ** 2
            light += float(strength) * np.exp(dist_sq * float(-0.5 / radius**2))
        return light


def _make_carpet_texture(rng: np.random.Generator, carpet_rgb: np.ndarray, lights: _Floodlights) -> np.ndarray:
    """Lit carpet over the carpet rectangle at CARPET_TEXEL_M, (rows, cols, 4) float32.

    Channels 0..2 are the lit carpet colour, channel 3 the illuminance (to light the lines with).
    The texture extends one texel beyond the carpet: its corner is at _CARPET_TEXTURE_ORIGIN_M.
    """
    grid_x, grid_y = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, CARPET_TEXEL_M)
    rows, cols = grid_x.shape
    # Mottling (worn and matted patches) in brightness and slightly in hue, plus texel grain.
    brightness = 1.0 + 0.07 * _smooth_noise(rng, rows, cols, 40) + 0.04 * _smooth_noise(rng, rows, cols, 8)
    tint = 0.03 * _smooth_noise(rng, rows, cols, 60)
    grain = 1.0 + 0.05 * rng.standard_normal((rows, cols)).astype(np.float32)
    albedo = carpet_rgb[None, None, :] * (brightness * grain)[..., None]
    albedo[..., 0] += tint * carpet_rgb[1]
    albedo[..., 2] -= tint * carpet_rgb[1]
    # Carpet strips are laid along the field length; their seams show as faint bands.
    strip_rows = rng.uniform(0.9, 1.1) / CARPET_TEXEL_M
    seam = np.abs(((np.arange(rows) / strip_rows) % 1.0) - 0.5) > 0.49
    albedo[seam] *= 0.93
    light = lights.at(grid_x, grid_y)
    texture = np.dstack([np.clip(albedo, 0.0, 1.0) * light[..., None], light]).astype(np.float32)
    # One replicated texel all round, so lookups at the carpet edge never blend with the outside.
    return np.pad(texture, ((1, 1), (1, 1), (0, 0)), mode="edge")


def _make_floor_texture(
    rng: np.random.Generator, half_length_m: float, half_width_m: float, lights: _Floodlights, *, greenish: bool
) -> tuple[np.ndarray, str]:
    """Lit hall floor around the carpet at FLOOR_TEXEL_M, (rows, cols, 3) float32, and its kind."""
    grid_x, grid_y = _texel_grid_m(half_length_m, half_width_m, FLOOR_TEXEL_M)
    rows, cols = grid_x.shape
    kinds = ["concrete", "wood", "sports floor", "dark carpet"]
    kind = "green sports floor" if greenish else kinds[int(rng.integers(0, len(kinds)))]
    if kind == "concrete":
        base = _grey(rng.uniform(0.4, 0.65)) * _hsv_rgb(rng.uniform(20, 60), 0.1, 1.0)
    elif kind == "wood":
        base = _hsv_rgb(rng.uniform(20, 40), rng.uniform(0.35, 0.6), rng.uniform(0.5, 0.8))
    elif kind == "sports floor":
        base = _hsv_rgb(rng.choice([0.0, 15.0, 30.0, 200.0, 215.0]), rng.uniform(0.35, 0.75), rng.uniform(0.4, 0.75))
    elif kind == "dark carpet":
        base = _grey(rng.uniform(0.12, 0.3)) * _hsv_rgb(rng.uniform(200, 260), 0.15, 1.0)
    else:
        base = _hsv_rgb(rng.uniform(90, 170), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.6))
    shade = (
        1.0 + 0.08 * _smooth_noise(rng, rows, cols, 30) + 0.04 * rng.standard_normal((rows, cols)).astype(np.float32)
    )
    if kind == "wood":
        plank_rows = max(1, int(round(0.12 / FLOOR_TEXEL_M)))
        plank_shade = 1.0 + 0.1 * rng.standard_normal(rows // plank_rows + 1).astype(np.float32)
        shade = shade * np.repeat(plank_shade, plank_rows)[:rows, None]
    texture = np.ascontiguousarray(base[None, None, :] * shade[..., None], dtype=np.float32)
    if kind != "concrete" and kind != "dark carpet" and rng.random() < 0.8:
        # Court markings of other sports: long straight coloured lines.
        for _ in range(int(rng.integers(2, 7))):
            colour = tuple(float(c) for c in _hsv_rgb(rng.choice([0.0, 50.0, 120.0, 210.0]), 0.8, 0.85))
            if rng.random() < 0.5:
                row = int(rng.integers(0, rows))
                cv2.line(texture, (0, row), (cols - 1, row), colour, 2)
            else:
                col = int(rng.integers(0, cols))
                cv2.line(texture, (col, 0), (col, rows - 1), colour, 2)
    lit = np.clip(texture, 0.0, 1.0) * lights.at(grid_x, grid_y)[..., None]
    return lit.astype(np.float32), kind


def _paint_rect(atlas: np.ndarray, left_m: float, bottom_m: float, width_m: float, height_m: float, rgb) -> None:
    """Fill, in place, a rectangle of the wall atlas given in wall metres (s along the walls, z up)."""
    height_px = atlas.shape[0]
    c0 = int(round(left_m / WALL_TEXEL_M))
    c1 = int(round((left_m + width_m) / WALL_TEXEL_M))
    r0 = height_px - int(round((bottom_m + height_m) / WALL_TEXEL_M))
    r1 = height_px - int(round(bottom_m / WALL_TEXEL_M))
    atlas[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = rgb


def _paint_wall_feature(atlas: np.ndarray, rng: np.random.Generator, start_m: float, length_m: float, height_m: float):
    """One window, door, poster or banner (with lettering) somewhere on a wall, in place."""
    kind = ("window", "door", "poster", "banner")[int(rng.integers(0, 4))]
    if kind == "window":
        width, height, bottom = rng.uniform(1.0, 3.0), rng.uniform(0.8, 1.6), rng.uniform(1.4, 2.0)
        colour = _hsv_rgb(rng.uniform(190, 220), rng.uniform(0.05, 0.3), rng.uniform(0.85, 1.0)) * 1.2
    elif kind == "door":
        width, height, bottom = rng.uniform(0.9, 1.8), 2.1, 0.0
        colour = _random_colour(rng) * 0.6
    elif kind == "poster":
        width, height, bottom = rng.uniform(0.5, 1.5), rng.uniform(0.7, 1.2), rng.uniform(0.8, 1.6)
        colour = _random_colour(rng)
    else:
        width, height, bottom = rng.uniform(2.0, 5.0), rng.uniform(0.4, 0.8), rng.uniform(1.5, 2.5)
        colour = _random_colour(rng)
    height = min(height, height_m - bottom)
    left = start_m + rng.uniform(0.0, max(length_m - width, 0.1))
    _paint_rect(atlas, left, bottom, width, height, colour)
    if kind in ("poster", "banner"):
        ink = np.clip(1.0 - colour, 0.05, 0.95)
        for line in range(int(rng.integers(1, 4))):
            z = bottom + height * (0.2 + 0.25 * line)
            s = left + 0.08
            while s < left + width - 0.2:
                glyph = rng.uniform(0.05, 0.15)
                _paint_rect(atlas, s, z, glyph, height * 0.12, ink)
                s += glyph + rng.uniform(0.03, 0.12)


def _paint_audience(atlas: np.ndarray, rng: np.random.Generator, start_m: float, length_m: float) -> None:
    """Spectators standing along a wall, as flat silhouettes (legs, torso, head), in place."""
    s = start_m + rng.uniform(0.0, 1.0)
    while s < start_m + length_m - 0.5:
        person_h = rng.uniform(1.5, 1.9)
        skin = _hsv_rgb(25, rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.9))
        _paint_rect(atlas, s, 0.0, 0.4, person_h * 0.5, _random_colour(rng) * 0.7)
        _paint_rect(atlas, s - 0.03, person_h * 0.5, 0.46, person_h * 0.35, _random_colour(rng))
        _paint_rect(atlas, s + 0.1, person_h * 0.85, 0.2, person_h * 0.15, skin)
        s += rng.uniform(0.45, 2.5)


def _make_wall_atlas(
    rng: np.random.Generator, half_length_m: float, half_width_m: float, height_m: float, *, green_poster: bool
) -> np.ndarray:
    """Radiance of the four walls unrolled side by side, (rows, cols, 3) float32 at WALL_TEXEL_M.

    Column s (in metres) runs along the walls in the order x=+L, y=+W, x=-L, y=-W (see
    _wall_coordinate_m); row 0 is the top of the wall.
    """
    lengths_m = [2 * half_width_m, 2 * half_length_m, 2 * half_width_m, 2 * half_length_m]
    starts_m = np.concatenate([[0.0], np.cumsum(lengths_m)])
    cols = int(math.ceil(starts_m[-1] / WALL_TEXEL_M)) + 1
    rows = int(math.ceil(height_m / WALL_TEXEL_M))
    atlas = np.zeros((rows, cols, 3), dtype=np.float32)
    palette = [_random_colour(rng) for _ in range(2)]
    poster_wall = int(rng.integers(0, 4))
    for wall, (start_m, length_m) in enumerate(zip(starts_m[:-1], lengths_m, strict=True)):
        base = palette[int(rng.integers(0, 2))] if rng.random() < 0.7 else _random_colour(rng)
        base = base * rng.uniform(0.75, 1.1)
        _paint_rect(atlas, start_m, 0.0, length_m, height_m, base)
        _paint_rect(atlas, start_m, 0.0, length_m, rng.uniform(0.08, 0.2), base * 0.45)
        for _ in range(int(rng.integers(1, 5))):
            _paint_wall_feature(atlas, rng, start_m, length_m, height_m)
        if green_poster and wall == poster_wall:
            width = rng.uniform(1.0, 3.0)
            left = start_m + rng.uniform(0.0, max(length_m - width, 0.1))
            green = _random_colour(rng, greenish=True)
            _paint_rect(atlas, left, rng.uniform(0.0, 0.8), width, rng.uniform(0.8, 1.8), green)
        if rng.random() < 0.6:
            _paint_audience(atlas, rng, start_m, length_m)
    # Lit from above: walls darken towards the ceiling; each wall faces the lights differently.
    vertical = np.linspace(rng.uniform(0.55, 0.9), 1.0, rows, dtype=np.float32)[:, None, None]
    wall_of_col = np.searchsorted(starts_m[1:], np.arange(cols) * WALL_TEXEL_M, side="right").clip(0, 3)
    facing = rng.uniform(0.7, 1.1, size=4).astype(np.float32)[wall_of_col][None, :, None]
    noise = 1.0 + 0.03 * rng.standard_normal((rows, cols, 1)).astype(np.float32)
    return cv2.GaussianBlur(atlas * vertical * facing * noise, (0, 0), 0.7)


# ---------------------------------------------------------------------------------------------
# Objects


@dataclass(frozen=True)
class _Box:
    """A vertical box standing (or hanging) in the room, possibly moving.

    centre_xy_m (F, 2) and yaw_rad (F,) per frame; half_size_m is (along local x, along local y).
    Faces normal to local x are coloured by `face_bands`, those normal to local y by `side_bands`:
    (tops_m (K,), rgb (K, 3)), each colour used up to its top height. `alpha` < 1 blends the box over
    what is behind it (goal nets) without occluding; `shadow_radius_m` > 0 casts a contact shadow.
    `kind` names what it is: robot, person, furniture or goal.
    """

    centre_xy_m: np.ndarray
    yaw_rad: np.ndarray
    half_size_m: tuple[float, float]
    z_range_m: tuple[float, float]
    face_bands: tuple[np.ndarray, np.ndarray]
    side_bands: tuple[np.ndarray, np.ndarray]
    top_rgb: np.ndarray
    kind: str
    alpha: float = 1.0
    shadow_radius_m: float = 0.0

    def corners_m(self) -> np.ndarray:
        """The 8 corners per frame, (F, 8, 3)."""
        hx, hy = self.half_size_m
        local = np.array([[sx * hx, sy * hy] for sx in (-1, 1) for sy in (-1, 1)])  # (4, 2)
        cos_y, sin_y = np.cos(self.yaw_rad)[:, None], np.sin(self.yaw_rad)[:, None]
        x = self.centre_xy_m[:, :1] + cos_y * local[:, 0] - sin_y * local[:, 1]
        y = self.centre_xy_m[:, 1:] + sin_y * local[:, 0] + cos_y * local[:, 1]
        frames = len(self.yaw_rad)
        corners = np.empty((frames, 8, 3))
        for k, z in enumerate(self.z_range_m):
            corners[:, 4 * k : 4 * k + 4] = np.stack([x, y, np.full_like(x, z)], axis=-1)
        return corners


@dataclass(frozen=True)
class _Ball:
    """centre_m (F, 3) and orientation (F, 3, 3), body to world, per frame."""

    centre_m: np.ndarray
    orientation: np.ndarray

    def corners_m(self, frame: int) -> np.ndarray:
        """The 8 corners of the bounding cube in `frame`, (1, 8, 3): one object for _screen_rects."""
        return (self.centre_m[frame] + BALL_RADIUS_M * _UNIT_CUBE)[None]


def _bands(*pairs: tuple[float, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Colour bands by height: pairs of (top_m, rgb) -> (tops_m (K,), rgb (K, 3))."""
    tops = np.array([top for top, _ in pairs], dtype=np.float32)
    colours = np.stack([np.asarray(rgb, dtype=np.float32) for _, rgb in pairs])
    return tops, colours


def _robot_box(centre_xy_m: np.ndarray, yaw_rad: np.ndarray, jersey_rgb: np.ndarray, rng: np.random.Generator) -> _Box:
    """A Nao: white shell with grey parts, dark joints, the team jersey on the torso, dark eye band."""
    white = _grey(rng.uniform(0.82, 0.95))
    grey = _grey(rng.uniform(0.5, 0.65))
    dark = _grey(rng.uniform(0.12, 0.25))
    front = _bands(
        (0.04, grey),
        (0.2, white),
        (0.24, grey),
        (0.33, white),
        (0.45, jersey_rgb),
        (0.47, dark),
        (0.515, white),
        (0.54, dark),
        (0.6, white),
    )
    side = _bands((0.04, grey), (0.2, white), (0.24, dark), (0.3, white), (0.45, grey), (0.47, dark), (0.6, white))
    half_size = (ROBOT_DEPTH_M / 2, ROBOT_WIDTH_M / 2)
    return _Box(
        centre_xy_m, yaw_rad, half_size, (0.0, ROBOT_HEIGHT_M), front, side, white, "robot", shadow_radius_m=0.17
    )


def _person_box(centre_xy_m: np.ndarray, yaw_rad: np.ndarray, rng: np.random.Generator) -> _Box:
    """A referee, team member or spectator standing near the field: shoes, trousers, shirt, head."""
    height = rng.uniform(1.55, 1.95)
    skin = _hsv_rgb(rng.uniform(15, 35), rng.uniform(0.25, 0.6), rng.uniform(0.3, 0.9))
    trousers, shirt = _random_colour(rng) * 0.7, _random_colour(rng)
    hair = _grey(0.1) + skin * 0.3
    bands = _bands(
        (0.08, _grey(0.1)),
        (0.5 * height, trousers),
        (0.82 * height, shirt),
        (0.93 * height, skin),
        (height + 0.01, hair),
    )
    return _Box(centre_xy_m, yaw_rad, (0.12, 0.22), (0.0, height), bands, bands, hair, "person", shadow_radius_m=0.3)


def _furniture_box(centre_xy_m: np.ndarray, yaw_rad: np.ndarray, rng: np.random.Generator, *, green: bool) -> _Box:
    """A bench, table or case off the carpet; `green` makes it a colour distractor."""
    colour = _random_colour(rng, greenish=green)
    kind = ("bench", "table", "case")[int(rng.integers(0, 3))]
    if kind == "table":
        half, height = (rng.uniform(0.35, 0.5), rng.uniform(0.6, 1.0)), 0.75
        bands = _bands((0.68, colour * 0.35), (0.76, colour))
    elif kind == "bench":
        half, height = (rng.uniform(0.18, 0.25), rng.uniform(0.8, 1.6)), 0.45
        bands = _bands((0.38, colour * 0.45), (0.46, colour))
    else:
        half, height = (rng.uniform(0.15, 0.35), rng.uniform(0.2, 0.5)), rng.uniform(0.2, 0.6)
        bands = _bands((height + 0.01, colour))
    return _Box(centre_xy_m, yaw_rad, half, (0.0, height), bands, bands, colour, "furniture")


def _goal_boxes(side: float, frames: int, net_rgb: np.ndarray) -> list[_Box]:
    """Posts, crossbar, frame and translucent nets of the goal behind the goal line at x = side * 4.5 m."""
    white = _bands((GOAL_HEIGHT_M + 0.01, _grey(0.92)))
    net = _bands((GOAL_HEIGHT_M + 0.01, net_rgb))
    line_x = side * FIELD_LENGTH_M / 2
    post_r = GOAL_POST_DIAMETER_M / 2
    post_y = GOAL_INNER_WIDTH_M / 2 + post_r
    bar = 0.03
    back_x = line_x + side * GOAL_DEPTH_M
    mid_x = (line_x + back_x) / 2
    top = GOAL_HEIGHT_M

    def box(x, y, half, z_range, bands=white, alpha=1.0) -> _Box:
        return _Box(
            np.tile([x, y], (frames, 1)), np.zeros(frames), half, z_range, bands, bands, bands[1][-1], "goal", alpha
        )

    return [
        box(line_x + side * post_r, -post_y, (post_r, post_r), (0.0, top)),
        box(line_x + side * post_r, post_y, (post_r, post_r), (0.0, top)),
        box(line_x + side * post_r, 0.0, (post_r, post_y + post_r), (top - GOAL_POST_DIAMETER_M, top)),
        box(back_x, -post_y, (bar / 2, bar / 2), (0.0, top)),
        box(back_x, post_y, (bar / 2, bar / 2), (0.0, top)),
        box(back_x, 0.0, (bar / 2, post_y), (top - bar, top)),
        box(mid_x, -post_y, (GOAL_DEPTH_M / 2, bar / 2), (top - bar, top)),
        box(mid_x, post_y, (GOAL_DEPTH_M / 2, bar / 2), (top - bar, top)),
        box(back_x, 0.0, (0.005, post_y), (0.0, top), net, 0.35),
        box(mid_x, -post_y, (GOAL_DEPTH_M / 2, 0.005), (0.0, top), net, 0.35),
        box(mid_x, post_y, (GOAL_DEPTH_M / 2, 0.005), (0.0, top), net, 0.35),
        box(mid_x, 0.0, (GOAL_DEPTH_M / 2, post_y), (top - 0.005, top), net, 0.35),
    ]


def _icosahedron_directions() -> np.ndarray:
    """The 12 unit vertex directions of an icosahedron (the ball's black pentagons), (12, 3)."""
    phi = (1 + math.sqrt(5)) / 2
    vertices = []
    for a in (-1.0, 1.0):
        for b in (-phi, phi):
            vertices += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    vertices = np.array(vertices, dtype=np.float32)
    return vertices / np.linalg.norm(vertices, axis=1, keepdims=True)


_PENTAGON_DIRECTIONS = _icosahedron_directions()
_UNIT_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_PENTAGON_COS = math.cos(0.36)


# ---------------------------------------------------------------------------------------------
# Scene sampling


@dataclass(frozen=True)
class _Lighting:
    """Exposure and sensor of one sequence: gain (F,) and image-space light gradient (F, 2) per frame."""

    gain: np.ndarray
    gradient_uv: np.ndarray
    colour_cast_rgb: np.ndarray
    vignette_strength: float
    blur_sigma_px_at_320: float
    read_noise: float
    shot_noise: float
    light_direction: np.ndarray
    ambient: float


@dataclass(frozen=True)
class _Scene:
    """Everything needed to render one sequence; arrays with a leading F are per frame.

    box_corners_m (F, N, 8, 3) bound the N boxes; shadow_corners_m (F, S, 4, 3) bound the S shadows
    on the floor, cast from shadow_centre_xy_m (F, S, 2) with shadow_radius_m and shadow_strength (S,).
    """

    room_half_length_m: float
    room_half_width_m: float
    room_height_m: float
    carpet_texture: np.ndarray
    floor_texture: np.ndarray
    wall_atlas: np.ndarray
    ceiling_rgb: np.ndarray
    line_rgb: np.ndarray
    floodlights: _Floodlights
    camera_position_m: np.ndarray
    camera_rotation: np.ndarray
    camera_rate_rad_per_frame: np.ndarray
    boxes: list[_Box]
    box_corners_m: np.ndarray
    ball: _Ball
    shadow_centre_xy_m: np.ndarray
    shadow_radius_m: np.ndarray
    shadow_strength: np.ndarray
    shadow_corners_m: np.ndarray
    lighting: _Lighting
    description: dict


def _smooth_walk(rng: np.random.Generator, frames: int, step_std: float, smooth_frames: float) -> np.ndarray:
    """A zero-mean smooth random process, (frames,); step_std sets its frame-to-frame change."""
    half = 20
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / smooth_frames) ** 2)
    walk = np.cumsum(rng.standard_normal(frames + 2 * half) * step_std)
    smooth = np.convolve(walk, kernel / kernel.sum(), mode="valid")
    return smooth - smooth.mean()


def _walk_on_field(
    rng: np.random.Generator,
    frames: int,
    start_xy_m: np.ndarray,
    heading_rad: float,
    speed_m_per_frame: float,
    turn_rad_per_frame: float,
    limit_xy_m: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (F, 2) and headings (F,) of a slow walk that turns back before leaving `limit_xy_m`."""
    positions = np.empty((frames, 2))
    headings = np.empty(frames)
    x, y, heading = float(start_xy_m[0]), float(start_xy_m[1]), heading_rad
    wobble = _smooth_walk(rng, frames, 0.05, 3.0)
    for i in range(frames):
        positions[i], headings[i] = (x, y), heading + wobble[i]
        ahead_x, ahead_y = x + 0.5 * math.cos(heading), y + 0.5 * math.sin(heading)
        if abs(ahead_x) > limit_xy_m[0] or abs(ahead_y) > limit_xy_m[1]:
            # Steer smoothly towards the centre rather than bouncing (keeps frames coherent).
            heading += 0.25 * math.remainder(math.atan2(-y, -x) - heading, 2 * math.pi)
        else:
            heading += turn_rad_per_frame
        x = min(max(x + speed_m_per_frame * math.cos(heading), -limit_xy_m[0]), limit_xy_m[0])
        y = min(max(y + speed_m_per_frame * math.sin(heading), -limit_xy_m[1]), limit_xy_m[1])
    return positions, headings


def _ball_motion(rng: np.random.Generator, frames: int) -> _Ball:
    """A ball rolling with friction, bouncing off the carpet edge, turning as it rolls."""
    position = np.array([rng.uniform(-4.2, 4.2), rng.uniform(-2.8, 2.8)])
    angle = rng.uniform(-math.pi, math.pi)
    velocity = rng.uniform(0.0, 0.12) * np.array([math.cos(angle), math.sin(angle)])
    orientation = _camera_rotation(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3))
    centres, orientations = np.empty((frames, 3)), np.empty((frames, 3, 3))
    limit = np.array([CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M]) - BALL_RADIUS_M
    for i in range(frames):
        centres[i] = (position[0], position[1], BALL_RADIUS_M)
        orientations[i] = orientation
        position = position + velocity
        for axis in range(2):
            if abs(position[axis]) > limit[axis]:
                position[axis] = math.copysign(limit[axis], position[axis])
                velocity[axis] = -velocity[axis]
        distance = float(np.linalg.norm(velocity))
        if distance > 1e-6:
            axis = np.array([-velocity[1], velocity[0], 0.0]) / distance
            orientation = cv2.Rodrigues(axis * distance / BALL_RADIUS_M)[0] @ orientation
        velocity = velocity * 0.96
    return _Ball(centres, orientations)


def _plan_camera(rng: np.random.Generator, frames: int, ball: _Ball) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """The walking robot's head camera: positions (F, 3), rotations (F, 3, 3), |yaw, pitch| rates (F, 2)."""
    limit = (CARPET_HALF_LENGTH_M - 0.25, CARPET_HALF_WIDTH_M - 0.25)
    start = rng.uniform(-1, 1, size=2) * limit
    speed_m_per_frame = rng.uniform(0.0, 0.05) if rng.random() < 0.85 else 0.0
    xy, heading = _walk_on_field(
        rng, frames, start, rng.uniform(-math.pi, math.pi), speed_m_per_frame, rng.normal(0, 0.02), limit
    )
    t = np.arange(frames)
    mode = "track ball" if rng.random() < 0.25 else "scan"
    if mode == "scan":
        # Nao head scanning: a pan of up to +-65 deg and a slower tilt, both smooth.
        pan_amp = math.radians(rng.uniform(25, 65))
        head_yaw = pan_amp * np.sin(2 * np.pi * t / rng.uniform(48, 120) + rng.uniform(0, 2 * np.pi))
        head_yaw += math.radians(rng.uniform(-25, 25))
        tilt_amp = math.radians(rng.uniform(0, 12))
        pitch = math.radians(rng.uniform(2, 32)) + tilt_amp * np.sin(
            2 * np.pi * t / rng.uniform(30, 100) + rng.uniform(0, 6.3)
        )
    else:
        # Look at the ball within the head's joint limits, low-pass filtered like a tracking controller.
        offset = ball.centre_m[:, :2] - xy
        head_yaw = np.clip(np.unwrap(np.arctan2(offset[:, 1], offset[:, 0]) - heading), -2.0, 2.0)
        pitch = np.clip(np.arctan2(CAMERA_HEIGHT_M, np.linalg.norm(offset, axis=1)), math.radians(2), math.radians(34))
        for i in range(1, frames):
            head_yaw[i] = head_yaw[i - 1] + 0.5 * (head_yaw[i] - head_yaw[i - 1])
            pitch[i] = pitch[i - 1] + 0.5 * (pitch[i] - pitch[i - 1])
        head_yaw = head_yaw + _smooth_walk(rng, frames, 0.04, 2.0)
    pitch = pitch + _smooth_walk(rng, frames, 0.01, 2.0)
    # Walking sways the torso sideways and bobs it at the step frequency (aliased by the frame rate).
    walking = speed_m_per_frame > 0.005
    step_phase = rng.uniform(0, 2 * np.pi) + t * rng.uniform(1.5, 2.8)
    sway_rad = math.radians(rng.uniform(1.0, 3.0)) if walking else 0.0
    roll = sway_rad * np.sin(step_phase) + _smooth_walk(rng, frames, 0.004, 2.0)
    height = CAMERA_HEIGHT_M + rng.uniform(-0.02, 0.02) + (0.008 if walking else 0.0) * np.cos(2 * step_phase)
    yaw = heading + head_yaw
    positions = np.column_stack([xy, height])
    rotations = np.stack([_camera_rotation(y, p, r) for y, p, r in zip(yaw, pitch, roll, strict=True)])
    rates = np.abs(np.column_stack([np.gradient(yaw), np.gradient(pitch)])) if frames > 1 else np.zeros((frames, 2))
    return (
        positions,
        rotations,
        rates,
        {"head_motion": mode, "walk_speed_m_per_frame": round(float(speed_m_per_frame), 4)},
    )


def _plan_lighting(rng: np.random.Generator, frames: int, yaw_rad: np.ndarray) -> tuple[_Lighting, str]:
    """Exposure over a sequence (F frames) for a camera with world yaw yaw_rad (F,), and the light's kind."""
    kind = ("night", "dim", "normal", "normal", "bright")[int(rng.integers(0, 5))]
    base = rng.uniform(*{"night": (0.3, 0.45), "dim": (0.5, 0.7), "normal": (0.8, 1.05), "bright": (1.15, 1.45)}[kind])
    cast = np.exp(rng.normal(0.0, 0.06, size=3))
    if kind == "night":
        cast *= np.array([1.12, 1.0, 0.8]) if rng.random() < 0.5 else np.array([0.9, 1.0, 1.15])
    cast = (cast / cast.mean()).astype(np.float32)
    t = np.arange(frames)
    gain = base * (1 + rng.uniform(0.0, 0.15) * np.sin(2 * np.pi * t / rng.uniform(30, 150) + rng.uniform(0, 6.3)))
    gain *= np.exp(_smooth_walk(rng, frames, 0.02, 3.0))
    # Occasional flicker: lights switching or the auto-exposure jumping, persisting for a while.
    steps = np.where(rng.random(frames) < 0.04, rng.uniform(0.8, 1.2, frames), 1.0)
    gain *= np.cumprod(steps)
    # The side the hall is lit from: its gradient across the image turns as the camera yaws.
    angle = rng.uniform(0, 2 * np.pi) + yaw_rad
    gradient = rng.uniform(0.0, 0.35) * np.column_stack([np.cos(angle), np.sin(angle)])
    light_dir = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    lighting = _Lighting(
        gain=gain.astype(np.float32),
        gradient_uv=gradient.astype(np.float32),
        colour_cast_rgb=cast,
        vignette_strength=rng.uniform(0.1, 0.45),
        blur_sigma_px_at_320=rng.uniform(0.4, 0.9),
        read_noise=rng.uniform(0.006, 0.014) / math.sqrt(base),
        shot_noise=rng.uniform(0.0002, 0.0008) / base,
        light_direction=(light_dir / np.linalg.norm(light_dir)).astype(np.float32),
        ambient=rng.uniform(0.45, 0.65),
    )
    return lighting, kind


def _views_mix_field_and_background(positions: np.ndarray, rotations: np.ndarray) -> bool:
    """Whether a camera path sees 25-75% carpet on average, and a field/background mix in half its frames."""
    camera = _pinhole_camera(_PLAN_WIDTH_PX, _PLAN_HEIGHT_PX)
    fractions = np.array(
        [np.count_nonzero(_carpet_mask(p, _world_rays(camera, r))) for p, r in zip(positions, rotations, strict=True)]
    ) / (camera.width_px * camera.height_px)
    mixed = (fractions > 0.02) & (fractions < 0.98)
    return 0.25 <= fractions.mean() <= 0.75 and mixed.mean() >= 0.5


def _sample_off_carpet_xy(rng: np.random.Generator, half_length_m: float, half_width_m: float) -> np.ndarray:
    """A floor position between the carpet and the walls, (2,)."""
    while True:
        xy = rng.uniform(-1, 1, size=2) * (half_length_m - 0.5, half_width_m - 0.5)
        if abs(xy[0]) > CARPET_HALF_LENGTH_M + 0.3 or abs(xy[1]) > CARPET_HALF_WIDTH_M + 0.3:
            return xy


def _sample_objects(
    rng: np.random.Generator,
    frames: int,
    camera_xy_m: np.ndarray,
    room_half_length_m: float,
    room_half_width_m: float,
    *,
    green_bench: bool,
) -> list[_Box]:
    """Robots on the field, people and furniture around it and the two goals."""
    boxes: list[_Box] = []
    field_limit = (FIELD_LENGTH_M / 2 + 0.3, FIELD_WIDTH_M / 2 + 0.3)
    jerseys = [_random_colour(rng), _random_colour(rng)]
    for _ in range(int(rng.integers(2, 9))):
        for _attempt in range(20):
            start = rng.uniform(-1, 1, size=2) * field_limit
            if np.linalg.norm(start - camera_xy_m) > 0.6:
                break
        speed_m_per_frame = rng.uniform(0, 0.03) if rng.random() < 0.5 else 0.0
        xy, heading = _walk_on_field(
            rng, frames, start, rng.uniform(-np.pi, np.pi), speed_m_per_frame, rng.normal(0, 0.03), field_limit
        )
        boxes.append(_robot_box(xy, heading, jerseys[int(rng.integers(0, 2))], rng))
    for _ in range(int(rng.integers(0, 5))):
        xy = _sample_off_carpet_xy(rng, room_half_length_m, room_half_width_m)
        drift = _smooth_walk(rng, frames, 0.02, 4.0)[:, None] * np.array([[1.0, 0.6]])
        boxes.append(_person_box(xy + drift, np.full(frames, rng.uniform(-np.pi, np.pi)), rng))
    for i in range(int(rng.integers(1, 6))):
        xy = np.tile(_sample_off_carpet_xy(rng, room_half_length_m, room_half_width_m), (frames, 1))
        yaw = np.full(frames, rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.1))
        boxes.append(_furniture_box(xy, yaw, rng, green=green_bench and i == 0))
    for side in (-1.0, 1.0):
        boxes += _goal_boxes(side, frames, _grey(rng.uniform(0.7, 0.9)))
    return boxes


def _sample_scene(seed: int, index: int, frames: int) -> _Scene:
    """The scene of sequence `index`, drawn from its own random streams."""
    plan_rng = np.random.default_rng([seed, index, 0])
    rng = np.random.default_rng([seed, index, 1])
    for _ in range(_MAX_PLAN_ATTEMPTS):
        ball = _ball_motion(plan_rng, frames)
        positions, rotations, rates, motion = _plan_camera(plan_rng, frames, ball)
        if _views_mix_field_and_background(positions, rotations):
            break
    yaw = np.unwrap(np.arctan2(rotations[:, 1, 2], rotations[:, 0, 2]))

    room_half_length = CARPET_HALF_LENGTH_M + rng.uniform(1.3, 5.0)
    room_half_width = CARPET_HALF_WIDTH_M + rng.uniform(1.3, 5.0)
    room_height = rng.uniform(3.5, 7.0)
    greenish_floor = rng.random() < 0.25
    green_poster = rng.random() < 0.6
    green_bench = rng.random() < 0.5

    lights = _Floodlights.sample(rng)
    carpet_rgb = _hsv_rgb(rng.uniform(95, 150), rng.uniform(0.45, 0.85), rng.uniform(0.35, 0.6))
    carpet = _make_carpet_texture(rng, carpet_rgb, lights)
    floor, floor_kind = _make_floor_texture(rng, room_half_length, room_half_width, lights, greenish=greenish_floor)
    walls = _make_wall_atlas(rng, room_half_length, room_half_width, room_height, green_poster=green_poster)
    line_rgb = np.clip(_grey(rng.uniform(0.85, 0.97)) * 0.85 + 0.15 * carpet_rgb, 0, 1).astype(np.float32)
    ceiling_rgb = _grey(rng.uniform(0.25, 0.6)) * _hsv_rgb(rng.uniform(0, 360), 0.1, 1.0)

    boxes = _sample_objects(rng, frames, positions[0, :2], room_half_length, room_half_width, green_bench=green_bench)
    casters = [box for box in boxes if box.shadow_radius_m > 0]
    shadow_centres = np.stack([box.centre_xy_m for box in casters] + [ball.centre_m[:, :2]], axis=1)
    shadow_radius = np.array([box.shadow_radius_m for box in casters] + [BALL_RADIUS_M * 1.2])
    square = np.array([[-1, -1, 0], [-1, 1, 0], [1, -1, 0], [1, 1, 0]], dtype=float)
    shadow_corners = np.concatenate([shadow_centres, np.zeros_like(shadow_centres[..., :1])], axis=-1)[:, :, None, :]
    shadow_corners = shadow_corners + 3 * shadow_radius[None, :, None, None] * square[None, None]

    lighting, light_kind = _plan_lighting(rng, frames, yaw)
    greens = [name for name, on in (("floor", greenish_floor), ("poster", green_poster), ("bench", green_bench)) if on]
    description = {
        "light": light_kind,
        "floor": floor_kind,
        "green_distractors": greens,
        "num_robots": int(sum(1 for box in boxes if box.kind == "robot")),
        **motion,
    }
    return _Scene(
        room_half_length_m=room_half_length,
        room_half_width_m=room_half_width,
        room_height_m=room_height,
        carpet_texture=carpet,
        floor_texture=floor,
        wall_atlas=walls,
        ceiling_rgb=ceiling_rgb,
        line_rgb=line_rgb,
        floodlights=lights,
        camera_position_m=positions,
        camera_rotation=rotations,
        camera_rate_rad_per_frame=rates,
        boxes=boxes,
        box_corners_m=np.stack([box.corners_m() for box in boxes], axis=1),
        ball=ball,
        shadow_centre_xy_m=shadow_centres,
        shadow_radius_m=shadow_radius,
        shadow_strength=np.array([0.45] * len(casters) + [0.5]),
        shadow_corners_m=shadow_corners,
        lighting=lighting,
        description=description,
    )


# ---------------------------------------------------------------------------------------------
# Rendering


def _sample_texture(
    texture: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    origin_xy_m: tuple[float, float],
    texel_m: float,
    outside: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """Bilinear lookup in a texture laid out in metres: texture (rows, cols[, C]), x_m/y_m (H, W) -> (H, W[, C]).

    origin_xy_m is the texture's corner; points off the texture read the constant `outside` (OpenCV's
    constant border is also by far its fastest).
    """
    map_x = ((x_m - origin_xy_m[0]) * (1 / texel_m) - 0.5).astype(np.float32, copy=False)
    map_y = ((y_m - origin_xy_m[1]) * (1 / texel_m) - 0.5).astype(np.float32, copy=False)
    return cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=outside)


def _planes(image: np.ndarray) -> np.ndarray:
    """Channel planes of an (H, W, C) image as one contiguous (C, H, W) array (faster than cv2.split)."""
    return np.ascontiguousarray(np.moveaxis(image, -1, 0))


def _wall_coordinate_m(hit_x, hit_y, wall_x_hit, half_length_m: float, half_width_m: float) -> np.ndarray:
    """Position along the unrolled walls (see _make_wall_atlas) of wall hits; all arrays (H, W), metres."""
    along_x_walls = np.where(hit_x > 0, half_width_m + hit_y, 3 * half_width_m + 2 * half_length_m - hit_y)
    along_y_walls = np.where(
        hit_y > 0, 2 * half_width_m + half_length_m - hit_x, 4 * half_width_m + 3 * half_length_m + hit_x
    )
    return np.where(wall_x_hit, along_x_walls, along_y_walls)


def _screen_rects(corners_m: np.ndarray, position_m: np.ndarray, rotation: np.ndarray, camera: _PinholeCamera):
    """Pixel rectangles covering each of N convex objects given by their corners (N, P, 3).

    Returns rects (N, 4) int as row0, row1, col0, col1 and visible (N,) bool. The part of an object
    behind the camera is clipped away first: the clipped hull is spanned by the corners in front and
    the points where segments between a corner in front and one behind cross the near plane.
    """
    near_m = 0.02
    cam = (corners_m - position_m) @ rotation
    depth = cam[..., 2]
    front = depth >= near_m
    first, second = np.triu_indices(cam.shape[1], k=1)
    depth_a, depth_b = depth[:, first], depth[:, second]
    crosses = (depth_a >= near_m) != (depth_b >= near_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        weight = np.where(crosses, (near_m - depth_a) / (depth_b - depth_a), 0.0)[..., None]
    crossing = cam[:, first] + weight * (cam[:, second] - cam[:, first])
    points = np.concatenate([cam, crossing], axis=1)
    usable = np.concatenate([front, crosses], axis=1)
    safe_depth = np.where(usable, np.maximum(points[..., 2], near_m), 1.0)
    u = camera.fx_px * points[..., 0] / safe_depth + camera.width_px / 2
    v = camera.fy_px * points[..., 1] / safe_depth + camera.height_px / 2
    big = 1e9
    col0 = np.floor(np.where(usable, u, big).min(axis=1)) - 1
    col1 = np.ceil(np.where(usable, u, -big).max(axis=1)) + 1
    row0 = np.floor(np.where(usable, v, big).min(axis=1)) - 1
    row1 = np.ceil(np.where(usable, v, -big).max(axis=1)) + 1
    rects = np.stack(
        [
            row0.clip(0, camera.height_px),
            row1.clip(0, camera.height_px),
            col0.clip(0, camera.width_px),
            col1.clip(0, camera.width_px),
        ],
        axis=1,
    ).astype(int)
    visible = front.any(axis=1) & (rects[:, 0] < rects[:, 1]) & (rects[:, 2] < rects[:, 3])
    return rects, visible


def _render_environment(scene: _Scene, frame: int, camera: _PinholeCamera, rays) -> tuple[np.ndarray, ...]:
    """Floor, carpet with lines, walls and ceiling.

    rays: unit world directions, three (H, W). Returns radiance (H, W, 3), depth along the ray in m
    (H, W) and the label, whether the ray meets the carpet, (H, W) bool.
    """
    ray_x, ray_y, ray_z = rays
    px, py, pz = (float(c) for c in scene.camera_position_m[frame])
    half_l, half_w, room_h = scene.room_half_length_m, scene.room_half_width_m, scene.room_height_m
    # Exit distance of each ray from the room: the nearest of floor, ceiling and the two facing walls.
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(ray_z < -1e-6, -pz / ray_z, np.inf)
        t_ceiling = np.where(ray_z > 1e-6, (room_h - pz) / ray_z, np.inf)
        t_wall_x = np.where(ray_x >= 0, np.float32(half_l - px), np.float32(half_l + px)) / np.abs(ray_x)
        t_wall_y = np.where(ray_y >= 0, np.float32(half_w - py), np.float32(half_w + py)) / np.abs(ray_y)
    t_wall = np.minimum(t_wall_x, t_wall_y)
    t_above = np.minimum(t_wall, t_ceiling)
    on_floor = t_floor <= t_above
    depth = np.minimum(t_floor, t_above).astype(np.float32)
    radiance = np.empty((camera.height_px, camera.width_px, 3), dtype=np.float32)
    on_carpet = np.zeros((camera.height_px, camera.width_px), dtype=bool)

    # Work on row bands: rows above the floor's first row never see it and vice versa.
    floor_rows = np.flatnonzero(on_floor.any(axis=1))
    wall_rows = np.flatnonzero(~on_floor.all(axis=1))
    if wall_rows.size:
        rows = slice(0, int(wall_rows[-1]) + 1)
        t_hit = np.where(on_floor[rows], 0.0, t_above[rows])
        hit_x, hit_y, hit_z = px + t_hit * ray_x[rows], py + t_hit * ray_y[rows], pz + t_hit * ray_z[rows]
        along = _wall_coordinate_m(hit_x, hit_y, t_wall_x[rows] <= t_wall_y[rows], half_l, half_w)
        radiance[rows] = _sample_texture(scene.wall_atlas, along, room_h - hit_z, (0.0, 0.0), WALL_TEXEL_M)
        on_ceiling = ~on_floor[rows] & (t_ceiling[rows] <= t_wall[rows])
        if on_ceiling.any():
            # Rows of light panels in a plain ceiling.
            panels = (np.abs(np.mod(hit_x, 3.0) - 1.5) < 0.4) & (np.abs(np.mod(hit_y, 2.0) - 1.0) < 0.2)
            ceiling = scene.ceiling_rgb * np.where(panels, 3.0, 1.0)[..., None]
            radiance[rows] = np.where(on_ceiling[..., None], ceiling, radiance[rows])
    if floor_rows.size:
        rows = slice(int(floor_rows[0]), camera.height_px)
        ground, on_carpet[rows] = _render_ground(scene, frame, camera, rays, rows, t_floor[rows], on_floor[rows])
        cv2.copyTo(ground, on_floor[rows].view(np.uint8), radiance[rows])
    return radiance, depth, on_carpet


def _render_ground(
    scene: _Scene, frame: int, camera: _PinholeCamera, rays, rows: slice, t_floor: np.ndarray, on_floor: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Radiance (h, W, 3) of the floor seen in image rows `rows`, and whether it is carpet, (h, W) bool.

    t_floor and on_floor are (h, W): the distance to the floor along each ray and whether it is seen.
    """
    ray_x, ray_y, ray_z = (ray[rows] for ray in rays)
    px, py, pz = (float(c) for c in scene.camera_position_m[frame])
    t_ground = np.where(on_floor, t_floor, 0.0).astype(np.float32)
    ground_x, ground_y = px + t_ground * ray_x, py + t_ground * ray_y
    on_carpet = on_floor & (np.abs(ground_x) <= CARPET_HALF_LENGTH_M) & (np.abs(ground_y) <= CARPET_HALF_WIDTH_M)

    # A pixel's ground footprint: the Jacobian of the ground point w.r.t. pixel (u, v). With the
    # unnormalised ray d(u, v) = R (x/fx, y/fy, 1), dg/du = t' (R[:, 0]/fx - d R[2, 0]/(fx d_z)).
    rotation = scene.camera_rotation[frame]
    du = [float(c) for c in rotation[:, 0] / camera.fx_px]
    dv = [float(c) for c in rotation[:, 1] / camera.fy_px]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = t_ground / camera.ray_norm[rows]
        slope_x = np.where(on_floor, ray_x / ray_z, 0.0).astype(np.float32)
        slope_y = np.where(on_floor, ray_y / ray_z, 0.0).astype(np.float32)
    jxu, jyu = scale * (du[0] - slope_x * du[2]), scale * (du[1] - slope_y * du[2])
    jxv, jyv = scale * (dv[0] - slope_x * dv[2]), scale * (dv[1] - slope_y * dv[2])
    g_xx, g_yy, g_xy = jxu * jxu + jxv * jxv, jyu * jyu + jyv * jyv, jxu * jyu + jxv * jyv

    carpet_origin = (-CARPET_HALF_LENGTH_M, -CARPET_HALF_WIDTH_M)
    line_dist, n_xx, n_yy, n_xy = _planes(
        _sample_texture(
            _field_line_texture(), ground_x, ground_y, carpet_origin, LINE_TEXEL_M, (_LINE_FIELD_CAP_M, 1, 0, 0)
        )
    )
    line_footprint = np.sqrt(np.maximum(n_xx * g_xx + n_yy * g_yy + 2 * n_xy * g_xy, 0.0))
    line_cover = _box_coverage(line_dist, LINE_WIDTH_M / 2, line_footprint)
    carpet_cover = _box_coverage(ground_x, CARPET_HALF_LENGTH_M, np.sqrt(g_xx)) * _box_coverage(
        ground_y, CARPET_HALF_WIDTH_M, np.sqrt(g_yy)
    )
    shadow = _shadow_factor(scene, frame, camera, rows, ground_x, ground_y)

    # Blend per colour plane: contiguous planes are several times faster than broadcasting.
    *carpet_rgb, light = _planes(
        _sample_texture(scene.carpet_texture, ground_x, ground_y, _CARPET_TEXTURE_ORIGIN_M, CARPET_TEXEL_M)
    )
    floor_origin = (-scene.room_half_length_m, -scene.room_half_width_m)
    floor_rgb = _planes(_sample_texture(scene.floor_texture, ground_x, ground_y, floor_origin, FLOOR_TEXEL_M))
    planes = []
    for carpet, floor, line_value in zip(carpet_rgb, floor_rgb, scene.line_rgb, strict=True):
        lit_carpet = carpet + line_cover * (light * float(line_value) - carpet)
        planes.append((floor + carpet_cover * (lit_carpet - floor)) * shadow)
    return cv2.merge(planes), on_carpet


def _box_coverage(offset_m: np.ndarray, half_width_m: float, footprint_m: np.ndarray) -> np.ndarray:
    """Fraction of a pixel's ground footprint inside [-half_width, half_width]; shapes broadcast.

    The pixel is a box of `footprint_m` centred at `offset_m`, so thin lines far away correctly
    dim to width/footprint instead of flickering on and off.
    """
    footprint_m = np.maximum(footprint_m, 1e-5)
    low = np.maximum(offset_m - 0.5 * footprint_m, -half_width_m)
    high = np.minimum(offset_m + 0.5 * footprint_m, half_width_m)
    return np.clip((high - low) / footprint_m, 0.0, 1.0)


def _shadow_factor(
    scene: _Scene, frame: int, camera: _PinholeCamera, rows: slice, ground_x: np.ndarray, ground_y: np.ndarray
) -> np.ndarray:
    """Soft contact shadows of robots, people and the ball on the ground seen in `rows`, (h, W) in (0, 1]."""
    factor = np.ones_like(ground_x)
    rects, visible = _screen_rects(
        scene.shadow_corners_m[frame], scene.camera_position_m[frame], scene.camera_rotation[frame], camera
    )
    for k in np.flatnonzero(visible):
        r0, r1, c0, c1 = rects[k]
        r0, r1 = max(r0 - rows.start, 0), max(r1 - rows.start, 0)
        if r0 >= r1:
            continue
        cx, cy = (float(c) for c in scene.shadow_centre_xy_m[frame, k])
        dist_sq = (ground_x[r0:r1, c0:c1] - cx) ** 2 + (ground_y[r0:r1, c0:c1] - cy) ** 2
        darkening = float(scene.shadow_strength[k]) * np.exp(dist_sq * float(-0.5 / scene.shadow_radius_m[k] ** 2))
        factor[r0:r1, c0:c1] *= 1.0 - darkening
    return factor


def _draw_box(box: _Box, frame: int, rect, scene: _Scene, rays, radiance: np.ndarray, depth: np.ndarray) -> None:
    """Ray-cast one box inside its pixel rect into radiance (H, W, 3) and depth (H, W), in place."""
    px, py, pz = (float(c) for c in scene.camera_position_m[frame])
    cx, cy = (float(c) for c in box.centre_xy_m[frame])
    yaw = float(box.yaw_rad[frame])
    hx, hy = box.half_size_m
    z0, z1 = box.z_range_m
    r0, r1, c0, c1 = rect
    dx, dy, dz = (ray[r0:r1, c0:c1] for ray in rays)
    # Slab test in the box's own frame, where it is axis-aligned.
    cos_y, sin_y = math.cos(yaw), math.sin(yaw)
    ox, oy = cos_y * (px - cx) + sin_y * (py - cy), -sin_y * (px - cx) + cos_y * (py - cy)
    lx, ly = cos_y * dx + sin_y * dy, -sin_y * dx + cos_y * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        tx0, tx1 = (-hx - ox) / lx, (hx - ox) / lx
        ty0, ty1 = (-hy - oy) / ly, (hy - oy) / ly
        tz0, tz1 = (z0 - pz) / dz, (z1 - pz) / dz
    near_x, near_y, near_z = np.minimum(tx0, tx1), np.minimum(ty0, ty1), np.minimum(tz0, tz1)
    t_enter = np.maximum(np.maximum(near_x, near_y), near_z)
    t_exit = np.minimum(np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1)), np.maximum(tz0, tz1))
    region_depth = depth[r0:r1, c0:c1]
    hit = (t_enter <= t_exit) & (t_enter > 0) & (t_enter < region_depth)
    if not hit.any():
        return
    t_hit = t_enter[hit]
    hit_z = pz + t_hit * dz[hit]
    near_x, near_y, near_z = near_x[hit], near_y[hit], near_z[hit]
    face_x = near_x >= np.maximum(near_y, near_z)
    face_y = ~face_x & (near_y >= near_z)
    face_z = ~face_x & ~face_y

    face_tops, face_rgb = box.face_bands
    side_tops, side_rgb = box.side_bands
    face_colour = face_rgb[np.searchsorted(face_tops, hit_z).clip(0, len(face_tops) - 1)]
    side_colour = side_rgb[np.searchsorted(side_tops, hit_z).clip(0, len(side_tops) - 1)]
    albedo = np.where(face_x[:, None], face_colour, np.where(face_z[:, None], box.top_rgb, side_colour))
    # Lambert shading with the face's outward normal (the one facing the ray).
    sign_x, sign_y = -np.sign(lx[hit]), -np.sign(ly[hit])
    normal_x = np.where(face_x, sign_x * cos_y, np.where(face_y, -sign_y * sin_y, 0.0))
    normal_y = np.where(face_x, sign_x * sin_y, np.where(face_y, sign_y * cos_y, 0.0))
    normal_z = np.where(face_z, -np.sign(dz[hit]), 0.0)
    lighting = scene.lighting
    light_dir = lighting.light_direction
    lambert = np.maximum(normal_x * light_dir[0] + normal_y * light_dir[1] + normal_z * light_dir[2], 0.0)
    shade = (lighting.ambient + (1 - lighting.ambient) * lambert) * float(scene.floodlights.at(cx, cy))
    colour = albedo * shade[:, None]
    region = radiance[r0:r1, c0:c1]
    if box.alpha >= 1.0:
        region[hit] = colour
        region_depth[hit] = t_hit
    else:
        behind = region[hit]
        region[hit] = behind + box.alpha * (colour - behind)


def _draw_ball(scene: _Scene, frame: int, rect, rays, radiance: np.ndarray, depth: np.ndarray) -> None:
    """Ray-cast the ball (white, black pentagons) inside its pixel rect into radiance and depth, in place."""
    centre = scene.ball.centre_m[frame]
    ox, oy, oz = (float(c) for c in scene.camera_position_m[frame] - centre)
    r0, r1, c0, c1 = rect
    dx, dy, dz = (ray[r0:r1, c0:c1] for ray in rays)
    b = ox * dx + oy * dy + oz * dz
    disc = b * b - (ox * ox + oy * oy + oz * oz - BALL_RADIUS_M**2)
    t_hit = -b - np.sqrt(np.maximum(disc, 0.0))
    region_depth = depth[r0:r1, c0:c1]
    hit = (disc > 0) & (t_hit > 0) & (t_hit < region_depth)
    if not hit.any():
        return
    t = t_hit[hit]
    normal = np.column_stack([ox + t * dx[hit], oy + t * dy[hit], oz + t * dz[hit]]) / BALL_RADIUS_M
    body_normal = normal @ scene.ball.orientation[frame].astype(np.float32)
    patch = (body_normal @ _PENTAGON_DIRECTIONS.T).max(axis=1) > _PENTAGON_COS
    albedo = np.where(patch, 0.08, 0.93)
    lighting = scene.lighting
    lambert = np.maximum(normal @ lighting.light_direction, 0.0)
    shade = (lighting.ambient + (1 - lighting.ambient) * lambert) * float(scene.floodlights.at(centre[0], centre[1]))
    radiance[r0:r1, c0:c1][hit] = (albedo * shade)[:, None]
    region_depth[hit] = t


class _SensorNoise:
    """Unit Gaussian noise images: random crops of a per-sequence bank, far cheaper than fresh draws."""

    _MARGIN_PX = 32

    def __init__(self, rng: np.random.Generator, height_px: int, width_px: int):
        self._rng = rng
        self._shape = (height_px, width_px)
        self._bank = rng.standard_normal((height_px + self._MARGIN_PX, width_px + self._MARGIN_PX, 3), dtype=np.float32)

    def sample(self) -> tuple[np.ndarray, float]:
        """A fresh crop (H, W, 3) float32 of the bank, and a random sign to apply to it."""
        top, left = (int(offset) for offset in self._rng.integers(0, self._MARGIN_PX + 1, size=2))
        sign = 1.0 if self._rng.random() < 0.5 else -1.0
        return self._bank[top : top + self._shape[0], left : left + self._shape[1]], sign


def _apply_sensor(scene: _Scene, frame: int, camera: _PinholeCamera, radiance: np.ndarray, noise: _SensorNoise):
    """Exposure, light gradient, vignette, blur, noise and YUV422 chroma: radiance (H, W, 3) -> RGB (H, W, 3) uint8."""
    lighting = scene.lighting
    grad_u, grad_v = (float(g) for g in lighting.gradient_uv[frame])
    radius_sq = (camera.image_u * camera.image_u + camera.image_v * camera.image_v) * 0.5
    exposure = (1 + grad_u * camera.image_u + grad_v * camera.image_v) * (1 - lighting.vignette_strength * radius_sq)
    exposure *= float(lighting.gain[frame])
    image = cv2.multiply(radiance, cv2.merge([exposure * float(c) for c in lighting.colour_cast_rgb]))
    scale = camera.width_px / 320
    image = cv2.GaussianBlur(image, (0, 0), lighting.blur_sigma_px_at_320 * scale)
    # Motion blur from the head turning during the exposure (a fraction of the inter-frame motion).
    yaw_rate_rad, pitch_rate_rad = scene.camera_rate_rad_per_frame[frame]
    blur_u = int(round(0.12 * yaw_rate_rad * camera.fx_px))
    blur_v = int(round(0.12 * pitch_rate_rad * camera.fy_px))
    if blur_u > 1 or blur_v > 1:
        image = cv2.blur(image, (max(blur_u, 1), max(blur_v, 1)))
    # Shot noise grows with the signal, read noise does not.
    sigma = np.sqrt(lighting.shot_noise * np.maximum(image, 0.0) + lighting.read_noise**2)
    unit_noise, sign = noise.sample()
    sigma *= unit_noise
    image = image + sigma if sign > 0 else image - sigma
    np.clip(image, 0.0, 1.0, out=image)
    # The Nao delivers YUV422: horizontal pixel pairs share their chroma.
    luma, red_diff, blue_diff = _planes(cv2.cvtColor(image, cv2.COLOR_RGB2YCrCb))
    pair_size = (max(camera.width_px // 2, 1), camera.height_px)
    full_size = (camera.width_px, camera.height_px)
    shared = [
        cv2.resize(
            cv2.resize(diff, pair_size, interpolation=cv2.INTER_AREA), full_size, interpolation=cv2.INTER_NEAREST
        )
        for diff in (red_diff, blue_diff)
    ]
    image = cv2.cvtColor(cv2.merge([luma, *shared]), cv2.COLOR_YCrCb2RGB)
    np.clip(image, 0.0, 1.0, out=image)
    return cv2.convertScaleAbs(image, alpha=255.0)


def _render_frame(
    scene: _Scene, frame: int, camera: _PinholeCamera, noise: _SensorNoise
) -> tuple[np.ndarray, np.ndarray]:
    """One camera frame: RGB image (H, W, 3) uint8 and label (H, W) uint8 in {0, 255}."""
    position, rotation = scene.camera_position_m[frame], scene.camera_rotation[frame]
    rays = _world_rays(camera, rotation)
    radiance, depth, on_carpet = _render_environment(scene, frame, camera, rays)
    rects, visible = _screen_rects(scene.box_corners_m[frame], position, rotation, camera)
    translucent = []
    for k in np.flatnonzero(visible):
        box = scene.boxes[k]
        if box.alpha < 1.0:
            translucent.append(k)
        else:
            _draw_box(box, frame, rects[k], scene, rays, radiance, depth)
    ball_rects, ball_visible = _screen_rects(scene.ball.corners_m(frame), position, rotation, camera)
    if ball_visible[0]:
        _draw_ball(scene, frame, ball_rects[0], rays, radiance, depth)
    for k in translucent:
        _draw_box(scene.boxes[k], frame, rects[k], scene, rays, radiance, depth)
    image = _apply_sensor(scene, frame, camera, radiance, noise)
    label = np.where(on_carpet, np.uint8(TARGET_VALUE), np.uint8(BACKGROUND_VALUE))
    return image, label


def _write_png(path: pathlib.Path, image: np.ndarray) -> None:
    """Write (H, W) or (H, W, 3) BGR uint8 as PNG, tuned for speed (sensor noise defeats deflate anyway)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    if not cv2.imwrite(str(path), image, params):
        raise OSError(f"could not write {path}")


def _render_sequence(
    seed: int,
    index: int,
    frames: int,
    camera: _PinholeCamera,
    out_dir: pathlib.Path,
    writer: ThreadPoolExecutor,
    stop: threading.Event,
) -> tuple[dict, list[Future]]:
    """Render sequence `index` into out_dir, handing the PNGs to `writer`; gives up once `stop` is set.

    Returns the sequence's description for the metadata and the pending writes.
    """
    scene = _sample_scene(seed, index, frames)
    noise = _SensorNoise(np.random.default_rng([seed, index, 2]), camera.height_px, camera.width_px)
    frames_dir, labels_dir = out_dir / "frames", out_dir / "labels"
    frames_dir.mkdir(parents=True)
    labels_dir.mkdir()
    pending, target_px = [], 0
    for frame in range(frames):
        if stop.is_set():
            raise _Cancelled
        image, label = _render_frame(scene, frame, camera, noise)
        stem = f"{frame:06d}"
        pending.append(writer.submit(_write_png, frames_dir / f"{stem}.png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR)))
        pending.append(writer.submit(_write_png, labels_dir / f"{stem}.png", label))
        target_px += np.count_nonzero(label)
    fraction = target_px / (frames * camera.width_px * camera.height_px)
    return {
        "name": out_dir.name,
        "num_frames": frames,
        "target_fraction": round(fraction, 4),
        **scene.description,
    }, pending


class _Cancelled(Exception):
    """Raised in a render thread after another one failed."""


def _render_all(params: dict, camera: _PinholeCamera, staging: pathlib.Path) -> list[dict]:
    """Render every sequence into staging; returns their descriptions in order.

    Sequences are independent (own random streams), so they render in parallel threads (numpy and
    OpenCV release the GIL) while another thread encodes the PNGs. The first failure stops the
    others and is re-raised once every thread has finished, so nothing writes into staging after.
    """
    _field_line_texture()  # build the shared cache once, not in every thread
    stop = threading.Event()
    workers = max(1, min(_RENDER_THREADS, os.cpu_count() or 1, params["num_sequences"]))
    with ThreadPoolExecutor(max_workers=1) as writer, ThreadPoolExecutor(max_workers=workers) as renderers:
        futures = [
            renderers.submit(
                _render_sequence,
                params["seed"],
                index,
                params["frames_per_sequence"],
                camera,
                staging / f"seq_{index:03d}",
                writer,
                stop,
            )
            for index in range(params["num_sequences"])
        ]
        try:
            results = [future.result() for future in futures]
            for _, writes in results:
                for write in writes:
                    write.result()
        except BaseException:
            stop.set()
            for future in futures:
                future.cancel()
            raise
    return [description for description, _ in results]


# ---------------------------------------------------------------------------------------------
# Public API


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def _parameters(num_sequences, frames_per_sequence, width, height, seed) -> dict:
    return {
        "num_sequences": _check_int("num_sequences", num_sequences, 1),
        "frames_per_sequence": _check_int("frames_per_sequence", frames_per_sequence, 1),
        "width": _check_int("width", width, 16),
        "height": _check_int("height", height, 16),
        "seed": _check_int("seed", seed, 0),
    }


def _read_metadata(root: pathlib.Path) -> dict | None:
    try:
        metadata = json.loads((root / METADATA_FILE).read_text())
    except (OSError, ValueError):
        return None
    return metadata if isinstance(metadata, dict) else None


def _is_current(root: pathlib.Path, params: dict) -> bool:
    metadata = _read_metadata(root)
    return metadata is not None and metadata.get("version") == SYNTHETIC_VERSION and metadata.get("params") == params


def generate_synthetic_spl(
    root: str | os.PathLike,
    *,
    num_sequences: int = 12,
    frames_per_sequence: int = 48,
    width: int = 320,
    height: int = 240,
    seed: int = 0,
) -> pathlib.Path:
    """Write the dataset under root and return root.

    Layout: `<root>/seq_NNN/frames/NNNNNN.png` (8-bit RGB), `<root>/seq_NNN/labels/NNNNNN.png`
    (8-bit, 255 = carpet, 0 = background) and `<root>/dflow_synthetic.json` (parameters, version,
    per-sequence notes). A root already holding this version with the same parameters is returned
    as is. Otherwise everything is rendered into a temporary sibling folder that is then renamed to
    root, so root is never half-written and a failure leaves nothing behind; an outdated synthetic
    set at root is replaced, any other non-empty folder is refused with FileExistsError.

    Raises ValueError naming the argument when a count is not a positive integer, width or height
    is below 16, or seed is negative.
    """
    params = _parameters(num_sequences, frames_per_sequence, width, height, seed)
    root = pathlib.Path(root)
    if _is_current(root, params):
        return root
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and _read_metadata(root) is None:
        raise FileExistsError(f"{root} is a non-empty folder without {METADATA_FILE}; refusing to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.tmp-", dir=root.parent))
    try:
        camera = _pinhole_camera(params["width"], params["height"])
        sequences = _render_all(params, camera, staging)
        metadata = {
            "generator": "dflow.data.synthetic.generate_synthetic_spl",
            "version": SYNTHETIC_VERSION,
            "params": params,
            "camera": {
                "hfov_deg": HFOV_DEG,
                "vfov_deg": VFOV_DEG,
                "fx_px": camera.fx_px,
                "fy_px": camera.fy_px,
                "height_m": CAMERA_HEIGHT_M,
            },
            "label": {
                "target": TARGET_VALUE,
                "background": BACKGROUND_VALUE,
                "definition": "the pixel's ray meets the carpet rectangle on the ground plane (objects ignored)",
            },
            "field": {
                "length_m": FIELD_LENGTH_M,
                "width_m": FIELD_WIDTH_M,
                "border_strip_m": BORDER_STRIP_M,
                "line_width_m": LINE_WIDTH_M,
            },
            "mean_target_fraction": round(float(np.mean([s["target_fraction"] for s in sequences])), 4),
            "sequences": sequences,
        }
        (staging / METADATA_FILE).write_text(json.dumps(metadata, indent=2) + "\n")
        _move_into_place(staging, root, params)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return root


def _move_into_place(staging: pathlib.Path, root: pathlib.Path, params: dict) -> None:
    """Rename the finished staging folder to root, replacing an outdated synthetic set there."""
    try:
        os.replace(staging, root)
        return
    except OSError:
        if not root.is_dir():
            raise
    if _is_current(root, params):
        # Another process finished the same data set first: keep theirs.
        shutil.rmtree(staging, ignore_errors=True)
        return
    retired = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.old-", dir=root.parent))
    os.replace(root, retired / "data")
    os.replace(staging, root)
    shutil.rmtree(retired, ignore_errors=True)


__all__ = ["SYNTHETIC_VERSION", "generate_synthetic_spl"]
