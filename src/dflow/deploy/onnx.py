"""ONNX export with the recurrent state as explicit inputs and outputs.

Streaming (the default) exports one recurrent step, so a runtime streams at one frame's cost and
carries the state itself; each `state_out_i` is fed back as `state_in_i`, zeros (of the shapes in
the metadata) at the start and after a cut:

    inputs   frame (1, 3, H, W) RGB in [0, 1],  state_in_0 ... state_in_{n-1}
    outputs  logits (1, 1, H, W),               state_out_0 ... state_out_{n-1}

Window mode exports `clip (1, K, 3, H, W), valid (1, K) bool -> logits`, K fixed: the state starts
afresh at the first valid frame, so a clip of n < K frames, padded at its start and marked
`valid` in its last n, gives what PyTorch gives those n frames. A model without a state exports
`frame -> logits`. The `dflow` metadata entry (JSON) holds mode, size, window, threshold, state
shapes and `input`, the preprocessing contract (`dflow.deploy.contract`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils._pytree import tree_flatten, tree_leaves, tree_unflatten

from dflow.cells.base import kept_state
from dflow.deploy.contract import INPUT, ExportError, read_metadata, write_metadata
from dflow.models.base import SegmentationModel

__all__ = ["INPUT", "OPSET", "ExportError", "export_onnx", "read_metadata", "write_metadata"]

OPSET = 18  # pinned: the opset every export is written and tested with


def flatten_state(state: Any) -> list[Tensor]:
    """A model's nested state (tuples of tuples of tensors) as a flat list, depth first."""
    return tree_leaves(state)


class StreamingStep(nn.Module):
    """(frame, *state) -> (logits, *state): one recurrent step with the state as plain tensors."""

    def __init__(self, net: nn.Module, template: Any):
        super().__init__()
        self.net, self.state_spec = net, tree_flatten(template)[1]

    def forward(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        logits, new_state = self.net.step(frame, tree_unflatten(list(state), self.state_spec))
        return (logits, *flatten_state(new_state))


class WindowClip(nn.Module):
    """(clip (1, K, 3, H, W), valid (1, K) bool) -> the last frame's logits, stepped from a zero state
    that each frame after an invalid one starts from again (the padded frames leave no trace)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, clip: Tensor, valid: Tensor) -> Tensor:
        state = None
        for t, x_t in enumerate(clip.unbind(dim=1)):
            if t:
                state = kept_state(valid[:, t - 1], state)
            logits, state = self.net.step(x_t, state)
        return logits


class SingleFrame(nn.Module):
    """frame (1, 3, H, W) -> logits, for models that see one frame."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, frame: Tensor) -> Tensor:
        return self.net(frame[:, None])


def partial_path(out: Path) -> Path:
    """Where a model is written before `publish` moves it to `out`: never a half-written model
    under the real name."""
    out.parent.mkdir(parents=True, exist_ok=True)
    return out.with_name(out.name + ".partial")


def publish(partial: Path, out: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """The model at `partial` with its `dflow` metadata, moved to `out`; returns the metadata."""
    write_metadata(partial, meta)
    partial.replace(out)
    return meta


def _traceable(net: SegmentationModel, mode: str, window: int, height: int, width: int) -> tuple:
    """(module to trace, example inputs, input names, output names, the metadata's state entries)."""
    frame = torch.rand(1, 3, height, width)
    if not net.recurrent:
        return SingleFrame(net), (frame,), ["frame"], ["logits"], []
    template = net.init_state(1, height, width, dtype=torch.float32)
    flat = flatten_state(template)
    if any(bool(t.any()) for t in flat):
        raise ExportError("the model's initial state is not all zeros, which the exported contract assumes")
    if mode == "window":
        clip, valid = torch.rand(1, window, 3, height, width), torch.ones(1, window, dtype=torch.bool)
        return WindowClip(net), (clip, valid), ["clip", "valid"], ["logits"], []
    state = [{"input": f"state_in_{i}", "output": f"state_out_{i}", "shape": list(t.shape)} for i, t in enumerate(flat)]
    inputs, outputs = ["frame", *[s["input"] for s in state]], ["logits", *[s["output"] for s in state]]
    return StreamingStep(net, template), (frame, *[torch.rand_like(t) for t in flat]), inputs, outputs, state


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
    width, height = size
    net = net.eval().float().cpu()
    if mode not in ("streaming", "window"):
        raise ExportError(f"mode must be streaming or window; got {mode!r}")
    if not net.trainable:  # a handcrafted method runs OpenCV on numpy frames: nothing to trace
        raise ExportError(
            f"{type(net).__name__} is an eval-only model, not a network: nothing to export; "
            "score it with python -m dflow.eval"
        )
    module, args, inputs, outputs, state = _traceable(net, mode, window, height, width)
    meta: dict[str, Any] = {
        "mode": mode if net.recurrent else "single_frame",
        "size": [width, height],
        "window": int(window),
        "threshold": float(threshold),
        "opset": opset,
        "input": INPUT,
        "state": state,
    }
    out = Path(out)
    partial = partial_path(out)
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
    return publish(partial, out, meta)
