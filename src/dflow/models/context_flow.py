"""ContextFlow: a two-scale recurrent model for a robot's CPU, its coarse state carrying the scene's context.

    stem      k x k conv / 4 (stacked colour spaces -> stem_channels), ReLU; 3x3 conv / 2
              (-> fine_channels), ReLU (each conv batch-normed with batch_norm)                      1/8
    context   3x3 conv / 2 (-> context_channels), ReLU; a cell at 1/16; plus a 1x1 conv of the
              cell's image-wide mean (what the whole frame looks like)                              1/16
    fine      a cell at 1/8 over the stem's features plus a 1x1 conv of the context, upsampled x2   1/8
    decoder   3x3 conv (fine_channels -> 1), the logits upsampled bilinearly to the frame

Both cells carry their state from frame to frame: the coarse one integrates what earlier frames
showed of the scene (a frame-by-frame model recomputes that context every frame, with a deep
encoder), the fine one the field's outline. Every convolution of a frame runs at 1/4 of its side
or less. Not a paper model: D-Flow's cells and colour inputs, arranged for a CPU
(`conf/model/context_flow.yaml` has the derivation).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dflow.cells.base import RecurrentCell, State, memory_format_of
from dflow.colour import RGB, build_colour
from dflow.colour import _Linear as LinearColour
from dflow.config.schema import NonEmpty, Note, Odd, Range
from dflow.models.base import RecurrentModel
from dflow.models.resolution import logits_at, upsample_logits
from dflow.registry import CELLS, MODELS

ContextState = tuple[State, State]  # (the context cell's, the fine cell's)
# how many times smaller per side the fine and the context cells run than the frame
FINE_STRIDE, CONTEXT_STRIDE = 8, 16


def cell_sizes(height: int, width: int) -> tuple[tuple[int, int], ...]:
    """(the context cell's, the fine cell's) map size for a frame: what stride-2 convolutions (odd k,
    padding k // 2) reach at 1/CONTEXT_STRIDE and 1/FINE_STRIDE of its side."""
    return tuple((-(-height // stride), -(-width // stride)) for stride in (CONTEXT_STRIDE, FINE_STRIDE))


def over_frames(module: nn.Module, x: Tensor) -> Tensor:
    """module over every frame of a clip at once: (B, T, C, H, W) -> (B, T, C', H', W')."""
    return module(x.flatten(0, 1)).unflatten(0, x.shape[:2])


class ColourConv(nn.Conv2d):
    """A k x k convolution over the colour spaces of an RGB frame, stacked: (B, 3, H, W) -> (B, C', H', W').

    Where every space is a linear map M of RGB without an offset (rgb, y), M is folded into the
    weight, conv(W, M x) = conv(W M, x): the same numbers and no colour pass over the frame (an
    export folds W M to a constant). Other spaces (hsv, yuv's offset) are computed and stacked."""

    def __init__(self, colours: Sequence[str], out_channels: int, kernel_size: int, stride: int, bias: bool):
        spaces = [build_colour(c) for c in colours]
        super().__init__(
            sum(c.channels for c in spaces), out_channels, kernel_size, stride, kernel_size // 2, bias=bias
        )
        self.spaces = nn.ModuleList(spaces)
        matrices = [linear_matrix(c) for c in spaces]
        folded = torch.cat(matrices) if all(m is not None for m in matrices) else None
        self.register_buffer("matrix", folded, persistent=False)  # (C, 3), or None: stacked

    def forward(self, rgb: Tensor) -> Tensor:
        if self.matrix is None:
            stacked = torch.cat([c(rgb) for c in self.spaces], dim=-3)
            return super().forward(stacked.contiguous(memory_format=memory_format_of(rgb)))
        weight = torch.einsum("ockl,cd->odkl", self.weight, self.matrix.to(self.weight.dtype))
        weight = weight.contiguous(memory_format=memory_format_of(rgb))
        return F.conv2d(rgb, weight, self.bias, self.stride, self.padding)


def linear_matrix(colour: nn.Module) -> Tensor | None:
    """The (C, 3) matrix of a colour space that is a linear map of RGB with no offset, else None."""
    if isinstance(colour, RGB):
        return torch.eye(3)
    if isinstance(colour, LinearColour) and not bool(colour.offset.any()):
        return colour.matrix.clone()
    return None


@MODELS.register("context_flow")
class ContextFlow(RecurrentModel):
    """A context cell at 1/16 and a fine cell at 1/8 of the frame (the module docstring)."""

    def __init__(
        self,
        colours: Annotated[Sequence[str], NonEmpty(), Note("colour spaces stacked at the input")] = ("rgb", "y"),
        stem_channels: Annotated[int, Range(1)] = 16,
        stem_kernel_size: Annotated[int, Odd(), Range(3), Note("the stride-4 stem's kernel")] = 7,
        fine_channels: Annotated[int, Range(1), Note("the 1/8 cell's width")] = 32,
        context_channels: Annotated[int, Range(1), Note("the 1/16 cell's width")] = 64,
        cell: dict[str, Any] | None = None,
        kernel_size: Annotated[int, Odd(), Range(1), Note("the cells' kernel")] = 3,
        global_context: Annotated[bool, Note("add the context's image-wide mean")] = True,
        context_layers: Annotated[int, Range(0), Note("3x3 conv + ReLU layers before the context cell")] = 2,
        batch_norm: Annotated[bool, Note("batch norm after the stem's and the context's convolutions")] = True,
    ):
        super().__init__()
        cell = dict(cell or {"name": "convmgu"})
        cell_name = cell.pop("name")

        def normed(layer: nn.Conv2d) -> list[nn.Module]:
            return [layer, *([nn.BatchNorm2d(layer.out_channels)] if batch_norm else []), nn.ReLU(inplace=True)]

        def conv(c_in: int, c_out: int, stride: int) -> list[nn.Module]:
            return normed(nn.Conv2d(c_in, c_out, 3, stride, padding=1, bias=not batch_norm))

        first = ColourConv(colours, stem_channels, int(stem_kernel_size), 4, bias=not batch_norm)
        self.stem = nn.Sequential(*normed(first), *conv(stem_channels, fine_channels, 2))
        down = conv(fine_channels, context_channels, 2)
        for _ in range(int(context_layers)):
            down += conv(context_channels, context_channels, 1)
        self.down = nn.Sequential(*down)
        self.context_cell: RecurrentCell = CELLS.build(
            cell_name, in_channels=context_channels, hidden_channels=context_channels, kernel_size=kernel_size, **cell
        )
        context_out = self.context_cell.out_channels
        self.global_proj = nn.Conv2d(context_out, context_out, 1) if global_context else None
        self.context_proj = nn.Conv2d(context_out, fine_channels, 1)
        self.fine_cell: RecurrentCell = CELLS.build(
            cell_name, in_channels=fine_channels, hidden_channels=fine_channels, kernel_size=kernel_size, **cell
        )
        self.decoder = nn.Conv2d(self.fine_cell.out_channels, 1, 3, padding=1)

    def init_state(self, batch_size: int, height: int, width: int, *, device=None, dtype=None) -> ContextState:
        """The zero state for frames of height x width (the cells run at 1/16 and 1/8 of that)."""
        context_size, fine_size = cell_sizes(height, width)
        context = self.context_cell.init_state(batch_size, *context_size, device=device, dtype=dtype)
        return context, self.fine_cell.init_state(batch_size, *fine_size, device=device, dtype=dtype)

    def context(self, features: Tensor) -> Tensor:
        """The context cell's output (..., C, h, w) -> what it adds to the fine cell's input, at (h, w)."""
        if self.global_proj is not None:
            features = features + self.global_proj(features.mean(dim=(-2, -1), keepdim=True))
        return self.context_proj(features)

    def check_state(self, state: ContextState, height: int, width: int) -> None:
        """A state from frames of another size is refused by name (a cell would fail deep inside)."""
        expected = cell_sizes(height, width)
        found = tuple(tuple(part[0].shape[-2:]) for part in state)
        if found != expected:
            raise ValueError(
                f"the state is for frames of another size: its cells are {found[1][1]}x{found[1][0]} (fine) and "
                f"{found[0][1]}x{found[0][0]} (context), a {width}x{height} frame needs {expected[1][1]}x"
                f"{expected[1][0]} and {expected[0][1]}x{expected[0][0]}; start from None (or init_state) at this size"
            )

    def forward_clip(self, x: Tensor, state: ContextState | None = None) -> tuple[Tensor, ContextState]:
        """The convolutions that need no state run over all frames at once."""
        batch, steps, _, height, width = x.shape
        state = self.state_or_zeros(state, x)
        self.check_state(state, height, width)
        fine_in = over_frames(self.stem, x)
        context, context_state = self.context_cell(over_frames(self.down, fine_in), state[0])
        added = over_frames(self.context, context)
        fine_in = fine_in + logits_at(added.flatten(0, 1), *fine_in.shape[-2:]).unflatten(0, (batch, steps))
        fine, fine_state = self.fine_cell(fine_in, state[1])
        logits = upsample_logits(over_frames(self.decoder, fine).flatten(0, 1), (height, width))
        return logits.unflatten(0, (batch, steps)), (context_state, fine_state)

    def forward(self, x: Tensor, state: ContextState | None = None) -> Tensor:
        return self.forward_clip(x, state)[0][:, -1]

    def step(self, x_t: Tensor, state: ContextState | None = None) -> tuple[Tensor, ContextState]:
        height, width = x_t.shape[-2:]
        state = self.state_or_zeros(state, x_t)
        self.check_state(state, height, width)
        fine_in = self.stem(x_t)
        context, context_state = self.context_cell.step(self.down(fine_in), state[0])
        fine_in = fine_in + logits_at(self.context(context), *fine_in.shape[-2:])
        fine, fine_state = self.fine_cell.step(fine_in, state[1])
        return upsample_logits(self.decoder(fine), (height, width)), (context_state, fine_state)
