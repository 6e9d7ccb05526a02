"""ConvMGU block: two stacked ConvMGU layers with a 3D-convolution shortcut (paper figure
"ConvMGU Block", parameter count eq. 4).

    h1_t = ConvMGU_1(x_t, h1_{t-1})
    h2_t = ConvMGU_2(h1_t, o_{t-1})
    s_t  = K * [x_{t-f+1}, ..., x_t] + b          (3D convolution over the input clip, kernel f^3)
    o_t  = h2_t + s_t                             (the block's output)

As drawn in the figure, the sum o_{t-1} (not h2_{t-1}) is what the second layer receives as its
previous state; `shortcut_in_state=False` feeds h2_{t-1} instead. The shortcut is causal in time
(past-side padding), so the block streams: its state carries h1, the second layer's state and the
last f - 1 input frames.

Parameters: 2 (m^2 (C_in + n) + 1) n + 2 (m^2 (2n) + 1) n + (f^3 C_in + 1) n. The paper's eq. 4
estimate, 2 (m^2 (C_in + n) + 1) n + (f^3 C_in + 1) n, counts one gate per layer and gives the
second layer C_in inputs.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dflow.cells.base import RecurrentCell, State, conv3d_last_frame, conv3d_over_time
from dflow.cells.convmgu import ConvMGU
from dflow.registry import CELLS


@CELLS.register("convmgu_block")
class ConvMGUBlock(RecurrentCell):
    """Two ConvMGU layers plus a causal 3D-convolution shortcut over the input.

    step(x_t: (B, C_in, H, W), (h1, h2, buffer)) -> (o_t: (B, n, H, W), (h1', h2', buffer'))
    with h1, h2: (B, n, H, W) and buffer: (B, f-1, C_in, H, W).
    """

    def __init__(
        self,
        in_channels: int,
        hidden_channels: int,
        kernel_size: int = 3,
        shortcut_kernel_size: int = 3,
        shortcut_in_state: bool = True,
    ):
        super().__init__()
        if shortcut_kernel_size % 2 != 1:
            raise ValueError(
                f"ConvMGUBlock shortcut_kernel_size must be odd to keep the frame size; got {shortcut_kernel_size}"
            )
        self.in_channels = in_channels
        self.out_channels = hidden_channels
        self.shortcut_kernel_size = shortcut_kernel_size
        self.shortcut_in_state = shortcut_in_state
        self.layer1 = ConvMGU(in_channels, hidden_channels, kernel_size)
        self.layer2 = ConvMGU(hidden_channels, hidden_channels, kernel_size)
        pad = shortcut_kernel_size // 2
        self.shortcut = nn.Conv3d(in_channels, hidden_channels, shortcut_kernel_size, padding=(0, pad, pad))

    def init_state(self, batch_size, height, width, *, device=None, dtype=None) -> State:
        (h1,) = self.layer1.init_state(batch_size, height, width, device=device, dtype=dtype)
        buffer_shape = (batch_size, self.shortcut_kernel_size - 1, self.in_channels, height, width)
        return (h1, torch.zeros_like(h1), torch.zeros(buffer_shape, device=device, dtype=dtype))

    def step(self, x_t: Tensor, state: State) -> tuple[Tensor, State]:
        h1, h2, buffer = state
        frames = torch.cat([buffer, x_t.unsqueeze(1)], dim=1)
        h1, _ = self.layer1.step(x_t, (h1,))
        h2, _ = self.layer2.step(h1, (h2,))
        out = h2 + conv3d_last_frame(self.shortcut, frames)
        return out, (h1, out if self.shortcut_in_state else h2, frames[:, 1:])

    def forward(self, x: Tensor, state: State | None = None) -> tuple[Tensor, State]:
        """x: (B, T, C_in, H, W) -> (o: (B, T, n, H, W), state after the last frame)."""
        h1, h2, buffer = self._state_for(x, state)
        frames = torch.cat([buffer, x], dim=1)
        shortcut = conv3d_over_time(self.shortcut, frames)
        layer1_out, (h1,) = self.layer1(x, (h1,))
        x_proj = self.layer2.input_conv(layer1_out.flatten(0, 1)).unflatten(0, x.shape[:2])
        outputs = []
        for x_t, shortcut_t in zip(x_proj.unbind(dim=1), shortcut.unbind(dim=1), strict=False):
            (h2,) = self.layer2.recur(x_t, (h2,))
            out = h2 + shortcut_t
            outputs.append(out)
            if self.shortcut_in_state:
                h2 = out
        keep = self.shortcut_kernel_size - 1
        return torch.stack(outputs, dim=1), (h1, h2, frames[:, frames.shape[1] - keep :])
