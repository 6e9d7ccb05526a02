"""One sequence's scene, drawn from its table row and seed: a camera path whose views mix field and
background, the lighting and exposure, the objects on and around the field, and their shadows."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dflow.data.synthetic.spl.camera import _carpet_mask, _pinhole_camera, _world_rays
from dflow.data.synthetic.spl.geometry import (
    BALL_RADIUS_M,
    CARPET_HALF_LENGTH_M,
    CARPET_HALF_WIDTH_M,
    FIELD_LENGTH_M,
    FIELD_WIDTH_M,
)
from dflow.data.synthetic.spl.light import _Exposure, _light_carpet, _plan_exposure, _plan_light, _SceneLight
from dflow.data.synthetic.spl.look import DEFAULT, Look
from dflow.data.synthetic.spl.motion import _ball_motion, _plan_camera, _smooth_walk, _walk_on_field
from dflow.data.synthetic.spl.objects import (
    _Ball,
    _Box,
    _furniture_box,
    _goal_boxes,
    _person_box,
    _robot_box,
    _team_jerseys,
)
from dflow.data.synthetic.spl.table import DATASET_TABLE, SequenceSpec
from dflow.data.synthetic.spl.textures import _grey, _texel_grid_m
from dflow.data.synthetic.spl.venue import _Venue, _venue

# Camera paths are drawn again until their views mix field and background, judged on a coarse
# raster so that the accepted scene does not depend on the resolution.
_PLAN_WIDTH_PX = 64
_PLAN_HEIGHT_PX = 48
_MAX_PLAN_ATTEMPTS = 200


@dataclass(frozen=True)
class _Scene:
    """Everything needed to render one sequence; arrays with a leading F are per frame. carpet_texture
    (see _light_carpet), floor_texture (rows, cols, 3) and wall_atlas (rows, cols, 4: colour and alpha)
    are the venue's, lit. box_corners_m (F, N, 8, 3) bound the N boxes and the shadow fields describe S
    soft shadows (see _shadows); image_motion (F, 2) is from _image_motion."""

    spec: SequenceSpec
    look: Look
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


def _views_mix_field_and_background(positions: np.ndarray, rotations: np.ndarray, look: Look) -> bool:
    """Whether a camera path sees 25-75% carpet on average, and a field/background mix in half its frames."""
    camera = _pinhole_camera(_PLAN_WIDTH_PX, _PLAN_HEIGHT_PX, look.hfov_deg, look.vfov_deg)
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


def _sample_robots(
    rng: np.random.Generator, frames: int, recording: str, camera_xy_m: np.ndarray, ball: _Ball | None, look: Look
) -> list[_Box]:
    """The robots besides the camera's own, apart on the field: in a game (five a side) they run, some
    after the ball; in tests half of them stroll."""
    game = recording == "Game"
    own, other = _team_jerseys(rng)
    if game:
        jerseys = [own] * 4 + [other] * 5
    elif recording == "Multi-testing":
        jerseys = [own if rng.random() < 0.6 else other for _ in range(int(rng.integers(2, 6)))]
    else:
        jerseys = []
    field_limit = (FIELD_LENGTH_M / 2 + 0.3, FIELD_WIDTH_M / 2 + 0.3)
    placed = [np.asarray(camera_xy_m, dtype=float)]
    robots = []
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
        heading0, turn = rng.uniform(-np.pi, np.pi), rng.normal(0, 0.03)
        wobble = 0.05 if speed_m_per_frame > 0 else 0.0
        xy, heading = _walk_on_field(
            rng, frames, start, heading0, speed_m_per_frame, turn, field_limit, wobble_rad=wobble, target_xy_m=target
        )
        robots.append(_robot_box(xy, heading, jersey, rng, look.robot_shell_grey))
    return robots


def _people_around(
    rng: np.random.Generator, frames: int, location: str, near_half_m: tuple[float, float]
) -> list[_Box]:
    """People standing between the carpet and the walls, shifting a little."""
    people = []
    for _ in range(int(rng.integers(*_PEOPLE_AROUND[location]))):
        xy = _sample_off_carpet_xy(rng, *near_half_m)
        drift = _smooth_walk(rng, frames, 0.02, 4.0)[:, None] * np.array([[1.0, 0.6]])
        people.append(_person_box(xy + drift, np.full(frames, rng.uniform(-np.pi, np.pi)), rng))
    return people


def _referees(rng: np.random.Generator, frames: int, ball: _Ball | None) -> list[_Box]:
    """One or two referees walking along the touch lines on the border strip, following play."""
    x = 0.8 * (ball.centre_m[:, 0] if ball is not None else np.zeros(frames))
    # Overwritten in place: x[i] still holds play's position when the lagged follower reads it.
    for i in range(1, frames):
        x[i] = x[i - 1] + 0.1 * (x[i] - x[i - 1])
    referees = []
    for side in rng.choice([-1.0, 1.0], size=int(rng.integers(1, 3)), replace=False):
        y = side * (FIELD_WIDTH_M / 2 + rng.uniform(0.3, 0.5)) + _smooth_walk(rng, frames, 0.01, 3.0)
        referees.append(_person_box(np.column_stack([x, y]), np.full(frames, -side * np.pi / 2), rng))
    return referees


def _watching_team_member(rng: np.random.Generator, frames: int) -> list[_Box]:
    """Sometimes a team member stands on the border strip, watching the test."""
    if rng.random() >= 0.3:
        return []
    side = 1.0 if rng.random() < 0.5 else -1.0
    xy = np.array([rng.uniform(-4.0, 4.0), side * (FIELD_WIDTH_M / 2 + rng.uniform(0.3, 0.55))])
    drift = _smooth_walk(rng, frames, 0.01, 4.0)[:, None] * np.array([[1.0, 0.3]])
    return [_person_box(xy + drift, np.full(frames, -side * np.pi / 2 + rng.normal(0, 0.3)), rng)]


def _furniture(
    rng: np.random.Generator, frames: int, location: str, near_half_m: tuple[float, float]
) -> tuple[list[_Box], bool]:
    """Benches, tables and cases off the carpet, and whether the first is a green bench."""
    green_bench = rng.random() < 0.5
    furniture = []
    for i in range(int(rng.integers(*_FURNITURE[location]))):
        xy = np.tile(_sample_off_carpet_xy(rng, *near_half_m), (frames, 1))
        yaw = np.full(frames, rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.1))
        furniture.append(_furniture_box(xy, yaw, rng, green=green_bench and i == 0))
    return furniture, bool(green_bench and furniture)


def _sample_objects(
    rng: np.random.Generator,
    frames: int,
    spec: SequenceSpec,
    venue: _Venue,
    camera_xy_m: np.ndarray,
    ball: _Ball | None,
    look: Look,
) -> tuple[list[_Box], dict]:
    """Robots on the field (by recording type), people and furniture around it, the two goals; and a description."""
    robots = _sample_robots(rng, frames, spec.recording, camera_xy_m, ball, look)
    near_half_m = (
        min(venue.room_half_length_m, CARPET_HALF_LENGTH_M + 4.0),
        min(venue.room_half_width_m, CARPET_HALF_WIDTH_M + 4.0),
    )
    around = _people_around(rng, frames, spec.location, near_half_m)
    on_carpet = _referees(rng, frames, ball) if spec.recording == "Game" else _watching_team_member(rng, frames)
    furniture, green_bench = _furniture(rng, frames, spec.location, near_half_m)
    goals = [box for side in (-1.0, 1.0) for box in _goal_boxes(side, frames, _grey(rng.uniform(0.7, 0.9)))]
    description = {"num_robots": len(robots), "people_on_carpet": len(on_carpet), "green_bench": green_bench}
    return robots + around + on_carpet + furniture + goals, description


_SURROUNDINGS = {
    "Indoor(Germany)": "competition hall",
    "Indoor(UNSW)": "lab",
    "Indoor(Sydney)": "convention venue",
    "Outdoor(Sydney)": "outdoor (trees, buildings, sky)",
}


def _plan_views(
    rng: np.random.Generator, frames: int, spec: SequenceSpec, look: Look
) -> tuple[_Ball | None, np.ndarray, np.ndarray, np.ndarray, dict]:
    """The ball and the camera path (positions, rotations, image motion, description), drawn again
    until the views mix field and background."""
    has_ball = rng.random() < {"Single-testing": 0.6, "Multi-testing": 0.8, "Game": 1.0}[spec.recording]
    for _ in range(_MAX_PLAN_ATTEMPTS):
        ball = _ball_motion(rng, frames, kicks=spec.recording == "Game") if has_ball else None
        positions, rotations, image_motion, motion = _plan_camera(rng, frames, ball, spec, look.camera_height_m)
        if _views_mix_field_and_background(positions, rotations, look):
            break
    return ball, positions, rotations, image_motion, motion


def _lit_surfaces(venue: _Venue, light: _SceneLight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The venue's carpet, floor and wall atlas as this sequence's light falls on them (see _Scene)."""
    carpet = _light_carpet(venue.carpet_albedo, light.illuminance)
    floor_x, floor_y = _texel_grid_m(venue.room_half_length_m, venue.room_half_width_m, venue.floor_texel_m)
    floor = venue.floor_albedo * light.illuminance.at(floor_x, floor_y)[..., :1]
    walls = venue.wall_albedo * light.wall_light + venue.wall_emissive * light.window_light
    return carpet, floor.astype(np.float32), np.dstack([walls, venue.wall_alpha]).astype(np.float32)


def _shadows(
    boxes: list[_Box], ball: _Ball | None, light: _SceneLight, frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Soft shadows of the boxes that cast one and of the ball: centres (F, S, 2), radii and
    strengths (S,), and the corners (F, S, 4, 3) of the floor squares that bound them."""
    casters = [
        (box.centre_xy_m, box.shadow_radius_m, light.shadow_strength) for box in boxes if box.shadow_radius_m > 0
    ]
    if ball is not None:
        casters.append((ball.centre_m[:, :2], BALL_RADIUS_M * 1.2, 0.5))
    # A low sun throws shadows away from it, longer for taller (wider) objects.
    centres = (
        np.stack([centre + light.shadow_offset_xy_m * (radius / 0.2) for centre, radius, _ in casters], axis=1)
        if casters
        else np.zeros((frames, 0, 2))
    )
    radius = np.array([radius for _, radius, _ in casters], dtype=float) * light.shadow_scale
    strength = np.array([strength for _, _, strength in casters], dtype=float)
    square = np.array([[-1, -1, 0], [-1, 1, 0], [1, -1, 0], [1, 1, 0]], dtype=float)
    corners = np.concatenate([centres, np.zeros_like(centres[..., :1])], axis=-1)[:, :, None, :]
    return centres, radius, strength, corners + 3 * radius[None, :, None, None] * square[None, None]


def _sample_scene(seed: int, index: int, frames: int, look: Look = DEFAULT) -> _Scene:
    """The scene of sequence `index` (its table row) with `frames` frames, drawn from its own random
    streams, rendered in `look`."""
    spec = DATASET_TABLE[index]
    venue = _venue(seed, spec.location, look)
    ball, positions, rotations, image_motion, motion = _plan_views(
        np.random.default_rng([seed, index, 0]), frames, spec, look
    )
    rng = np.random.default_rng([seed, index, 1])
    light = _plan_light(rng, spec.lighting, venue)
    carpet, floor, wall_atlas = _lit_surfaces(venue, light)
    boxes, objects = _sample_objects(rng, frames, spec, venue, positions[0, :2], ball, look)
    shadow_centres, shadow_radius, shadow_strength, shadow_corners = _shadows(boxes, ball, light, frames)
    exposure = _plan_exposure(rng, spec, frames, np.unwrap(np.arctan2(rotations[:, 1, 2], rotations[:, 0, 2])))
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
        look=look,
        venue=venue,
        light=light,
        exposure=exposure,
        carpet_texture=carpet,
        floor_texture=floor,
        wall_atlas=wall_atlas,
        camera_position_m=positions,
        camera_rotation=rotations,
        image_motion=image_motion,
        boxes=boxes,
        box_corners_m=np.stack([box.corners_m() for box in boxes], axis=1),
        ball=ball,
        shadow_centre_xy_m=shadow_centres,
        shadow_radius_m=shadow_radius,
        shadow_strength=shadow_strength,
        shadow_corners_m=shadow_corners,
        description=description,
    )
