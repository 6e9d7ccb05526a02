"""A procedural RoboCup SPL benchmark: a Nao's head-camera view of a soccer field, with weak and exact labels.

The real task (segmenting the field carpet in a walking robot's camera stream) has no freely
redistributable data set, so this module renders a stand-in that mirrors the paper's data set and
exercises the same difficulties:

* Table. The 20 sequences follow the paper's Table "Dataset Information" (DATASET_TABLE): in that
  order, each with its frame count, location, lighting, body motion and recording type, and each
  row drives its scene. `scale` scales the frame counts, never below MIN_FRAMES so that every
  sequence yields clips of up to 8 frames: scale=1 renders the table's counts (2,585 frames), except
  that its three rows of 5, 6 and 7 frames are padded to 8 (2,591 in all).
* Venues. The location picks the surroundings, shared by every sequence recorded there: a German
  competition hall (sports floor, banners, audience), the UNSW lab (low ceiling, desks,
  whiteboards, windows), a dark Sydney convention venue (drapes, spectators) or an outdoor Sydney
  site where trees, buildings and fences stand in front of the sky instead of walls.
* Geometry. A pinhole camera with the Nao V6 top camera's field of view (56.3 x 43.7 deg) sits
  about 0.5 m above the ground. A Static robot stands while its head pans and tilts slowly; a
  Dynamic one walks (drift, bob and sway) while the head scans faster or tracks the ball, so
  consecutive frames differ a little and a sequence sweeps from mostly-field to mostly-background
  views. Every pixel's ray is cast into the venue: floor, walls or backdrop, ceiling or sky.
* Field. The SPL carpet (9 m x 6 m field plus a 0.7 m border strip) carries 5 cm white lines drawn
  in ground coordinates, so they are perspective-correct, and box-filtered by each pixel's ground
  footprint, so far lines fade instead of aliasing. The artificial grass has grain, mottling, seams
  and mowing stripes (bands across the field length whose pile leans alternately, so their
  lightness flips with the viewing direction), and it reflects lamps and the sun as white glare.
* Lighting. Constant rows are evenly lit at a low, medium or high level; Uneven(medium) has pools
  under a few lamps; Extremely uneven has sunlight falling through windows in bright panes across
  a dim carpet; Night is dark with the pools of four floodlight masts; Morning(uneven) has a low
  sun, a brightness gradient, the long shadow of the tree line and strong glare.
* Recording. Single-testing has no robot on the field but the camera's own (maybe a ball, maybe a
  team member on the border strip), Multi-testing several robots, Game ten robots of two teams
  chasing a kicked ball with referees on the border strip. Robots in jerseys, people, benches and
  tables are vertical boxes, the ball a patterned sphere, the goals posts, bars and translucent
  nets; all are ray-cast and z-buffered, so they occlude the field and each other. Robots and
  people cast soft shadows.
* Distractors. Off-field floors (sometimes green: a green sports floor, a lawn), posters, benches,
  trees and audience, so colour alone does not separate field from background.
* Sensor. Per frame the scene light flickers a little; a slow auto-exposure meters the view and
  partly compensates (a view of the bright sky darkens the field, night stays darker than a bright
  hall); the white balance wanders; then a light gradient that turns with the head, vignetting,
  optical blur, motion blur along the head's image motion (longer exposures in the dark), shot and
  read noise amplified by the gain, and the Nao's YUV422 chroma subsampling.

Two labels per frame, both 0/255:

* `labels/` is deliberately weak, as in the paper: 255 wherever a pixel's ray meets the carpet
  rectangle on the ground plane, i.e. the carpet polygon as the camera sees it, including the lines
  and the robots, ball, goals and people standing in front of carpet.
* `exact/` is the field actually visible: the pixels whose rendered surface is the carpet itself
  (lines and shadows included, every object excluded, goal nets too). It is a subset of `labels/`
  and equal to it wherever nothing stands in front of the carpet.

Everything is vectorised numpy/OpenCV and deterministic given the seed: sequence `i` depends only
on `(seed, i)` and its frame count, not on the other sequences; its scene does not depend on the
resolution (only the auto-exposure's metering sees the rendered pixels).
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
from dataclasses import asdict, dataclass
from functools import lru_cache
from numbers import Real

import cv2
import numpy as np

from dflow.data.staging import METADATA_FILE, check_int, is_current, move_into_place, read_metadata

SYNTHETIC_VERSION = 3

FRAMES_DIR = "frames"
LABELS_DIR = "labels"
EXACT_DIR = "exact"
TARGET_VALUE = 255
BACKGROUND_VALUE = 0


# ---------------------------------------------------------------------------------------------
# The paper's Table "Dataset Information"


@dataclass(frozen=True)
class SequenceSpec:
    """One row of the paper's Table "Dataset Information"; `frames` is the sequence's frame count there."""

    frames: int
    location: str
    lighting: str
    motion: str
    recording: str


DATASET_TABLE: tuple[SequenceSpec, ...] = tuple(
    SequenceSpec(*row)
    for row in (
        (19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing"),
        (19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing"),
        (19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing"),
        (5, "Indoor(Germany)", "Constant(high)", "Static", "Single-testing"),
        (6, "Indoor(Germany)", "Constant(high)", "Static", "Single-testing"),
        (19, "Indoor(Germany)", "Constant(low)", "Dynamic", "Single-testing"),
        (7, "Indoor(Germany)", "Constant(low)", "Dynamic", "Game"),
        (259, "Indoor(UNSW)", "Constant(medium)", "Dynamic", "Single-testing"),
        (199, "Outdoor(Sydney)", "Night", "Static", "Single-testing"),
        (121, "Indoor(UNSW)", "Uneven(medium)", "Dynamic", "Single-testing"),
        (271, "Indoor(UNSW)", "Uneven(medium)", "Dynamic", "Multi-testing"),
        (113, "Indoor(UNSW)", "Uneven(medium)", "Dynamic", "Multi-testing"),
        (68, "Outdoor(Sydney)", "Night", "Static", "Single-testing"),
        (119, "Outdoor(Sydney)", "Night", "Static", "Single-testing"),
        (298, "Indoor(Sydney)", "Constant(low)", "Dynamic", "Multi-testing"),
        (251, "Outdoor(Sydney)", "Morning(uneven)", "Static", "Single-testing"),
        (210, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Single-testing"),
        (181, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Single-testing"),
        (213, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Multi-testing"),
        (188, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Multi-testing"),
    )
)

# Every sequence keeps at least this many frames, so clips of up to 8 frames exist in each.
MIN_FRAMES = 8

_LOCATIONS = ("Indoor(Germany)", "Indoor(UNSW)", "Indoor(Sydney)", "Outdoor(Sydney)")
_LOCATION_SLUGS = dict(
    zip(_LOCATIONS, ("indoor_germany", "indoor_unsw", "indoor_sydney", "outdoor_sydney"), strict=True)
)
_LIGHTING_SLUGS = {
    "Constant(low)": "low",
    "Constant(medium)": "medium",
    "Constant(high)": "high",
    "Uneven(medium)": "uneven",
    "Extremely uneven": "extreme",
    "Night": "night",
    "Morning(uneven)": "morning",
}
SEQUENCE_NAMES: tuple[str, ...] = tuple(
    f"seq_{i:02d}_{_LOCATION_SLUGS[s.location]}_{_LIGHTING_SLUGS[s.lighting]}_{s.motion.lower()}"
    for i, s in enumerate(DATASET_TABLE)
)


# The split written as splits.yaml (table rows). Each held-out sequence has a sibling of the same
# location and lighting in training, and the table's one-of-a-kind rows (7, 14, 15) train, so val
# and test measure generalisation to new recordings of known conditions, not to an unseen venue.
SPLIT_ROWS: dict[str, tuple[int, ...]] = {
    "train": (0, 3, 4, 5, 6, 7, 8, 9, 14, 15, 16, 19),
    "val": (2, 11, 13, 18),
    "test": (1, 10, 12, 17),
}


def sequence_frame_counts(scale: float = 0.25) -> tuple[int, ...]:
    """Frames of each sequence at `scale`: max(min(MIN_FRAMES, count), round(count * scale)) per row.

    Python's round (halves to even). A scaled-down sequence keeps MIN_FRAMES so it can still give
    clips, but never more than the table's own count, so scale=1 gives the table exactly (2,585).
    """
    scale = _check_scale(scale)
    return tuple(max(min(MIN_FRAMES, spec.frames), round(spec.frames * scale)) for spec in DATASET_TABLE)


# ---------------------------------------------------------------------------------------------
# Constants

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
ILLUMINANCE_TEXEL_M = 0.1
# Outdoor backdrops and grounds are far away and large: coarser texels cost nothing visible.
INDOOR_FLOOR_TEXEL_M = 0.04
OUTDOOR_FLOOR_TEXEL_M = 0.08
INDOOR_WALL_TEXEL_M = 0.03
OUTDOOR_WALL_TEXEL_M = 0.08
# Outdoors the room's "ceiling" is this high: rays leaving through it see the sky.
SKY_HEIGHT_M = 500.0
_LINE_FIELD_CAP_M = 1.0
_CARPET_TEXTURE_ORIGIN_M = (-CARPET_HALF_LENGTH_M - CARPET_TEXEL_M, -CARPET_HALF_WIDTH_M - CARPET_TEXEL_M)

# Glare lobe of the grass: angular spread in azimuth (rad) and in the sine of the elevation.
_GLARE_AZIMUTH_RAD = math.radians(7)
_GLARE_ELEVATION = 0.25

# Auto-exposure: the gain that would bring the metered mean to the target, raised to STRENGTH < 1
# because the Nao's AE (and the recordings) leave dark venues dark, approached at RATE per frame.
_AE_TARGET = 0.4
_AE_STRENGTH = 0.5
_AE_RATE = 0.35
_AE_GAIN_LIMITS = (0.55, 2.0)

# Sequences are re-drawn until their views mix field and background; judged on a coarse raster
# so that the accepted scene does not depend on the requested resolution.
_PLAN_WIDTH_PX = 64
_PLAN_HEIGHT_PX = 48
_MAX_PLAN_ATTEMPTS = 200
_RENDER_THREADS = 2
# Random streams: sequence i draws from (seed, i, stream), venues from (seed, _VENUE_STREAM, location).
_VENUE_STREAM = 1_000_000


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


def _image_motion(rotations: np.ndarray) -> np.ndarray:
    """Per frame, how far the view centre moves in one frame, in normalised image units (x/z, y/z); (F, 2).

    Central differences of where the neighbouring frames' optical axes land in this frame's image.
    """
    frames = len(rotations)
    motion = np.zeros((frames, 2))
    if frames < 2:
        return motion
    forward = rotations[:, :, 2]
    for t in range(frames):
        before, after = max(t - 1, 0), min(t + 1, frames - 1)
        ends = forward[[before, after]] @ rotations[t]  # the neighbours' axes in this camera's frame
        projected = ends[:, :2] / np.maximum(ends[:, 2:], 1e-3)
        motion[t] = (projected[1] - projected[0]) / (after - before)
    return motion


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


def _make_carpet_albedo(rng: np.random.Generator, carpet_rgb: np.ndarray) -> np.ndarray:
    """Unlit artificial grass over the carpet rectangle at CARPET_TEXEL_M, (rows, cols, 3) float32."""
    grid_x, _ = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, CARPET_TEXEL_M)
    rows, cols = grid_x.shape
    # Mottling (worn and matted patches) in brightness and slightly in hue, plus texel grain.
    brightness = 1.0 + 0.05 * _smooth_noise(rng, rows, cols, 40) + 0.04 * _smooth_noise(rng, rows, cols, 8)
    tint = 0.03 * _smooth_noise(rng, rows, cols, 60)
    grain = 1.0 + 0.05 * rng.standard_normal((rows, cols)).astype(np.float32)
    albedo = carpet_rgb[None, None, :] * (brightness * grain)[..., None]
    albedo[..., 0] += tint * carpet_rgb[1]
    albedo[..., 2] -= tint * carpet_rgb[1]
    # Carpet strips are laid along the field length; their seams show as faint bands.
    strip_rows = rng.uniform(0.9, 1.1) / CARPET_TEXEL_M
    seam = np.abs(((np.arange(rows) / strip_rows) % 1.0) - 0.5) > 0.49
    albedo[seam] *= 0.93
    return np.clip(albedo, 0.0, 1.0).astype(np.float32)


def _light_carpet(albedo: np.ndarray, illuminance: _Illuminance) -> np.ndarray:
    """Lit carpet, (rows, cols, 4) float32 from the albedo (rows - 2, cols - 2, 3).

    Channels 0..2 are the lit carpet colour, channel 3 the illuminance (to light the lines with).
    The texture extends one texel beyond the carpet: its corner is at _CARPET_TEXTURE_ORIGIN_M.
    """
    grid_x, grid_y = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, CARPET_TEXEL_M)
    light = illuminance.at(grid_x, grid_y)[..., 0]
    texture = np.dstack([albedo * light[..., None], light]).astype(np.float32)
    # One replicated texel all round, so lookups at the carpet edge never blend with the outside.
    return np.pad(texture, ((1, 1), (1, 1), (0, 0)), mode="edge")


# Per location: the kinds of floor around the carpet and how likely each is.
_FLOOR_KINDS = {
    "Indoor(Germany)": (("sports floor", "wood", "green sports floor"), (0.45, 0.35, 0.2)),
    "Indoor(UNSW)": (("concrete", "grey lino", "dark carpet"), (0.35, 0.4, 0.25)),
    "Indoor(Sydney)": (("dark carpet", "concrete"), (0.7, 0.3)),
    "Outdoor(Sydney)": (("lawn", "paving", "asphalt"), (0.45, 0.35, 0.2)),
}
# How strongly each floor reflects lamps and the sun, relative to the artificial grass.
_FLOOR_GLOSS = {
    "sports floor": 1.2,
    "wood": 1.0,
    "green sports floor": 1.2,
    "concrete": 0.4,
    "grey lino": 0.8,
    "dark carpet": 0.1,
    "lawn": 0.2,
    "paving": 0.3,
    "asphalt": 0.25,
}


def _make_floor_albedo(
    rng: np.random.Generator, location: str, half_length_m: float, half_width_m: float, texel_m: float
) -> tuple[np.ndarray, str]:
    """Unlit floor around the carpet at texel_m, (rows, cols, 3) float32, and its kind."""
    grid_x, grid_y = _texel_grid_m(half_length_m, half_width_m, texel_m)
    rows, cols = grid_x.shape
    kinds, weights = _FLOOR_KINDS[location]
    kind = str(rng.choice(kinds, p=weights))
    if kind == "concrete":
        base = _grey(rng.uniform(0.4, 0.65)) * _hsv_rgb(rng.uniform(20, 60), 0.1, 1.0)
    elif kind == "wood":
        base = _hsv_rgb(rng.uniform(20, 40), rng.uniform(0.35, 0.6), rng.uniform(0.5, 0.8))
    elif kind == "sports floor":
        base = _hsv_rgb(rng.choice([0.0, 15.0, 30.0, 200.0, 215.0]), rng.uniform(0.35, 0.75), rng.uniform(0.4, 0.75))
    elif kind == "dark carpet":
        base = _grey(rng.uniform(0.12, 0.3)) * _hsv_rgb(rng.uniform(200, 260), 0.15, 1.0)
    elif kind == "grey lino":
        base = _grey(rng.uniform(0.5, 0.7)) * _hsv_rgb(rng.uniform(150, 220), 0.08, 1.0)
    elif kind == "lawn":
        base = _hsv_rgb(rng.uniform(70, 100), rng.uniform(0.45, 0.7), rng.uniform(0.3, 0.45))
    elif kind == "paving":
        base = _grey(rng.uniform(0.45, 0.65)) * _hsv_rgb(rng.uniform(25, 45), 0.15, 1.0)
    elif kind == "asphalt":
        base = _grey(rng.uniform(0.15, 0.25))
    else:
        base = _hsv_rgb(rng.uniform(90, 170), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.6))
    shade = (
        1.0 + 0.08 * _smooth_noise(rng, rows, cols, 30) + 0.04 * rng.standard_normal((rows, cols)).astype(np.float32)
    )
    if kind == "wood":
        plank_rows = max(1, int(round(0.12 / texel_m)))
        plank_shade = 1.0 + 0.1 * rng.standard_normal(rows // plank_rows + 1).astype(np.float32)
        shade = shade * np.repeat(plank_shade, plank_rows)[:rows, None]
    elif kind == "lawn":
        # Real grass: clumps, bare and dry patches, much more texture than the carpet.
        shade = shade + 0.15 * _smooth_noise(rng, rows, cols, 6) + 0.1 * rng.standard_normal((rows, cols))
    elif kind == "paving":
        tile_px = max(2, int(round(rng.uniform(0.3, 0.6) / texel_m)))
        joints = (np.arange(rows)[:, None] % tile_px == 0) | (np.arange(cols)[None, :] % tile_px == 0)
        shade = np.where(joints, shade * 0.85, shade)
    texture = np.ascontiguousarray(base[None, None, :] * shade[..., None], dtype=np.float32)
    if kind == "lawn":
        dry = np.clip(_smooth_noise(rng, rows, cols, 25), 0.0, None)[..., None]
        texture += 0.12 * dry * np.array([0.8, 0.5, -0.2], dtype=np.float32)
    if kind in ("wood", "sports floor", "green sports floor") and rng.random() < 0.8:
        # Court markings of other sports: long straight coloured lines.
        width_px = max(1, int(round(0.08 / texel_m)))
        for _ in range(int(rng.integers(2, 7))):
            colour = tuple(float(c) for c in _hsv_rgb(rng.choice([0.0, 50.0, 120.0, 210.0]), 0.8, 0.85))
            if rng.random() < 0.5:
                row = int(rng.integers(0, rows))
                cv2.line(texture, (0, row), (cols - 1, row), colour, width_px)
            else:
                col = int(rng.integers(0, cols))
                cv2.line(texture, (col, 0), (col, rows - 1), colour, width_px)
    return np.clip(texture, 0.0, 1.0).astype(np.float32), kind


def _paint_rect(
    atlas: np.ndarray,
    left_m: float,
    bottom_m: float,
    width_m: float,
    height_m: float,
    value,
    texel_m: float = INDOOR_WALL_TEXEL_M,
) -> None:
    """Fill, in place, a rectangle of a wall atlas given in wall metres (s along the walls, z up)."""
    height_px = atlas.shape[0]
    c0 = int(round(left_m / texel_m))
    c1 = int(round((left_m + width_m) / texel_m))
    r0 = height_px - int(round((bottom_m + height_m) / texel_m))
    r1 = height_px - int(round(bottom_m / texel_m))
    atlas[max(r0, 0) : max(r1, 0), max(c0, 0) : max(c1, 0)] = value


def _paint_wall_feature(
    atlas: np.ndarray,
    emissive: np.ndarray,
    rng: np.random.Generator,
    kinds: tuple[str, ...],
    start_m: float,
    length_m: float,
    height_m: float,
) -> None:
    """One window, door, poster, whiteboard or banner (with lettering) somewhere on a wall, in place.

    Windows go into the emissive layer: they shine with daylight, however the room is lit.
    """
    kind = kinds[int(rng.integers(0, len(kinds)))]
    if kind == "window":
        width, height, bottom = rng.uniform(1.0, 3.0), rng.uniform(0.8, 1.6), rng.uniform(0.9, 2.0)
        colour = _hsv_rgb(rng.uniform(190, 220), rng.uniform(0.05, 0.3), rng.uniform(0.85, 1.0)) * 1.2
    elif kind == "door":
        width, height, bottom = rng.uniform(0.9, 1.8), 2.1, 0.0
        colour = _random_colour(rng) * 0.6
    elif kind == "poster":
        width, height, bottom = rng.uniform(0.5, 1.5), rng.uniform(0.7, 1.2), rng.uniform(0.8, 1.6)
        colour = _random_colour(rng)
    elif kind == "whiteboard":
        width, height, bottom = rng.uniform(1.2, 3.0), rng.uniform(0.9, 1.2), rng.uniform(0.8, 1.0)
        colour = _grey(rng.uniform(0.85, 0.95))
    else:
        width, height, bottom = rng.uniform(2.0, 5.0), rng.uniform(0.4, 0.8), rng.uniform(1.5, 2.5)
        colour = _random_colour(rng)
    height = max(min(height, height_m - bottom - 0.05), 0.1)
    left = start_m + rng.uniform(0.0, max(length_m - width, 0.1))
    if kind == "window":
        _paint_rect(atlas, left - 0.05, bottom - 0.05, width + 0.1, height + 0.1, _grey(0.15))
        _paint_rect(emissive, left, bottom, width, height, colour)
        # Mullions split the glass into panes.
        for k in range(1, int(rng.integers(2, 5))):
            _paint_rect(emissive, left + k * width / 4 - 0.03, bottom, 0.06, height, 0.0)
        return
    _paint_rect(atlas, left, bottom, width, height, colour)
    if kind in ("poster", "banner", "whiteboard"):
        ink = np.clip(1.0 - colour, 0.05, 0.95) if kind != "whiteboard" else _hsv_rgb(rng.uniform(200, 240), 0.6, 0.3)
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


def _wall_layout_m(half_length_m: float, half_width_m: float) -> tuple[list[float], np.ndarray]:
    """Lengths (4,) of the walls x=+L, y=+W, x=-L, y=-W and their starts (5,) along the unrolled atlas."""
    lengths_m = [2 * half_width_m, 2 * half_length_m, 2 * half_width_m, 2 * half_length_m]
    return lengths_m, np.concatenate([[0.0], np.cumsum(lengths_m)])


def _make_wall_atlas(
    rng: np.random.Generator,
    location: str,
    half_length_m: float,
    half_width_m: float,
    height_m: float,
    *,
    green_poster: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The four indoor walls unrolled side by side at INDOOR_WALL_TEXEL_M: albedo and emissive, (rows, cols, 3) each.

    Column s (in metres) runs along the walls in the order x=+L, y=+W, x=-L, y=-W (see
    _wall_coordinate_m); row 0 is the top of the wall. The albedo already carries the room's
    fixed shading (darker towards the ceiling, each wall facing the lights differently).
    """
    lengths_m, starts_m = _wall_layout_m(half_length_m, half_width_m)
    cols = int(math.ceil(starts_m[-1] / INDOOR_WALL_TEXEL_M)) + 1
    rows = int(math.ceil(height_m / INDOOR_WALL_TEXEL_M))
    atlas = np.zeros((rows, cols, 3), dtype=np.float32)
    emissive = np.zeros((rows, cols, 3), dtype=np.float32)
    if location == "Indoor(UNSW)":
        # A lab: pale walls, whiteboards, doors and windows, team members' posters.
        palette = [_grey(rng.uniform(0.65, 0.9)) * _hsv_rgb(rng.uniform(30, 60), rng.uniform(0.03, 0.12), 1.0)]
        kinds, features, audience = ("window", "window", "door", "poster", "whiteboard"), (2, 6), 0.0
    elif location == "Indoor(Sydney)":
        # A convention venue: black drapes, sponsor banners, crowds.
        palette = [_grey(rng.uniform(0.04, 0.1))]
        kinds, features, audience = ("banner", "banner", "poster", "door"), (1, 4), 0.9
    else:
        palette = [_random_colour(rng) for _ in range(2)]
        kinds, features, audience = ("window", "door", "poster", "banner"), (1, 5), 0.6
    poster_wall = int(rng.integers(0, 4))
    for wall, (start_m, length_m) in enumerate(zip(starts_m[:-1], lengths_m, strict=True)):
        pale = {"Indoor(UNSW)": 0.9, "Indoor(Sydney)": 1.0}.get(location, 0.7)
        base = palette[int(rng.integers(0, len(palette)))] if rng.random() < pale else _random_colour(rng)
        base = base * rng.uniform(0.75, 1.1)
        _paint_rect(atlas, start_m, 0.0, length_m, height_m, base)
        _paint_rect(atlas, start_m, 0.0, length_m, rng.uniform(0.08, 0.2), base * 0.45)
        for _ in range(int(rng.integers(*features))):
            _paint_wall_feature(atlas, emissive, rng, kinds, start_m, length_m, height_m)
        if green_poster and wall == poster_wall:
            width = rng.uniform(1.0, 3.0)
            left = start_m + rng.uniform(0.0, max(length_m - width, 0.1))
            green = _random_colour(rng, greenish=True)
            _paint_rect(atlas, left, rng.uniform(0.0, 0.8), width, rng.uniform(0.8, 1.8), green)
        if rng.random() < audience:
            _paint_audience(atlas, rng, start_m, length_m)
    if location == "Indoor(Sydney)":
        # Drapes hang in folds.
        fold_m = rng.uniform(0.2, 0.4)
        folds = 1.0 + 0.3 * np.sin(np.arange(cols) * (2 * np.pi * INDOOR_WALL_TEXEL_M / fold_m))
        atlas *= folds.astype(np.float32)[None, :, None]
    # Lit from above: walls darken towards the ceiling; each wall faces the lights differently.
    vertical = np.linspace(rng.uniform(0.55, 0.9), 1.0, rows, dtype=np.float32)[:, None, None]
    wall_of_col = np.searchsorted(starts_m[1:], np.arange(cols) * INDOOR_WALL_TEXEL_M, side="right").clip(0, 3)
    facing = rng.uniform(0.7, 1.1, size=4).astype(np.float32)[wall_of_col][None, :, None]
    noise = 1.0 + 0.03 * rng.standard_normal((rows, cols, 1)).astype(np.float32)
    atlas = cv2.GaussianBlur(atlas * vertical * facing * noise, (0, 0), 0.7)
    return atlas, cv2.GaussianBlur(emissive, (0, 0), 0.7)


def _make_backdrop_atlas(
    rng: np.random.Generator, half_length_m: float, half_width_m: float, height_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The outdoor surroundings unrolled like the walls, at OUTDOOR_WALL_TEXEL_M.

    Returns albedo (rows, cols, 3), emissive (rows, cols, 3) (windows lit at night) and alpha
    (rows, cols): 1 where trees, buildings, hedges or fences stand, 0 where the sky shows.
    """
    texel = OUTDOOR_WALL_TEXEL_M
    lengths_m, starts_m = _wall_layout_m(half_length_m, half_width_m)
    cols = int(math.ceil(starts_m[-1] / texel)) + 1
    rows = int(math.ceil(height_m / texel))
    albedo = np.zeros((rows, cols, 3), dtype=np.float32)
    emissive = np.zeros((rows, cols, 3), dtype=np.float32)
    alpha = np.zeros((rows, cols), dtype=np.float32)

    def solid(left_m: float, bottom_m: float, width_m: float, tall_m: float, rgb) -> None:
        _paint_rect(albedo, left_m, bottom_m, width_m, tall_m, rgb, texel)
        _paint_rect(alpha, left_m, bottom_m, width_m, tall_m, 1.0, texel)

    for start_m, length_m in zip(starts_m[:-1], lengths_m, strict=True):
        s = start_m
        while s < start_m + length_m:
            width = min(rng.uniform(3.0, 12.0), start_m + length_m - s)
            kind = rng.choice(["trees", "building", "open"], p=[0.5, 0.3, 0.2])
            if kind == "building":
                tall = rng.uniform(5.0, 14.0)
                solid(s, 0.0, width, tall, _grey(rng.uniform(0.35, 0.8)) * _hsv_rgb(rng.uniform(15, 45), 0.25, 1.0))
                pitch_m = rng.uniform(1.5, 2.5)
                for floor_z in np.arange(1.0, tall - 1.5, 3.0):
                    for left in np.arange(s + 0.4, s + width - 1.0, pitch_m):
                        _paint_rect(albedo, left, floor_z, 0.9, 1.3, _hsv_rgb(210, 0.3, 0.3), texel)
                        if rng.random() < 0.35:
                            lit = _hsv_rgb(rng.uniform(30, 50), rng.uniform(0.2, 0.5), rng.uniform(0.7, 1.2))
                            _paint_rect(emissive, left, floor_z, 0.9, 1.3, lit, texel)
            elif kind == "trees":
                for _ in range(int(rng.integers(1, 4))):
                    centre_s, centre_z = s + rng.uniform(0, width), rng.uniform(3.0, 7.0)
                    radius_s, radius_z = rng.uniform(1.5, 3.5), rng.uniform(1.5, 3.0)
                    solid(centre_s - 0.15, 0.0, 0.3, centre_z, _hsv_rgb(25, 0.5, 0.25))
                    crown = _hsv_rgb(rng.uniform(80, 130), rng.uniform(0.4, 0.7), rng.uniform(0.15, 0.35))
                    centre_px = (int(round(centre_s / texel)), int(round((height_m - centre_z) / texel)))
                    axes_px = (int(round(radius_s / texel)), int(round(radius_z / texel)))
                    cv2.ellipse(albedo, centre_px, axes_px, 0, 0, 360, tuple(float(c) for c in crown), -1)
                    cv2.ellipse(alpha, centre_px, axes_px, 0, 0, 360, 1.0, -1)
            # Along the bottom a hedge or a fence closes the view.
            if rng.random() < 0.5:
                hedge = _hsv_rgb(rng.uniform(80, 120), rng.uniform(0.4, 0.6), rng.uniform(0.15, 0.3))
                solid(s, 0.0, width, rng.uniform(0.6, 1.6), hedge)
            else:
                solid(s, 0.0, width, rng.uniform(1.2, 2.0), _grey(rng.uniform(0.3, 0.5)))
            s += width
    facing = rng.uniform(0.6, 1.1, size=4).astype(np.float32)
    wall_of_col = np.searchsorted(starts_m[1:], np.arange(cols) * texel, side="right").clip(0, 3)
    leaves = 1.0 + 0.15 * _smooth_noise(rng, rows, cols, 2) + 0.05 * rng.standard_normal((rows, cols))
    albedo = albedo * (leaves[..., None] * facing[wall_of_col][None, :, None])
    return (
        cv2.GaussianBlur(np.clip(albedo, 0, 1).astype(np.float32), (0, 0), 0.7),
        cv2.GaussianBlur(emissive, (0, 0), 0.7),
        cv2.GaussianBlur(alpha, (0, 0), 0.7),
    )


# ---------------------------------------------------------------------------------------------
# Venues: what all sequences at one location share


@dataclass(frozen=True)
class _Venue:
    """The fixed surroundings of one location: room, carpet and floor albedo, walls or backdrop.

    carpet_albedo (rows, cols, 3) at CARPET_TEXEL_M; floor_albedo (rows, cols, 3) at floor_texel_m;
    wall_albedo and wall_emissive (rows, cols, 3) and wall_alpha (rows, cols) at wall_texel_m over
    wall_height_m. room_height_m is the ceiling (SKY_HEIGHT_M outdoors, where ceiling_rgb is None).
    """

    location: str
    outdoor: bool
    room_half_length_m: float
    room_half_width_m: float
    room_height_m: float
    wall_height_m: float
    wall_texel_m: float
    floor_texel_m: float
    carpet_albedo: np.ndarray
    floor_albedo: np.ndarray
    floor_kind: str
    wall_albedo: np.ndarray
    wall_emissive: np.ndarray
    wall_alpha: np.ndarray
    ceiling_rgb: np.ndarray | None
    line_rgb: np.ndarray
    stripe_width_m: float
    stripe_contrast: float
    green_distractors: tuple[str, ...]


@lru_cache(maxsize=8)
def _venue(seed: int, location: str) -> _Venue:
    """The venue at `location` for this seed (cached: its sequences share it; read-only arrays)."""
    rng = np.random.default_rng([seed, _VENUE_STREAM, _LOCATIONS.index(location)])
    outdoor = location.startswith("Outdoor")
    # Margins between carpet and walls (m) and ceiling heights: a big hall, a cramped lab, a huge venue.
    margin_m, height_m = {
        "Indoor(Germany)": ((2.5, 5.0), (7.0, 10.0)),
        "Indoor(UNSW)": ((1.2, 2.5), (2.7, 3.4)),
        "Indoor(Sydney)": ((3.0, 6.0), (8.0, 12.0)),
        "Outdoor(Sydney)": ((9.0, 14.0), (14.0, 18.0)),
    }[location]
    half_l = CARPET_HALF_LENGTH_M + rng.uniform(*margin_m)
    half_w = CARPET_HALF_WIDTH_M + rng.uniform(*margin_m)
    wall_height = rng.uniform(*height_m)
    carpet_rgb = _hsv_rgb(rng.uniform(95, 150), rng.uniform(0.45, 0.85), rng.uniform(0.35, 0.6))
    carpet = _make_carpet_albedo(rng, carpet_rgb)
    floor_texel = OUTDOOR_FLOOR_TEXEL_M if outdoor else INDOOR_FLOOR_TEXEL_M
    floor, floor_kind = _make_floor_albedo(rng, location, half_l, half_w, floor_texel)
    green_poster = not outdoor and rng.random() < 0.6
    if outdoor:
        walls, emissive, alpha = _make_backdrop_atlas(rng, half_l, half_w, wall_height)
        ceiling = None
    else:
        walls, emissive = _make_wall_atlas(rng, location, half_l, half_w, wall_height, green_poster=green_poster)
        alpha = np.ones(walls.shape[:2], dtype=np.float32)
        ceiling_value = {"Indoor(UNSW)": (0.55, 0.75), "Indoor(Sydney)": (0.03, 0.08)}.get(location, (0.25, 0.5))
        ceiling = _grey(rng.uniform(*ceiling_value)) * _hsv_rgb(rng.uniform(0, 360), 0.1, 1.0)
    green_floor = floor_kind in ("green sports floor", "lawn")
    greens = [name for name, on in (("floor", green_floor), ("poster", green_poster)) if on]
    if outdoor:
        greens.append("trees")
    for shared in (carpet, floor, walls, emissive, alpha):
        shared.setflags(write=False)  # every sequence at this location reads the same arrays
    return _Venue(
        location=location,
        outdoor=outdoor,
        room_half_length_m=half_l,
        room_half_width_m=half_w,
        room_height_m=SKY_HEIGHT_M if outdoor else wall_height,
        wall_height_m=wall_height,
        wall_texel_m=OUTDOOR_WALL_TEXEL_M if outdoor else INDOOR_WALL_TEXEL_M,
        floor_texel_m=floor_texel,
        carpet_albedo=carpet,
        floor_albedo=floor,
        floor_kind=floor_kind,
        wall_albedo=walls,
        wall_emissive=emissive,
        wall_alpha=alpha,
        ceiling_rgb=ceiling,
        line_rgb=np.clip(_grey(rng.uniform(0.85, 0.97)) * 0.85 + 0.15 * carpet_rgb, 0, 1).astype(np.float32),
        stripe_width_m=FIELD_LENGTH_M / int(rng.integers(9, 15)),
        stripe_contrast=rng.uniform(0.14, 0.24),
        green_distractors=tuple(greens),
    )


# ---------------------------------------------------------------------------------------------
# Lighting


@dataclass(frozen=True)
class _Illuminance:
    """Light falling on the ground relative to its mean over the carpet, baked on a grid over the room.

    grid (rows, cols, 2) float32 at ILLUMINANCE_TEXEL_M with its corner at origin_xy_m: channel 0 is
    the illuminance, channel 1 the fraction of it that is direct sunlight (which gates the sun's glare).
    """

    grid: np.ndarray
    origin_xy_m: tuple[float, float]

    def at(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """(illuminance, sunlit fraction) at ground points x_m, y_m (H, W): (H, W, 2) float32."""
        return _sample_texture(self.grid, x_m, y_m, self.origin_xy_m, ILLUMINANCE_TEXEL_M, (1.0, 0.0, 0.0, 0.0))

    def at_point(self, x_m: float, y_m: float) -> float:
        """The illuminance at one ground point."""
        x, y = np.full((1, 1), x_m, dtype=np.float32), np.full((1, 1), y_m, dtype=np.float32)
        return float(self.at(x, y)[0, 0, 0])


@dataclass(frozen=True)
class _Sky:
    """Outdoor sky radiance by ray direction: a horizon-to-zenith gradient plus the sun's glow."""

    horizon_rgb: np.ndarray
    zenith_rgb: np.ndarray
    sun_direction: np.ndarray | None
    sun_rgb: np.ndarray

    def radiance(self, ray_x: np.ndarray, ray_y: np.ndarray, ray_z: np.ndarray) -> np.ndarray:
        """Radiance (h, W, 3) float32 seen along unit rays given as three (h, W) arrays."""
        elevation = np.sqrt(np.clip(ray_z, 0.0, 1.0))
        planes = [float(h) + float(z - h) * elevation for h, z in zip(self.horizon_rgb, self.zenith_rgb, strict=True)]
        if self.sun_direction is not None:
            sx, sy, sz = (float(c) for c in self.sun_direction)
            cos_sun = ray_x * sx + ray_y * sy + ray_z * sz
            # A wide aureole and the (over-exposed) disc itself.
            glow = 0.6 * np.exp((cos_sun - 1) * 30.0) + 6.0 * np.exp((cos_sun - 1) * 2500.0)
            planes = [plane + float(c) * glow for plane, c in zip(planes, self.sun_rgb, strict=True)]
        return cv2.merge([plane.astype(np.float32) for plane in planes])


@dataclass(frozen=True)
class _SceneLight:
    """How one sequence's scene is lit (fixed over the sequence).

    Lamps at lamp_position_m (K, 3) and the sun (sun_direction (3,), towards it, or None) are
    reflected by the grass as glare: lamp_glare (K,) and sun_glare are peak radiances. sheen
    brightens the grass at grazing angles. Objects are shaded from light_direction (3,) with
    `ambient`; their shadows shift by shadow_offset_xy_m (2,) and grow by shadow_scale. wall_light
    and window_light scale the walls' albedo and emissive layers.
    """

    illuminance: _Illuminance
    lamp_position_m: np.ndarray
    lamp_glare: np.ndarray
    sun_direction: np.ndarray | None
    sun_glare: float
    sheen: float
    light_direction: np.ndarray
    ambient: float
    shadow_offset_xy_m: np.ndarray
    shadow_scale: float
    shadow_strength: float
    wall_light: float
    window_light: float
    sky: _Sky | None
    description: dict


def _window_light_quads(rng: np.random.Generator, venue: _Venue) -> tuple[list[np.ndarray], np.ndarray]:
    """Sunlight falling through the panes of a row of windows onto the floor.

    Returns the panes' floor quadrilaterals, each (4, 2) in metres, and the unit direction towards the sun (3,).
    """
    wall = int(rng.integers(0, 4))
    inward = np.array([(-1.0, 0.0), (0.0, -1.0), (1.0, 0.0), (0.0, 1.0)][wall])
    along = np.array([-inward[1], inward[0]])
    wall_distance = venue.room_half_length_m if wall % 2 == 0 else venue.room_half_width_m
    wall_half_extent = venue.room_half_width_m if wall % 2 == 0 else venue.room_half_length_m
    elevation = math.radians(rng.uniform(12, 25))
    turn = math.radians(rng.uniform(-40, 40))
    travel = math.cos(turn) * inward + math.sin(turn) * along  # horizontal direction the light travels
    reach = 1.0 / math.tan(elevation)  # floor distance travelled per metre of fall
    quads = []
    mullion_m = 0.2
    for _ in range(int(rng.integers(3, 6))):
        centre = rng.uniform(-0.8, 0.8) * wall_half_extent
        width = rng.uniform(1.0, 2.5)
        sill = rng.uniform(0.5, 1.0)
        top = min(rng.uniform(2.2, 2.8), venue.room_height_m - 0.2)
        panes = int(rng.integers(2, 5))
        pane = (width - mullion_m * (panes - 1)) / panes
        for k in range(panes):
            left = centre - width / 2 + k * (pane + mullion_m)
            corners = []
            for offset, height in ((left, sill), (left + pane, sill), (left + pane, top), (left, top)):
                on_wall = -inward * wall_distance + along * offset
                corners.append(on_wall + travel * (height * reach))
            quads.append(np.array(corners))
    towards_sun = np.array([-travel[0] * math.cos(elevation), -travel[1] * math.cos(elevation), math.sin(elevation)])
    return quads, towards_sun


def _plan_light(rng: np.random.Generator, lighting: str, venue: _Venue) -> _SceneLight:
    """The lighting of one sequence from its table row's lighting: illuminance, glare sources, sky."""
    texel = ILLUMINANCE_TEXEL_M
    half_l, half_w = venue.room_half_length_m + texel, venue.room_half_width_m + texel
    grid_x, grid_y = _texel_grid_m(half_l, half_w, texel)
    rows, cols = grid_x.shape
    light = np.zeros((rows, cols), dtype=np.float32)
    sun_light = np.zeros((rows, cols), dtype=np.float32)
    lamps: list[tuple[float, float, float, float]] = []  # x, y, z of a lamp and its glare
    lamp_z = min(venue.room_height_m - 0.3, 12.0)

    def pool(cx: float, cy: float, radius_m: float, strength: float) -> None:
        light[...] += strength * np.exp(((grid_x - cx) ** 2 + (grid_y - cy) ** 2) * (-0.5 / radius_m**2))

    sun_direction, sun_glare = None, 0.0
    light_direction = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), 1.0])
    ambient = rng.uniform(0.45, 0.65)
    shadow_offset, shadow_scale, shadow_strength = np.zeros(2), 1.0, 0.45
    wall_light, window_light, sky = 1.0, rng.uniform(0.8, 1.1), None
    sheen = rng.uniform(0.04, 0.12)
    description: dict = {}
    if lighting.startswith("Constant"):
        # Regular rows of hall lamps, their pools so wide and weak that the field looks evenly lit.
        light += 1.0
        for cx in (-3.5, 0.0, 3.5):
            for cy in (-2.0, 2.0):
                x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
                pool(x, y, rng.uniform(2.5, 4.0), rng.uniform(0.04, 0.1))
                lamps.append((x, y, lamp_z, rng.uniform(0.15, 0.35)))
        light *= 1 + 0.02 * _smooth_noise(rng, rows, cols, 20)
    elif lighting == "Uneven(medium)":
        light += rng.uniform(0.3, 0.45)
        for _ in range(int(rng.integers(3, 7))):
            x, y = rng.uniform(-1, 1, size=2) * (CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M)
            pool(x, y, rng.uniform(1.2, 2.5), rng.uniform(0.6, 1.2))
            lamps.append((x, y, lamp_z, rng.uniform(0.35, 0.7)))
        light *= 1 + 0.12 * _smooth_noise(rng, rows, cols, 30)
        window_light = rng.uniform(1.0, 1.3)
    elif lighting == "Extremely uneven":
        # A dim lab lit by a few spot lamps, and the sun falling through the windows in bright panes.
        light += rng.uniform(0.15, 0.25)
        for _ in range(int(rng.integers(3, 6))):
            x, y = rng.uniform(-1, 1, size=2) * (CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M)
            pool(x, y, rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.6))
            lamps.append((x, y, lamp_z, rng.uniform(0.3, 0.5)))
        quads, sun_direction = _window_light_quads(rng, venue)
        mask = np.zeros((rows, cols), dtype=np.float32)
        for quad in quads:
            # Sub-texel corners: fillConvexPoly takes fixed-point coordinates with `shift` fraction bits.
            px = np.column_stack([(quad[:, 0] + half_l) / texel - 0.5, (quad[:, 1] + half_w) / texel - 0.5])
            cv2.fillConvexPoly(mask, np.round(px * 16).astype(np.int32), 1.0, cv2.LINE_AA, 4)
        sun_light += cv2.GaussianBlur(np.clip(mask, 0, 1), (0, 0), 0.7) * rng.uniform(1.5, 2.2)
        sun_glare = rng.uniform(0.6, 1.2)
        light_direction = sun_direction + np.array([0.0, 0.0, 1.0])
        ambient = rng.uniform(0.35, 0.45)
        window_light = rng.uniform(1.8, 2.5)
        description["window_panes"] = len(quads)
    elif lighting == "Night":
        # Four floodlight masts outside the corners, each lighting a pool on its quarter of the field.
        light += rng.uniform(0.03, 0.06)
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                mast_x = sx * (CARPET_HALF_LENGTH_M + rng.uniform(1.0, 2.5))
                mast_y = sy * (CARPET_HALF_WIDTH_M + rng.uniform(1.0, 2.5))
                towards_centre = rng.uniform(0.25, 0.4)
                pool(
                    mast_x * (1 - towards_centre),
                    mast_y * (1 - towards_centre),
                    rng.uniform(2.5, 3.5),
                    rng.uniform(0.8, 1.3),
                )
                lamps.append((mast_x, mast_y, rng.uniform(8.0, 12.0), rng.uniform(0.8, 1.4)))
        light *= 1 + 0.04 * _smooth_noise(rng, rows, cols, 20)
        light_direction = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 0.8])
        wall_light, window_light = 0.05, 1.0
        sky = _Sky(
            horizon_rgb=np.array([0.09, 0.06, 0.045]) * rng.uniform(0.7, 1.3),
            zenith_rgb=np.array([0.01, 0.012, 0.025]),
            sun_direction=None,
            sun_rgb=np.zeros(3),
        )
    elif lighting == "Morning(uneven)":
        # A low sun: a brightness gradient towards it, the ragged shadow of the tree line on its
        # side, single trees' shadows elsewhere, and strong glare on the grass looking into it.
        azimuth = rng.uniform(0, 2 * np.pi)
        elevation = math.radians(rng.uniform(12, 28))
        cos_a, sin_a = math.cos(azimuth), math.sin(azimuth)
        s = grid_x * cos_a + grid_y * sin_a
        s_edge = abs(CARPET_HALF_LENGTH_M * cos_a) + abs(CARPET_HALF_WIDTH_M * sin_a)
        edge = s_edge * (1 - 2 * rng.uniform(0.15, 0.4))
        shaded = s > edge + 0.8 * _smooth_noise(rng, rows, cols, 15)
        # Single trees in front of the tree line: blotches of shade just beyond its shadow's edge.
        tree_shadows = (_smooth_noise(rng, rows, cols, 10) > 1.0) & (s > edge - 3.0)
        direct = np.where(shaded | tree_shadows, 0.0, 1.0).astype(np.float32)
        direct = cv2.GaussianBlur(direct, (0, 0), 1.5)
        sun_light += direct * (1 + rng.uniform(0.2, 0.35) * np.clip(s / s_edge, -1.0, 1.0))
        light += rng.uniform(0.25, 0.35)
        sun_direction = np.array([math.cos(elevation) * cos_a, math.cos(elevation) * sin_a, math.sin(elevation)])
        sun_glare = rng.uniform(0.6, 1.0)
        light_direction = sun_direction
        ambient = rng.uniform(0.3, 0.4)
        shadow_offset = -np.array([cos_a, sin_a]) * rng.uniform(0.25, 0.4)
        shadow_scale, shadow_strength = 1.5, 0.6
        wall_light, window_light = 1.1, 0.0
        sheen = rng.uniform(0.1, 0.2)
        sky = _Sky(
            horizon_rgb=np.array([1.05, 1.1, 1.2]) * rng.uniform(0.9, 1.1),
            zenith_rgb=np.array([0.35, 0.55, 1.0]) * rng.uniform(0.9, 1.1),
            sun_direction=sun_direction.astype(np.float32),
            sun_rgb=np.array([1.0, 0.9, 0.7]),
        )
        description["sun_elevation_deg"] = round(math.degrees(elevation), 1)
    else:
        raise ValueError(f"unknown lighting {lighting!r}")
    total = light + sun_light
    on_carpet = (np.abs(grid_x) <= CARPET_HALF_LENGTH_M) & (np.abs(grid_y) <= CARPET_HALF_WIDTH_M)
    scale = 1.0 / float(total[on_carpet].mean())
    grid = np.dstack([total * scale, sun_light / np.maximum(total, 1e-6)]).astype(np.float32)
    illuminance = _Illuminance(grid, (-half_l, -half_w))
    carpet_light = grid[..., 0][on_carpet]
    description["illuminance_spread"] = round(float(carpet_light.std()), 3)
    lamp_array = np.array(lamps, dtype=np.float64).reshape(-1, 4)
    return _SceneLight(
        illuminance=illuminance,
        lamp_position_m=lamp_array[:, :3],
        lamp_glare=lamp_array[:, 3],
        sun_direction=None if sun_direction is None else np.asarray(sun_direction, dtype=np.float64),
        sun_glare=sun_glare,
        sheen=sheen,
        light_direction=(light_direction / np.linalg.norm(light_direction)).astype(np.float32),
        ambient=ambient,
        shadow_offset_xy_m=shadow_offset,
        shadow_scale=shadow_scale,
        shadow_strength=shadow_strength,
        wall_light=wall_light,
        window_light=window_light,
        sky=sky,
        description=description,
    )


# Scene brightness per lighting row (multiplies the exposure): the auto-exposure only partly undoes it.
_LIGHT_LEVEL = {
    "Constant(low)": (0.5, 0.6),
    "Constant(medium)": (0.8, 0.9),
    "Constant(high)": (1.2, 1.35),
    "Uneven(medium)": (0.75, 0.9),
    "Extremely uneven": (0.75, 0.9),
    "Night": (0.33, 0.42),
    "Morning(uneven)": (1.0, 1.15),
}


@dataclass(frozen=True)
class _Exposure:
    """The camera's view of one sequence's light: per frame light_level (F,) (the scene's brightness
    with its drift and flicker), white_balance_rgb (F, 3) (colour cast times the wandering colour
    temperature) and gradient_uv (F, 2) (an image-space light gradient that turns with the head);
    exposure_fraction is the exposure time over the frame interval (longer in the dark: more blur).
    """

    base_level: float
    light_level: np.ndarray
    white_balance_rgb: np.ndarray
    gradient_uv: np.ndarray
    vignette_strength: float
    blur_sigma_px_at_320: float
    exposure_fraction: float
    read_noise: float
    shot_noise: float


def _colour_cast(rng: np.random.Generator, spec: SequenceSpec) -> np.ndarray:
    """Per-sequence channel gains (3,) with mean 1: the light's colour as the camera's white balance leaves it."""
    cast = np.exp(rng.normal(0.0, 0.04, size=3))
    if spec.lighting == "Night":
        # Sodium or LED floodlights.
        cast *= np.array([1.15, 1.0, 0.75]) if rng.random() < 0.5 else np.array([0.92, 1.0, 1.1])
    elif spec.lighting == "Morning(uneven)":
        cast *= np.array([1.08, 1.0, 0.9])
    elif spec.location == "Indoor(UNSW)":
        cast *= np.array([0.97, 1.02, 1.01])  # fluorescent tubes
    elif spec.location == "Indoor(Sydney)":
        cast *= np.array([1.1, 1.0, 0.85])  # warm stage lighting
    return (cast / cast.mean()).astype(np.float32)


def _plan_exposure(rng: np.random.Generator, spec: SequenceSpec, frames: int, yaw_rad: np.ndarray) -> _Exposure:
    """The scene brightness, white balance and sensor of a sequence of F frames; yaw_rad (F,) is the camera's."""
    kind = spec.lighting
    base = rng.uniform(*_LIGHT_LEVEL[kind])
    if kind.startswith("Constant") or kind == "Night":
        drift, walk_std, flicker = 0.02, 0.004, 0.01
    elif kind == "Morning(uneven)":
        drift, walk_std, flicker = 0.1, 0.015, 0.0  # clouds passing the sun
    else:
        drift, walk_std, flicker = 0.06, 0.01, 0.03
    t = np.arange(frames)
    level = base * (1 + rng.uniform(0.0, drift) * np.sin(2 * np.pi * t / rng.uniform(30, 150) + rng.uniform(0, 6.3)))
    level *= np.exp(_smooth_walk(rng, frames, walk_std, 3.0))
    # Occasional flicker: a lamp or the mains frequency beating with the exposure, for a while.
    level *= np.cumprod(np.where(rng.random(frames) < flicker, rng.uniform(0.9, 1.1, frames), 1.0))
    # The auto white balance never settles: the colour temperature wanders (red against blue) and
    # the tint (green) a little.
    temperature = 0.1 * np.tanh(_smooth_walk(rng, frames, 0.01, 4.0) / 0.1)
    tint = 0.03 * np.tanh(_smooth_walk(rng, frames, 0.004, 4.0) / 0.03)
    balance = np.column_stack([np.exp(temperature), 1 + tint, np.exp(-temperature)]) * _colour_cast(rng, spec)
    amplitude = {
        "Uneven(medium)": (0.1, 0.25),
        "Extremely uneven": (0.15, 0.35),
        "Night": (0.1, 0.3),
        "Morning(uneven)": (0.25, 0.45),
    }.get(kind, (0.0, 0.12))
    angle = rng.uniform(0, 2 * np.pi) + yaw_rad
    gradient = rng.uniform(*amplitude) * np.column_stack([np.cos(angle), np.sin(angle)])
    return _Exposure(
        base_level=base,
        light_level=level.astype(np.float32),
        white_balance_rgb=balance.astype(np.float32),
        gradient_uv=gradient.astype(np.float32),
        vignette_strength=rng.uniform(0.1, 0.45),
        blur_sigma_px_at_320=rng.uniform(0.4, 0.9),
        exposure_fraction=float(np.clip(0.05 / base, 0.04, 0.15)),
        read_noise=rng.uniform(0.006, 0.012),
        shot_noise=rng.uniform(0.0002, 0.0006),
    )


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


# SPL jersey colours (rules 2023): blue, red, yellow, black, white, green, orange, purple, brown, grey.
_JERSEY_RGB = np.array(
    [
        (0.1, 0.25, 0.75),
        (0.8, 0.1, 0.1),
        (0.9, 0.8, 0.1),
        (0.08, 0.08, 0.08),
        (0.9, 0.9, 0.9),
        (0.1, 0.55, 0.2),
        (0.95, 0.45, 0.05),
        (0.45, 0.15, 0.6),
        (0.45, 0.28, 0.12),
        (0.5, 0.5, 0.5),
    ],
    dtype=np.float32,
)


def _team_jerseys(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two different jersey colours, (3,) each: the camera's team first."""
    first, second = rng.choice(len(_JERSEY_RGB), size=2, replace=False)
    return _JERSEY_RGB[first], _JERSEY_RGB[second]


# ---------------------------------------------------------------------------------------------
# Scene sampling


@dataclass(frozen=True)
class _Scene:
    """Everything needed to render one sequence; arrays with a leading F are per frame.

    carpet_texture (see _light_carpet), floor_texture (rows, cols, 3) at venue.floor_texel_m and
    wall_atlas (rows, cols, 4) (lit colour and alpha) at venue.wall_texel_m are lit for this
    sequence. box_corners_m (F, N, 8, 3) bound the N boxes; shadow_corners_m (F, S, 4, 3) bound the
    S shadows on the floor, centred at shadow_centre_xy_m (F, S, 2) with shadow_radius_m and
    shadow_strength (S,). image_motion (F, 2) is the view's motion per frame (see _image_motion).
    """

    spec: SequenceSpec
    venue: _Venue
    light: _SceneLight
    exposure: _Exposure
    carpet_texture: np.ndarray
    floor_texture: np.ndarray
    wall_atlas: np.ndarray
    camera_position_m: np.ndarray
    camera_rotation: np.ndarray
    image_motion: np.ndarray
    boxes: list[_Box]
    box_corners_m: np.ndarray
    ball: _Ball | None
    shadow_centre_xy_m: np.ndarray
    shadow_radius_m: np.ndarray
    shadow_strength: np.ndarray
    shadow_corners_m: np.ndarray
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
    *,
    wobble_rad: float = 0.05,
    target_xy_m: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (F, 2) and headings (F,) of a slow walk that turns back before leaving `limit_xy_m`.

    With target_xy_m (F, 2) the walker heads for the target (the ball) and stops close to it.
    wobble_rad scales the body's heading jitter (0 for a robot standing still).
    """
    positions = np.empty((frames, 2))
    headings = np.empty(frames)
    x, y, heading = float(start_xy_m[0]), float(start_xy_m[1]), heading_rad
    wobble = _smooth_walk(rng, frames, 1.0, 3.0) * wobble_rad
    for i in range(frames):
        positions[i], headings[i] = (x, y), heading + wobble[i]
        step = speed_m_per_frame
        ahead_x, ahead_y = x + 0.5 * math.cos(heading), y + 0.5 * math.sin(heading)
        if step <= 0:
            continue  # standing: the body keeps its heading
        if target_xy_m is not None:
            to_x, to_y = target_xy_m[i, 0] - x, target_xy_m[i, 1] - y
            if math.hypot(to_x, to_y) < 0.35:
                step = 0.0
            else:
                heading += 0.2 * math.remainder(math.atan2(to_y, to_x) - heading, 2 * math.pi)
        elif abs(ahead_x) > limit_xy_m[0] or abs(ahead_y) > limit_xy_m[1]:
            # Steer smoothly towards the centre rather than bouncing (keeps frames coherent).
            heading += 0.25 * math.remainder(math.atan2(-y, -x) - heading, 2 * math.pi)
        else:
            heading += turn_rad_per_frame
        x = min(max(x + step * math.cos(heading), -limit_xy_m[0]), limit_xy_m[0])
        y = min(max(y + step * math.sin(heading), -limit_xy_m[1]), limit_xy_m[1])
    return positions, headings


def _ball_motion(rng: np.random.Generator, frames: int, *, kicks: bool) -> _Ball:
    """A ball rolling with friction, bouncing off the carpet edge, spinning; in a game kicked now and then."""
    position = np.array([rng.uniform(-4.2, 4.2), rng.uniform(-2.8, 2.8)])
    angle = rng.uniform(-math.pi, math.pi)
    velocity = rng.uniform(0.0, 0.12 if kicks else 0.06) * np.array([math.cos(angle), math.sin(angle)])
    orientation = _camera_rotation(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3))
    centres, orientations = np.empty((frames, 3)), np.empty((frames, 3, 3))
    limit = np.array([CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M]) - BALL_RADIUS_M
    for i in range(frames):
        centres[i] = (position[0], position[1], BALL_RADIUS_M)
        orientations[i] = orientation
        if kicks and rng.random() < 0.05:
            angle = rng.uniform(-math.pi, math.pi)
            velocity = rng.uniform(0.05, 0.18) * np.array([math.cos(angle), math.sin(angle)])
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


def _plan_camera(
    rng: np.random.Generator, frames: int, ball: _Ball | None, spec: SequenceSpec
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """The robot's head camera: positions (F, 3), rotations (F, 3, 3), image motion (F, 2) and a description.

    Static: the robot stands and its head pans and tilts slowly (or follows the ball sluggishly),
    with only servo jitter. Dynamic: it walks, swaying, bobbing and nodding at the step rhythm,
    while the head scans faster or tracks the ball; in a game it often walks after the ball.
    """
    static = spec.motion == "Static"
    limit = (CARPET_HALF_LENGTH_M - 0.25, CARPET_HALF_WIDTH_M - 0.25)
    start = rng.uniform(-1, 1, size=2) * limit
    heading0 = rng.uniform(-math.pi, math.pi)
    speed_m_per_frame = 0.0 if static else rng.uniform(0.015, 0.05)
    chase = spec.recording == "Game" and ball is not None and not static and rng.random() < 0.6
    xy, heading = _walk_on_field(
        rng,
        frames,
        start,
        heading0,
        speed_m_per_frame,
        0.0 if static else rng.normal(0, 0.02),
        limit,
        wobble_rad=0.004 if static else 0.05,
        target_xy_m=ball.centre_m[:, :2] if chase else None,
    )
    t = np.arange(frames)
    mode = "track ball" if ball is not None and rng.random() < (0.7 if spec.recording == "Game" else 0.25) else "scan"
    if mode == "scan":
        if static:
            pan_deg, pan_period, tilt_deg, tilt_period = (15, 50), (100, 260), (0, 5), (90, 220)
        else:
            pan_deg, pan_period, tilt_deg, tilt_period = (25, 65), (50, 120), (0, 12), (30, 100)
        pan_amp = math.radians(rng.uniform(*pan_deg))
        head_yaw = pan_amp * np.sin(2 * np.pi * t / rng.uniform(*pan_period) + rng.uniform(0, 2 * np.pi))
        head_yaw += math.radians(rng.uniform(-25, 25))
        tilt_amp = math.radians(rng.uniform(*tilt_deg))
        pitch = math.radians(rng.uniform(2, 32)) + tilt_amp * np.sin(
            2 * np.pi * t / rng.uniform(*tilt_period) + rng.uniform(0, 6.3)
        )
    else:
        # Look at the ball within the head's joint limits, low-pass filtered like a tracking controller.
        offset = ball.centre_m[:, :2] - xy
        head_yaw = np.clip(np.unwrap(np.arctan2(offset[:, 1], offset[:, 0]) - heading), -2.0, 2.0)
        pitch = np.clip(np.arctan2(CAMERA_HEIGHT_M, np.linalg.norm(offset, axis=1)), math.radians(2), math.radians(34))
        follow = 0.2 if static else 0.5
        for i in range(1, frames):
            head_yaw[i] = head_yaw[i - 1] + follow * (head_yaw[i] - head_yaw[i - 1])
            pitch[i] = pitch[i - 1] + follow * (pitch[i] - pitch[i - 1])
        head_yaw = head_yaw + _smooth_walk(rng, frames, 0.01 if static else 0.04, 2.0)
    pitch = pitch + _smooth_walk(rng, frames, 0.003 if static else 0.01, 2.0)
    step_phase = rng.uniform(0, 2 * np.pi) + t * rng.uniform(1.5, 2.8)
    height = CAMERA_HEIGHT_M + rng.uniform(-0.02, 0.02)
    if static:
        roll = _smooth_walk(rng, frames, 0.001, 2.0)
        height = height + 0.001 * np.sin(0.1 * step_phase)
    else:
        # Walking sways the torso sideways, bobs it and nods the head at the step frequency
        # (aliased by the frame rate).
        roll = math.radians(rng.uniform(1.5, 3.5)) * np.sin(step_phase) + _smooth_walk(rng, frames, 0.004, 2.0)
        height = height + rng.uniform(0.008, 0.014) * np.cos(2 * step_phase)
        pitch = pitch + math.radians(rng.uniform(0.5, 1.2)) * np.sin(2 * step_phase + 0.5)
    yaw = heading + head_yaw
    positions = np.column_stack([xy, np.broadcast_to(height, (frames,))])
    rotations = np.stack([_camera_rotation(y, p, r) for y, p, r in zip(yaw, pitch, roll, strict=True)])
    description = {
        "head_motion": mode,
        "walk_speed_m_per_frame": round(float(speed_m_per_frame), 4),
        "walks_to_ball": chase,
    }
    return positions, rotations, _image_motion(rotations), description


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


# People standing around and furniture off the carpet per location: (low, high) counts, high exclusive.
_PEOPLE_AROUND = {
    "Indoor(Germany)": (1, 6),
    "Indoor(UNSW)": (0, 4),
    "Indoor(Sydney)": (1, 6),
    "Outdoor(Sydney)": (0, 4),
}
_FURNITURE = {"Indoor(Germany)": (1, 6), "Indoor(UNSW)": (2, 7), "Indoor(Sydney)": (1, 5), "Outdoor(Sydney)": (0, 4)}


def _sample_objects(
    rng: np.random.Generator,
    frames: int,
    spec: SequenceSpec,
    venue: _Venue,
    camera_xy_m: np.ndarray,
    ball: _Ball | None,
) -> tuple[list[_Box], dict]:
    """Robots on the field (by recording type), people and furniture around it, the two goals; and a description."""
    boxes: list[_Box] = []
    field_limit = (FIELD_LENGTH_M / 2 + 0.3, FIELD_WIDTH_M / 2 + 0.3)
    own, other = _team_jerseys(rng)
    game = spec.recording == "Game"
    if game:
        # Five a side: the camera's four team mates and five opponents.
        jerseys = [own] * 4 + [other] * 5
    elif spec.recording == "Multi-testing":
        jerseys = [own if rng.random() < 0.6 else other for _ in range(int(rng.integers(2, 6)))]
    else:
        jerseys = []
    placed = [np.asarray(camera_xy_m, dtype=float)]
    for jersey in jerseys:
        for _attempt in range(20):
            start = rng.uniform(-1, 1, size=2) * field_limit
            if min(float(np.linalg.norm(start - p)) for p in placed) > 0.6:
                break
        placed.append(start)
        if game:
            speed_m_per_frame = rng.uniform(0.01, 0.04)
            target = ball.centre_m[:, :2] if ball is not None and rng.random() < 0.5 else None
        else:
            speed_m_per_frame = rng.uniform(0.005, 0.02) if rng.random() < 0.5 else 0.0
            target = None
        xy, heading = _walk_on_field(
            rng,
            frames,
            start,
            rng.uniform(-np.pi, np.pi),
            speed_m_per_frame,
            rng.normal(0, 0.03),
            field_limit,
            wobble_rad=0.05 if speed_m_per_frame > 0 else 0.0,
            target_xy_m=target,
        )
        boxes.append(_robot_box(xy, heading, jersey, rng))
    near_half_length = min(venue.room_half_length_m, CARPET_HALF_LENGTH_M + 4.0)
    near_half_width = min(venue.room_half_width_m, CARPET_HALF_WIDTH_M + 4.0)
    for _ in range(int(rng.integers(*_PEOPLE_AROUND[spec.location]))):
        xy = _sample_off_carpet_xy(rng, near_half_length, near_half_width)
        drift = _smooth_walk(rng, frames, 0.02, 4.0)[:, None] * np.array([[1.0, 0.6]])
        boxes.append(_person_box(xy + drift, np.full(frames, rng.uniform(-np.pi, np.pi)), rng))
    people_on_carpet = 0
    if game:
        # Referees walk along the touch lines on the border strip, following play.
        for side in rng.choice([-1.0, 1.0], size=int(rng.integers(1, 3)), replace=False):
            play_x = 0.8 * (ball.centre_m[:, 0] if ball is not None else np.zeros(frames))
            x = np.empty(frames)
            x[0] = play_x[0]
            for i in range(1, frames):
                x[i] = x[i - 1] + 0.1 * (play_x[i] - x[i - 1])
            y = side * (FIELD_WIDTH_M / 2 + rng.uniform(0.3, 0.5)) + _smooth_walk(rng, frames, 0.01, 3.0)
            boxes.append(_person_box(np.column_stack([x, y]), np.full(frames, -side * np.pi / 2), rng))
            people_on_carpet += 1
    elif rng.random() < 0.3:
        # A team member stands on the border strip, watching the test.
        side = 1.0 if rng.random() < 0.5 else -1.0
        xy = np.array([rng.uniform(-4.0, 4.0), side * (FIELD_WIDTH_M / 2 + rng.uniform(0.3, 0.55))])
        drift = _smooth_walk(rng, frames, 0.01, 4.0)[:, None] * np.array([[1.0, 0.3]])
        boxes.append(_person_box(xy + drift, np.full(frames, -side * np.pi / 2 + rng.normal(0, 0.3)), rng))
        people_on_carpet += 1
    green_bench = rng.random() < 0.5
    for i in range(int(rng.integers(*_FURNITURE[spec.location]))):
        xy = np.tile(_sample_off_carpet_xy(rng, near_half_length, near_half_width), (frames, 1))
        yaw = np.full(frames, rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.1))
        boxes.append(_furniture_box(xy, yaw, rng, green=green_bench and i == 0))
    for side in (-1.0, 1.0):
        boxes += _goal_boxes(side, frames, _grey(rng.uniform(0.7, 0.9)))
    description = {
        "num_robots": len(jerseys),
        "people_on_carpet": people_on_carpet,
        "green_bench": bool(green_bench and any(box.kind == "furniture" for box in boxes)),
    }
    return boxes, description


_SURROUNDINGS = {
    "Indoor(Germany)": "competition hall",
    "Indoor(UNSW)": "lab",
    "Indoor(Sydney)": "convention venue",
    "Outdoor(Sydney)": "outdoor (trees, buildings, sky)",
}


def _sample_scene(seed: int, index: int, frames: int) -> _Scene:
    """The scene of sequence `index` (its table row) with `frames` frames, drawn from its own random streams."""
    spec = DATASET_TABLE[index]
    venue = _venue(seed, spec.location)
    plan_rng = np.random.default_rng([seed, index, 0])
    rng = np.random.default_rng([seed, index, 1])
    has_ball = plan_rng.random() < {"Single-testing": 0.6, "Multi-testing": 0.8, "Game": 1.0}[spec.recording]
    for _ in range(_MAX_PLAN_ATTEMPTS):
        ball = _ball_motion(plan_rng, frames, kicks=spec.recording == "Game") if has_ball else None
        positions, rotations, image_motion, motion = _plan_camera(plan_rng, frames, ball, spec)
        if _views_mix_field_and_background(positions, rotations):
            break
    yaw = np.unwrap(np.arctan2(rotations[:, 1, 2], rotations[:, 0, 2]))

    light = _plan_light(rng, spec.lighting, venue)
    carpet = _light_carpet(venue.carpet_albedo, light.illuminance)
    floor_x, floor_y = _texel_grid_m(venue.room_half_length_m, venue.room_half_width_m, venue.floor_texel_m)
    floor = venue.floor_albedo * light.illuminance.at(floor_x, floor_y)[..., :1]
    walls = venue.wall_albedo * light.wall_light + venue.wall_emissive * light.window_light
    wall_atlas = np.dstack([walls, venue.wall_alpha]).astype(np.float32)

    boxes, objects = _sample_objects(rng, frames, spec, venue, positions[0, :2], ball)
    casters = [
        (box.centre_xy_m, box.shadow_radius_m, light.shadow_strength) for box in boxes if box.shadow_radius_m > 0
    ]
    if ball is not None:
        casters.append((ball.centre_m[:, :2], BALL_RADIUS_M * 1.2, 0.5))
    # A low sun throws shadows away from it, longer for taller (wider) objects.
    shadow_centres = (
        np.stack([centre + light.shadow_offset_xy_m * (radius / 0.2) for centre, radius, _ in casters], axis=1)
        if casters
        else np.zeros((frames, 0, 2))
    )
    shadow_radius = np.array([radius for _, radius, _ in casters], dtype=float) * light.shadow_scale
    square = np.array([[-1, -1, 0], [-1, 1, 0], [1, -1, 0], [1, 1, 0]], dtype=float)
    shadow_corners = np.concatenate([shadow_centres, np.zeros_like(shadow_centres[..., :1])], axis=-1)[:, :, None, :]
    shadow_corners = shadow_corners + 3 * shadow_radius[None, :, None, None] * square[None, None]

    exposure = _plan_exposure(rng, spec, frames, yaw)
    greens = list(venue.green_distractors) + (["bench"] if objects.pop("green_bench") else [])
    description = {
        "surroundings": _SURROUNDINGS[spec.location],
        "floor": venue.floor_kind,
        "green_distractors": greens,
        "ball": ball is not None,
        **objects,
        **motion,
        "light_level": round(exposure.base_level, 3),
        **light.description,
    }
    return _Scene(
        spec=spec,
        venue=venue,
        light=light,
        exposure=exposure,
        carpet_texture=carpet,
        floor_texture=floor.astype(np.float32),
        wall_atlas=wall_atlas,
        camera_position_m=positions,
        camera_rotation=rotations,
        image_motion=image_motion,
        boxes=boxes,
        box_corners_m=np.stack([box.corners_m() for box in boxes], axis=1),
        ball=ball,
        shadow_centre_xy_m=shadow_centres,
        shadow_radius_m=shadow_radius,
        shadow_strength=np.array([strength for _, _, strength in casters], dtype=float),
        shadow_corners_m=shadow_corners,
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
    """Floor, carpet with lines, walls or backdrop, ceiling or sky.

    rays: unit world directions, three (H, W). Returns radiance (H, W, 3), depth along the ray in m
    (H, W) and the weak label, whether the ray meets the carpet, (H, W) bool.
    """
    ray_x, ray_y, ray_z = rays
    venue = scene.venue
    px, py, pz = (float(c) for c in scene.camera_position_m[frame])
    half_l, half_w, room_h = venue.room_half_length_m, venue.room_half_width_m, venue.room_height_m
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
        wall = _sample_texture(scene.wall_atlas, along, venue.wall_height_m - hit_z, (0.0, 0.0), venue.wall_texel_m)
        on_ceiling = ~on_floor[rows] & (t_ceiling[rows] <= t_wall[rows])
        if scene.light.sky is None:
            radiance[rows] = wall[..., :3]
            if on_ceiling.any():
                # Rows of light panels in a plain ceiling.
                panels = (np.abs(np.mod(hit_x, 3.0) - 1.5) < 0.4) & (np.abs(np.mod(hit_y, 2.0) - 1.0) < 0.2)
                ceiling = venue.ceiling_rgb * np.where(panels, 3.0, 1.0)[..., None]
                radiance[rows] = np.where(on_ceiling[..., None], ceiling, radiance[rows])
        else:
            # Above the skyline (alpha 0) and through the open "ceiling" the sky shows.
            sky = scene.light.sky.radiance(ray_x[rows], ray_y[rows], ray_z[rows])
            alpha = np.where(on_ceiling, 0.0, wall[..., 3])[..., None]
            radiance[rows] = sky + alpha * (wall[..., :3] - sky)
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
    venue = scene.venue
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
    footprint_x = np.sqrt(g_xx)
    carpet_cover = _box_coverage(ground_x, CARPET_HALF_LENGTH_M, footprint_x) * _box_coverage(
        ground_y, CARPET_HALF_WIDTH_M, np.sqrt(g_yy)
    )
    shadow = _shadow_factor(scene, frame, camera, rows, ground_x, ground_y)

    # Mowing stripes: alternate bands across the length have their pile leaning towards +x and -x,
    # so a band looks lighter seen along its lean and darker against it (and alike from the side);
    # where a pixel's footprint spans a band the stripes average out instead of aliasing.
    along_x = ray_x / (np.sqrt(ray_x * ray_x + ray_y * ray_y) + 1e-6)
    band = np.clip(np.cos(ground_x * (np.pi / venue.stripe_width_m)) * 6.0, -1.0, 1.0)
    fade = np.clip(1.0 - footprint_x * (1.0 / venue.stripe_width_m), 0.0, 1.0)
    stripes = 1.0 + venue.stripe_contrast * band * fade * (0.3 + 0.7 * along_x)

    # Blend per colour plane: contiguous planes are several times faster than broadcasting.
    *carpet_rgb, light = _planes(
        _sample_texture(scene.carpet_texture, ground_x, ground_y, _CARPET_TEXTURE_ORIGIN_M, CARPET_TEXEL_M)
    )
    floor_origin = (-venue.room_half_length_m, -venue.room_half_width_m)
    floor_rgb = _planes(_sample_texture(scene.floor_texture, ground_x, ground_y, floor_origin, venue.floor_texel_m))
    # Glare is white light added on top of the colour: bright spots wash out to white.
    gloss = _FLOOR_GLOSS[venue.floor_kind]
    grazing = (1.0 + ray_z) ** 5  # ray_z < 0 on the floor: 1 at the horizon, small looking down
    glare = _glare(scene, ground_x, ground_y, ray_x, ray_y, ray_z) * (gloss + carpet_cover * (1.0 - gloss))
    glare += carpet_cover * (scene.light.sheen * light * grazing)
    planes = []
    for carpet, floor, line_value in zip(carpet_rgb, floor_rgb, venue.line_rgb, strict=True):
        grass = carpet * stripes
        lit_carpet = grass + line_cover * (light * float(line_value) - grass)
        planes.append((floor + carpet_cover * (lit_carpet - floor) + glare) * shadow)
    return cv2.merge(planes), on_carpet


def _glare(scene: _Scene, ground_x, ground_y, ray_x, ray_y, ray_z) -> np.ndarray:
    """Specular reflection of the lamps and the sun off the ground towards the camera, (h, W) float32.

    All arguments are (h, W): ground points and the unit view rays that hit them. The glare peaks
    where the view ray mirrored in the ground points at a light. Rough grass spreads it far more in
    elevation than in azimuth, so a low light's reflection is a streak running towards the camera
    rather than a disc. The sun's glare only appears on sunlit ground.
    """
    light = scene.light
    glare = np.zeros_like(ground_x)
    mirrored_z = -ray_z
    view_horizontal = np.sqrt(ray_x * ray_x + ray_y * ray_y)
    azimuth_k = np.float32(1.0 / _GLARE_AZIMUTH_RAD**2)
    elevation_k = np.float32(0.5 / _GLARE_ELEVATION**2)

    def lobe(to_x, to_y, to_z, to_horizontal) -> np.ndarray:
        # |a_h||b_h| - a_h.b_h ~ (azimuth difference * cos elevation)^2 / 2, with no trigonometry.
        azimuth = view_horizontal * to_horizontal - (ray_x * to_x + ray_y * to_y)
        elevation = mirrored_z - to_z
        return np.exp(-(azimuth * azimuth_k + elevation * elevation * elevation_k))

    for (lamp_x, lamp_y, lamp_z), strength in zip(light.lamp_position_m, light.lamp_glare, strict=True):
        to_x, to_y = np.float32(lamp_x) - ground_x, np.float32(lamp_y) - ground_y
        horizontal_sq = to_x * to_x + to_y * to_y
        inverse = 1.0 / np.sqrt(horizontal_sq + np.float32(lamp_z) ** 2)
        glare += np.float32(strength) * lobe(
            to_x * inverse, to_y * inverse, np.float32(lamp_z) * inverse, np.sqrt(horizontal_sq) * inverse
        )
    if light.sun_direction is not None and light.sun_glare > 0:
        sun_x, sun_y, sun_z = (float(c) for c in light.sun_direction)
        sunlit = light.illuminance.at(ground_x, ground_y)[..., 1]
        reflection = lobe(np.float32(sun_x), np.float32(sun_y), np.float32(sun_z), np.float32(math.hypot(sun_x, sun_y)))
        glare += np.float32(light.sun_glare) * reflection * sunlit
    return glare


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
    """Soft shadows of robots, people and the ball on the ground seen in `rows`, (h, W) in (0, 1]."""
    factor = np.ones_like(ground_x)
    if not len(scene.shadow_radius_m):
        return factor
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


def _draw_box(
    box: _Box, frame: int, rect, scene: _Scene, rays, radiance: np.ndarray, depth: np.ndarray, covered: np.ndarray
) -> None:
    """Ray-cast one box inside its pixel rect into radiance (H, W, 3) and depth (H, W), in place.

    covered (H, W) bool is set where the box is seen (translucent boxes included).
    """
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
    covered[r0:r1, c0:c1] |= hit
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
    light = scene.light
    light_dir = light.light_direction
    lambert = np.maximum(normal_x * light_dir[0] + normal_y * light_dir[1] + normal_z * light_dir[2], 0.0)
    shade = (light.ambient + (1 - light.ambient) * lambert) * light.illuminance.at_point(cx, cy)
    colour = albedo * shade[:, None]
    region = radiance[r0:r1, c0:c1]
    if box.alpha >= 1.0:
        region[hit] = colour
        region_depth[hit] = t_hit
    else:
        behind = region[hit]
        region[hit] = behind + box.alpha * (colour - behind)


def _draw_ball(
    scene: _Scene, frame: int, rect, rays, radiance: np.ndarray, depth: np.ndarray, covered: np.ndarray
) -> None:
    """Ray-cast the ball (white, black pentagons) inside its pixel rect into radiance, depth and covered, in place."""
    ball = scene.ball
    centre = ball.centre_m[frame]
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
    covered[r0:r1, c0:c1] |= hit
    t = t_hit[hit]
    normal = np.column_stack([ox + t * dx[hit], oy + t * dy[hit], oz + t * dz[hit]]) / BALL_RADIUS_M
    body_normal = normal @ ball.orientation[frame].astype(np.float32)
    patch = (body_normal @ _PENTAGON_DIRECTIONS.T).max(axis=1) > _PENTAGON_COS
    albedo = np.where(patch, 0.08, 0.93)
    light = scene.light
    lambert = np.maximum(normal @ light.light_direction, 0.0)
    shade = (light.ambient + (1 - light.ambient) * lambert) * light.illuminance.at_point(centre[0], centre[1])
    radiance[r0:r1, c0:c1][hit] = (albedo * shade)[:, None]
    region_depth[hit] = t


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
    """The camera of one sequence: its auto-exposure state and a bank of unit Gaussian noise.

    Noise images are random crops of a per-sequence bank, far cheaper than fresh draws. Frames must
    be exposed in order: the auto-exposure adapts from one frame to the next.
    """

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
        scale = camera.width_px / 320
        image = cv2.GaussianBlur(image, (0, 0), exposure.blur_sigma_px_at_320 * scale)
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
        shared = [
            cv2.resize(
                cv2.resize(diff, pair_size, interpolation=cv2.INTER_AREA), full_size, interpolation=cv2.INTER_NEAREST
            )
            for diff in (red_diff, blue_diff)
        ]
        image = cv2.cvtColor(cv2.merge([luma, *shared]), cv2.COLOR_YCrCb2RGB)
        np.clip(image, 0.0, 1.0, out=image)
        return cv2.convertScaleAbs(image, alpha=255.0)


def _render_radiance(scene: _Scene, frame: int, camera: _PinholeCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene in one frame before the sensor: radiance (H, W, 3) float32, weak and exact label (H, W) bool.

    The weak label is every ray meeting the carpet; the exact one drops the rays that an object
    (robot, person, ball, goal, net, furniture) intercepts first.
    """
    position, rotation = scene.camera_position_m[frame], scene.camera_rotation[frame]
    rays = _world_rays(camera, rotation)
    radiance, depth, on_carpet = _render_environment(scene, frame, camera, rays)
    covered = np.zeros_like(on_carpet)
    rects, visible = _screen_rects(scene.box_corners_m[frame], position, rotation, camera)
    translucent = []
    for k in np.flatnonzero(visible):
        box = scene.boxes[k]
        if box.alpha < 1.0:
            translucent.append(k)
        else:
            _draw_box(box, frame, rects[k], scene, rays, radiance, depth, covered)
    if scene.ball is not None:
        ball_rects, ball_visible = _screen_rects(scene.ball.corners_m(frame), position, rotation, camera)
        if ball_visible[0]:
            _draw_ball(scene, frame, ball_rects[0], rays, radiance, depth, covered)
    # Nets last, over whatever opaque surface is behind them.
    for k in translucent:
        _draw_box(scene.boxes[k], frame, rects[k], scene, rays, radiance, depth, covered)
    return radiance, on_carpet, on_carpet & ~covered


def _render_frame(
    scene: _Scene, frame: int, camera: _PinholeCamera, sensor: _Sensor
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One camera frame: RGB image (H, W, 3) uint8, weak label and exact label (H, W) uint8 in {0, 255}."""
    radiance, weak, exact = _render_radiance(scene, frame, camera)
    image = sensor.expose(scene, frame, camera, radiance)
    target, background = np.uint8(TARGET_VALUE), np.uint8(BACKGROUND_VALUE)
    return image, np.where(weak, target, background), np.where(exact, target, background)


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
    sensor = _Sensor(np.random.default_rng([seed, index, 2]), camera.height_px, camera.width_px)
    dirs = [out_dir / name for name in (FRAMES_DIR, LABELS_DIR, EXACT_DIR)]
    for folder in dirs:
        folder.mkdir(parents=True)
    pending, weak_px, exact_px = [], 0, 0
    for frame in range(frames):
        if stop.is_set():
            raise _Cancelled
        image, weak, exact = _render_frame(scene, frame, camera, sensor)
        stem = f"{frame:06d}"
        for folder, array in zip(dirs, (cv2.cvtColor(image, cv2.COLOR_RGB2BGR), weak, exact), strict=True):
            pending.append(writer.submit(_write_png, folder / f"{stem}.png", array))
        weak_px += np.count_nonzero(weak)
        exact_px += np.count_nonzero(exact)
    pixels = frames * camera.width_px * camera.height_px
    return {
        "name": out_dir.name,
        "table_row": asdict(scene.spec),
        "num_frames": frames,
        "target_fraction": round(weak_px / pixels, 4),
        "exact_fraction": round(exact_px / pixels, 4),
        **scene.description,
    }, pending


class _Cancelled(Exception):
    """Raised in a render thread after another one failed."""


def _render_all(
    params: dict, camera: _PinholeCamera, staging: pathlib.Path, indices: list[int] | None = None
) -> list[dict]:
    """Render the sequences `indices` (default: the whole table) into staging; returns their descriptions in order.

    Sequences are independent (own random streams), so they render in parallel threads (numpy and
    OpenCV release the GIL) while another thread encodes the PNGs. The first failure stops the
    others and is re-raised once every thread has finished, so nothing writes into staging after.
    """
    indices = list(range(len(DATASET_TABLE))) if indices is None else list(indices)
    counts = sequence_frame_counts(params["scale"])
    _field_line_texture()  # build the shared cache once, not in every thread
    stop = threading.Event()
    workers = max(1, min(_RENDER_THREADS, os.cpu_count() or 1, len(indices)))
    with ThreadPoolExecutor(max_workers=1) as writer, ThreadPoolExecutor(max_workers=workers) as renderers:
        futures = [
            renderers.submit(
                _render_sequence,
                params["seed"],
                index,
                counts[index],
                camera,
                staging / SEQUENCE_NAMES[index],
                writer,
                stop,
            )
            for index in indices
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


def _check_scale(value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"scale must be a positive finite number, got {value!r}")
    return float(value)


def _parameters(scale, width, height, seed) -> dict:
    return {
        "scale": _check_scale(scale),
        "width": check_int("width", width, 16),
        "height": check_int("height", height, 16),
        "seed": check_int("seed", seed, 0),
    }


def generate_synthetic_spl(
    root: str | os.PathLike,
    *,
    scale: float = 0.25,
    width: int = 320,
    height: int = 240,
    seed: int = 0,
) -> pathlib.Path:
    """Write the data set (the 20 sequences of DATASET_TABLE) under root and return root.

    Sequence i, named SEQUENCE_NAMES[i], gets sequence_frame_counts(scale)[i] frames:
    max(MIN_FRAMES, round(table count * scale)); scale=1 gives the table's 2,585 frames.
    Layout: `<root>/<sequence>/frames/NNNNNN.png` (8-bit RGB), `<root>/<sequence>/labels/NNNNNN.png`
    (the weak label, 8-bit, 255 = the ray meets the carpet, 0 = background),
    `<root>/<sequence>/exact/NNNNNN.png` (the exact label: 255 = the carpet itself is visible) and
    `<root>/dflow_synthetic.json` (parameters, version, per-sequence table row and notes). A root
    already holding this version with the same parameters is returned as is. Otherwise everything
    is rendered into a temporary sibling folder that is then renamed to root, so root is never
    half-written and a failure leaves nothing behind; an outdated synthetic set at root is
    replaced, any other non-empty folder is refused with FileExistsError.

    Raises ValueError naming the argument when scale is not a positive finite number (bools
    refused), width or height is not an integer >= 16, or seed is not an integer >= 0.
    """
    params = _parameters(scale, width, height, seed)
    root = pathlib.Path(root)
    if is_current(root, SYNTHETIC_VERSION, params):
        return root
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and read_metadata(root) is None:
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
            "num_frames": sum(s["num_frames"] for s in sequences),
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
                LABELS_DIR: "weak: the pixel's ray meets the carpet rectangle on the ground plane (objects ignored)",
                EXACT_DIR: "exact: the visible surface is the carpet (lines and shadows included, objects excluded)",
            },
            "field": {
                "length_m": FIELD_LENGTH_M,
                "width_m": FIELD_WIDTH_M,
                "border_strip_m": BORDER_STRIP_M,
                "line_width_m": LINE_WIDTH_M,
            },
            "mean_target_fraction": round(float(np.mean([s["target_fraction"] for s in sequences])), 4),
            "mean_exact_fraction": round(float(np.mean([s["exact_fraction"] for s in sequences])), 4),
            "sequences": sequences,
        }
        (staging / METADATA_FILE).write_text(json.dumps(metadata, indent=2) + "\n")
        splits = {split: [SEQUENCE_NAMES[i] for i in rows] for split, rows in SPLIT_ROWS.items()}
        (staging / "splits.yaml").write_text(
            "".join(f"{split}: [{', '.join(names)}]\n" for split, names in splits.items())
        )
        move_into_place(staging, root, lambda r: is_current(r, SYNTHETIC_VERSION, params))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return root


__all__ = [
    "DATASET_TABLE",
    "MIN_FRAMES",
    "SEQUENCE_NAMES",
    "SYNTHETIC_VERSION",
    "SequenceSpec",
    "generate_synthetic_spl",
    "sequence_frame_counts",
]
