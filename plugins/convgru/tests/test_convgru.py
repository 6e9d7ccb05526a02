"""ConvGRU against Ballas et al.'s equations written out with F.conv2d, and the cell contract."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dflow.registry import CELLS
from dflow.testing import check_cell

B, T, C_IN, H, W, N = 2, 4, 3, 7, 9, 5


def test_convgru_keeps_the_cell_contract():
    passed = check_cell("convgru")
    assert "stepping" in passed and "export" in passed


def test_convgru_matches_the_equations():
    torch.manual_seed(0)
    cell = CELLS.build("convgru", in_channels=C_IN, hidden_channels=N).double()
    x = torch.rand(B, T, C_IN, H, W, dtype=torch.double)
    y, (h_last,) = cell(x)
    w, b = cell.input_conv.weight, cell.input_conv.bias
    u = cell.u_zr.weight
    w_z, w_r, w_c = w[:N], w[N : 2 * N], w[2 * N :]
    b_z, b_r, b_c = b[:N], b[N : 2 * N], b[2 * N :]
    u_z, u_r = u[:N], u[N:]
    h = torch.zeros(B, N, H, W, dtype=torch.double)
    for t in range(T):
        x_t = x[:, t]
        z = torch.sigmoid(F.conv2d(x_t, w_z, b_z, padding=1) + F.conv2d(h, u_z, padding=1))
        r = torch.sigmoid(F.conv2d(x_t, w_r, b_r, padding=1) + F.conv2d(h, u_r, padding=1))
        c = torch.tanh(F.conv2d(x_t, w_c, b_c, padding=1) + F.conv2d(r * h, cell.u_c.weight, padding=1))
        h = (1 - z) * h + z * c
        torch.testing.assert_close(y[:, t], h, rtol=0, atol=1e-12)
    torch.testing.assert_close(h_last, h, rtol=0, atol=1e-12)


def test_convgru_parameter_count():
    # 3 * (m^2 (C_in + n) + 1) * n for kernel m = 3: D-Flow's first cell (RGB in, n = 40)
    cell = CELLS.build("convgru", in_channels=3, hidden_channels=40)
    assert sum(p.numel() for p in cell.parameters()) == 3 * (9 * (3 + 40) + 1) * 40 == 46_560
