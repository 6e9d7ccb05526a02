"""Deployment engines in evaluation: a trained model's streaming scores in each, beside PyTorch
fp32 (`score_engines`), and the bench's exports (`ExportedFiles`).

int8 is calibrated on the run's training split, never on the split scored. Usage:
docs/deploy.md#engines-onnx-runtime-openvino-and-int8.
"""

from __future__ import annotations

import copy
import logging
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from dflow.deploy.contract import PRECISIONS
from dflow.deploy.cpu import bf16_native_here
from dflow.deploy.runtimes import ENGINES
from dflow.errors import UserError
from dflow.evaluation.runs import run_training_sequences
from dflow.evaluation.streaming import count_sequences, streamed
from dflow.models.base import SegmentationModel

log = logging.getLogger(__name__)

FP32_TOLERANCE = 0.005  # |Dice(engine) - Dice(PyTorch)| an fp32 engine must stay within


class EngineError(UserError, ValueError):
    """An engine name that cannot be run; the message lists the ones that can."""


def parse_engine(spec: str) -> tuple[str, str]:
    """'openvino-int8' -> ('openvino', 'int8'); a bare runtime is fp32."""
    runtime, _, precision = str(spec).partition("-")
    precision = precision or "fp32"
    if runtime not in ENGINES or precision not in PRECISIONS:
        known = ", ".join(f"{r}[-{'|'.join(PRECISIONS)}]" for r in ENGINES)
        raise EngineError(f"engines: {spec!r} is not an engine; use {known}")
    if precision == "bf16" and runtime != "openvino":
        raise EngineError(f"engines: {spec!r}: bf16 runs in openvino only (openvino-bf16)")
    return runtime, precision


class TimedModel:
    """An exported model whose `step` calls are timed (the scores' own frames); `ms_per_frame` is
    their median, as the PyTorch row's (`dflow.evaluation.profiling`): a slow first call is one frame."""

    def __init__(self, model: Any):
        self.model, self.times = model, []  # ms of each call
        self.recurrent, self.training = model.recurrent, False

    def _timed(self, call, *args):
        started = time.perf_counter()
        out = call(*args)
        self.times.append((time.perf_counter() - started) * 1e3)
        return out

    @property
    def ms_per_frame(self) -> float:
        return statistics.median(self.times) if self.times else float("nan")

    def step(self, frame, state):
        return self._timed(self.model.step, frame, state)

    def forward(self, clip):
        return self._timed(self.model, clip)

    def parameters(self):
        return iter(())

    def eval(self):
        return self

    def train(self, mode: bool = True):
        return self


def score_engines(
    net: Any,
    specs: list[str],
    datamodule: Any,
    split: str,
    logit_threshold: float,
    threshold: float,
    drift_frames: int,
    torch_dice: float | None,
    calibration_frames: int = 48,
    warmup: int = 0,
    checkpoint: Path | None = None,
) -> dict[str, dict[str, float]]:
    """{engine spec: streaming metrics, `ms_per_frame` and `dice_stream_vs_torch`} for one trained
    model, exported once as `dflow export` ships it (folded) and streamed through each engine on the
    sequences PyTorch's row streams (those past the task's `warmup`). int8 is calibrated on the
    training split of the checkpoint's run, as `dflow export --calibration train` does, else of
    `datamodule`."""
    from dflow.deploy.folds import auto_fold, fold
    from dflow.deploy.onnx import export_onnx
    from dflow.deploy.quantize import quantize, split_sequences
    from dflow.deploy.runtimes import open_model

    wanted = [(spec, *parse_engine(spec)) for spec in specs]  # every name checked before any work
    size = (int(datamodule.width), int(datamodule.height))
    sequences, _ = streamed(datamodule.dataset(split).sequences, warmup)
    found: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="dflow-engines-") as scratch:
        fp32 = Path(scratch) / "model.onnx"
        export_onnx(fold(net, auto_fold(net, exported=True)), fp32, size=size, threshold=threshold)
        int8 = None
        for spec, runtime, precision in wanted:
            if precision == "bf16" and not bf16_native_here():
                log.info("engines: %s skipped: this CPU class has no native bf16", spec)
                continue
            if precision == "int8" and int8 is None:
                int8 = Path(scratch) / "model.int8.onnx"
                train = run_training_sequences(checkpoint) if checkpoint else None
                train = datamodule.dataset("train").sequences if train is None else train
                calibration = split_sequences(train, size, calibration_frames)
                log.info("engines: quantizing to int8 on %d training sequences", len(calibration))
                quantize(fp32, int8, calibration, frames=calibration_frames, source="train split")
            timed = TimedModel(open_model(int8 if precision == "int8" else fp32, runtime, precision))
            log.info("engines: streaming the %s split through %s", split, spec)
            metrics = count_sequences(timed, sequences, logit_threshold, drift_frames).metrics()
            metrics["ms_per_frame"] = timed.ms_per_frame
            if torch_dice is not None:
                gap = metrics["dice_stream_vs_torch"] = metrics["dice_stream"] - torch_dice
                if precision == "fp32" and abs(gap) > FP32_TOLERANCE:
                    warning = "engines: %s differs from PyTorch fp32 by %.4f streaming Dice (more than %.3f)"
                    log.warning(warning, spec, gap, FP32_TOLERANCE)
            found[spec] = metrics
    return found


class ExportedFiles:
    """A bench model exported once (streaming ONNX) and, when asked, quantized to int8 on random
    frames, in a scratch folder; `open` gives it in an engine at a precision and thread count."""

    def __init__(self, net: SegmentationModel, size: tuple[int, int], folder: Path):
        self.net, self.size, self.folder = net, size, folder
        self.fp32: Path | None = None
        self.int8: Path | None = None

    def path(self, precision: str) -> Path:
        from dflow.deploy.onnx import export_onnx
        from dflow.deploy.quantize import quantize

        if self.fp32 is None:
            self.fp32 = self.folder / "model.onnx"
            plain_copy = copy.deepcopy(self.net).to(memory_format=torch.contiguous_format)  # the bench keeps its own
            export_onnx(plain_copy, self.fp32, size=self.size)
        if precision != "int8":
            return self.fp32
        if self.int8 is None:
            width, height = self.size
            g = torch.Generator().manual_seed(0)
            sequences = [[torch.rand(1, 3, height, width, generator=g) for _ in range(8)] for _ in range(2)]
            self.int8 = self.folder / "model.int8.onnx"
            quantize(self.fp32, self.int8, sequences, frames=16, per_sequence=8, source="random frames")
        return self.int8

    def open(self, engine: str, precision: str, count: int):
        from dflow.deploy.runtimes import open_model

        return open_model(self.path(precision), engine, "fp32" if precision == "int8" else precision, count)
