"""The paper's Table "Dataset Information": the 20 sequences, their names, their frame counts at a
scale, and the train/val/test split written as splits.yaml."""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real


@dataclass(frozen=True)
class SequenceSpec:
    """One row of the paper's Table "Dataset Information"; `frames` is the sequence's frame count there."""

    frames: int
    location: str
    lighting: str
    motion: str
    recording: str


DATASET_TABLE: tuple[SequenceSpec, ...] = tuple(
    SequenceSpec(*row)
    for row in (
        (19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing"),
        (19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing"),
        (19, "Indoor(Germany)", "Constant(low)", "Static", "Multi-testing"),
        (5, "Indoor(Germany)", "Constant(high)", "Static", "Single-testing"),
        (6, "Indoor(Germany)", "Constant(high)", "Static", "Single-testing"),
        (19, "Indoor(Germany)", "Constant(low)", "Dynamic", "Single-testing"),
        (7, "Indoor(Germany)", "Constant(low)", "Dynamic", "Game"),
        (259, "Indoor(UNSW)", "Constant(medium)", "Dynamic", "Single-testing"),
        (199, "Outdoor(Sydney)", "Night", "Static", "Single-testing"),
        (121, "Indoor(UNSW)", "Uneven(medium)", "Dynamic", "Single-testing"),
        (271, "Indoor(UNSW)", "Uneven(medium)", "Dynamic", "Multi-testing"),
        (113, "Indoor(UNSW)", "Uneven(medium)", "Dynamic", "Multi-testing"),
        (68, "Outdoor(Sydney)", "Night", "Static", "Single-testing"),
        (119, "Outdoor(Sydney)", "Night", "Static", "Single-testing"),
        (298, "Indoor(Sydney)", "Constant(low)", "Dynamic", "Multi-testing"),
        (251, "Outdoor(Sydney)", "Morning(uneven)", "Static", "Single-testing"),
        (210, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Single-testing"),
        (181, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Single-testing"),
        (213, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Multi-testing"),
        (188, "Indoor(UNSW)", "Extremely uneven", "Dynamic", "Multi-testing"),
    )
)

# Every sequence keeps at least this many frames, so clips of up to 8 frames exist in each.
MIN_FRAMES = 8

_LOCATIONS = ("Indoor(Germany)", "Indoor(UNSW)", "Indoor(Sydney)", "Outdoor(Sydney)")
_LOCATION_SLUGS = dict(
    zip(_LOCATIONS, ("indoor_germany", "indoor_unsw", "indoor_sydney", "outdoor_sydney"), strict=True)
)
_LIGHTING_SLUGS = {
    "Constant(low)": "low",
    "Constant(medium)": "medium",
    "Constant(high)": "high",
    "Uneven(medium)": "uneven",
    "Extremely uneven": "extreme",
    "Night": "night",
    "Morning(uneven)": "morning",
}
SEQUENCE_NAMES: tuple[str, ...] = tuple(
    f"seq_{i:02d}_{_LOCATION_SLUGS[s.location]}_{_LIGHTING_SLUGS[s.lighting]}_{s.motion.lower()}"
    for i, s in enumerate(DATASET_TABLE)
)


# The split written as splits.yaml (table rows). Each held-out sequence has a sibling of the same
# location and lighting in training, and the table's one-of-a-kind rows (7, 14, 15) train, so val
# and test measure generalisation to new recordings of known conditions, not to an unseen venue.
SPLIT_ROWS: dict[str, tuple[int, ...]] = {
    "train": (0, 3, 4, 5, 6, 7, 8, 9, 14, 15, 16, 19),
    "val": (2, 11, 13, 18),
    "test": (1, 10, 12, 17),
}


def sequence_frame_counts(scale: float = 0.25) -> tuple[int, ...]:
    """Frames of each sequence at `scale`: max(min(MIN_FRAMES, count), round(count * scale)) per row.
    Python's round (halves to even). A scaled-down sequence keeps MIN_FRAMES so it can still give clips,
    but never more than the table's own count, so scale=1 gives the table exactly (2,585)."""
    scale = _check_scale(scale)
    return tuple(max(min(MIN_FRAMES, spec.frames), round(spec.frames * scale)) for spec in DATASET_TABLE)


def _check_scale(value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"scale must be a positive finite number, got {value!r}")
    return float(value)
