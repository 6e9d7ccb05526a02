"""Venues: the surroundings that every sequence recorded at one location shares (room, carpet, floor,
walls or backdrop), built once per seed and location."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dflow.data.synthetic.spl.geometry import CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, FIELD_LENGTH_M
from dflow.data.synthetic.spl.look import DEFAULT, Look
from dflow.data.synthetic.spl.table import _LOCATIONS
from dflow.data.synthetic.spl.textures import (
    INDOOR_WALL_TEXEL_M,
    OUTDOOR_WALL_TEXEL_M,
    _grey,
    _hsv_rgb,
    _make_backdrop_atlas,
    _make_carpet_albedo,
    _make_floor_albedo,
    _make_wall_atlas,
)

# Outdoor grounds are far away and large: coarser texels cost nothing visible.
INDOOR_FLOOR_TEXEL_M = 0.04
OUTDOOR_FLOOR_TEXEL_M = 0.08
# Outdoors the room's "ceiling" is this high: rays leaving through it see the sky.
SKY_HEIGHT_M = 500.0
# Random streams: sequence i draws from (seed, i, stream), venues from (seed, _VENUE_STREAM, location).
_VENUE_STREAM = 1_000_000
_LOOK_STREAM = 2_000_000  # a look's own draws (the wall tints), so the default look's venues stay as they were


@dataclass(frozen=True)
class _Venue:
    """The fixed surroundings of one location: room, carpet and floor albedo (rows, cols, 3), walls or
    backdrop (albedo, emissive (rows, cols, 3) and alpha (rows, cols) over wall_height_m). Outdoors
    room_height_m is SKY_HEIGHT_M and ceiling_rgb None."""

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
def _venue(seed: int, location: str, look: Look = DEFAULT) -> _Venue:
    """The venue at `location` for this seed and look (cached: its sequences share it; read-only arrays)."""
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
    carpet_rgb = _hsv_rgb(
        rng.uniform(*look.carpet_hue_deg), rng.uniform(*look.carpet_saturation), rng.uniform(*look.carpet_value)
    )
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
    if look.wall_tint_saturation > 0:
        tint_rng = np.random.default_rng([seed, _LOOK_STREAM, _LOCATIONS.index(location)])
        tint = _hsv_rgb(tint_rng.uniform(0, 360), look.wall_tint_saturation, 1.0)
        walls = np.clip(walls * (tint / tint.mean()), 0, 1).astype(walls.dtype)
    green_floor = floor_kind in ("green sports floor", "lawn")
    greens = [name for name, on in (("floor", green_floor), ("poster", green_poster), ("trees", outdoor)) if on]
    for shared in (carpet, floor, walls, emissive, alpha):
        shared.setflags(write=False)  # every sequence at this location reads the same arrays
    return _Venue(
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
        stripe_width_m=FIELD_LENGTH_M / int(rng.integers(*look.stripes)),
        stripe_contrast=rng.uniform(*look.stripe_contrast),
        green_distractors=tuple(greens),
    )
