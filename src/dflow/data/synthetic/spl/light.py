"""How a sequence is lit and exposed: the illuminance on the ground, lamps, sun and sky for each
lighting row, and per frame the light level, white balance and light gradient the camera sees."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from dflow.data.synthetic.spl.geometry import CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M
from dflow.data.synthetic.spl.motion import _smooth_walk
from dflow.data.synthetic.spl.table import SequenceSpec
from dflow.data.synthetic.spl.textures import CARPET_TEXEL_M, _sample_texture, _smooth_noise, _texel_grid_m
from dflow.data.synthetic.spl.venue import _Venue

ILLUMINANCE_TEXEL_M = 0.1


@dataclass(frozen=True)
class _Illuminance:
    """Light on the ground relative to its mean over the carpet: grid (rows, cols, 2) float32 at
    ILLUMINANCE_TEXEL_M from origin_xy_m holds the illuminance and the share of it that is direct
    sunlight (which gates the sun's glare)."""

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
    """Outdoor sky radiance by ray direction: a horizon-to-zenith gradient plus the sun's glow, if any."""

    horizon_rgb: np.ndarray
    zenith_rgb: np.ndarray
    sun_direction: np.ndarray | None = None
    sun_rgb: np.ndarray = field(default_factory=lambda: np.zeros(3))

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
    """How one sequence's scene is lit (fixed over the sequence); the defaults are a hall's, without sun.

    Lamps at lamp_position_m (K, 3) and the sun (sun_direction (3,), towards it) glare off the grass
    with peak radiance lamp_glare (K,) and sun_glare; sheen brightens it at grazing angles. Objects
    are shaded from light_direction (3,) with `ambient`, their shadows shifted by shadow_offset_xy_m
    and grown by shadow_scale; wall_light and window_light scale the walls' albedo and emissive layers.
    """

    illuminance: _Illuminance
    lamp_position_m: np.ndarray
    lamp_glare: np.ndarray
    light_direction: np.ndarray
    ambient: float
    window_light: float
    sheen: float
    description: dict
    sun_direction: np.ndarray | None = None
    sun_glare: float = 0.0
    shadow_offset_xy_m: np.ndarray = field(default_factory=lambda: np.zeros(2))
    shadow_scale: float = 1.0
    shadow_strength: float = 0.45
    wall_light: float = 1.0
    sky: _Sky | None = None


def _window_light_quads(rng: np.random.Generator, venue: _Venue) -> tuple[list[np.ndarray], np.ndarray]:
    """Sunlight falling through a row of windows onto the floor: each pane's floor quadrilateral (4, 2)
    in metres, and the unit direction towards the sun (3,)."""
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
            # Each corner of the pane on the wall (along it, up it), carried down to the floor by the light.
            corners = ((left, sill), (left + pane, sill), (left + pane, top), (left, top))
            quads.append(np.array([-inward * wall_distance + along * s + travel * (z * reach) for s, z in corners]))
    towards_sun = np.array([-travel[0] * math.cos(elevation), -travel[1] * math.cos(elevation), math.sin(elevation)])
    return quads, towards_sun


class _LightGrid:
    """Light on the ground while a lighting plan builds it, on ILLUMINANCE_TEXEL_M texels over the
    room and one texel beyond: lamp pools and ambient light in `light`, direct sunlight in `sun_light`."""

    def __init__(self, venue: _Venue):
        half_l, half_w = venue.room_half_length_m + ILLUMINANCE_TEXEL_M, venue.room_half_width_m + ILLUMINANCE_TEXEL_M
        self.grid_x, self.grid_y = _texel_grid_m(half_l, half_w, ILLUMINANCE_TEXEL_M)
        self.origin_xy_m = (-half_l, -half_w)
        self.light = np.zeros(self.grid_x.shape, dtype=np.float32)
        self.sun_light = np.zeros_like(self.light)
        self.lamp_z = min(venue.room_height_m - 0.3, 12.0)
        self.lamps: list[tuple[float, float, float, float]] = []  # x, y, z and glare

    def pool(self, cx: float, cy: float, radius_m: float, strength: float) -> None:
        self.light += strength * np.exp(((self.grid_x - cx) ** 2 + (self.grid_y - cy) ** 2) * (-0.5 / radius_m**2))

    def spot_lamps(self, rng: np.random.Generator, count, radius_m, strength, glare) -> None:
        """Lamps over random points of the carpet, each lighting a pool; all arguments are (low, high)."""
        for _ in range(int(rng.integers(*count))):
            x, y = rng.uniform(-1, 1, size=2) * (CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M)
            self.pool(x, y, rng.uniform(*radius_m), rng.uniform(*strength))
            self.lamps.append((x, y, self.lamp_z, rng.uniform(*glare)))

    def illuminance(self) -> tuple[_Illuminance, float]:
        """The light relative to its mean over the carpet, and its spread (std) there."""
        total = self.light + self.sun_light
        on_carpet = (np.abs(self.grid_x) <= CARPET_HALF_LENGTH_M) & (np.abs(self.grid_y) <= CARPET_HALF_WIDTH_M)
        scale = 1.0 / float(total[on_carpet].mean())
        grid = np.dstack([total * scale, self.sun_light / np.maximum(total, 1e-6)]).astype(np.float32)
        return _Illuminance(grid, self.origin_xy_m), round(float(grid[..., 0][on_carpet].std()), 3)


# Each lighting row's plan lights the grid and returns the _SceneLight fields it sets.
def _hall_lamps(rng: np.random.Generator, grid: _LightGrid, venue: _Venue) -> dict:
    """Regular rows of hall lamps, their pools so wide and weak that the field looks evenly lit."""
    grid.light += 1.0
    for cx in (-3.5, 0.0, 3.5):
        for cy in (-2.0, 2.0):
            x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
            grid.pool(x, y, rng.uniform(2.5, 4.0), rng.uniform(0.04, 0.1))
            grid.lamps.append((x, y, grid.lamp_z, rng.uniform(0.15, 0.35)))
    grid.light *= 1 + 0.02 * _smooth_noise(rng, *grid.light.shape, 20)
    return {}


def _uneven_lamps(rng: np.random.Generator, grid: _LightGrid, venue: _Venue) -> dict:
    """A few lamps over the field, each lighting a bright pool of its own."""
    grid.light += rng.uniform(0.3, 0.45)
    grid.spot_lamps(rng, (3, 7), (1.2, 2.5), (0.6, 1.2), (0.35, 0.7))
    grid.light *= 1 + 0.12 * _smooth_noise(rng, *grid.light.shape, 30)
    return {"window_light": rng.uniform(1.0, 1.3)}


def _sun_through_windows(rng: np.random.Generator, grid: _LightGrid, venue: _Venue) -> dict:
    """A dim lab lit by a few spot lamps, and the sun falling through the windows in bright panes."""
    grid.light += rng.uniform(0.15, 0.25)
    grid.spot_lamps(rng, (3, 6), (0.8, 1.6), (0.8, 1.6), (0.3, 0.5))
    quads, sun_direction = _window_light_quads(rng, venue)
    mask = np.zeros(grid.light.shape, dtype=np.float32)
    for quad in quads:
        # Sub-texel corners: fillConvexPoly takes fixed-point coordinates with `shift` fraction bits.
        px = (quad - grid.origin_xy_m) / ILLUMINANCE_TEXEL_M - 0.5
        cv2.fillConvexPoly(mask, np.round(px * 16).astype(np.int32), 1.0, cv2.LINE_AA, 4)
    grid.sun_light += cv2.GaussianBlur(np.clip(mask, 0, 1), (0, 0), 0.7) * rng.uniform(1.5, 2.2)
    return {
        "sun_direction": sun_direction,
        "sun_glare": rng.uniform(0.6, 1.2),
        "light_direction": sun_direction + np.array([0.0, 0.0, 1.0]),
        "ambient": rng.uniform(0.35, 0.45),
        "window_light": rng.uniform(1.8, 2.5),
        "description": {"window_panes": len(quads)},
    }


def _floodlights(rng: np.random.Generator, grid: _LightGrid, venue: _Venue) -> dict:
    """Four floodlight masts outside the corners, each lighting a pool on its quarter of the field."""
    grid.light += rng.uniform(0.03, 0.06)
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            mast_x = sx * (CARPET_HALF_LENGTH_M + rng.uniform(1.0, 2.5))
            mast_y = sy * (CARPET_HALF_WIDTH_M + rng.uniform(1.0, 2.5))
            towards_centre = rng.uniform(0.25, 0.4)
            pool_x, pool_y = mast_x * (1 - towards_centre), mast_y * (1 - towards_centre)
            grid.pool(pool_x, pool_y, rng.uniform(2.5, 3.5), rng.uniform(0.8, 1.3))
            grid.lamps.append((mast_x, mast_y, rng.uniform(8.0, 12.0), rng.uniform(0.8, 1.4)))
    grid.light *= 1 + 0.04 * _smooth_noise(rng, *grid.light.shape, 20)
    return {
        "light_direction": np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 0.8]),
        "wall_light": 0.05,
        "window_light": 1.0,
        "sky": _Sky(
            horizon_rgb=np.array([0.09, 0.06, 0.045]) * rng.uniform(0.7, 1.3),
            zenith_rgb=np.array([0.01, 0.012, 0.025]),
        ),
    }


def _low_sun(rng: np.random.Generator, grid: _LightGrid, venue: _Venue) -> dict:
    """A low sun: a brightness gradient towards it, the ragged shadow of the tree line on its side,
    single trees' shadows elsewhere, and strong glare on the grass looking into it."""
    azimuth = rng.uniform(0, 2 * np.pi)
    elevation = math.radians(rng.uniform(12, 28))
    cos_a, sin_a = math.cos(azimuth), math.sin(azimuth)
    s = grid.grid_x * cos_a + grid.grid_y * sin_a
    s_edge = abs(CARPET_HALF_LENGTH_M * cos_a) + abs(CARPET_HALF_WIDTH_M * sin_a)
    edge = s_edge * (1 - 2 * rng.uniform(0.15, 0.4))
    shaded = s > edge + 0.8 * _smooth_noise(rng, *grid.light.shape, 15)
    # Single trees in front of the tree line: blotches of shade just beyond its shadow's edge.
    tree_shadows = (_smooth_noise(rng, *grid.light.shape, 10) > 1.0) & (s > edge - 3.0)
    direct = cv2.GaussianBlur(np.where(shaded | tree_shadows, 0.0, 1.0).astype(np.float32), (0, 0), 1.5)
    grid.sun_light += direct * (1 + rng.uniform(0.2, 0.35) * np.clip(s / s_edge, -1.0, 1.0))
    grid.light += rng.uniform(0.25, 0.35)
    sun_direction = np.array([math.cos(elevation) * cos_a, math.cos(elevation) * sin_a, math.sin(elevation)])
    return {
        "sun_direction": sun_direction,
        "sun_glare": rng.uniform(0.6, 1.0),
        "light_direction": sun_direction,
        "ambient": rng.uniform(0.3, 0.4),
        "shadow_offset_xy_m": -np.array([cos_a, sin_a]) * rng.uniform(0.25, 0.4),
        "shadow_scale": 1.5,
        "shadow_strength": 0.6,
        "wall_light": 1.1,
        "window_light": 0.0,
        "sheen": rng.uniform(0.1, 0.2),
        "sky": _Sky(
            horizon_rgb=np.array([1.05, 1.1, 1.2]) * rng.uniform(0.9, 1.1),
            zenith_rgb=np.array([0.35, 0.55, 1.0]) * rng.uniform(0.9, 1.1),
            sun_direction=sun_direction.astype(np.float32),
            sun_rgb=np.array([1.0, 0.9, 0.7]),
        ),
        "description": {"sun_elevation_deg": round(math.degrees(elevation), 1)},
    }


_LIGHTING_PLANS = {
    "Constant": _hall_lamps,
    "Uneven(medium)": _uneven_lamps,
    "Extremely uneven": _sun_through_windows,
    "Night": _floodlights,
    "Morning(uneven)": _low_sun,
}


def _plan_light(rng: np.random.Generator, lighting: str, venue: _Venue) -> _SceneLight:
    """The lighting of one sequence from its table row's lighting: illuminance, glare sources, sky."""
    plan = _LIGHTING_PLANS["Constant" if lighting.startswith("Constant") else lighting]
    grid = _LightGrid(venue)
    drawn = {  # every lighting row draws these; its plan may replace them
        "light_direction": np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), 1.0]),
        "ambient": rng.uniform(0.45, 0.65),
        "window_light": rng.uniform(0.8, 1.1),
        "sheen": rng.uniform(0.04, 0.12),
    }
    settings = {**drawn, **plan(rng, grid, venue)}
    illuminance, spread = grid.illuminance()
    lamps = np.array(grid.lamps, dtype=np.float64).reshape(-1, 4)
    direction = settings.pop("light_direction")
    return _SceneLight(
        illuminance=illuminance,
        lamp_position_m=lamps[:, :3],
        lamp_glare=lamps[:, 3],
        light_direction=(direction / np.linalg.norm(direction)).astype(np.float32),
        description={**settings.pop("description", {}), "illuminance_spread": spread},
        **settings,
    )


def _light_carpet(albedo: np.ndarray, illuminance: _Illuminance) -> np.ndarray:
    """Lit carpet, (rows + 2, cols + 2, 4) float32 from the albedo (rows, cols, 3): the lit colour and the
    illuminance (to light the lines with); its corner is at _CARPET_TEXTURE_ORIGIN_M."""
    grid_x, grid_y = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, CARPET_TEXEL_M)
    light = illuminance.at(grid_x, grid_y)[..., 0]
    texture = np.dstack([albedo * light[..., None], light]).astype(np.float32)
    # One replicated texel all round, so lookups at the carpet edge never blend with the outside.
    return np.pad(texture, ((1, 1), (1, 1), (0, 0)), mode="edge")


# Per lighting row: the scene brightness (multiplies the exposure; the auto-exposure only partly undoes
# it), how it drifts (sinusoid amplitude, random-walk step, flicker probability per frame) and the
# strength of the light gradient across the view; ranges are (low, high).
_EXPOSURE_PLANS = {
    "Constant(low)": ((0.5, 0.6), (0.02, 0.004, 0.01), (0.0, 0.12)),
    "Constant(medium)": ((0.8, 0.9), (0.02, 0.004, 0.01), (0.0, 0.12)),
    "Constant(high)": ((1.2, 1.35), (0.02, 0.004, 0.01), (0.0, 0.12)),
    "Uneven(medium)": ((0.75, 0.9), (0.06, 0.01, 0.03), (0.1, 0.25)),
    "Extremely uneven": ((0.75, 0.9), (0.06, 0.01, 0.03), (0.15, 0.35)),
    "Night": ((0.33, 0.42), (0.02, 0.004, 0.01), (0.1, 0.3)),
    "Morning(uneven)": ((1.0, 1.15), (0.1, 0.015, 0.0), (0.25, 0.45)),  # clouds passing the sun
}


@dataclass(frozen=True)
class _Exposure:
    """The camera's view of one sequence's light, per frame: light_level (F,) (brightness with drift and
    flicker), white_balance_rgb (F, 3) and gradient_uv (F, 2) (a light gradient turning with the head);
    exposure_fraction is the exposure time over the frame interval (longer in the dark: more blur)."""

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
    level_range, (drift, walk_std, flicker), gradient_range = _EXPOSURE_PLANS[spec.lighting]
    base = rng.uniform(*level_range)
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
    angle = rng.uniform(0, 2 * np.pi) + yaw_rad
    gradient = rng.uniform(*gradient_range) * np.column_stack([np.cos(angle), np.sin(angle)])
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
