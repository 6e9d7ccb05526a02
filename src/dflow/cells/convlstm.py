"""ConvLSTM (Shi et al. 2015): an LSTM whose matrix products are 2D convolutions.

    i_t = sigmoid(W_i * x_t + U_i * h_{t-1} + b_i)
    f_t = sigmoid(W_f * x_t + U_f * h_{t-1} + b_f)
    o_t = sigmoid(W_o * x_t + U_o * h_{t-1} + b_o)
    g_t = tanh(W_g * x_t + U_g * h_{t-1} + b_g)
    c_t = f_t . c_{t-1} + i_t . g_t
    h_t = o_t . tanh(c_t)

Shi et al. also add peephole terms (W_c . c_{t-1}); they are left out here, as in the paper's
parameter estimate (eq. 3): 4 * (m^2 (C_in + n) + 1) * n parameters per layer.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dflow.cells.base import ProjectedCell, State, dense_chunks, zeros_state
from dflow.registry import CELLS


@CELLS.register("convlstm")
class ConvLSTM(ProjectedCell):
    """Convolutional LSTM cell.

    step(x_t: (B, C_in, H, W), (h, c): 2 x (B, n, H, W)) -> (h_t: (B, n, H, W), (h_t, c_t))
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3):
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"ConvLSTM kernel_size must be odd to keep the frame size; got {kernel_size}")
        self.in_channels = in_channels
        self.out_channels = hidden_channels
        self.hidden_channels = hidden_channels
        pad = kernel_size // 2
        # The four gates' W (with their biases) in one convolution, their U in another.
        self.input_conv = nn.Conv2d(in_channels, 4 * hidden_channels, kernel_size, padding=pad)
        self.state_conv = nn.Conv2d(hidden_channels, 4 * hidden_channels, kernel_size, padding=pad, bias=False)

    def init_state(self, batch_size, height, width, *, device=None, dtype=None) -> State:
        h = zeros_state(batch_size, self.hidden_channels, height, width, device, dtype)
        return (h, torch.zeros_like(h))

    def recur(self, x_proj: Tensor, state: State) -> State:
        """One update from the projected input x_proj = W * x + b: (B, 4n, H, W)."""
        h, c = state
        gates = x_proj + self.state_conv(h)
        i, f, o, g = dense_chunks(gates, 4)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c
