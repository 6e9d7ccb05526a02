"""ConvMGU: the convolutional minimal gated unit of D-Flow (paper eq. 1-2).

    f_t = sigmoid(W_f * x_t + U_f * h_{t-1} + b_f)                                  (1)
    h_t = (1 - f_t) . h_{t-1} + f_t . tanh(W_h * x_t + U_h * (f_t . h_{t-1}) + b_h)  (2)

`*` is a 2D convolution and `.` the element-wise product; f_t = 1 takes the candidate, f_t = 0
keeps h_{t-1}. The MGU's reset acts inside the candidate: U_h convolves the gated state
f_t . h_{t-1} (not the convolved state gated afterwards).

Parameters for kernel m, C_in inputs and n hidden channels: 2 * (m^2 (C_in + n) + 1) * n.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dflow.cells.base import (
    ProjectedCell,
    State,
    dense_chunks,
    in_memory_format_of,
    is_channels_last,
    split_conv,
    zeros_state,
)
from dflow.registry import CELLS


@CELLS.register("convmgu")
class ConvMGU(ProjectedCell):
    """Convolutional minimal gated unit (paper eq. 1-2).

    step(x_t: (B, C_in, H, W), (h,): (B, n, H, W)) -> (h_t: (B, n, H, W), (h_t,))
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3):
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"ConvMGU kernel_size must be odd to keep the frame size; got {kernel_size}")
        self.in_channels = in_channels
        self.out_channels = hidden_channels
        self.hidden_channels = hidden_channels
        pad = kernel_size // 2
        # W_f and W_h share one convolution over the input (bias = b_f, b_h): one pass over x_t.
        self.input_conv = nn.Conv2d(in_channels, 2 * hidden_channels, kernel_size, padding=pad)
        self.u_f = nn.Conv2d(hidden_channels, hidden_channels, kernel_size, padding=pad, bias=False)
        self.u_h = nn.Conv2d(hidden_channels, hidden_channels, kernel_size, padding=pad, bias=False)

    def init_state(self, batch_size, height, width, *, device=None, dtype=None) -> State:
        return (zeros_state(batch_size, self.hidden_channels, height, width, device, dtype),)

    def recur(self, x_proj: Tensor, state: State) -> State:
        """One update from the projected input x_proj = [W_f*x + b_f, W_h*x + b_h]: (B, 2n, H, W)."""
        return (self.gates(*dense_chunks(x_proj, 2), state[0]),)

    def gates(self, x_f: Tensor, x_h: Tensor, h: Tensor) -> Tensor:
        """Eq. 1-2 from the projected input's two halves, W_f*x + b_f and W_h*x + b_h."""
        f = torch.sigmoid(x_f + self.u_f(h))  # eq. 1
        candidate = torch.tanh(x_h + self.u_h(f * h))  # eq. 2, inner term
        return h + f * (candidate - h)  # eq. 2: (1 - f) . h + f . candidate, one op fewer

    def step(self, x_t: Tensor, state: State) -> tuple[Tensor, State]:
        """One frame. On channels-last frames (the CPU's fast layout) the state is kept channels-last
        and W_f and W_h run as two convolutions, so no gate input is copied to make it dense."""
        (h,) = in_memory_format_of(state, x_t)
        if is_channels_last(x_t):
            h = self.gates(*split_conv(self.input_conv, x_t, 2), h)
        else:
            (h,) = self.recur(self.input_conv(x_t), (h,))
        return h, (h,)
