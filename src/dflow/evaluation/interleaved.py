"""Speed ratios measured interleaved: variants of one model streamed in turn, round after round.

On a shared machine the speed drifts by tens of percent over minutes, more than two variants of
one model differ by. Timing a few frames of A, then of B, then A again, and so on, puts both
under the same drift, so their ratio holds where one median after the other does not. `dflow.bench
--folds none,colour,flows --rounds 15` times the folds of `dflow.deploy.folds` this way.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dflow.deploy.runtimes import ENGINES as EXPORTED
from dflow.evaluation.engines import ExportedFiles


def streaming_caller(model: Any, size: tuple[int, int], precision: str, channels_last: bool) -> Callable[[], None]:
    """One streamed frame per call, the state carried: a PyTorch model (bf16 autocast where asked)
    or an exported one (`dflow.deploy.runtimes`, its precision its own)."""
    width, height = size
    g = torch.Generator().manual_seed(0)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    video = [torch.rand(1, 3, height, width, generator=g).contiguous(memory_format=fmt) for _ in range(4)]
    state: Any = None
    index = 0
    in_torch = isinstance(model, torch.nn.Module)

    def call() -> None:
        nonlocal state, index
        frame = video[index % len(video)]
        index += 1
        if not in_torch:
            _, state = model.step(frame, state)
            return
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            _, state = model.step(frame, state)

    return call


def interleaved_ms(callers: dict[str, Callable[[], None]], rounds: int, frames: int, warmup: int) -> dict[str, float]:
    """{name: median ms per frame}: every caller warmed up, then `rounds` rounds in which each runs
    `frames` frames in turn; the median is over the rounds' means."""
    for call in callers.values():
        for _ in range(max(warmup, 1)):
            call()
    times: dict[str, list[float]] = {name: [] for name in callers}
    for _ in range(rounds):
        for name, call in callers.items():
            start = time.perf_counter()
            for _ in range(frames):
                call()
            times[name].append((time.perf_counter() - start) / frames * 1e3)
    return {name: statistics.median(values) for name, values in times.items()}


def fold_ratios(
    folded: dict[str, dict[str, nn.Module]], size: tuple[int, int], pairs: list[tuple[str, str]],
    thread_counts: list[int], rounds: int, frames: int, warmup: int, channels_last: bool,
) -> dict[str, dict[str, dict[str, float]]]:  # fmt: skip
    """{model: {"engine precision/threads": {"ms": the unfolded model's ms, fold: its time over
    that}}} for every model with its "none" and at least one fold, each (engine, precision) of
    `pairs` (eager, or an exported engine run on each variant's own export) at each thread count."""
    found: dict[str, dict[str, dict[str, float]]] = {}
    before = torch.get_num_threads()
    try:
        for name, by_level in folded.items():
            if len(by_level) < 2 or "none" not in by_level:
                continue
            with tempfile.TemporaryDirectory(prefix="dflow-bench-folds-") as scratch:
                files = {}
                for level, net in by_level.items():
                    (Path(scratch) / level).mkdir()
                    files[level] = ExportedFiles(net, size, Path(scratch) / level)
                for count in thread_counts:
                    torch.set_num_threads(count)
                    for engine, precision in pairs:
                        callers = {
                            level: streaming_caller(
                                files[level].open(engine, precision, count) if engine in EXPORTED else net,
                                size, precision, channels_last and engine not in EXPORTED,
                            )
                            for level, net in by_level.items()
                        }  # fmt: skip
                        ms = interleaved_ms(callers, rounds, frames, warmup)
                        found.setdefault(name, {})[f"{engine} {precision}/{count}"] = {
                            "ms": ms["none"],
                            **{level: ms[level] / ms["none"] for level in ms if level != "none"},
                        }
    finally:
        torch.set_num_threads(before)
    return found
