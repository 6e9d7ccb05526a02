"""Weak labels (`labels/`) drawn from the carpet mask as a person draws them on video with a polygon tool.

A keyframe's polygon is carried unchanged until `keyframe_every` frames have passed or it differs
from the carpet on more than `redraw_fraction` of the frame (where a person scrubbing redraws). Its
vertices are the carpet outline's corners (Douglas-Peucker: a field through a pinhole is a convex
polygon clipped by the image), clicked imprecisely: Gaussian jitter (its spread drawn per sequence,
one annotator's care) and a push along the bisector that cuts or overshoots the corner; a vertex on
the image's edge snaps to it. Objects on the field are labelled field, as in the paper's labels.

Lengths are px at a frame 320 wide (a quarter of the native 1280): 0.7-1.8 px of jitter is where a
click on a moving frame zoomed to a screen lands; keyframes every 5 frames with a redraw past 4% are
how video-annotation tools are used when every frame needs a label. `label_agreement` in
`dflow_synthetic.json` says how far the weak labels lie from the exact ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_SUBPIXEL_BITS = 4  # cv2.fillPoly draws vertices at 1/16 px


@dataclass(frozen=True)
class Annotator:
    """A person with a polygon tool; lengths in px at a frame 320 px wide (scaled to the frame's width)."""

    keyframe_every: int = 5
    redraw_fraction: float = 0.04
    vertex_tolerance_px: float = 1.5
    jitter_px: tuple[float, float] = (0.7, 1.8)
    corner_px: float = 3.0
    min_region_fraction: float = 0.002  # carpet specks smaller than this share of the frame are not drawn


ANNOTATOR = Annotator()


class _Labeller:
    """One sequence's annotator: `label(carpet)` gives frame after frame's weak label, (H, W) bool."""

    def __init__(self, rng: np.random.Generator, height: int, width: int, annotator: Annotator = ANNOTATOR):
        self.rng, self.height, self.width, self.a = rng, height, width, annotator
        self.px = width / 320.0
        self.jitter = float(rng.uniform(*annotator.jitter_px)) * self.px
        self.carried: np.ndarray | None = None
        self.since_key = 0

    def label(self, carpet: np.ndarray) -> np.ndarray:
        """The weak label of the next frame, given its carpet mask (H, W) bool."""
        a = self.a
        carry = self.carried is not None and self.since_key < a.keyframe_every
        if carry and np.count_nonzero(self.carried != carpet) / carpet.size <= a.redraw_fraction:
            self.since_key += 1
        else:
            self.carried, self.since_key = self._draw(carpet), 1
        return self.carried

    def _draw(self, carpet: np.ndarray) -> np.ndarray:
        """A polygon drawn on this frame: a few jittered vertices per carpet region, filled."""
        out = np.zeros((self.height, self.width), np.uint8)
        contours, _ = cv2.findContours(carpet.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        polygons = []
        for contour in contours:
            if cv2.contourArea(contour) < self.a.min_region_fraction * carpet.size:
                continue
            corners = cv2.approxPolyDP(contour, self.a.vertex_tolerance_px * self.px, True)[:, 0].astype(np.float64)
            if len(corners) >= 3:
                polygons.append(self._click(corners))
        scale = 1 << _SUBPIXEL_BITS
        cv2.fillPoly(out, [np.round(p * scale).astype(np.int32) for p in polygons], 1, cv2.LINE_8, _SUBPIXEL_BITS)
        return out.astype(bool)

    def _click(self, corners: np.ndarray) -> np.ndarray:
        """The vertices (K, 2) in (x, y) as clicked: jittered, corners cut or overshot, edges snapped."""
        k = len(corners)
        centre = corners.mean(axis=0)
        before, after = np.roll(corners, 1, axis=0), np.roll(corners, -1, axis=0)
        bisector = (corners - before) / _norm(corners - before) + (corners - after) / _norm(corners - after)
        outward = np.where(((corners - centre) * bisector).sum(axis=1, keepdims=True) < 0, -bisector, bisector)
        outward /= _norm(outward)
        push = self.rng.uniform(-self.a.corner_px, self.a.corner_px, size=(k, 1)) * self.px
        clicked = corners + self.rng.normal(0.0, self.jitter, size=(k, 2)) + push * outward
        for axis, last in enumerate((self.width - 1, self.height - 1)):
            clicked[corners[:, axis] <= 0, axis] = -0.5
            clicked[corners[:, axis] >= last, axis] = last + 0.5
        return clicked


def _norm(v: np.ndarray) -> np.ndarray:
    return np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
