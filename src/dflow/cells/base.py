"""The contract every temporal encoder cell follows.

A cell turns a clip into a clip of features and carries a state between frames, so the same
weights train on clips and run frame by frame on a robot:

    init_state(batch_size, height, width) -> state            (a tuple of tensors)
    step(x_t: (B, C_in, H, W), state) -> (y_t: (B, C_out, H, W), state)
    forward(x: (B, T, C_in, H, W), state=None) -> (y: (B, T, C_out, H, W), state)

`forward` must equal stepping frame by frame from the same state. Cells may override it to batch
the work that does not depend on the state (for example the input-to-state convolutions of a
whole clip as one convolution); the contract tests hold them to the frame-by-frame result.
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils._pytree import tree_map

State = tuple[Tensor, ...]
# what every model gives each cell it builds (dflow.models.dflow, .context_flow); the cell config gives the rest
MODEL_GIVEN = ("in_channels", "hidden_channels", "kernel_size")


def untaken_arguments(cell: Callable[..., Any]) -> str | None:
    """Why no model can build `cell` (a class or builder): the MODEL_GIVEN keywords it does not
    take, where it is defined and the fix, in one line; None when it takes them all."""
    try:
        params = inspect.signature(cell).parameters
    except (TypeError, ValueError):
        return None  # no signature to read: building it says what is wrong
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    missing = [k for k in MODEL_GIVEN if k not in params or params[k].kind is inspect.Parameter.POSITIONAL_ONLY]
    if not missing:
        return None
    try:
        where = f" ({inspect.getsourcefile(cell)}:{inspect.getsourcelines(cell)[1]})"
    except (TypeError, OSError):
        where = ""
    return (
        f"{getattr(cell, '__qualname__', cell)}{where} takes no keyword {', '.join(missing)}, which every model "
        f"gives a cell it builds ({', '.join(MODEL_GIVEN)}); add {' and '.join(missing)} to its __init__"
    )


class RecurrentCell(nn.Module):
    """Base class of the temporal encoder cells; see the module docstring for the contract."""

    in_channels: int
    out_channels: int

    def init_state(
        self,
        batch_size: int,
        height: int,
        width: int,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> State:
        raise NotImplementedError

    def step(self, x_t: Tensor, state: State) -> tuple[Tensor, State]:
        raise NotImplementedError

    def forward(self, x: Tensor, state: State | None = None) -> tuple[Tensor, State]:
        """x: (B, T, C_in, H, W) -> (y: (B, T, C_out, H, W), state after the last frame)."""
        return step_clip(self.step, x, self._state_for(x, state))

    def _state_for(self, x: Tensor, state: State | None) -> State:
        if x.dim() != 5:
            raise ValueError(f"{type(self).__name__} expects a clip (B, T, C, H, W); got shape {tuple(x.shape)}")
        if x.shape[2] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__} was built for {self.in_channels} input channels; "
                f"got {x.shape[2]} (shape {tuple(x.shape)})"
            )
        if state is not None:
            return state
        return self.init_state(x.shape[0], *x.shape[-2:], device=x.device, dtype=x.dtype)

    def extra_repr(self) -> str:
        return f"in_channels={self.in_channels}, out_channels={self.out_channels}"


class ProjectedCell(RecurrentCell):
    """A cell whose input reaches its state through one convolution, `input_conv`, and whose update
    is `recur(x_proj, state) -> state` (its output: the new state's first tensor). `forward` runs
    the input convolution of the whole clip as one batched convolution and only `recur` frame by
    frame: the state-to-state work is all that must wait for the previous frame."""

    input_conv: nn.Conv2d

    def recur(self, x_proj: Tensor, state: State) -> State:
        """One update from the projected input `input_conv(x_t)`."""
        raise NotImplementedError

    def step(self, x_t: Tensor, state: State) -> tuple[Tensor, State]:
        state = self.recur(self.input_conv(x_t), in_memory_format_of(state, x_t))
        return state[0], state

    def forward(self, x: Tensor, state: State | None = None) -> tuple[Tensor, State]:
        """x: (B, T, C_in, H, W) -> (y: (B, T, n, H, W), state after the last frame)."""
        state = self._state_for(x, state)
        x_proj = self.input_conv(x.flatten(0, 1)).unflatten(0, x.shape[:2])
        outputs = []
        for x_t in x_proj.unbind(dim=1):  # unbind, not x_proj[:, t]: its backward allocates no zeros
            state = self.recur(x_t, state)
            outputs.append(state[0])
        return torch.stack(outputs, dim=1), state


def step_clip(step: Callable[[Tensor, Any], tuple[Tensor, Any]], x: Tensor, state: Any = None) -> tuple[Tensor, Any]:
    """x: (B, T, ...) -> (the y_t stacked on dim 1: (B, T, ...), the state after the last frame), by
    `step(x_t, state) -> (y_t, state)` frame after frame from `state` (None reaches the first step)."""
    outputs = []
    for x_t in x.unbind(dim=1):
        y_t, state = step(x_t, state)
        outputs.append(y_t)
    return torch.stack(outputs, dim=1), state


def kept_state(keep: Tensor, state: Any) -> Any:
    """`state` (any tree of (B, ...) tensors) where `keep` (B,) bool holds, zeros elsewhere (where, not
    a product: a non-finite state is zeroed too)."""
    return tree_map(lambda s: torch.where(keep.view(-1, *[1] * (s.dim() - 1)), s, 0.0), state)


def zeros_state(
    batch_size: int,
    channels: int,
    height: int,
    width: int,
    device: torch.device | str | None,
    dtype: torch.dtype | None,
) -> Tensor:
    """A zero hidden state: (B, channels, H, W)."""
    return torch.zeros(batch_size, channels, height, width, device=device, dtype=dtype)


def dense_chunks(x: Tensor, chunks: int) -> tuple[Tensor, ...]:
    """x.chunk(chunks, dim=1), each chunk dense in x's memory format: element-wise ops on the
    strided channel slices of a channels-last tensor take a slow path on a CPU."""
    parts = x.chunk(chunks, dim=1)
    if x.is_contiguous():
        return parts  # NCHW: channel slices are already dense
    return tuple(p.contiguous(memory_format=memory_format_of(x)) for p in parts)


def is_channels_last(x: Tensor) -> bool:
    """A 4-D tensor laid out channels-last (and not also plain NCHW, as a 1x1 image is)."""
    return x.dim() == 4 and x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous()


def memory_format_of(x: Tensor) -> torch.memory_format:
    return torch.channels_last if is_channels_last(x) else torch.contiguous_format


def in_memory_format_of(state: State, like: Tensor) -> State:
    """The state in the memory format of `like`, the frame a step is given: a zero state is made
    NCHW, and on channels-last frames it would be converted inside every state convolution and
    gate, every step. Converted once here, it stays in the frame's format."""
    if not is_channels_last(like):
        return state
    return tuple(
        t if t.dim() != 4 or is_channels_last(t) else t.contiguous(memory_format=torch.channels_last) for t in state
    )  # a 3D convolution's frame buffer (B, k - 1, C, H, W) keeps its layout


def channels_last_weights(module: nn.Module) -> nn.Module:
    """`module`, its 4-D parameters and buffers made channels-last in place: the CPU's fast layout
    for 2D convolutions. The 5-D weights of 3D convolutions (the conv3d cell, the ConvMGU block's
    shortcut) keep theirs, where `module.to(memory_format=torch.channels_last)` refuses them."""
    with torch.no_grad():
        for tensor in [*module.parameters(), *module.buffers()]:
            if tensor.dim() == 4:
                tensor.data = tensor.data.contiguous(memory_format=torch.channels_last)
    return module


def channels_last_copy(net: nn.Module) -> nn.Module:
    """A copy of `net` in eval mode with its 4-D weights channels-last, for a fast CPU pass over
    channels-last frames while `net` trains on in its own layout (a compiled graph is specialised
    to it)."""
    return channels_last_weights(copy.deepcopy(net)).eval()


def has_channels_last_weights(net: nn.Module) -> bool:
    """Whether `net`'s 2D convolution weights are channels-last: its frames should be too."""
    return any(is_channels_last(p) for p in net.parameters() if p.dim() == 4)


def last_frame_conv3d(conv: nn.Conv3d, frames: Tensor) -> Tensor:
    """conv over the k frames of `frames` (B, k, C_in, H, W), time unpadded: its one output frame,
    (B, C_out, H, W), as one 2D convolution over the k frames stacked on the channels (the same
    sum within fp32 rounding). At batch 1 torch 2.13 runs a CPU Conv3d through its slow reference
    kernel, a 2D convolution through oneDNN."""
    if conv.stride != (1, 1, 1) or conv.dilation != (1, 1, 1) or conv.padding[0] != 0 or conv.groups != 1:
        raise ValueError(f"last_frame_conv3d needs stride 1, dilation 1, no time padding, one group; got {conv}")
    batch, steps, channels, height, width = frames.shape
    if steps != conv.kernel_size[0]:
        raise ValueError(f"last_frame_conv3d needs the kernel's {conv.kernel_size[0]} frames; got {steps}")
    weight = conv.weight.transpose(1, 2).reshape(conv.out_channels, steps * channels, *conv.kernel_size[1:])
    return F.conv2d(frames.reshape(batch, steps * channels, height, width), weight, conv.bias, padding=conv.padding[1:])


def fp32_on_cpu(module: nn.Module | Callable[[Tensor], Tensor], x: Tensor) -> Tensor:
    """module(x) (a layer, or a function of one tensor) in fp32 when CPU autocast is on, else as it
    is: torch 2.13's bf16 CPU kernels fail Conv3d (a training step orders of magnitude slower) and
    FCN's 4096 -> 1 scoring conv (its oneDNN backward corrupts the heap when fewer than 16 output
    channels read 4096 inputs)."""
    if x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
        with torch.autocast("cpu", enabled=False):
            return module(x.float())
    return module(x)


def conv3d_over_time(conv: nn.Conv3d, frames: Tensor) -> Tensor:
    """conv over frames (B, T + k - 1, C_in, H, W), time unpadded -> (B, T, C_out, H, W)."""
    return fp32_on_cpu(conv, frames.transpose(1, 2)).transpose(1, 2)  # Conv3d wants (B, C, T, H, W)


def conv3d_last_frame(conv: nn.Conv3d, frames: Tensor) -> Tensor:
    """The streaming step's one output frame of `conv3d_over_time`, by `last_frame_conv3d`."""
    return fp32_on_cpu(lambda f: last_frame_conv3d(conv, f), frames)


def split_conv(conv: nn.Conv2d, x: Tensor, chunks: int) -> tuple[Tensor, ...]:
    """conv(x).chunk(chunks, dim=1) as `chunks` convolutions over slices of its output channels:
    each output is dense in x's memory format, where `dense_chunks` would copy the slices."""
    weights = conv.weight.chunk(chunks, dim=0)
    biases = conv.bias.chunk(chunks, dim=0) if conv.bias is not None else [None] * chunks
    return tuple(
        F.conv2d(x, w, b, conv.stride, conv.padding, conv.dilation, conv.groups)
        for w, b in zip(weights, biases, strict=True)
    )
