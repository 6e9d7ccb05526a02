"""How far two labels of the same frames are apart: Dice with the pixels pooled, and the mean
symmetric distance between their outlines in pixels (the frame's own edge is no outline).

The synthetic SPL generator reports its weak labels against the exact ones with these, and
`python -m dflow.data stats` does the same for any data set with exact labels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


def _outline(mask: np.ndarray) -> np.ndarray:
    """The mask's boundary pixels inside the frame (the frame's own edge is not a boundary), bool."""
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return mask & ~eroded.astype(bool)


def boundary_distance_px(mask: np.ndarray, truth: np.ndarray) -> tuple[float, int]:
    """Sum of the distances (px) from each outline pixel of either mask to the other's outline, and
    the number of outline pixels: their ratio is the mean symmetric boundary distance."""
    a, b = _outline(mask), _outline(truth)
    outline_px = int(a.sum() + b.sum())
    if not a.any() or not b.any():  # no outline to measure to: each pixel counts the frame's diagonal
        return float(math.hypot(*mask.shape)) * outline_px, outline_px
    to_b, to_a = (cv2.distanceTransform((~o).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) for o in (b, a))
    return float(to_b[a].sum() + to_a[b].sum()), outline_px


@dataclass
class Agreement:
    """Running totals of how a weak label agrees with the exact and the carpet labels."""

    both: int = 0  # pixels in weak and exact
    weak: int = 0
    exact: int = 0
    distance_px: float = 0.0  # to the carpet's outline
    outline_px: int = 0

    def add(self, weak: np.ndarray, exact: np.ndarray, carpet: np.ndarray) -> None:
        self.both += int(np.count_nonzero(weak & exact))
        self.weak += int(np.count_nonzero(weak))
        self.exact += int(np.count_nonzero(exact))
        distance, count = boundary_distance_px(weak, carpet)
        self.distance_px += distance
        self.outline_px += count

    def __add__(self, other: Agreement) -> Agreement:
        return Agreement(*(getattr(self, f) + getattr(other, f) for f in self.__dataclass_fields__))

    @classmethod
    def pooled(cls, agreements) -> Agreement:
        """The totals of several (the sequences of a split)."""
        return sum(agreements, cls())

    def summary(self) -> dict:
        """Dice of weak against exact (pixels pooled) and the mean boundary distance to the carpet, px."""
        total = self.weak + self.exact
        return {
            "dice_weak_vs_exact": round(2 * self.both / total, 4) if total else 1.0,
            "boundary_px": round(self.distance_px / self.outline_px, 3) if self.outline_px else 0.0,
        }


def label_agreement(masks, exact) -> dict:
    """Dice of `masks` against `exact` (both (N, H, W) bool), pixels pooled, and the mean distance
    between their outlines in px."""
    total = Agreement()
    for m, e in zip(masks, exact, strict=True):
        e = np.asarray(e, bool)
        total.add(np.asarray(m, bool), e, e)
    summary = total.summary()
    return {"dice_vs_exact": summary["dice_weak_vs_exact"], "boundary_px_vs_exact": summary["boundary_px"]}
