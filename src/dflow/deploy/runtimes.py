"""Exported models run by ONNX Runtime or OpenVINO behind the interface `dflow.Segmenter` drives:
`open_model(path, engine, precision)`, then `step(frame, state)`, each file first checked against
its `dflow` metadata.

ONNX Runtime feeds the state back as arrays. OpenVINO keeps a float model's state inside as
variables in its own layout (`apply_make_stateful_transformation`), saving a conversion and a copy
of every state tensor each frame; `step(frame, None)` resets them. An int8 (QDQ) model keeps the explicit state:
OpenVINO 2026.5's low-precision pass fails on a stateful int8 graph. bf16 is OpenVINO's
`INFERENCE_PRECISION_HINT`; an int8 file runs in int8 in either runtime whatever is asked.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dflow.cells.base import step_clip
from dflow.deploy.contract import PRECISIONS, ExportError, check_contract, read_metadata, runs_in

ENGINES = ("onnxruntime", "openvino")


def engine_of(path: str | Path, engine: str | None) -> str:
    """The runtime for a file: the one asked for, else OpenVINO for an IR (.xml), ONNX Runtime otherwise."""
    suffix = Path(path).suffix.lower()
    if engine is None:
        return "openvino" if suffix == ".xml" else "onnxruntime"
    if engine not in ENGINES:
        raise ExportError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")
    if suffix == ".xml" and engine != "openvino":
        raise ExportError(f"{path} is an OpenVINO IR: run it with engine=openvino, or export an .onnx for {engine}")
    return engine


class ExportedModel:
    """What Segmenter and the streaming scores need of a model: `recurrent`, `step`, a call on a
    clip, and no-op `to`/`eval`/`train`. Subclasses run one set of feeds (`_run`)."""

    engine = ""
    training = False

    def __init__(self, path: str | Path, meta: dict[str, Any], precision: str):
        self.path = Path(path)
        self.meta = meta
        self.precision = runs_in(self.path, meta, precision)
        self.recurrent = meta["mode"] in ("streaming", "window")
        self.streaming = meta["mode"] == "streaming"

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, {self.meta['mode']}, {self.precision})"

    def to(self, *args: Any, **kwargs: Any) -> ExportedModel:
        return self

    def eval(self) -> ExportedModel:
        return self

    def train(self, mode: bool = True) -> ExportedModel:
        return self

    def parameters(self) -> Iterator[Tensor]:  # none: the scores run it on CPU tensors
        return iter(())

    def stream(self) -> ExportedModel:
        """This model for another sequence: itself, as the state is fed back as arrays."""
        return self

    def init_state(self) -> list[np.ndarray]:
        return [np.zeros(s["shape"], np.float32) for s in self.meta["state"]]

    def _run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        raise NotImplementedError

    def feeds(self, frame: Tensor, state: Any) -> dict[str, np.ndarray]:
        """The inputs of one streaming step: the frame (1, 3, H, W) and the state (None: zeros)."""
        state = self.init_state() if state is None else state
        feeds = {"frame": frame.detach().cpu().float().numpy()}
        return {**feeds, **{s["input"]: value for s, value in zip(self.meta["state"], state, strict=True)}}

    def step(self, frame: Tensor, state: Any) -> tuple[Tensor, Any]:
        """One frame (1, 3, H, W) -> (logits (1, 1, H, W), the new state); state None: a fresh one."""
        if not self.streaming:
            raise ExportError(
                f"{self.path} was exported in {self.meta['mode']} mode; export with --mode streaming to stream"
            )
        logits, *new_state = self._run(self.feeds(frame, state))
        return torch.from_numpy(np.asarray(logits)), new_state

    def __call__(self, clip: Tensor) -> Tensor:
        """clip (1, T, 3, H, W) -> logits of its last frame. A window-mode export takes exactly
        `window` frames: a shorter clip is padded at its start with zeros marked not `valid`, which
        the export skips, so it gives PyTorch's logits of those T frames from a fresh state."""
        clip = clip.detach().cpu().float()
        if self.meta["mode"] == "window":
            missing = max(self.meta["window"] - clip.shape[1], 0)
            clip = torch.cat([clip.new_zeros(1, missing, *clip.shape[2:]), clip], dim=1)
            valid = np.arange(clip.shape[1])[None] >= missing
            return torch.from_numpy(np.asarray(self._run({"clip": clip.numpy(), "valid": valid})[0]))
        if self.meta["mode"] == "single_frame":
            return torch.from_numpy(np.asarray(self._run({"frame": clip[:, -1].numpy()})[0]))
        return step_clip(self.step, clip)[0][:, -1]

    forward = __call__


class OnnxModel(ExportedModel):
    """An exported .onnx run by ONNX Runtime (CPU), the state fed back as arrays."""

    engine = "onnxruntime"

    def __init__(self, path: str | Path, threads: int | None = None, precision: str = "fp32"):
        import onnxruntime as ort

        if precision not in ("fp32", "int8"):
            raise ExportError(f"ONNX Runtime runs fp32 (or an int8 file); got precision {precision!r}")
        super().__init__(path, read_metadata(path), precision)
        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = int(threads)
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        check_contract(
            self.path,
            self.meta,
            {i.name: list(i.shape) for i in self.session.get_inputs()},
            {o.name: list(o.shape) for o in self.session.get_outputs()},
        )

    def _run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        return self.session.run(None, feeds)


class OpenVinoModel(ExportedModel):
    """An exported .onnx or OpenVINO IR (.xml) run by OpenVINO's CPU plugin; a float model keeps
    its state inside the runtime (see the module docstring)."""

    engine = "openvino"

    def __init__(self, path: str | Path, threads: int | None = None, precision: str = "fp32"):
        from dflow.deploy.lite import compile_openvino

        if precision not in PRECISIONS:
            raise ExportError(f"OpenVINO runs fp32 or bf16 (or an int8 file); got precision {precision!r}")
        path = Path(path)
        self.compiled, meta, self.stateful = compile_openvino(path, threads=threads, precision=precision)
        super().__init__(path, meta, precision)
        self.request = self.compiled.create_infer_request()
        self.outputs = [p.get_any_name() for p in self.compiled.outputs]

    def stream(self) -> OpenVinoModel:
        """This compiled model with a request of its own, so the state inside is its own."""
        other = copy.copy(self)
        other.request = self.compiled.create_infer_request()
        return other

    def _run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        result = self.request.infer(feeds)
        return [result[name] for name in self.outputs]

    def step(self, frame: Tensor, state: Any) -> tuple[Tensor, Any]:
        if not self.stateful:
            return super().step(frame, state)
        if state is None:
            self.request.reset_state()  # a fresh sequence: the variables back to zeros
        (logits,) = self._run({"frame": frame.detach().cpu().float().numpy()})
        return torch.from_numpy(np.array(logits)), OpenVinoState(self.request)


class OpenVinoState:
    """The state a stateful OpenVINO request holds; `arrays()` copies it out (for checks)."""

    def __init__(self, request: Any):
        self.request = request

    def arrays(self) -> list[np.ndarray]:
        found = {s.name: np.array(s.state.data) for s in self.request.query_state()}
        return [found[name] for name in sorted(found, key=lambda n: int(n.rsplit("_", 1)[-1]))]


def state_arrays(state: Any) -> list[np.ndarray]:
    return state.arrays() if isinstance(state, OpenVinoState) else list(state)


def open_model(
    path: str | Path, engine: str | None = None, precision: str = "fp32", threads: int | None = None
) -> ExportedModel:
    """An exported model in the runtime `engine` (default: by the file, see `engine_of`)."""
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path} does not exist; write it with python -m dflow.export")
    if engine_of(path, engine) == "openvino":
        return OpenVinoModel(path, threads=threads, precision=precision)
    return OnnxModel(path, threads=threads, precision=precision)


def save_ir(onnx_path: str | Path, out: str | Path) -> Path:
    """An ONNX export as an OpenVINO IR (`out`.xml and .bin) with its dflow metadata in `rt_info`;
    written under a temporary name first, so a failure leaves no half-written IR."""
    import openvino as ov

    out = Path(out).with_suffix(".xml")
    model = ov.Core().read_model(str(onnx_path))
    model.set_rt_info(json.dumps(read_metadata(onnx_path)), ["dflow"])
    partial = out.with_name(out.stem + ".partial.xml")
    ov.save_model(model, str(partial), compress_to_fp16=False)
    partial.with_suffix(".bin").replace(out.with_suffix(".bin"))
    partial.replace(out)
    return out


def verify(net: Any, exported: ExportedModel, frames: int = 8, seed: int = 0) -> float:
    """The largest absolute difference between PyTorch and an exported model over `frames`
    frames, the state fed back at every step in streaming mode (logits and state both compared);
    in window mode every frame's window, the short ones at the start included."""
    from dflow.deploy.onnx import flatten_state

    meta = exported.meta
    width, height = meta["size"]
    video = torch.rand(frames, 1, 3, height, width, generator=torch.Generator().manual_seed(seed))
    net = net.eval().float().cpu()
    worst = 0.0
    with torch.no_grad():
        if meta["mode"] == "streaming":
            state, exported_state = None, None
            for frame in video:
                logits, state = net.step(frame, state)
                exported_logits, exported_state = exported.step(frame, exported_state)
                worst = max(worst, float((logits - exported_logits).abs().max()))
                for a, b in zip(flatten_state(state), state_arrays(exported_state), strict=True):
                    worst = max(worst, float(np.abs(a.numpy() - b).max()))
        else:
            k = meta["window"] if meta["mode"] == "window" else 1
            for end in range(1, frames + 1):
                clip = video[max(end - k, 0) : end, 0][None]
                worst = max(worst, float((net(clip) - exported(clip)).abs().max()))
    return worst
