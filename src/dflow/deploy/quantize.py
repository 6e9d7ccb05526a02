"""int8 post-training quantization of an export (ONNX Runtime's static quantization), calibrated
on real frames with the state carried.

The fp32 export streams each calibration sequence with its state fed back, so each sample is what
the deployed model sees at that frame; ranges are min-max over those samples. Weights are int8 per
output channel, activations uint8 (ONNX Runtime's recommended pairing on x86), as QDQ pairs around
the convolutions only: the gates and the state stay fp32, so the int8 file keeps the export's
contract and runs in ONNX Runtime and OpenVINO alike (both run QDQ in int8).
"""

from __future__ import annotations

import itertools
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dflow.deploy.contract import resize_area
from dflow.deploy.onnx import ExportError, partial_path, publish, read_metadata
from dflow.errors import UserError
from dflow.models.resolution import frame_tensor

DEFAULT_FRAMES = 48  # calibration frames: a few whole sequences' worth, spread over the split
CHUNK = 4  # frames whose activations are held at once while the ranges are taken


class QuantizationError(UserError, ValueError):
    """A quantization that cannot be done; the message names the setting to change."""


def spread(sequences: Sequence[Any], frames: int, per_sequence: int = 12) -> list[Any]:
    """Up to frames // per_sequence sequences, evenly spaced over `sequences` (the calibration set
    should see the split's variety, not its first sequences only)."""
    wanted = max(1, -(-frames // per_sequence))
    if len(sequences) <= wanted:
        return list(sequences)
    step = len(sequences) / wanted
    return [sequences[int(i * step)] for i in range(wanted)]


class StreamingCalibration:
    """onnxruntime's CalibrationDataReader: the feeds of each calibration frame, made by streaming
    the fp32 model with the state carried; one sequence in memory at a time."""

    def __init__(self, model_path: Path, sequences: Sequence[Sequence[Tensor]], frames: int, per_sequence: int):
        from dflow.deploy.runtimes import OnnxModel

        self.model = OnnxModel(model_path)
        self.sequences = sequences
        self.per_sequence = per_sequence
        available = sum(min(len(s), per_sequence) for s in sequences)
        self.total = min(frames, available)
        self.stride = min(CHUNK, self.total)
        if self.stride:
            self.total -= self.total % self.stride  # onnxruntime's strided calibration takes whole chunks
        self.used = 0
        self.used_sequences = 0
        self.stop = self.total
        self.feeds = self._feeds()

    def __len__(self) -> int:
        return self.total

    def set_range(self, start_index: int, end_index: int) -> None:
        """The next chunk onnxruntime asks for: the frames up to end_index (they come in order)."""
        self.stop = end_index

    def _feeds(self) -> Iterator[dict[str, np.ndarray]]:
        for sequence in self.sequences:
            state = None
            for t, frame in enumerate(list(sequence)[: self.per_sequence]):
                if self.used >= self.total:
                    return
                self.used_sequences += t == 0
                yield self.model.feeds(frame, state)
                self.used += 1
                if self.model.meta["state"]:
                    _, state = self.model.step(frame, state)

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.used >= self.stop:
            return None
        return next(self.feeds, None)


def check_int8_mode(mode: str, name: str) -> None:
    """The export modes int8 takes; `name`: the export, or the setting, that asks for another."""
    if mode == "window":
        raise ExportError(f"{name}: int8 quantizes streaming or single-frame exports, not window-mode ones")


def _check_calibration(model_path: Path, meta: dict[str, Any], sequences: Sequence[Sequence[Tensor]], key: str) -> None:
    if not any(len(s) for s in sequences):
        raise QuantizationError(f"int8 needs calibration frames and none were given; set {key}")
    check_int8_mode(meta["mode"], str(model_path))
    if meta.get("precision") == "int8":
        raise QuantizationError(f"{model_path} is already int8; quantize its fp32 export")
    width, height = meta["size"]
    for sequence in sequences:
        for frame in sequence[:1]:
            if (shape := tuple(frame.shape)) != (1, 3, height, width):
                raise QuantizationError(f"calibration frames must be (1, 3, {height}, {width}); got {shape}")


def _quantize_static(model_path: Path, out: Path, reader: StreamingCalibration) -> None:
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        quant_pre_process(str(model_path), str(prepared), skip_symbolic_shape=True)
        quantize_static(
            str(prepared),
            str(out),
            reader,
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            # 7-bit weights: x86 CPUs without VNNI multiply u8 by s8 in 16-bit pairs that saturate
            # with full-range weights (docs/deploy.md, "Engines")
            reduce_range=True,
            op_types_to_quantize=["Conv"],
            calibrate_method=CalibrationMethod.MinMax,
            # ranges taken and merged CHUNK frames at a time: a few frames' activations in memory, not all
            extra_options={"CalibStridedMinMax": reader.stride},
        )


def quantize(
    model_path: str | Path,
    out: str | Path,
    sequences: Sequence[Sequence[Tensor]],
    *,
    frames: int = DEFAULT_FRAMES,
    per_sequence: int = 12,
    source: str = "",
    key: str = "--calibration",
) -> dict[str, Any]:
    """Write the int8 version of a streaming or single-frame fp32 export; returns its metadata,
    with `precision: int8` and what it was calibrated on. sequences: lists of (1, 3, H, W) frames
    in [0, 1] at the model's size, of which `frames` are used, `per_sequence` from each of evenly
    spaced sequences. key: the setting that gives calibration data, named when there is none."""
    model_path, out = Path(model_path), Path(out)
    meta = read_metadata(model_path)
    _check_calibration(model_path, meta, sequences, key)
    reader = StreamingCalibration(model_path, spread(sequences, frames, per_sequence), frames, per_sequence)
    if not reader.total:
        raise QuantizationError(f"the calibration sequences held no frames; set {key}")
    partial = partial_path(out)
    _quantize_static(model_path, partial, reader)
    calibration = {"frames": reader.used, "sequences": reader.used_sequences, "source": source}
    return publish(partial, out, {**meta, "precision": "int8", "calibration": calibration})


def frames_tensor(frame: np.ndarray, size: tuple[int, int], bgr: bool = False) -> Tensor:
    """(H, W, 3) uint8 -> (1, 3, height, width) in [0, 1], as `Segmenter.prepare` makes it."""
    if bgr:
        frame = frame[..., ::-1]
    if frame.shape[1::-1] != tuple(size):
        frame = resize_area(np.ascontiguousarray(frame), size)
    return frame_tensor(frame, torch.device("cpu"))


def split_sequences(
    sequences: Sequence[Any], size: tuple[int, int], frames: int = DEFAULT_FRAMES, per_sequence: int = 12
) -> list[list[Tensor]]:
    """Calibration sequences from a data set's decoded sequences (RGB uint8 frames), evenly spaced
    over it, the first `per_sequence` frames of each, at `size`."""
    return [[frames_tensor(f, size) for f in s.frames[:per_sequence]] for s in spread(sequences, frames, per_sequence)]


def source_sequences(
    source: str, size: tuple[int, int], frames: int = DEFAULT_FRAMES, per_sequence: int = 12, most: int = 3000
) -> list[list[Tensor]]:
    """Calibration sequences from a video or an image folder (`dflow.data.sources`): its first
    `most` frames cut into runs of `per_sequence`, of which evenly spaced ones are kept."""
    from dflow.data.sources import open_source

    stream, _, _ = open_source(source)
    kept = [frame for _, frame in itertools.islice(stream, most)]
    chunks = [kept[i : i + per_sequence] for i in range(0, len(kept), per_sequence)]
    chosen = spread(chunks, frames, per_sequence)
    return [[frames_tensor(f, size, bgr=True) for f in chunk] for chunk in chosen]
