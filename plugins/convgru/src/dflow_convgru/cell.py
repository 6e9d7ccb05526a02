"""ConvGRU: the convolutional gated recurrent unit of Ballas et al. (2016), "Delving deeper into
convolutional networks for learning video representations".

    z_t = sigmoid(W_z * x_t + U_z * h_{t-1} + b_z)           update gate
    r_t = sigmoid(W_r * x_t + U_r * h_{t-1} + b_r)           reset gate
    c_t = tanh(W_c * x_t + U_c * (r_t . h_{t-1}) + b_c)      candidate
    h_t = (1 - z_t) . h_{t-1} + z_t . c_t

`*` is a 2D convolution and `.` the element-wise product. Against D-Flow's ConvMGU it has a
separate reset gate r_t where the MGU reuses its one gate; that is a third set of convolutions.

Parameters for kernel m, C_in inputs and n hidden channels: 3 * (m^2 (C_in + n) + 1) * n.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dflow.cells.base import ProjectedCell, State, zeros_state


class ConvGRU(ProjectedCell):
    """Convolutional GRU (Ballas et al. 2016).

    step(x_t: (B, C_in, H, W), (h,): (B, n, H, W)) -> (h_t: (B, n, H, W), (h_t,))
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3):
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"ConvGRU kernel_size must be odd to keep the frame size; got {kernel_size}")
        self.in_channels = in_channels
        self.out_channels = hidden_channels
        self.hidden_channels = hidden_channels
        pad = kernel_size // 2
        # W_z, W_r and W_c in one convolution over the input (biases b_z, b_r, b_c)
        self.input_conv = nn.Conv2d(in_channels, 3 * hidden_channels, kernel_size, padding=pad)
        # U_z and U_r both read h_{t-1}: one convolution
        self.u_zr = nn.Conv2d(hidden_channels, 2 * hidden_channels, kernel_size, padding=pad, bias=False)
        self.u_c = nn.Conv2d(hidden_channels, hidden_channels, kernel_size, padding=pad, bias=False)

    def init_state(self, batch_size, height, width, *, device=None, dtype=None) -> State:
        return (zeros_state(batch_size, self.hidden_channels, height, width, device, dtype),)

    def recur(self, x_proj: Tensor, state: State) -> State:
        """One update from the projected input x_proj = [W_z*x + b_z, W_r*x + b_r, W_c*x + b_c]."""
        (h,) = state
        x_z, x_r, x_c = x_proj.chunk(3, dim=1)
        h_z, h_r = self.u_zr(h).chunk(2, dim=1)
        z = torch.sigmoid(x_z + h_z)  # update gate
        r = torch.sigmoid(x_r + h_r)  # reset gate
        candidate = torch.tanh(x_c + self.u_c(r * h))
        return ((1 - z) * h + z * candidate,)
