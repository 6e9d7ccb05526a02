"""The field's white lines: their centre segments and a distance field of them over the carpet, which
the ground's rendering filters by each pixel's footprint."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from dflow.data.synthetic.spl.geometry import (
    CARPET_HALF_LENGTH_M,
    CARPET_HALF_WIDTH_M,
    CENTRE_CIRCLE_RADIUS_M,
    FIELD_LENGTH_M,
    FIELD_WIDTH_M,
    GOAL_AREA_LENGTH_M,
    GOAL_AREA_WIDTH_M,
    MARK_SIZE_M,
    PENALTY_AREA_LENGTH_M,
    PENALTY_AREA_WIDTH_M,
    PENALTY_MARK_DISTANCE_M,
)
from dflow.data.synthetic.spl.textures import _texel_grid_m

LINE_TEXEL_M = 0.02
_LINE_FIELD_CAP_M = 1.0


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
    """Distance field of the line centres over the carpet, (H_t, W_t, 4) float32. Channel 0 is the
    distance in metres to the nearest line centre, capped at _LINE_FIELD_CAP_M; channels 1..3 are n_x^2,
    n_y^2 and n_x*n_y of the unit normal towards that line: a sign-free form that survives bilinear
    interpolation across a line, which is all the footprint needs."""
    grid_x, grid_y = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, LINE_TEXEL_M)
    xs, ys = grid_x[0], grid_y[:, 0]
    best = np.full(grid_x.shape, _LINE_FIELD_CAP_M, dtype=np.float32)
    normal_x, normal_y = np.ones_like(best), np.zeros_like(best)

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
