"""ONNX export with the recurrent state as explicit inputs and outputs, and its onnxruntime runner.

Streaming (the default) exports one recurrent step, so a C++ or Python runtime on a robot streams
at one frame's cost and carries the state itself:

    inputs   frame (1, 3, H, W) RGB in [0, 1],  state_in_0 ... state_in_{n-1}
    outputs  logits (1, 1, H, W),               state_out_0 ... state_out_{n-1}

Feed each `state_out_i` back as `state_in_i` for the next frame; the first frame (and the first
after a cut) gets zeros of the shapes listed in the model's metadata. Window mode exports the
paper's way: `clip (1, K, 3, H, W) -> logits` (K fixed; `OnnxModel` pads a sequence's first
frames with copies of its first frame). A model without a state (Fast-SCNN, FCN) exports as
`frame -> logits`. The metadata entry `dflow` holds the mode, size, window, threshold and state
shapes as JSON. `verify` runs an export with onnxruntime beside PyTorch, the state fed back.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from dflow.errors import UserError
from dflow.models.base import SegmentationModel

OPSET = 18  # pinned: the opset every export is written and tested with


class ExportError(UserError, ValueError):
    """An export that cannot be done; the message says why and what to change."""


def flatten_state(state: Any) -> list[Tensor]:
    """A model's nested state (tuples of tuples of tensors) as a flat list, depth first."""
    if isinstance(state, Tensor):
        return [state]
    return [t for part in state for t in flatten_state(part)]


def unflatten_state(flat: Sequence[Tensor], like: Any) -> Any:
    """The inverse of flatten_state, shaped like `like`."""
    items = iter(flat)

    def build(template: Any) -> Any:
        if isinstance(template, Tensor):
            return next(items)
        return tuple(build(part) for part in template)

    return build(like)


class StreamingStep(nn.Module):
    """(frame, *state) -> (logits, *state): one recurrent step with the state as plain tensors."""

    def __init__(self, net: nn.Module, template: Any):
        super().__init__()
        self.net, self.template = net, template

    def forward(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        logits, new_state = self.net.step(frame, unflatten_state(state, self.template))
        return (logits, *flatten_state(new_state))


class SingleFrame(nn.Module):
    """frame (1, 3, H, W) -> logits, for models that see one frame."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, frame: Tensor) -> Tensor:
        return self.net(frame[:, None])


def export_onnx(
    net: SegmentationModel,
    out: str | Path,
    *,
    size: tuple[int, int],
    mode: str = "streaming",
    window: int = 4,
    threshold: float = 0.5,
    opset: int = OPSET,
) -> dict[str, Any]:
    """Write `net` as ONNX at batch 1 and `size` (width, height); returns the metadata written."""
    import onnx

    width, height = size
    net = net.eval().float().cpu()
    recurrent = net.recurrent
    if mode not in ("streaming", "window"):
        raise ExportError(f"mode must be streaming or window; got {mode!r}")
    frame = torch.rand(1, 3, height, width)
    meta: dict[str, Any] = {
        "mode": mode if recurrent else "single_frame",
        "size": [width, height],
        "window": int(window),
        "threshold": float(threshold),
        "opset": opset,
        "state": [],
    }
    if not recurrent:
        module, args, inputs, outputs = SingleFrame(net), (frame,), ["frame"], ["logits"]
    elif mode == "window":
        module, args, inputs, outputs = net, (torch.rand(1, window, 3, height, width),), ["clip"], ["logits"]
    else:
        template = net.init_state(1, height, width, dtype=torch.float32)
        flat = flatten_state(template)
        if any(bool(t.any()) for t in flat):
            raise ExportError("the model's initial state is not all zeros, which the exported contract assumes")
        module, args = StreamingStep(net, template), (frame, *[torch.rand_like(t) for t in flat])
        inputs = ["frame", *[f"state_in_{i}" for i in range(len(flat))]]
        outputs = ["logits", *[f"state_out_{i}" for i in range(len(flat))]]
        meta["state"] = [
            {"input": i, "output": o, "shape": list(t.shape)}
            for i, o, t in zip(inputs[1:], outputs[1:], flat, strict=True)
        ]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")  # never a half-written model under the real name
    with torch.no_grad():
        torch.onnx.export(
            module.eval(),
            args,
            str(partial),
            dynamo=True,
            opset_version=opset,
            input_names=inputs,
            output_names=outputs,
            verbose=False,
            external_data=False,
        )
    model = onnx.load(str(partial))
    entry = model.metadata_props.add()
    entry.key, entry.value = "dflow", json.dumps(meta)
    onnx.save(model, str(partial))
    partial.replace(out)
    return meta


def read_metadata(path: str | Path) -> dict[str, Any]:
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # protobuf and onnx raise several kinds for a damaged file
        raise ExportError(f"{path} cannot be read as an ONNX model ({type(err).__name__}); export it again") from None
    for entry in model.metadata_props:
        if entry.key == "dflow":
            return json.loads(entry.value)
    raise ExportError(f"{path} has no dflow metadata; export it with python -m dflow.export")


class OnnxModel:
    """An exported model run by onnxruntime, with the interface `dflow.Segmenter` drives."""

    def __init__(self, path: str | Path, providers: Sequence[str] | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        self.meta = read_metadata(self.path)
        self.session = ort.InferenceSession(str(self.path), providers=list(providers or ["CPUExecutionProvider"]))
        self.recurrent = self.meta["mode"] in ("streaming", "window")
        self.streaming = self.meta["mode"] == "streaming"

    def to(self, device: Any) -> OnnxModel:
        return self

    def eval(self) -> OnnxModel:
        return self

    def init_state(self) -> list[np.ndarray]:
        return [np.zeros(s["shape"], np.float32) for s in self.meta["state"]]

    def step(self, frame: Tensor, state: list[np.ndarray] | None) -> tuple[Tensor, list[np.ndarray]]:
        if not self.streaming:
            raise ExportError(
                f"{self.path} was exported in {self.meta['mode']} mode; export with --mode streaming to stream"
            )
        state = self.init_state() if state is None else state
        feeds = {"frame": frame.cpu().numpy().astype(np.float32)}
        feeds.update({s["input"]: value for s, value in zip(self.meta["state"], state, strict=True)})
        logits, *new_state = self.session.run(None, feeds)
        return torch.from_numpy(logits), new_state

    def __call__(self, clip: Tensor) -> Tensor:
        """clip (1, T, 3, H, W) -> logits of its last frame.

        A window-mode export takes exactly `window` frames: a shorter clip (the first frames of a
        sequence) is padded at its start with copies of its first frame."""
        if self.meta["mode"] == "window":
            missing = self.meta["window"] - clip.shape[1]
            if missing > 0:
                clip = torch.cat([clip[:, :1].expand(-1, missing, -1, -1, -1), clip], dim=1)
            return torch.from_numpy(self.session.run(None, {"clip": clip.cpu().numpy().astype(np.float32)})[0])
        if self.meta["mode"] == "single_frame":
            return torch.from_numpy(self.session.run(None, {"frame": clip[:, -1].cpu().numpy().astype(np.float32)})[0])
        logits, state = None, None
        for t in range(clip.shape[1]):
            logits, state = self.step(clip[:, t], state)
        return logits


def verify(net: SegmentationModel, path: str | Path, frames: int = 8, seed: int = 0) -> float:
    """The largest absolute difference between PyTorch and onnxruntime over `frames` frames, the
    state fed back at every step in streaming mode (logits and state both compared)."""
    onnx_model = OnnxModel(path)
    meta = onnx_model.meta
    width, height = meta["size"]
    g = torch.Generator().manual_seed(seed)
    video = torch.rand(frames, 1, 3, height, width, generator=g)
    net = net.eval().float().cpu()
    worst = 0.0
    with torch.no_grad():
        if meta["mode"] == "streaming":
            state, ort_state = None, None
            for frame in video:
                logits, state = net.step(frame, state)
                ort_logits, ort_state = onnx_model.step(frame, ort_state)
                worst = max(worst, float((logits - ort_logits).abs().max()))
                for a, b in zip(flatten_state(state), ort_state, strict=True):
                    worst = max(worst, float(np.abs(a.numpy() - b).max()))
        else:
            k = meta["window"] if meta["mode"] == "window" else 1
            for end in range(k, frames + 1):
                clip = video[end - k : end, 0][None]
                worst = max(worst, float((net(clip) - onnx_model(clip)).abs().max()))
    return worst
