"""Looks: how the synthetic SPL benchmark renders its world. `default` is the benchmark models
train, select and test on; `shifted` renders the same sequences differently, a test set for
generalisation only (`data=spl_shifted`; training or validating on it is refused). The shift changes
what a model could learn by heart (turf, wall tints, light colour, camera height and lens, robot
shells) and keeps what defines the task: a green carpet with white lines seen from a robot's head.

Looks are frozen values, so venues (cached per seed, location and look) are reproducible. The
default look draws exactly the random numbers the benchmark always drew; the shifted look's extra
draws (the wall tints) come from a stream of their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dflow.data.synthetic.spl.geometry import CAMERA_HEIGHT_M, HFOV_DEG, VFOV_DEG


@dataclass(frozen=True)
class Look:
    """How the world is rendered: ranges are (low, high) of a uniform draw per venue or object."""

    name: str
    carpet_hue_deg: tuple[float, float]
    carpet_saturation: tuple[float, float]
    carpet_value: tuple[float, float]
    # mowing stripes along the field: integers(low, high) of them, and their contrast
    stripes: tuple[int, int]
    stripe_contrast: tuple[float, float]
    # 0: walls as drawn; > 0: tinted by a random hue at this saturation
    wall_tint_saturation: float
    light_rgb: tuple[float, float, float]
    camera_height_m: float
    hfov_deg: float
    vfov_deg: float
    robot_shell_grey: tuple[float, float]
    # a test-only data set refuses the train and val splits
    test_only: bool


def _vfov(hfov_deg: float, aspect: float = 4 / 3) -> float:
    return math.degrees(2 * math.atan(math.tan(math.radians(hfov_deg) / 2) / aspect))


DEFAULT = Look(
    name="default",
    carpet_hue_deg=(95, 150),
    carpet_saturation=(0.45, 0.85),
    carpet_value=(0.35, 0.6),
    stripes=(9, 15),
    stripe_contrast=(0.14, 0.24),
    wall_tint_saturation=0.0,
    light_rgb=(1.0, 1.0, 1.0),
    camera_height_m=CAMERA_HEIGHT_M,
    hfov_deg=HFOV_DEG,
    vfov_deg=VFOV_DEG,
    robot_shell_grey=(0.82, 0.95),
    test_only=False,
)

SHIFTED = Look(
    name="shifted",
    carpet_hue_deg=(80, 105),
    carpet_saturation=(0.25, 0.5),
    carpet_value=(0.3, 0.5),
    stripes=(4, 7),
    stripe_contrast=(0.04, 0.1),
    wall_tint_saturation=0.35,
    light_rgb=(1.0, 0.9, 0.76),
    camera_height_m=0.62,
    hfov_deg=65.0,
    vfov_deg=round(_vfov(65.0), 1),
    robot_shell_grey=(0.15, 0.3),
    test_only=True,
)

LOOKS = {look.name: look for look in (DEFAULT, SHIFTED)}


def look_named(name: str) -> Look:
    """The look called `name`; ValueError naming the known ones otherwise."""
    if name not in LOOKS:
        raise ValueError(f"look must be one of {', '.join(LOOKS)}; got {name!r}")
    return LOOKS[name]
