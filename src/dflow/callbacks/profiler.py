"""InferenceProfiler: latency at batch 1, FLOPs and parameters of the trained model."""

from __future__ import annotations

import logging
from typing import Annotated

from lightning.pytorch.callbacks import Callback

from dflow.config.schema import Range
from dflow.evaluation.profiling import profile_model

log = logging.getLogger(__name__)


class InferenceProfiler(Callback):
    """At the end of fit and of test: milliseconds per frame at batch 1 and the data resolution
    (streaming and window modes for recurrent models), FLOPs per frame and parameters, as
    `profile/*` in `self.metrics` (which dflow.train and dflow.eval write to metrics.json) and
    to every logger. See `dflow.evaluation.profiling` for how it is timed."""

    def __init__(self, frames: Annotated[int, Range(1)] = 30, warmup: Annotated[int, Range(0)] = 5):
        self.frames, self.warmup = int(frames), int(warmup)
        self.metrics: dict[str, float] = {}
        self.profiled: tuple | None = None  # (network, height, width, clip_len) last timed

    def profile(self, trainer, pl_module) -> None:
        datamodule = trainer.datamodule
        height, width, clip_len = int(datamodule.height), int(datamodule.width), int(datamodule.clip_len)
        # fit then test the best checkpoint: the same network at the same size, timed once
        if self.profiled == (id(pl_module.net), height, width, clip_len):
            return
        self.profiled = (id(pl_module.net), height, width, clip_len)
        result = profile_model(pl_module.net, height, width, clip_len, self.frames, self.warmup)
        self.metrics = {f"profile/{k}": float(v) for k, v in result.items()}
        self.metrics.update({"profile/height": height, "profile/width": width, "profile/clip_len": clip_len})
        log.info(
            "inference at batch 1, %dx%d: %.1f ms per frame, %.2f GFLOP per frame, %d parameters",
            width,
            height,
            result["ms_per_frame"],
            result["flops_per_frame"] / 1e9,
            result["params"],
        )
        for logger in trainer.loggers:
            logger.log_metrics(self.metrics, step=trainer.global_step)

    def on_fit_end(self, trainer, pl_module) -> None:
        if trainer.is_global_zero and not trainer.fast_dev_run:
            self.profile(trainer, pl_module)

    def on_test_end(self, trainer, pl_module) -> None:
        if trainer.is_global_zero:
            self.profile(trainer, pl_module)
