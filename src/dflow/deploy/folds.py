"""Inference algebra: rewrites of a trained D-Flow that change its speed, not its result (exact up
to rounding, tests/test_folds.py).

"colour": a flow computes conv(W, pad0(M x + b)) on the RGB frame x (colour matrix M, C x 3,
offset b). With M r0 = -b that is conv(W M, pad0(x - r0)), weight (C_out, 3, k, k): the transform
vanishes for RGB and Y (b = 0) and is one subtraction for YUV. It applies where the flow's first
convolution alone sees the colour frame: a stem, or a ConvMGU/ConvLSTM first cell (a ConvMGU
block's 3D shortcut also sees it, so that is left unfolded).

"flows": the colour fold, then the F flows (same cells, same widths, features summed) as one
`GroupedDFlow`: the first convolution reads the shared frame with F times the outputs (grouped
over shifted copies where the shifts r0 differ), later ones are grouped (groups = F), the
element-wise gates run once over all channels, and sum_i conv(D, h_i) = conv([D, ..., D], concat_i h_i).

Where each pays (docs/deploy.md, "Folds"): the colour fold speeds up the small D-Flows and leaves
D-Flow level; the flow fold pays only in PyTorch where a step is bound by its number of operations
(cells on few pixels), never in OpenVINO, and a grouped convolution is slower than two at full size
with many channels. So `auto` folds every D-Flow's colours, and its flows too in PyTorch where a
stem of stride >= 4 puts the cells on <= 1/16 of the pixels; an export (`exported=True`) gets the
colour fold only (`dflow.export --fold flows` asks for the other).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from dflow.cells.base import in_memory_format_of, is_channels_last
from dflow.cells.convlstm import ConvLSTM
from dflow.cells.convmgu import ConvMGU
from dflow.colour import RGB, ColourSpace, _Linear
from dflow.errors import UserError
from dflow.models.base import RecurrentModel
from dflow.models.dflow import DFlow

FOLDS = ("none", "colour", "flows")
# the stem stride from which `auto` also folds the flows (module docstring)
AUTO_FLOWS_STEM_STRIDE = 4
# cells whose input convolution is the only use of their input frame
_INPUT_CONV_CELLS = (ConvMGU, ConvLSTM)


class FoldError(UserError, ValueError):
    """A fold asked for a model it does not apply to."""


class Shift(ColourSpace):
    """x - r0 per channel: what stays of an affine colour transform folded into a convolution."""

    def __init__(self, r0: Tensor):
        super().__init__()
        self.channels = 3
        self.register_buffer("r0", r0.reshape(3, 1, 1).clone(), persistent=False)

    def forward(self, rgb: Tensor) -> Tensor:
        out = rgb - self.r0.to(rgb.dtype)
        if is_channels_last(rgb) and not is_channels_last(out):
            out = out.contiguous(memory_format=torch.channels_last)
        return out


def _affine(colour: nn.Module) -> tuple[Tensor, Tensor] | None:
    """(M: (C, 3), b: (C,)) of an affine colour transform; None where it is not affine."""
    if isinstance(colour, RGB):
        return torch.eye(3), torch.zeros(3)
    if isinstance(colour, _Linear):
        return colour.matrix.detach().double().cpu(), colour.offset.detach().double().cpu()
    return None


def _first_conv(flow: nn.Module) -> nn.Conv2d | None:
    if flow.stem is not None:
        return flow.stem[0]
    first = flow.cells[0]
    return first.input_conv if type(first) in _INPUT_CONV_CELLS else None


def _shift_for(matrix: Tensor, offset: Tensor) -> Tensor | None:
    """r0 with M r0 = -b, or None where there is none (the offset leaves M's column space)."""
    if not bool(offset.any()):
        return torch.zeros(3, dtype=torch.float64)
    r0 = torch.linalg.lstsq(matrix, -offset[:, None]).solution[:, 0]
    return r0 if torch.allclose(matrix @ r0, -offset, atol=1e-9) else None


def foldable_colour(flow: nn.Module) -> str | None:
    """Why a flow's colour cannot be folded; None where it can."""
    affine = _affine(flow.colour)
    if affine is None:
        return f"colour {flow.colour_name!r} is not an affine transform of RGB"
    if _first_conv(flow) is None:
        return f"its first cell ({type(flow.cells[0]).__name__}) sees the colour frame outside its input convolution"
    if _shift_for(*affine) is None:
        return f"colour {flow.colour_name!r} has an offset outside its matrix's column space"
    return None


def _conv_like(conv: nn.Conv2d, weight: Tensor, bias: Tensor | None, groups: int = 1) -> nn.Conv2d:
    """A Conv2d with `conv`'s kernel, stride, padding and dilation holding copies of `weight` and `bias`."""
    out_channels, in_per_group = weight.shape[:2]
    geometry = (conv.kernel_size, conv.stride, conv.padding, conv.dilation, groups)
    new = nn.Conv2d(in_per_group * groups, out_channels, *geometry, bias=bias is not None)
    new = new.to(device=weight.device, dtype=weight.dtype)
    with torch.no_grad():
        new.weight.copy_(weight)
        if bias is not None:
            new.bias.copy_(bias)
    return new


def fold_colour(model: DFlow) -> DFlow:
    """A copy of `model` whose flows take the RGB frame, each colour transform inside its flow's
    first convolution (module docstring). A flow that cannot be folded is kept as it is; a model
    with no flow to fold is returned as a copy."""
    if not isinstance(model, DFlow):
        raise FoldError(f"the colour fold applies to D-Flow models; got {type(model).__name__}")
    folded = copy.deepcopy(model)
    for flow in folded.flows:
        if isinstance(flow.colour, (RGB, Shift)) or foldable_colour(flow) is not None:
            continue
        matrix, offset = _affine(flow.colour)
        r0 = _shift_for(matrix, offset)
        conv = _first_conv(flow)
        weight = torch.einsum("ockl,cr->orkl", conv.weight.double(), matrix.to(conv.weight.device))
        new = _conv_like(conv, weight.to(conv.weight.dtype), conv.bias)
        if is_channels_last(conv.weight):
            new = new.to(memory_format=torch.channels_last)
        if flow.stem is not None:
            flow.stem[0] = new
        else:
            flow.cells[0].input_conv = new
            flow.cells[0].in_channels = 3
        flow.colour = RGB() if not bool(r0.any()) else Shift(r0.float().to(conv.weight.device))
        flow.colour_name = "rgb" if isinstance(flow.colour, RGB) else f"{flow.colour_name} (folded)"
    return folded


def _grouped(convs: Sequence[nn.Conv2d], shared_input: bool) -> nn.Conv2d:
    """One convolution that computes every conv of `convs` side by side: over a shared input (their
    weights stacked along the outputs), or grouped over their concatenated inputs."""
    weight = torch.cat([c.weight for c in convs], dim=0)
    bias = None if convs[0].bias is None else torch.cat([c.bias for c in convs], dim=0)
    return _conv_like(convs[0], weight, bias, groups=1 if shared_input else len(convs))


def _halves(conv: nn.Conv2d) -> tuple[nn.Conv2d, nn.Conv2d]:
    """A ConvMGU input convolution as its W_f and W_h convolutions."""
    (w_f, w_h), (b_f, b_h) = conv.weight.chunk(2, 0), conv.bias.chunk(2, 0)
    return _conv_like(conv, w_f, b_f), _conv_like(conv, w_h, b_h)


class GroupedLayer(nn.Module):
    """Depth l of every flow's ConvMGU as one cell over the flows' concatenated channels."""

    def __init__(self, cells: Sequence[ConvMGU], shared_input: bool):
        super().__init__()
        halves = [_halves(c.input_conv) for c in cells]
        self.w_f = _grouped([f for f, _ in halves], shared_input)
        self.w_h = _grouped([h for _, h in halves], shared_input)
        self.u_f = _grouped([c.u_f for c in cells], shared_input=False)
        self.u_h = _grouped([c.u_h for c in cells], shared_input=False)
        self.hidden_channels = sum(c.hidden_channels for c in cells)

    def step(self, x_t: Tensor, h: Tensor) -> Tensor:
        f = torch.sigmoid(self.w_f(x_t) + self.u_f(h))  # eq. 1
        candidate = torch.tanh(self.w_h(x_t) + self.u_h(f * h))  # eq. 2, inner term
        return h + f * (candidate - h)


class GroupedDFlow(RecurrentModel):
    """A D-Flow of ConvMGU flows run as one flow of grouped convolutions (module docstring):
    step(x_t (B, 3, H, W), state=None) -> (logits (B, 1, H, W), state), the state one tensor per
    depth, the flows' states concatenated along the channels (`group_state` converts a D-Flow's)."""

    def __init__(self, model: DFlow):
        super().__init__()
        reasons = flow_fold_refusals(model)
        if reasons:
            raise FoldError("the flow fold needs ConvMGU flows of one shape with folded colours; " + "; ".join(reasons))
        folded = fold_colour(model)
        flows = list(folded.flows)
        self.num_flows = len(flows)
        self.stem_stride = folded.stem_stride
        shifts = [f.colour.r0.flatten() if isinstance(f.colour, Shift) else None for f in flows]
        self.shared_input = all(s is None for s in shifts) or (
            all(s is not None for s in shifts) and all(torch.equal(s, shifts[0]) for s in shifts)
        )
        # the first convolution's input: the frame itself, one shifted frame, or each flow's shifted copy
        self.shifts = nn.ModuleList(copy.deepcopy(f.colour) for f in (flows[:1] if self.shared_input else flows))
        self.stem: nn.Module | None = None
        if folded.stem_stride > 1:
            self.stem = nn.Sequential(_grouped([f.stem[0] for f in flows], self.shared_input), nn.ReLU(inplace=True))
        self.layers = nn.ModuleList(
            GroupedLayer([f.cells[i] for f in flows], shared_input=self.shared_input and self.stem is None and i == 0)
            for i in range(len(flows[0].cells))
        )
        decoder = folded.decoder
        self.decoder = _conv_like(decoder, decoder.weight.repeat(1, self.num_flows, 1, 1), decoder.bias)
        self._cell_size = folded.cell_size
        self._upsample = folded.upsample

    def init_state(self, batch_size: int, height: int, width: int, *, device=None, dtype=None) -> tuple[Tensor, ...]:
        height, width = self._cell_size(height, width)
        return tuple(
            torch.zeros(batch_size, layer.hidden_channels, height, width, device=device, dtype=dtype)
            for layer in self.layers
        )

    def step(self, x_t: Tensor, state: tuple[Tensor, ...] | None = None) -> tuple[Tensor, tuple[Tensor, ...]]:
        state = self.state_or_zeros(state, x_t)
        if len(state) != len(self.layers):
            raise ValueError(f"the state holds {len(state)} tensors and this model has {len(self.layers)} layers")
        state = in_memory_format_of(tuple(state), x_t)
        copies = [shift(x_t) for shift in self.shifts]
        x = copies[0] if len(copies) == 1 else torch.cat(copies, dim=1)
        if self.stem is not None:
            x = self.stem(x)
        new_state = []
        for layer, h in zip(self.layers, state, strict=True):
            x = layer.step(x, h)
            new_state.append(x)
        return self._upsample(self.decoder(x), *x_t.shape[-2:]), tuple(new_state)

    def forward(self, x: Tensor, state: Any = None) -> Tensor:
        logits, _ = self.forward_clip(x, state)
        return logits[:, -1]


def flow_fold_refusals(model: DFlow) -> list[str]:
    """Why the flow fold cannot take `model` (none: it can): a colour the colour fold leaves, a
    cell that is not a ConvMGU, or a flow whose cells differ from the first flow's."""
    reasons = unfolded_flows(model)
    shape_of = [
        [(c.hidden_channels, c.u_f.kernel_size) if type(c) is ConvMGU else None for c in f.cells] for f in model.flows
    ]
    for flow, shape in zip(model.flows, shape_of, strict=True):
        if None in shape:
            reasons.append(f"{flow.colour_name}: its cells are not all ConvMGU")
        elif shape != shape_of[0]:
            reasons.append(f"{flow.colour_name}: its cells {shape} differ from the first flow's")
    return reasons


def group_state(state: Sequence[Sequence[Sequence[Tensor]]]) -> tuple[Tensor, ...]:
    """A D-Flow (ConvMGU) state, per flow per cell (h,), as a GroupedDFlow's: per depth, the flows'
    h concatenated along the channels."""
    return tuple(torch.cat([flow[i][0] for flow in state], dim=1) for i in range(len(state[0])))


def auto_fold(model: nn.Module, exported: bool = False) -> str:
    """The fold `auto` picks for `model` run in PyTorch, or exported to ONNX (module docstring):
    none for a model without flows."""
    if not isinstance(model, DFlow):
        return "none"
    if not exported and model.stem_stride >= AUTO_FLOWS_STEM_STRIDE and not flow_fold_refusals(model):
        return "flows"
    foldable = any(foldable_colour(f) is None and not isinstance(f.colour, RGB) for f in model.flows)
    return "colour" if foldable else "none"


def fold(model: nn.Module, level: str) -> nn.Module:
    """`model` rewritten to `level`: none (itself), colour, flows, or auto (module docstring)."""
    if level == "auto":
        level = auto_fold(model)
    if level not in FOLDS:
        raise FoldError(f"fold must be one of auto, {', '.join(FOLDS)}; got {level!r}")
    if level == "none":
        return model
    if not isinstance(model, DFlow):
        raise FoldError(f"fold={level} applies to D-Flow models; {type(model).__name__} has no flows to fold")
    out = fold_colour(model) if level == "colour" else GroupedDFlow(model)
    return out.train(model.training)


def unfolded_flows(model: nn.Module) -> list[str]:
    """The flows a colour fold left as they were, each with why (for logs and the bench)."""
    if not isinstance(model, DFlow):
        return []
    return [
        f"{f.colour_name}: {why}" for f in model.flows if (why := foldable_colour(f)) and not isinstance(f.colour, RGB)
    ]
