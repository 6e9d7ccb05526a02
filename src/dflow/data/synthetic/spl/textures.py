"""Procedural textures laid out in metres and their lookup: noise and colours, the artificial-grass
carpet, the floors around it, the indoor walls and the outdoor backdrops."""

from __future__ import annotations

import colorsys
import math

import cv2
import numpy as np

from dflow.data.synthetic.spl.geometry import CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M

CARPET_TEXEL_M = 0.02
# Outdoor backdrops are far away and large: coarser texels cost nothing visible.
INDOOR_WALL_TEXEL_M = 0.03
OUTDOOR_WALL_TEXEL_M = 0.08
_CARPET_TEXTURE_ORIGIN_M = (-CARPET_HALF_LENGTH_M - CARPET_TEXEL_M, -CARPET_HALF_WIDTH_M - CARPET_TEXEL_M)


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


def _sample_texture(
    texture: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    origin_xy_m: tuple[float, float],
    texel_m: float,
    outside: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """Bilinear lookup in a texture laid out in metres: texture (rows, cols[, C]), x_m/y_m (H, W) -> (H, W[, C]).

    origin_xy_m is the texture's corner; points off the texture read the constant `outside`.
    """
    map_x = ((x_m - origin_xy_m[0]) * (1 / texel_m) - 0.5).astype(np.float32, copy=False)
    map_y = ((y_m - origin_xy_m[1]) * (1 / texel_m) - 0.5).astype(np.float32, copy=False)
    return cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=outside)


def _planes(image: np.ndarray) -> np.ndarray:
    """Channel planes of an (H, W, C) image as one contiguous (C, H, W) array (faster than cv2.split)."""
    return np.ascontiguousarray(np.moveaxis(image, -1, 0))


def _make_carpet_albedo(rng: np.random.Generator, carpet_rgb: np.ndarray) -> np.ndarray:
    """Unlit artificial grass over the carpet rectangle at CARPET_TEXEL_M, (rows, cols, 3) float32."""
    rows, cols = _texel_grid_m(CARPET_HALF_LENGTH_M, CARPET_HALF_WIDTH_M, CARPET_TEXEL_M)[0].shape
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
# Each floor's base colour, drawn from the rng.
_FLOOR_COLOUR = {
    "sports floor": lambda rng: _hsv_rgb(
        rng.choice([0.0, 15.0, 30.0, 200.0, 215.0]), rng.uniform(0.35, 0.75), rng.uniform(0.4, 0.75)
    ),
    "wood": lambda rng: _hsv_rgb(rng.uniform(20, 40), rng.uniform(0.35, 0.6), rng.uniform(0.5, 0.8)),
    "green sports floor": lambda rng: _hsv_rgb(rng.uniform(90, 170), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.6)),
    "concrete": lambda rng: _grey(rng.uniform(0.4, 0.65)) * _hsv_rgb(rng.uniform(20, 60), 0.1, 1.0),
    "grey lino": lambda rng: _grey(rng.uniform(0.5, 0.7)) * _hsv_rgb(rng.uniform(150, 220), 0.08, 1.0),
    "dark carpet": lambda rng: _grey(rng.uniform(0.12, 0.3)) * _hsv_rgb(rng.uniform(200, 260), 0.15, 1.0),
    "lawn": lambda rng: _hsv_rgb(rng.uniform(70, 100), rng.uniform(0.45, 0.7), rng.uniform(0.3, 0.45)),
    "paving": lambda rng: _grey(rng.uniform(0.45, 0.65)) * _hsv_rgb(rng.uniform(25, 45), 0.15, 1.0),
    "asphalt": lambda rng: _grey(rng.uniform(0.15, 0.25)),
}


def _make_floor_albedo(
    rng: np.random.Generator, location: str, half_length_m: float, half_width_m: float, texel_m: float
) -> tuple[np.ndarray, str]:
    """Unlit floor around the carpet at texel_m, (rows, cols, 3) float32, and its kind."""
    rows, cols = _texel_grid_m(half_length_m, half_width_m, texel_m)[0].shape
    kinds, weights = _FLOOR_KINDS[location]
    kind = str(rng.choice(kinds, p=weights))
    base = _FLOOR_COLOUR[kind](rng)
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
    c0, c1 = (max(int(round(s / texel_m)), 0) for s in (left_m, left_m + width_m))
    # Row 0 is the atlas's top: the rectangle's top edge gives its first row.
    r0, r1 = (max(atlas.shape[0] - int(round(z / texel_m)), 0) for z in (bottom_m + height_m, bottom_m))
    atlas[r0:r1, c0:c1] = value


def _paint_wall_feature(
    atlas: np.ndarray,
    emissive: np.ndarray,
    rng: np.random.Generator,
    kinds: tuple[str, ...],
    start_m: float,
    length_m: float,
    height_m: float,
) -> None:
    """One window, door, poster, whiteboard or banner (with lettering) somewhere on a wall, in place;
    windows go into the emissive layer: they shine with daylight, however the room is lit."""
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


def _wall_layout_m(
    half_length_m: float, half_width_m: float, height_m: float, texel_m: float
) -> tuple[list[float], np.ndarray, tuple[int, int]]:
    """Lengths (4,) of the walls x=+L, y=+W, x=-L, y=-W, their starts (5,) along the unrolled atlas
    and its (rows, cols) at texel_m."""
    lengths_m = [2 * half_width_m, 2 * half_length_m, 2 * half_width_m, 2 * half_length_m]
    starts_m = np.concatenate([[0.0], np.cumsum(lengths_m)])
    return lengths_m, starts_m, (int(math.ceil(height_m / texel_m)), int(math.ceil(starts_m[-1] / texel_m)) + 1)


def _wall_facing(rng: np.random.Generator, low: float, starts_m: np.ndarray, cols: int, texel_m: float) -> np.ndarray:
    """A shade (1, cols, 1) per wall of the atlas: each wall faces the lights differently."""
    wall_of_col = np.searchsorted(starts_m[1:], np.arange(cols) * texel_m, side="right").clip(0, 3)
    return rng.uniform(low, 1.1, size=4).astype(np.float32)[wall_of_col][None, :, None]


def _make_wall_atlas(
    rng: np.random.Generator,
    location: str,
    half_length_m: float,
    half_width_m: float,
    height_m: float,
    *,
    green_poster: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The four indoor walls unrolled side by side at INDOOR_WALL_TEXEL_M: albedo and emissive,
    (rows, cols, 3) each. Columns run along the walls x=+L, y=+W, x=-L, y=-W (see _wall_coordinate_m),
    row 0 at the top; the albedo carries the room's fixed shading."""
    lengths_m, starts_m, (rows, cols) = _wall_layout_m(half_length_m, half_width_m, height_m, INDOOR_WALL_TEXEL_M)
    atlas = np.zeros((rows, cols, 3), dtype=np.float32)
    emissive = np.zeros((rows, cols, 3), dtype=np.float32)
    if location == "Indoor(UNSW)":
        # A lab: pale walls, whiteboards, doors and windows, team members' posters.
        palette = [_grey(rng.uniform(0.65, 0.9)) * _hsv_rgb(rng.uniform(30, 60), rng.uniform(0.03, 0.12), 1.0)]
        kinds, features, audience, pale = ("window", "window", "door", "poster", "whiteboard"), (2, 6), 0.0, 0.9
    elif location == "Indoor(Sydney)":
        # A convention venue: black drapes, sponsor banners, crowds.
        palette = [_grey(rng.uniform(0.04, 0.1))]
        kinds, features, audience, pale = ("banner", "banner", "poster", "door"), (1, 4), 0.9, 1.0
    else:
        palette = [_random_colour(rng) for _ in range(2)]
        kinds, features, audience, pale = ("window", "door", "poster", "banner"), (1, 5), 0.6, 0.7
    poster_wall = int(rng.integers(0, 4))
    for wall, (start_m, length_m) in enumerate(zip(starts_m[:-1], lengths_m, strict=True)):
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
    facing = _wall_facing(rng, 0.7, starts_m, cols, INDOOR_WALL_TEXEL_M)
    noise = 1.0 + 0.03 * rng.standard_normal((rows, cols, 1)).astype(np.float32)
    return tuple(cv2.GaussianBlur(layer, (0, 0), 0.7) for layer in (atlas * vertical * facing * noise, emissive))


class _BackdropLayers:
    """The outdoor surroundings being painted at OUTDOOR_WALL_TEXEL_M: albedo and emissive (rows,
    cols, 3) (windows lit at night) and alpha (rows, cols), 1 where something hides the sky."""

    def __init__(self, rows: int, cols: int, height_m: float):
        self.albedo = np.zeros((rows, cols, 3), dtype=np.float32)
        self.emissive = np.zeros((rows, cols, 3), dtype=np.float32)
        self.alpha = np.zeros((rows, cols), dtype=np.float32)
        self.height_m = height_m

    def solid(self, left_m: float, bottom_m: float, width_m: float, tall_m: float, rgb) -> None:
        _paint_rect(self.albedo, left_m, bottom_m, width_m, tall_m, rgb, OUTDOOR_WALL_TEXEL_M)
        _paint_rect(self.alpha, left_m, bottom_m, width_m, tall_m, 1.0, OUTDOOR_WALL_TEXEL_M)

    def building(self, rng: np.random.Generator, left_m: float, width_m: float) -> None:
        """A building with storeys of windows, some of them lit."""
        tall = rng.uniform(5.0, 14.0)
        self.solid(left_m, 0.0, width_m, tall, _grey(rng.uniform(0.35, 0.8)) * _hsv_rgb(rng.uniform(15, 45), 0.25, 1.0))
        pitch_m = rng.uniform(1.5, 2.5)
        for floor_z in np.arange(1.0, tall - 1.5, 3.0):
            for left in np.arange(left_m + 0.4, left_m + width_m - 1.0, pitch_m):
                _paint_rect(self.albedo, left, floor_z, 0.9, 1.3, _hsv_rgb(210, 0.3, 0.3), OUTDOOR_WALL_TEXEL_M)
                if rng.random() < 0.35:
                    lit = _hsv_rgb(rng.uniform(30, 50), rng.uniform(0.2, 0.5), rng.uniform(0.7, 1.2))
                    _paint_rect(self.emissive, left, floor_z, 0.9, 1.3, lit, OUTDOOR_WALL_TEXEL_M)

    def trees(self, rng: np.random.Generator, left_m: float, width_m: float) -> None:
        """One to three trees: a trunk and an elliptic crown."""
        texel = OUTDOOR_WALL_TEXEL_M
        for _ in range(int(rng.integers(1, 4))):
            centre_s, centre_z = left_m + rng.uniform(0, width_m), rng.uniform(3.0, 7.0)
            radius_s, radius_z = rng.uniform(1.5, 3.5), rng.uniform(1.5, 3.0)
            self.solid(centre_s - 0.15, 0.0, 0.3, centre_z, _hsv_rgb(25, 0.5, 0.25))
            crown = _hsv_rgb(rng.uniform(80, 130), rng.uniform(0.4, 0.7), rng.uniform(0.15, 0.35))
            centre_px = (int(round(centre_s / texel)), int(round((self.height_m - centre_z) / texel)))
            axes_px = (int(round(radius_s / texel)), int(round(radius_z / texel)))
            cv2.ellipse(self.albedo, centre_px, axes_px, 0, 0, 360, tuple(float(c) for c in crown), -1)
            cv2.ellipse(self.alpha, centre_px, axes_px, 0, 0, 360, 1.0, -1)


def _make_backdrop_atlas(
    rng: np.random.Generator, half_length_m: float, half_width_m: float, height_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The outdoor surroundings unrolled like the walls, albedo, emissive and alpha (see _BackdropLayers):
    trees, buildings or open stretches along every side, a hedge or a fence in front of them."""
    lengths_m, starts_m, (rows, cols) = _wall_layout_m(half_length_m, half_width_m, height_m, OUTDOOR_WALL_TEXEL_M)
    layers = _BackdropLayers(rows, cols, height_m)
    for start_m, length_m in zip(starts_m[:-1], lengths_m, strict=True):
        s = start_m
        while s < start_m + length_m:
            width = min(rng.uniform(3.0, 12.0), start_m + length_m - s)
            kind = rng.choice(["trees", "building", "open"], p=[0.5, 0.3, 0.2])
            if kind == "building":
                layers.building(rng, s, width)
            elif kind == "trees":
                layers.trees(rng, s, width)
            if rng.random() < 0.5:
                hedge = _hsv_rgb(rng.uniform(80, 120), rng.uniform(0.4, 0.6), rng.uniform(0.15, 0.3))
                layers.solid(s, 0.0, width, rng.uniform(0.6, 1.6), hedge)
            else:
                layers.solid(s, 0.0, width, rng.uniform(1.2, 2.0), _grey(rng.uniform(0.3, 0.5)))
            s += width
    facing = _wall_facing(rng, 0.6, starts_m, cols, OUTDOOR_WALL_TEXEL_M)
    leaves = 1.0 + 0.15 * _smooth_noise(rng, rows, cols, 2) + 0.05 * rng.standard_normal((rows, cols))
    albedo = np.clip(layers.albedo * (leaves[..., None] * facing), 0, 1).astype(np.float32)
    return tuple(cv2.GaussianBlur(layer, (0, 0), 0.7) for layer in (albedo, layers.emissive, layers.alpha))
