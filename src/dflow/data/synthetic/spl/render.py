"""One frame before the sensor: rays cast into the venue (walls, ceiling or sky, the ground), the boxes
and the ball z-buffered over it, and the weak and exact labels."""

from __future__ import annotations

import math

import cv2
import numpy as np

from dflow.data.synthetic.spl.camera import _PinholeCamera, _screen_rects, _world_rays
from dflow.data.synthetic.spl.geometry import BALL_RADIUS_M
from dflow.data.synthetic.spl.ground import _render_ground
from dflow.data.synthetic.spl.objects import _PENTAGON_COS, _PENTAGON_DIRECTIONS, _Box
from dflow.data.synthetic.spl.scene import _Scene
from dflow.data.synthetic.spl.textures import _sample_texture


def _wall_coordinate_m(hit_x, hit_y, wall_x_hit, half_length_m: float, half_width_m: float) -> np.ndarray:
    """Position along the unrolled walls (see _make_wall_atlas) of wall hits; all arrays (H, W), metres."""
    along_x_walls = np.where(hit_x > 0, half_width_m + hit_y, 3 * half_width_m + 2 * half_length_m - hit_y)
    along_y_walls = np.where(
        hit_y > 0, 2 * half_width_m + half_length_m - hit_x, 4 * half_width_m + 3 * half_length_m + hit_x
    )
    return np.where(wall_x_hit, along_x_walls, along_y_walls)


def _render_environment(scene: _Scene, frame: int, camera: _PinholeCamera, rays) -> tuple[np.ndarray, ...]:
    """Floor, carpet with lines, walls or backdrop, ceiling or sky along the unit rays (three (H, W)):
    radiance (H, W, 3), depth along the ray in m (H, W), and whether it meets the carpet (H, W) bool."""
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


def _draw_box(
    box: _Box, frame: int, rect, scene: _Scene, rays, radiance: np.ndarray, depth: np.ndarray, covered: np.ndarray
) -> None:
    """Ray-cast one box inside its pixel rect into radiance (H, W, 3) and depth (H, W), in place, and
    set covered (H, W) bool where it is seen (translucent boxes included)."""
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


def _render_radiance(scene: _Scene, frame: int, camera: _PinholeCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene in one frame before the sensor: radiance (H, W, 3) float32, and the carpet and exact
    labels (H, W) bool: every ray meeting the carpet, less those an object intercepts first."""
    position, rotation = scene.camera_position_m[frame], scene.camera_rotation[frame]
    rays = _world_rays(camera, rotation)
    radiance, depth, on_carpet = _render_environment(scene, frame, camera, rays)
    covered = np.zeros_like(on_carpet)
    rects, visible = _screen_rects(scene.box_corners_m[frame], position, rotation, camera)
    shown = np.flatnonzero(visible)
    for k in [k for k in shown if scene.boxes[k].alpha >= 1.0]:
        _draw_box(scene.boxes[k], frame, rects[k], scene, rays, radiance, depth, covered)
    if scene.ball is not None:
        ball_rects, ball_visible = _screen_rects(scene.ball.corners_m(frame), position, rotation, camera)
        if ball_visible[0]:
            _draw_ball(scene, frame, ball_rects[0], rays, radiance, depth, covered)
    # Nets last, over whatever opaque surface is behind them.
    for k in [k for k in shown if scene.boxes[k].alpha < 1.0]:
        _draw_box(scene.boxes[k], frame, rects[k], scene, rays, radiance, depth, covered)
    return radiance, on_carpet, on_carpet & ~covered
