"""D-Flow: parallel colour-space flows of recurrent cells, added, then a Conv2d decoder (paper fig. 1).

    features_t = sum_i  Flow_i(colour_i(RGB_{t-k..t}))       each flow: a stack of cells
    logits_t   = Conv2d(features_t)                           one logit channel: the target area

From a clip it predicts the mask of the clip's last frame (the paper's one-step prediction);
as every cell carries its state, the same weights also stream one frame at a time (`step`).

With `stem_stride` s > 1 (`model=dflow_fast`, for CPUs without fast bf16 convolutions) each flow
first runs a strided `stem_kernel_size` conv + ReLU (-> `stem_channels`), so its cells see 1/s^2
of the pixels, and the logits are upsampled bilinearly to the frame. A kernel narrower than its
stride skips pixels: at stride 4 a 3x3 kernel reads 9 of every 16, from 7x7 on every pixel.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Annotated, Any

from torch import Tensor, nn

from dflow.cells.base import State
from dflow.colour import build_colour
from dflow.config.schema import NonEmpty, Note, Odd, Range, check_arguments
from dflow.models.base import RecurrentModel
from dflow.models.resolution import upsample_logits
from dflow.registry import CELLS, MODELS

ModelState = tuple[tuple[State, ...], ...]


def _added(flows: Iterable[tuple[Tensor, tuple[State, ...]]]) -> tuple[Tensor, ModelState]:
    """(the flows' features added, each as soon as its flow has run; their states)."""
    total, states = None, []
    for features, state in flows:
        total = features if total is None else total + features
        states.append(state)
    return total, tuple(states)


class Flow(nn.Module):
    """One colour space and a stack of cells.

    forward(rgb: (B, T, 3, H, W), state=None) -> (features: (B, T, C_out, H, W), state)
    """

    def __init__(
        self,
        colour: str,
        hidden_channels: Sequence[int],
        cell: dict[str, Any],
        kernel_size: int = 3,
        stem_stride: int = 1,
        stem_channels: int = 8,
        stem_kernel_size: int = 3,
    ):
        super().__init__()
        if not hidden_channels:
            raise ValueError("a flow needs at least one cell: hidden_channels is empty")
        self.colour_name = colour
        self.colour = build_colour(colour)
        cell_kwargs = dict(cell)
        cell_name = cell_kwargs.pop("name")
        in_channels = self.colour.channels
        self.stem: nn.Module | None = None
        if stem_stride > 1:
            self.stem = nn.Sequential(
                nn.Conv2d(in_channels, stem_channels, stem_kernel_size, stem_stride, padding=stem_kernel_size // 2),
                nn.ReLU(inplace=True),
            )
            in_channels = stem_channels
        self.cells = nn.ModuleList()
        for width in hidden_channels:
            layer = CELLS.build(
                cell_name, in_channels=in_channels, hidden_channels=int(width), kernel_size=kernel_size, **cell_kwargs
            )
            self.cells.append(layer)
            in_channels = layer.out_channels
        self.out_channels = in_channels

    def init_state(self, batch_size: int, height: int, width: int, *, device=None, dtype=None) -> tuple[State, ...]:
        return tuple(c.init_state(batch_size, height, width, device=device, dtype=dtype) for c in self.cells)

    def forward(self, rgb: Tensor, state: tuple[State, ...] | None = None) -> tuple[Tensor, tuple[State, ...]]:
        x = self.colour(rgb)
        if self.stem is not None:
            x = self.stem(x.flatten(0, 1)).unflatten(0, x.shape[:2])
        new_state = []
        for i, cell in enumerate(self.cells):
            x, s = cell(x, None if state is None else state[i])
            new_state.append(s)
        return x, tuple(new_state)

    def step(self, rgb_t: Tensor, state: tuple[State, ...]) -> tuple[Tensor, tuple[State, ...]]:
        """rgb_t: (B, 3, H, W) -> (features: (B, C_out, H', W'), state); H' = H / stem_stride."""
        x = self.colour(rgb_t)
        if self.stem is not None:
            x = self.stem(x)
        new_state = []
        for cell, s in zip(self.cells, state, strict=True):
            x, s = cell.step(x, s)
            new_state.append(s)
        return x, tuple(new_state)


@MODELS.register("dflow")
class DFlow(RecurrentModel):
    """N colour flows whose features are added, then one Conv2d decoder (the module docstring)."""

    def __init__(
        self,
        colours: Annotated[Sequence[str], NonEmpty(), Note("colour space names")] = ("rgb", "yuv"),
        hidden_channels: Annotated[Sequence[int], NonEmpty(), Range(1), Note("channels per cell")] = (40, 40),
        cell: dict[str, Any] | None = None,
        kernel_size: Annotated[int, Odd(), Range(1), Note("keeps the frame size")] = 3,
        decoder_kernel_size: Annotated[int, Odd(), Range(1), Note("keeps the frame size")] = 3,
        stem_stride: Annotated[int, Range(1)] = 1,
        stem_channels: Annotated[int, Range(1)] = 8,
        stem_kernel_size: Annotated[int, Odd(), Range(1), Note("the stem's kernel; odd keeps the cell size")] = 3,
    ):
        super().__init__()
        check_arguments(
            DFlow.__init__,
            "model.",
            colours=list(colours),
            hidden_channels=list(hidden_channels),
            kernel_size=kernel_size,
            decoder_kernel_size=decoder_kernel_size,
            stem_stride=stem_stride,
            stem_channels=stem_channels,
            stem_kernel_size=stem_kernel_size,
        )
        cell = dict(cell or {"name": "convmgu"})
        self.stem_stride = int(stem_stride)
        self.flows = nn.ModuleList(
            Flow(c, hidden_channels, cell, kernel_size, self.stem_stride, stem_channels, int(stem_kernel_size))
            for c in colours
        )
        widths = {f.out_channels for f in self.flows}
        if len(widths) != 1:
            raise ValueError(f"flows must end with the same number of channels to be added; got {sorted(widths)}")
        self.feature_channels = widths.pop()
        self.decoder = nn.Conv2d(self.feature_channels, 1, decoder_kernel_size, padding=decoder_kernel_size // 2)

    def init_state(self, batch_size: int, height: int, width: int, *, device=None, dtype=None) -> ModelState:
        """The zero state for frames of height x width (the cells run at the stem's output size)."""
        height, width = self.cell_size(height, width)
        return tuple(f.init_state(batch_size, height, width, device=device, dtype=dtype) for f in self.flows)

    def cell_size(self, height: int, width: int) -> tuple[int, int]:
        """The size the cells see for a frame of height x width: the stem's output (odd k, padding k // 2)."""
        s = self.stem_stride
        return (height - 1) // s + 1, (width - 1) // s + 1

    def upsample(self, logits: Tensor, height: int, width: int) -> Tensor:
        if self.stem_stride == 1:
            return logits
        return upsample_logits(logits, (height, width))

    def encode(self, x: Tensor, state: ModelState | None = None) -> tuple[Tensor, ModelState]:
        """x: (B, T, 3, H, W) -> (summed features: (B, T, C, H, W), state)."""
        return _added(flow(x, None if state is None else state[i]) for i, flow in enumerate(self.flows))

    def forward(self, x: Tensor, state: ModelState | None = None) -> Tensor:
        features, _ = self.encode(x, state)
        return self.upsample(self.decoder(features[:, -1]), *x.shape[-2:])

    def forward_clip(self, x: Tensor, state: ModelState | None = None) -> tuple[Tensor, ModelState]:
        """Logits for every frame of the clip: (B, T, 1, H, W), and the state after it."""
        features, state = self.encode(x, state)
        logits = self.upsample(self.decoder(features.flatten(0, 1)), *x.shape[-2:])
        return logits.unflatten(0, features.shape[:2]), state

    def step(self, x_t: Tensor, state: ModelState | None = None) -> tuple[Tensor, ModelState]:
        state = self.state_or_zeros(state, x_t)
        if len(state) != len(self.flows):
            raise ValueError(
                f"the state holds {len(state)} flow state(s) and this model has {len(self.flows)} flows; "
                "pass the state its own step or init_state returned (None starts from zeros)"
            )
        features, new_state = _added(flow.step(x_t, s) for flow, s in zip(self.flows, state, strict=True))
        return self.upsample(self.decoder(features), *x_t.shape[-2:]), new_state
