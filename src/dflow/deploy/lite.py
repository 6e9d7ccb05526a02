"""An exported model streamed from Python without torch: numpy, OpenCV and OpenVINO only (and
`onnx` to open an .onnx), so a robot needs no torch install.

`Model(path, threads=, precision=)` compiles a file once (fp32 or bf16; an int8 file runs int8);
`model.stream(colour_order)` gives one camera its own request and state; `stream.segment(frame)` ->
(mask, probability) at the frame's size. Frames follow the preprocessing contract
(`dflow.deploy.contract`), so a stream gives what `dflow.Segmenter` on "openvino" and the C++
runtime give; the state stays inside OpenVINO as there (an int8 file's is fed back as arrays).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dflow.deploy.contract import (
    COLOUR_ORDERS,
    PRECISIONS,
    ExportError,
    at_frame_size,
    check_contract,
    read_ir_metadata,
    resize_area,
    runs_in,
    thread_count,
    to_rgb,
)


def openvino_reason(err: BaseException) -> str:
    """OpenVINO's reason for a failure in one line, as the C++ runtime names it (runtime.cpp): the
    last line of its message (the lines above give its source locations), 200 characters at most."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return (lines[-1] if lines else type(err).__name__)[:200]


def compile_openvino(path: Path, *, threads: int | None = None, precision: str = "fp32") -> tuple[Any, dict, bool]:
    """(compiled model, dflow metadata, stateful) of an exported file on OpenVINO's CPU plugin: the
    file checked against its metadata, and a float streaming model's state pairs made variables
    (`apply_make_stateful_transformation`), so the state stays inside the runtime."""
    try:
        import openvino as ov
        from openvino._offline_transformations import apply_make_stateful_transformation
    except ImportError:
        raise ExportError(
            "engine=openvino needs OpenVINO: pip install 'dflow[openvino]' (or pip install openvino)"
        ) from None
    core = ov.Core()
    try:
        model = core.read_model(str(path))
    except RuntimeError as err:  # a damaged file, or an .xml without its .bin: the C++ runtime's words
        raise ExportError(
            f"{path} cannot be read by OpenVINO ({openvino_reason(err)}); export it again with python -m dflow.export"
        ) from None
    meta = read_ir_metadata(model, path)

    def shapes(ports: Any) -> dict[str, list]:
        return {p.get_any_name(): [int(d) for d in p.get_partial_shape().to_shape()] for p in ports}

    check_contract(path, meta, shapes(model.inputs), shapes(model.outputs))
    runs = runs_in(path, meta, precision)
    if runs == "bf16" and "BF16" not in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES"):
        raise ExportError("precision bf16 needs a CPU with native bf16 (AMX or AVX512-BF16), which CPU lacks; run fp32")
    # OpenVINO's low-precision pass fails on a stateful int8 graph: an int8 file feeds its state back
    stateful = meta["mode"] == "streaming" and bool(meta["state"]) and runs != "int8"
    if stateful:
        apply_make_stateful_transformation(model, {s["input"]: s["output"] for s in meta["state"]})
    config: dict[str, Any] = {
        "PERFORMANCE_HINT": "LATENCY",
        "INFERENCE_PRECISION_HINT": "bf16" if runs == "bf16" else "f32",
    }
    if thread_count(threads):
        config["INFERENCE_NUM_THREADS"] = int(threads)
    return core.compile_model(model, "CPU", config), meta, stateful


class Model:
    """An exported streaming or single-frame model, read, checked and compiled once."""

    def __init__(self, path: str | Path, *, threads: int | None = None, precision: str = "fp32"):
        path = Path(path)
        if not path.is_file():
            raise ExportError(f"{path} does not exist; write it with python -m dflow.export")
        if precision not in PRECISIONS:  # the C++ runtime's, int8 included (it runs an int8 file)
            raise ExportError(f"precision must be one of {', '.join(PRECISIONS)}; got {precision!r}")
        self.compiled, self.meta, self.stateful = compile_openvino(path, threads=threads, precision=precision)
        self.path = path
        if self.meta["mode"] == "window":
            raise ExportError(f"{path} was exported in window mode; export with --mode streaming to stream")
        self.size = tuple(self.meta["size"])
        self.threshold = float(self.meta["threshold"])

    def stream(self, colour_order: str = "rgb") -> Stream:
        """A new stream (one camera) from a fresh state; frames in `colour_order` (rgb, bgr, yuyv)."""
        if colour_order not in COLOUR_ORDERS:
            raise ValueError(f"colour_order must be one of {', '.join(COLOUR_ORDERS)}; got {colour_order!r}")
        return Stream(self, colour_order)


class Stream:
    """One camera's sequence on a `Model`: its own OpenVINO request and state."""

    def __init__(self, model: Model, colour_order: str):
        self.model, self.colour_order = model, colour_order
        self.request = model.compiled.create_infer_request()
        self.reset()

    def reset(self) -> None:
        """Forget the sequence: the state back to zeros."""
        if self.model.stateful:
            self.request.reset_state()
        self.state = [np.zeros(s["shape"], np.float32) for s in self.model.meta["state"]]

    def segment(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One camera frame -> (mask (H, W) bool, probability (H, W) float32) at the frame's size."""
        height, width = frame.shape[:2]
        rgb = resize_area(to_rgb(frame, self.colour_order), self.model.size)
        feeds = {"frame": (rgb.transpose(2, 0, 1)[None].astype(np.float32) / np.float32(255))}
        specs = self.model.meta["state"]
        if not self.model.stateful:  # an explicit state (an int8 file) is fed back as arrays
            feeds.update({s["input"]: value for s, value in zip(specs, self.state, strict=True)})
        result = self.request.infer(feeds)
        outputs = [result[port] for port in self.model.compiled.outputs]
        if not self.model.stateful and specs:
            self.state = [np.array(v) for v in outputs[1:]]
        logits = np.asarray(outputs[0], np.float32)[0, 0]
        prob = at_frame_size((1 / (1 + np.exp(-logits))).astype(np.float32), height, width)
        return prob > self.model.threshold, prob
