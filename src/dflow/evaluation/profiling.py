"""Inference cost of a model at batch 1: milliseconds per frame, FLOPs and parameters.

Timed eagerly on frames made in memory, with the current thread count, so a figure is the model's
alone. Definitions: docs/evaluation.md#the-metrics.
"""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from dflow.deploy.cpu import cpuinfo_field
from dflow.models.base import SegmentationModel


def describe_device(device: torch.device | str = "cpu") -> str:
    """The processor or GPU by name, with the thread count for a CPU: what timings are quoted on."""
    device = torch.device(device)
    if device.type == "cuda":
        return f"cuda: {torch.cuda.get_device_name(device)}"
    name = cpuinfo_field("model name") or platform.processor() or platform.machine()
    return f"cpu: {name}, {torch.get_num_threads()} threads"


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def model_device(model: nn.Module) -> torch.device:
    first = next(iter(model.parameters()), None)
    return first.device if first is not None else torch.device("cpu")


def flops_per_frame(model: SegmentationModel, height: int, width: int) -> int:
    """FLOPs (a multiply-add counts as two) to process one new (1, 3, height, width) frame:
    one recurrent step from a zero state for a recurrent model, a one-frame clip otherwise.
    Handcrafted models run OpenCV, which the counter cannot see: they count 0."""
    frame = torch.rand(1, 3, height, width, device=model_device(model))
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        if model.recurrent:
            model.step(frame, None)
        else:
            model(frame.unsqueeze(1))
    return int(counter.get_total_flops())


def p90(ms: list[float]) -> float:
    """The 90th percentile, linear between the two nearest ranks: numpy's rule, which the C++ runtime applies too."""
    return float(np.quantile(ms, 0.9))


def time_calls(fn: Callable[[], object], warmup: int, repeats: int, device: torch.device) -> list[float]:
    """Milliseconds of each of `repeats` calls of fn() after `warmup` untimed ones."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def frame_times(
    model: SegmentationModel, height: int, width: int, mode: str, *, clip_len: int, frames: int, warmup: int
) -> list[float]:
    """Milliseconds per new frame at batch 1, in one mode: `streaming` steps a recurrent model, the
    state carried; `window` runs the last `clip_len` frames from a fresh state; a model without state
    runs its forward on the newest frame (`forward`, not a `Module.compile()` wrapper that would
    recompile for batch 1)."""
    device = model_device(model)
    dtype = next((p.dtype for p in model.parameters()), torch.float32)
    stream = list(torch.rand(warmup + frames + clip_len, 1, 3, height, width, device=device, dtype=dtype))
    position = iter(range(len(stream)))
    if mode == "streaming" and model.recurrent:
        state = model.init_state(1, height, width, device=device, dtype=dtype)

        def call() -> None:
            nonlocal state
            _, state = model.step(stream[next(position)], state)

    elif mode == "window" and model.recurrent:

        def call() -> None:
            start = next(position)
            model.forward(torch.stack(stream[start : start + clip_len], dim=1))

    else:

        def call() -> None:
            model.forward(stream[next(position)][:, None])

    return time_calls(call, warmup, frames, device)


@torch.inference_mode()
def profile_model(
    model: SegmentationModel, height: int, width: int, clip_len: int, frames: int = 30, warmup: int = 5
) -> dict[str, float]:
    """{ms_per_frame, ms_per_frame_p90, [ms_per_frame_window, ms_per_frame_streaming], params,
    flops_per_frame} at batch 1; ms_per_frame is the deployment mode: streaming for a recurrent
    model, a one-frame forward otherwise (medians over `frames` timed frames)."""
    was_training = model.training
    model.eval()
    result: dict[str, float] = {"params": count_params(model), "flops_per_frame": flops_per_frame(model, height, width)}
    timing = {"clip_len": clip_len, "frames": frames, "warmup": warmup}
    try:
        if model.recurrent:
            result["ms_per_frame_window"] = statistics.median(frame_times(model, height, width, "window", **timing))
        deployed = frame_times(model, height, width, "streaming", **timing)  # a recurrent step, else a forward
        if model.recurrent:
            result["ms_per_frame_streaming"] = statistics.median(deployed)
        result["ms_per_frame"] = statistics.median(deployed)
        result["ms_per_frame_p90"] = p90(deployed)
    finally:
        model.train(was_training)
    return result
