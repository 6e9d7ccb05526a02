"""Images of predictions: mask overlays, and grids of them with titles, drawn with OpenCV.

All images are (H, W, 3) uint8 RGB; masks are (H, W) bool, True = target.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from torch import Tensor

TARGET_RGB = (255, 0, 200)  # magenta: it stands out on a green field and on the sea
LABEL_RGB = (255, 230, 0)


def frame_to_uint8(frame: Tensor) -> np.ndarray:
    """(3, H, W) float RGB in [0, 1] -> (H, W, 3) uint8."""
    return frame.detach().float().clamp(0, 1).mul(255).round().byte().permute(1, 2, 0).cpu().numpy()


def overlay(frame: np.ndarray, mask: np.ndarray, label: np.ndarray | None = None, alpha: float = 0.45) -> np.ndarray:
    """The frame with the mask's pixels tinted magenta and the label's outline drawn in yellow."""
    out = np.ascontiguousarray(frame, dtype=np.float32)  # OpenCV draws into C-ordered arrays only
    tint = np.asarray(TARGET_RGB, np.float32)
    out[mask] = (1 - alpha) * out[mask] + alpha * tint
    out = out.round().astype(np.uint8)
    if label is not None:
        contours, _ = cv2.findContours(label.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, LABEL_RGB, 1)
    return out


def mask_image(mask: np.ndarray) -> np.ndarray:
    """A binary mask as a white-on-black RGB image."""
    return np.repeat((mask.astype(np.uint8) * 255)[..., None], 3, axis=2)


def titled(image: np.ndarray, title: str, bar_height: int = 18) -> np.ndarray:
    """The image with a white title bar above it."""
    bar = np.full((bar_height, image.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, title, (3, bar_height - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, image], axis=0)


def _join(images: Sequence[np.ndarray], axis: int, gap: int) -> np.ndarray:
    """The images side by side (axis 1) or one above the other (axis 0), a white gap between two."""
    gap_shape = list(images[0].shape)
    gap_shape[axis] = gap
    white = np.full(gap_shape, 255, np.uint8)
    return np.concatenate([x for image in images for x in (image, white)][:-1], axis=axis)


def grid(
    rows: Sequence[Sequence[np.ndarray]], titles: Sequence[str] | None = None, gap: int = 2, min_width: int = 160
) -> np.ndarray:
    """Images of one size in rows and columns, white gaps between, the column titles on top;
    images narrower than `min_width` are enlarged by a whole factor so titles fit."""
    if not rows or not rows[0]:
        raise ValueError("a figure needs at least one row and one column")
    height, width = rows[0][0].shape[:2]
    factor = max(1, -(-min_width // width))
    size = (width * factor, height * factor)
    columns = len(rows[0])
    out_rows = []
    for row in rows:
        if len(row) != columns:
            raise ValueError(f"every row needs {columns} images; got {len(row)}")
        out_rows.append(_join([cv2.resize(image, size, interpolation=cv2.INTER_NEAREST) for image in row], 1, gap))
    body = _join(out_rows, 0, gap)
    if titles is None:
        return body
    header = _join([titled(np.zeros((0, size[0], 3), np.uint8), t) for t in titles], 1, gap)
    return np.concatenate([header, body], axis=0)


def write_png(path, image: np.ndarray) -> None:
    """Write an RGB image as PNG; raises naming the path when OpenCV cannot write it."""
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}; check that its folder exists and is writable")


def plot_drift(curves: dict[str, list[dict[str, float]]], path, smooth: int = 5) -> None:
    """stream_drift.png: for each model, streaming Dice against frame index (the age of the
    carried state; a running mean over `smooth` frames, with how many sequences reach each index
    in the lower panel's caption) above the state's RMS value against frame index."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=True)
    for name, rows in curves.items():
        label = textwrap.fill(name, 90)  # a run named by its overrides: wrapped under the axes
        frames = np.array([r["frame"] for r in rows], dtype=float)
        dice = np.array([r["dice"] for r in rows], dtype=float)
        if smooth > 1 and len(dice) >= smooth:
            # a frame index without a Dice (NaN, as stream_drift.csv has it: none labelled there) is left out, not a 0
            known = ~np.isnan(dice)
            sums = np.convolve(np.where(known, dice, 0.0), np.ones(smooth), mode="valid")
            counts = np.convolve(known.astype(float), np.ones(smooth), mode="valid")
            valid = np.divide(sums, counts, out=np.full(len(sums), np.nan), where=counts > 0)
            top.plot(frames[smooth - 1 :], valid, label=label)
        else:
            top.plot(frames, dice, label=label)
        rms = np.array([r["state_rms"] for r in rows], dtype=float)
        if not np.isnan(rms).all():
            bottom.plot(frames, rms, label=label)
    longest = len(next(iter(curves.values()), []))
    top.set_ylabel(f"streaming Dice ({smooth}-frame mean)" if smooth > 1 else "streaming Dice")
    top.grid(alpha=0.3)
    bottom.set_ylabel("state RMS")
    bottom.set_xlabel(f"frame index (state age); {longest} frames in the longest sequence")
    bottom.grid(alpha=0.3)
    handles, labels = top.get_legend_handles_labels()
    figure.tight_layout()
    figure.legend(handles, labels, loc="upper left", bbox_to_anchor=(0.02, 0.0), fontsize=7, frameon=False)
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
