"""The Nao's head camera: a pinhole's per-pixel rays, camera rotations, where rays meet the ground
and the carpet (the weak label), the view's image motion, and the pixel rectangles objects cover."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dflow.data.synthetic.spl.geometry import CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, HFOV_DEG, VFOV_DEG


@dataclass(frozen=True)
class _PinholeCamera:
    """Intrinsics and per-pixel arrays (height_px, width_px) float32: the unit rays in the camera frame
    (x right, y down, z forward), ray_norm the length of the unnormalised ray (x/f_x, y/f_y, 1), and
    image_u/v the pixel centres in [-1, 1]."""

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
def _pinhole_camera(
    width_px: int, height_px: int, hfov_deg: float = HFOV_DEG, vfov_deg: float = VFOV_DEG
) -> _PinholeCamera:
    fx_px = (width_px / 2) / math.tan(math.radians(hfov_deg) / 2)
    fy_px = (height_px / 2) / math.tan(math.radians(vfov_deg) / 2)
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


def _carpet_mask(position_m: np.ndarray, rays: tuple[np.ndarray, ...]) -> np.ndarray:
    """The weak label: rays whose ground hit lies on the carpet rectangle; (H, W) bool."""
    descends = rays[2] < -1e-6  # rays that do not descend never hit the ground
    with np.errstate(divide="ignore", invalid="ignore"):
        t_m = np.where(descends, -position_m[2] / rays[2], 0.0).astype(np.float32)
    ground_x = position_m[0] + t_m * rays[0]
    ground_y = position_m[1] + t_m * rays[1]
    return descends & (np.abs(ground_x) <= CARPET_HALF_LENGTH_M) & (np.abs(ground_y) <= CARPET_HALF_WIDTH_M)


def _image_motion(rotations: np.ndarray) -> np.ndarray:
    """How far the view centre moves per frame in normalised image units (x/z, y/z), (F, 2): central
    differences of where the neighbouring frames' optical axes land in each frame's image."""
    frames = len(rotations)
    if frames < 2:
        return np.zeros((frames, 2))
    t = np.arange(frames)
    before, after = np.maximum(t - 1, 0), np.minimum(t + 1, frames - 1)
    ends = rotations[np.stack([before, after], axis=1), :, 2] @ rotations  # the neighbours' axes in this camera's frame
    projected = ends[..., :2] / np.maximum(ends[..., 2:], 1e-3)
    return (projected[:, 1] - projected[:, 0]) / (after - before)[:, None]


def _screen_rects(corners_m: np.ndarray, position_m: np.ndarray, rotation: np.ndarray, camera: _PinholeCamera):
    """Pixel rectangles covering N convex objects given by their corners (N, P, 3): rects (N, 4) int as
    row0, row1, col0, col1 and visible (N,) bool. What is behind the camera is clipped away first: the
    hull is spanned by the corners in front and where edges to the corners behind cross the near plane.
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
    big, rows, cols = 1e9, camera.height_px, camera.width_px
    col0 = np.floor(np.where(usable, u, big).min(axis=1)) - 1
    col1 = np.ceil(np.where(usable, u, -big).max(axis=1)) + 1
    row0 = np.floor(np.where(usable, v, big).min(axis=1)) - 1
    row1 = np.ceil(np.where(usable, v, -big).max(axis=1)) + 1
    rects = np.stack([row0, row1, col0, col1], axis=1).clip(0, [rows, rows, cols, cols]).astype(int)
    visible = front.any(axis=1) & (rects[:, 0] < rects[:, 1]) & (rects[:, 2] < rects[:, 3])
    return rects, visible
