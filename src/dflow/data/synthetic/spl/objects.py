"""The objects of a scene: vertical boxes (robots in jerseys, people, furniture, goal posts, bars and
nets) and the patterned ball."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dflow.data.synthetic.spl.geometry import (
    BALL_RADIUS_M,
    FIELD_LENGTH_M,
    GOAL_DEPTH_M,
    GOAL_HEIGHT_M,
    GOAL_INNER_WIDTH_M,
    GOAL_POST_DIAMETER_M,
    ROBOT_DEPTH_M,
    ROBOT_HEIGHT_M,
    ROBOT_WIDTH_M,
)
from dflow.data.synthetic.spl.textures import _grey, _hsv_rgb, _random_colour


@dataclass(frozen=True)
class _Box:
    """A vertical box (robot, person, furniture or goal part) standing or hanging in the room, maybe
    moving. centre_xy_m (F, 2) and yaw_rad (F,) per frame; half_size_m is (along local x, along local
    y). Faces normal to local x are coloured by `face_bands`, the others by `side_bands`:
    (tops_m (K,), rgb (K, 3)), each colour up to its top. `alpha` < 1 blends the box over what is behind
    it without occluding (goal nets); `shadow_radius_m` > 0 casts a contact shadow."""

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
        # The four corners at the bottom, then the four at the top.
        return np.concatenate([np.stack([x, y, np.full_like(x, z)], axis=-1) for z in self.z_range_m], axis=1)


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


def _robot_box(
    centre_xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    jersey_rgb: np.ndarray,
    rng: np.random.Generator,
    shell_grey: tuple[float, float],
) -> _Box:
    """A Nao: a shell of grey level `shell_grey` (low, high) with grey parts, dark joints, the team
    jersey on the torso and a dark eye band."""
    white = _grey(rng.uniform(*shell_grey))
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
