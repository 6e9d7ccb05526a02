"""Conv3D: the 3D-CNN temporal encoder (Tran et al. 2015), made causal so it can stream.

    y_t = relu(K * [x_{t-k+1}, ..., x_t] + b)

K is a (k, m, m) spatio-temporal kernel. Over a clip the time axis is padded on the past side
only (with the carried state, zeros at the start), so y_t never sees a future frame. Frame by
frame, the state is the buffer of the last k - 1 input frames: no recurrence, just memory.

Parameters: (k m^2 C_in + 1) * n.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dflow.cells.base import RecurrentCell, State, conv3d_last_frame, conv3d_over_time
from dflow.registry import CELLS


@CELLS.register("conv3d")
class Conv3D(RecurrentCell):
    """Causal 3D convolution over time.

    step(x_t: (B, C_in, H, W), (buffer,): (B, k-1, C_in, H, W)) -> (y_t: (B, n, H, W), (buffer',))
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3, time_kernel_size: int = 3):
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"Conv3D kernel_size must be odd to keep the frame size; got {kernel_size}")
        if time_kernel_size < 1:
            raise ValueError(f"Conv3D time_kernel_size must be >= 1; got {time_kernel_size}")
        self.in_channels = in_channels
        self.out_channels = hidden_channels
        self.time_kernel_size = time_kernel_size
        pad = kernel_size // 2
        self.conv = nn.Conv3d(
            in_channels, hidden_channels, (time_kernel_size, kernel_size, kernel_size), padding=(0, pad, pad)
        )

    def init_state(self, batch_size, height, width, *, device=None, dtype=None) -> State:
        shape = (batch_size, self.time_kernel_size - 1, self.in_channels, height, width)
        return (torch.zeros(shape, device=device, dtype=dtype),)

    def step(self, x_t: Tensor, state: State) -> tuple[Tensor, State]:
        frames = torch.cat([state[0], x_t.unsqueeze(1)], dim=1)
        return torch.relu(conv3d_last_frame(self.conv, frames)), (frames[:, 1:],)

    def forward(self, x: Tensor, state: State | None = None) -> tuple[Tensor, State]:
        """x: (B, T, C_in, H, W) -> (y: (B, T, n, H, W), (last k - 1 frames,)); one 3D convolution."""
        (buffer,) = self._state_for(x, state)
        frames = torch.cat([buffer, x], dim=1)
        keep = self.time_kernel_size - 1
        return torch.relu(conv3d_over_time(self.conv, frames)), (frames[:, frames.shape[1] - keep :],)
