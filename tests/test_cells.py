"""Each cell against its equations computed independently with F.conv*, and its memory layouts."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from dflow.cells import Conv3D, ConvLSTM, ConvMGU, ConvMGUBlock
from dflow.registry import CELLS

B, T, C_IN, H, W = 2, 5, 3, 9, 11
HIDDEN = 6


def make(name: str, **kwargs):
    torch.manual_seed(0)
    return CELLS.build(name, in_channels=C_IN, hidden_channels=HIDDEN, **kwargs).double()


def clip(steps: int = T) -> torch.Tensor:
    torch.manual_seed(1)
    return torch.rand(B, steps, C_IN, H, W, dtype=torch.double)


ALL_CELLS = ["convmgu", "convlstm", "conv3d", "convmgu_block"]


def test_registry_has_the_built_in_cells():
    assert set(ALL_CELLS) <= set(CELLS.names())


# The contract every cell keeps (shapes, stepping, carried state, gradients, bad input):
# tests/test_cell_contract.py, through dflow.testing.check_cell.


# --- ConvMGU: paper eq. 1-2 --------------------------------------------------------------------


def mgu_reference(cell: ConvMGU, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Eq. 1-2 written out with separate convolutions for W_f, U_f, W_h, U_h."""
    n = cell.hidden_channels
    w, b = cell.input_conv.weight, cell.input_conv.bias
    w_f, w_h, b_f, b_h = w[:n], w[n:], b[:n], b[n:]
    pad = w.shape[-1] // 2
    f = torch.sigmoid(F.conv2d(x, w_f, b_f, padding=pad) + F.conv2d(h, cell.u_f.weight, padding=pad))
    candidate = torch.tanh(F.conv2d(x, w_h, b_h, padding=pad) + F.conv2d(f * h, cell.u_h.weight, padding=pad))
    return (1 - f) * h + f * candidate


def test_convmgu_matches_equations_1_and_2():
    cell = make("convmgu")
    x = clip()
    h = torch.zeros(B, HIDDEN, H, W, dtype=x.dtype)
    y, _ = cell(x)
    for t in range(T):
        h = mgu_reference(cell, x[:, t], h)
        torch.testing.assert_close(y[:, t], h, rtol=0, atol=1e-12)


def _force_gate(cell: ConvMGU, value: float) -> None:
    """Make f_t a constant: zero the gate's convolutions, a huge bias of the right sign."""
    n = cell.hidden_channels
    with torch.no_grad():
        cell.input_conv.weight[:n].zero_()
        cell.u_f.weight.zero_()
        cell.input_conv.bias[:n].fill_(60.0 if value == 1 else -60.0)


def test_convmgu_gate_one_yields_the_candidate():
    cell = make("convmgu")
    _force_gate(cell, 1)
    torch.manual_seed(3)
    x = torch.rand(B, C_IN, H, W, dtype=torch.double)
    h = torch.rand(B, HIDDEN, H, W, dtype=torch.double) * 2 - 1
    n, pad = HIDDEN, 1
    w, b = cell.input_conv.weight, cell.input_conv.bias
    # f = 1, so the candidate sees the full old state: tanh(W_h*x + U_h*h + b_h)
    candidate = torch.tanh(F.conv2d(x, w[n:], b[n:], padding=pad) + F.conv2d(h, cell.u_h.weight, padding=pad))
    h_next, _ = cell.step(x, (h,))
    torch.testing.assert_close(h_next, candidate, rtol=0, atol=1e-12)


def test_convmgu_gate_zero_keeps_the_old_state():
    cell = make("convmgu")
    _force_gate(cell, 0)
    torch.manual_seed(4)
    x = torch.rand(B, C_IN, H, W, dtype=torch.double)
    h = torch.rand(B, HIDDEN, H, W, dtype=torch.double) * 2 - 1
    h_next, _ = cell.step(x, (h,))
    torch.testing.assert_close(h_next, h, rtol=0, atol=1e-12)


# --- ConvLSTM: Shi et al. 2015 -------------------------------------------------------------------


def test_convlstm_matches_shi_et_al():
    cell = make("convlstm")
    x = clip()
    n, pad = HIDDEN, 1
    w, b, u = cell.input_conv.weight, cell.input_conv.bias, cell.state_conv.weight
    h = torch.zeros(B, n, H, W, dtype=x.dtype)
    c = torch.zeros_like(h)
    y, (h_last, c_last) = cell(x)
    for t in range(T):
        gate = [
            F.conv2d(x[:, t], w[k * n : (k + 1) * n], b[k * n : (k + 1) * n], padding=pad)
            + F.conv2d(h, u[k * n : (k + 1) * n], padding=pad)
            for k in range(4)
        ]
        i, f, o, g = torch.sigmoid(gate[0]), torch.sigmoid(gate[1]), torch.sigmoid(gate[2]), torch.tanh(gate[3])
        c = f * c + i * g
        h = o * torch.tanh(c)
        torch.testing.assert_close(y[:, t], h, rtol=0, atol=1e-12)
    torch.testing.assert_close(c_last, c, rtol=0, atol=1e-12)


# --- Conv3D ------------------------------------------------------------------------------------


def test_conv3d_is_a_causal_3d_convolution():
    cell = make("conv3d", time_kernel_size=3)
    x = clip()
    y, (buffer,) = cell(x)
    # oracle: zero-pad two frames in the past, then a plain valid-in-time 3D convolution
    padded = torch.cat([torch.zeros_like(x[:, :2]), x], 1).transpose(1, 2)
    expected = torch.relu(F.conv3d(padded, cell.conv.weight, cell.conv.bias, padding=(0, 1, 1))).transpose(1, 2)
    torch.testing.assert_close(y, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(buffer, x[:, -2:], rtol=0, atol=0)
    # causal: changing the last frame leaves every earlier output unchanged
    x2 = x.clone()
    x2[:, -1] += 1
    y2, _ = cell(x2)
    torch.testing.assert_close(y2[:, :-1], y[:, :-1], rtol=0, atol=0)


# --- ConvMGU block -----------------------------------------------------------------------------


def causal_conv3d(x: torch.Tensor, conv: torch.nn.Conv3d) -> torch.Tensor:
    """(B, T, C, H, W) -> (B, T, n, H, W): zero-pad two past frames, then a valid-in-time 3D conv."""
    padded = torch.cat([torch.zeros_like(x[:, :2]), x], 1).transpose(1, 2)
    return F.conv3d(padded, conv.weight, conv.bias, padding=(0, 1, 1)).transpose(1, 2)


def test_convmgu_block_follows_the_figure():
    """o_t = ConvMGU_2(ConvMGU_1(x)_t, o_{t-1}) + causal Conv3d(x)_t."""
    block = make("convmgu_block")
    x = clip()
    y, _ = block(x)
    h1 = torch.zeros(B, HIDDEN, H, W, dtype=x.dtype)
    out = torch.zeros_like(h1)
    shortcut = causal_conv3d(x, block.shortcut)
    for t in range(T):
        h1 = mgu_reference(block.layer1, x[:, t], h1)
        out = mgu_reference(block.layer2, h1, out) + shortcut[:, t]
        torch.testing.assert_close(y[:, t], out, rtol=0, atol=1e-12)


def test_convmgu_block_without_shortcut_in_state():
    block = make("convmgu_block", shortcut_in_state=False)
    x = clip()
    y, _ = block(x)
    h1 = torch.zeros(B, HIDDEN, H, W, dtype=x.dtype)
    h2 = torch.zeros_like(h1)
    shortcut = causal_conv3d(x, block.shortcut)
    for t in range(T):
        h1 = mgu_reference(block.layer1, x[:, t], h1)
        h2 = mgu_reference(block.layer2, h1, h2)
        torch.testing.assert_close(y[:, t], h2 + shortcut[:, t], rtol=0, atol=1e-12)


def test_convmgu_block_streams_without_shortcut_in_state():
    """Stepping frame by frame with shortcut_in_state=False keeps the equations too: the second
    layer's state is its own h2_{t-1}, not the sum o_{t-1} (check_cell steps only the default)."""
    block = make("convmgu_block", shortcut_in_state=False)
    x = clip()
    h1 = torch.zeros(B, HIDDEN, H, W, dtype=x.dtype)
    h2 = torch.zeros_like(h1)
    shortcut = causal_conv3d(x, block.shortcut)
    state = block.init_state(B, H, W, dtype=x.dtype)
    for t in range(T):
        h1 = mgu_reference(block.layer1, x[:, t], h1)
        h2 = mgu_reference(block.layer2, h1, h2)
        y_t, state = block.step(x[:, t], state)
        torch.testing.assert_close(y_t, h2 + shortcut[:, t], rtol=0, atol=1e-12)


def test_cells_reject_even_kernels():
    for cls in (ConvMGU, ConvLSTM, Conv3D, ConvMGUBlock):
        with pytest.raises(ValueError, match="odd"):
            kw = {"shortcut_kernel_size": 2} if cls is ConvMGUBlock else {"kernel_size": 4}
            cls(3, 4, **kw)


@pytest.mark.parametrize("name", ["conv3d", "convmgu_block"])
def test_3d_convolutions_run_in_fp32_under_cpu_autocast(name):
    # bf16 Conv3d has no fast CPU kernel: the cells keep their 3D convolution in fp32
    cell = CELLS.build(name, in_channels=3, hidden_channels=4)
    seen = []
    conv = cell.conv if name == "conv3d" else cell.shortcut
    conv.register_forward_hook(lambda module, inputs, output: seen.append((inputs[0].dtype, output.dtype)))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y, _ = cell(torch.rand(1, 3, 3, 8, 8))
    assert seen == [(torch.float32, torch.float32)]
    assert torch.isfinite(y.float()).all()


@pytest.mark.parametrize("name", ["convmgu", "convlstm"])
def test_channels_last_memory_gives_the_same_result(name):
    """The deployment layout (channels-last, where a channel slice is strided) computes the same."""
    cell = make(name)
    x = clip()
    want, _ = cell(x)
    cell_cl = cell.to(memory_format=torch.channels_last)
    state = tuple(s.contiguous(memory_format=torch.channels_last) for s in cell_cl.init_state(B, H, W, dtype=x.dtype))
    outputs = []
    for t in range(T):
        y_t, state = cell_cl.step(x[:, t].contiguous(memory_format=torch.channels_last), state)
        outputs.append(y_t)
    torch.testing.assert_close(torch.stack(outputs, 1), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["convmgu", "convlstm"])
def test_a_channels_last_stream_from_a_zero_state_keeps_its_state_channels_last(name):
    """A stream starts from init_state's NCHW zeros: on channels-last frames the first step turns
    the state channels-last and every later one keeps it so, with the clip forward's result."""
    from dflow.cells.base import is_channels_last

    cell = make(name)
    x = clip()
    want, _ = cell(x)
    cell_cl = cell.to(memory_format=torch.channels_last)
    state = cell_cl.init_state(B, H, W, dtype=x.dtype)
    assert not any(is_channels_last(s) for s in state)
    outputs = []
    for t in range(T):
        y_t, state = cell_cl.step(x[:, t].contiguous(memory_format=torch.channels_last), state)
        assert all(is_channels_last(s) for s in state) and is_channels_last(y_t)
        outputs.append(y_t)
    torch.testing.assert_close(torch.stack(outputs, 1), want, rtol=0, atol=1e-12)


def test_split_conv_is_the_convolution_chunked_with_dense_outputs():
    from dflow.cells.base import is_channels_last, split_conv

    torch.manual_seed(0)
    conv = nn.Conv2d(5, 6, 3, padding=1).double().to(memory_format=torch.channels_last)
    x = torch.rand(2, 5, 7, 9, dtype=torch.double).contiguous(memory_format=torch.channels_last)
    parts = split_conv(conv, x, 2)
    for part, want in zip(parts, conv(x).chunk(2, dim=1), strict=True):
        torch.testing.assert_close(part, want, rtol=0, atol=1e-12)
        assert is_channels_last(part)  # a chunk of conv(x) is not: its channels are strided
    assert not is_channels_last(conv(x).chunk(2, dim=1)[0])


def test_the_streaming_steps_3d_convolution_is_torchs_conv3d():
    """The step's one-frame 3D convolution, computed as a 2D convolution over the stacked frames,
    is F.conv3d's output frame; a layer it cannot stand for is refused."""
    from dflow.cells.base import last_frame_conv3d

    torch.manual_seed(0)
    for time_k, k, c_in in ((3, 3, 4), (2, 5, 3), (1, 3, 2)):
        conv = torch.nn.Conv3d(c_in, 5, (time_k, k, k), padding=(0, k // 2, k // 2)).double()
        frames = torch.rand(2, time_k, c_in, 7, 9, dtype=torch.float64)
        want = torch.nn.functional.conv3d(frames.transpose(1, 2), conv.weight, conv.bias, padding=conv.padding)
        torch.testing.assert_close(last_frame_conv3d(conv, frames), want[:, :, 0], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="3 frames"):
        last_frame_conv3d(torch.nn.Conv3d(2, 2, 3, padding=(0, 1, 1)), torch.rand(1, 4, 2, 5, 5))
    with pytest.raises(ValueError, match="stride 1"):
        last_frame_conv3d(torch.nn.Conv3d(2, 2, 3, stride=2), torch.rand(1, 3, 2, 5, 5))


def test_convmgu_block_with_a_one_frame_shortcut_carries_no_frames():
    """shortcut_kernel_size=1: the shortcut is a 1x1 convolution of x_t alone, so the state keeps no
    past frames and a clip run in two calls gives the figure's o_t throughout."""
    block = make("convmgu_block", shortcut_kernel_size=1)
    x = clip()
    first, state = block(x[:, :2])
    assert state[2].shape == (B, 0, C_IN, H, W)
    second, _ = block(x[:, 2:], state)
    h1 = torch.zeros(B, HIDDEN, H, W, dtype=x.dtype)
    out = torch.zeros_like(h1)
    for t, y_t in enumerate(torch.cat([first, second], 1).unbind(1)):
        h1 = mgu_reference(block.layer1, x[:, t], h1)
        shortcut = F.conv2d(x[:, t], block.shortcut.weight[:, :, 0], block.shortcut.bias)
        out = mgu_reference(block.layer2, h1, out) + shortcut
        torch.testing.assert_close(y_t, out, rtol=0, atol=1e-12)
