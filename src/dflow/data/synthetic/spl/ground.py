"""The ground as the camera sees it: carpet, lines and mowing stripes filtered by each pixel's
footprint, the floor around the carpet, the glare of lamps and sun, and soft shadows."""

from __future__ import annotations

import math

import cv2
import numpy as np

from dflow.data.synthetic.spl.camera import _PinholeCamera, _screen_rects
from dflow.data.synthetic.spl.field import _LINE_FIELD_CAP_M, LINE_TEXEL_M, _field_line_texture
from dflow.data.synthetic.spl.geometry import CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, LINE_WIDTH_M
from dflow.data.synthetic.spl.scene import _Scene
from dflow.data.synthetic.spl.textures import (
    _CARPET_TEXTURE_ORIGIN_M,
    _FLOOR_GLOSS,
    CARPET_TEXEL_M,
    _planes,
    _sample_texture,
)
from dflow.data.synthetic.spl.venue import _Venue

# Glare lobe of the grass: angular spread in azimuth (rad) and in the sine of the elevation.
_GLARE_AZIMUTH_RAD = math.radians(7)
_GLARE_ELEVATION = 0.25


def _footprint_metric(
    scene: _Scene, frame: int, camera: _PinholeCamera, rows: slice, rays, t_ground: np.ndarray, on_floor: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """g_xx, g_yy, g_xy (h, W): the metric of a pixel's ground footprint, J J^T of the Jacobian of the
    ground point w.r.t. pixel (u, v). With the unnormalised ray d(u, v) = R (x/fx, y/fy, 1),
    dg/du = t' (R[:, 0]/fx - d R[2, 0]/(fx d_z))."""
    ray_x, ray_y, ray_z = rays
    rotation = scene.camera_rotation[frame]
    du = [float(c) for c in rotation[:, 0] / camera.fx_px]
    dv = [float(c) for c in rotation[:, 1] / camera.fy_px]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = t_ground / camera.ray_norm[rows]
        slope_x = np.where(on_floor, ray_x / ray_z, 0.0).astype(np.float32)
        slope_y = np.where(on_floor, ray_y / ray_z, 0.0).astype(np.float32)
    jxu, jyu = scale * (du[0] - slope_x * du[2]), scale * (du[1] - slope_y * du[2])
    jxv, jyv = scale * (dv[0] - slope_x * dv[2]), scale * (dv[1] - slope_y * dv[2])
    return jxu * jxu + jxv * jxv, jyu * jyu + jyv * jyv, jxu * jyu + jxv * jyv


def _mowing_stripes(
    venue: _Venue, ground_x: np.ndarray, ray_x: np.ndarray, ray_y: np.ndarray, footprint_x: np.ndarray
) -> np.ndarray:
    """Brightness factor (h, W) of the mowing stripes: alternate bands across the length have their
    pile leaning towards +x and -x, so a band looks lighter seen along its lean and darker against
    it (and alike from the side); where a footprint spans a band they average out instead of aliasing."""
    along_x = ray_x / (np.sqrt(ray_x * ray_x + ray_y * ray_y) + 1e-6)
    band = np.clip(np.cos(ground_x * (np.pi / venue.stripe_width_m)) * 6.0, -1.0, 1.0)
    fade = np.clip(1.0 - footprint_x * (1.0 / venue.stripe_width_m), 0.0, 1.0)
    return 1.0 + venue.stripe_contrast * band * fade * (0.3 + 0.7 * along_x)


def _render_ground(
    scene: _Scene, frame: int, camera: _PinholeCamera, rays, rows: slice, t_floor: np.ndarray, on_floor: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Radiance (h, W, 3) of the floor seen in image rows `rows`, and whether it is carpet, (h, W) bool;
    t_floor and on_floor (h, W) are the distance to the floor along each ray and whether it is seen."""
    venue = scene.venue
    ray_x, ray_y, ray_z = (ray[rows] for ray in rays)
    px, py = (float(c) for c in scene.camera_position_m[frame][:2])
    t_ground = np.where(on_floor, t_floor, 0.0).astype(np.float32)
    ground_x, ground_y = px + t_ground * ray_x, py + t_ground * ray_y
    on_carpet = on_floor & (np.abs(ground_x) <= CARPET_HALF_LENGTH_M) & (np.abs(ground_y) <= CARPET_HALF_WIDTH_M)
    g_xx, g_yy, g_xy = _footprint_metric(scene, frame, camera, rows, (ray_x, ray_y, ray_z), t_ground, on_floor)
    carpet_origin = (-CARPET_HALF_LENGTH_M, -CARPET_HALF_WIDTH_M)
    far_from_lines = (_LINE_FIELD_CAP_M, 1, 0, 0)
    lines = _sample_texture(_field_line_texture(), ground_x, ground_y, carpet_origin, LINE_TEXEL_M, far_from_lines)
    line_dist, n_xx, n_yy, n_xy = _planes(lines)
    line_footprint = np.sqrt(np.maximum(n_xx * g_xx + n_yy * g_yy + 2 * n_xy * g_xy, 0.0))
    line_cover = _box_coverage(line_dist, LINE_WIDTH_M / 2, line_footprint)
    footprint_x = np.sqrt(g_xx)
    carpet_cover = _box_coverage(ground_x, CARPET_HALF_LENGTH_M, footprint_x) * _box_coverage(
        ground_y, CARPET_HALF_WIDTH_M, np.sqrt(g_yy)
    )
    shadow = _shadow_factor(scene, frame, camera, rows, ground_x, ground_y)
    stripes = _mowing_stripes(venue, ground_x, ray_x, ray_y, footprint_x)
    # Blend per colour plane: contiguous planes are faster than broadcasting over channels.
    carpet = _sample_texture(scene.carpet_texture, ground_x, ground_y, _CARPET_TEXTURE_ORIGIN_M, CARPET_TEXEL_M)
    *carpet_rgb, light = _planes(carpet)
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
    All arguments are (h, W): ground points and the unit view rays that hit them. The glare peaks where
    the mirrored view ray points at a light; rough grass spreads it far more in elevation than in
    azimuth, so a low light's reflection is a streak towards the camera. The sun's needs sunlight."""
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
    """Fraction of a pixel's ground footprint, a box of `footprint_m` centred at `offset_m`, inside
    [-half_width, half_width]: thin lines far away dim to width/footprint instead of flickering."""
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
