"""The preprocessing contract's size rule (docs/deploy.md), without torch: a frame is at least the
model's size. The contract (`dflow.deploy.contract`) refuses a smaller frame, as the C++ runtime
does; `dflow data check` and the loader name one (`upsized`) before a model trains on it."""

from __future__ import annotations

from collections.abc import Collection


def smaller_than_model(frame: tuple[int, int], size: tuple[int, int]) -> str | None:
    """What is wrong with a (width, height) frame for a model of (width, height) `size`: None for
    a frame at least that size."""
    (width, height), (model_width, model_height) = frame, size
    if width < model_width or height < model_height:
        return f"the frame ({width}x{height}) is smaller than the model's {model_width}x{model_height}"
    return None


def upsized(sizes: Collection[tuple[int, int]], size: tuple[int, int]) -> str | None:
    """The problem, with its fix, of training at `size` (data.width, data.height) on frames of
    `sizes` (width, height): None where none is smaller than the model."""
    small = sorted(s for s in sizes if smaller_than_model(s, size))
    if not small:
        return None
    width, height = min(w for w, _ in sizes), min(h for _, h in sizes)
    return (
        f"{smaller_than_model(small[0], size)}: training upsizes it and the deployed model refuses it; set "
        f"data.width/data.height to at most {width}x{height}, or record at a larger size"
    )
