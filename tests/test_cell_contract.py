"""dflow.testing.check_cell: the built-in cells keep the contract, and cells broken in one known way
each fail the check that covers it, with a message that says what to change."""

from __future__ import annotations

import re

import pytest
import torch
from torch import nn

from dflow.cells.base import RecurrentCell, zeros_state
from dflow.errors import ConfigError
from dflow.testing import CHECK_ORDER, CellContractError, check_cell

BUILT_IN = ["convmgu", "convlstm", "conv3d", "convmgu_block"]


@pytest.mark.parametrize("name", BUILT_IN)
def test_built_in_cells_keep_the_contract(name):
    assert check_cell(name) == CHECK_ORDER


class RNN(RecurrentCell):
    """A correct convolutional Elman RNN; the broken cells below change one thing each."""

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, hidden_channels
        self.w = nn.Conv2d(in_channels, hidden_channels, kernel_size, padding=kernel_size // 2)
        self.u = nn.Conv2d(hidden_channels, hidden_channels, kernel_size, padding=kernel_size // 2)

    def init_state(self, batch_size, height, width, *, device=None, dtype=None):
        return (zeros_state(batch_size, self.out_channels, height, width, device, dtype),)

    def step(self, x_t, state):
        h = torch.tanh(self.w(x_t) + self.u(state[0]))
        return h, (h,)


class UpdatesStateInPlace(RNN):
    def step(self, x_t, state):
        h = state[0]
        h.copy_(torch.tanh(self.w(x_t) + self.u(h)))
        return h, (h,)


class IgnoresState(RNN):
    def step(self, x_t, state):
        h = torch.tanh(self.w(x_t))
        return h + 0 * self.u(state[0]), (h,)


class MixesTheBatch(RNN):
    def step(self, x_t, state):
        return super().step(x_t - x_t.mean(dim=0, keepdim=True), state)


class ForwardDiffersFromStepping(RNN):
    def forward(self, x, state=None):
        y, state = super().forward(x.flip(1), state)  # runs the clip backwards
        return y.flip(1), state


class BranchesOnValues(RNN):
    def step(self, x_t, state):
        if bool(x_t.detach().mean() > 0.5):  # Python control flow on a tensor's value: not exportable
            x_t = x_t * 2
        return super().step(x_t, state)


class IgnoresDtype(RNN):
    def init_state(self, batch_size, height, width, *, device=None, dtype=None):
        return (torch.zeros(batch_size, self.out_channels, height, width),)


class DeadParameter(RNN):
    def __init__(self, in_channels, hidden_channels, kernel_size=3):
        super().__init__(in_channels, hidden_channels, kernel_size)
        self.unused = nn.Conv2d(hidden_channels, hidden_channels, 1)


class FixedKernel(RNN):
    """Correct as a cell, but its constructor takes no kernel_size."""

    def __init__(self, in_channels: int, hidden_channels: int):
        super().__init__(in_channels, hidden_channels)


class TakesAnyKeyword(RNN):
    def __init__(self, in_channels: int, hidden_channels: int, **rest):
        super().__init__(in_channels, hidden_channels)


@pytest.mark.parametrize("cell", [RNN, FixedKernel, TakesAnyKeyword])
def test_check_cell_and_the_config_check_pass_a_cell_exactly_when_the_models_build_it(cell):
    """The oracle is D-Flow and ContextFlow building the cell: one they cannot build must fail
    check_cell's interface check and the training config check, each naming the keyword and the file."""
    from dflow.models import build_model
    from dflow.registry import CELLS
    from dflow.training.validate import check_model

    snapshot = CELLS.snapshot()
    CELLS.register("probe_cell", cell, origin="local plugin probe")
    try:
        configs = [
            {"name": "dflow", "colours": ["rgb"], "hidden_channels": [4], "cell": {"name": "probe_cell"}},
            {"name": "context_flow", "cell": {"name": "probe_cell"}},
        ]
        for config in configs:
            try:
                build_model(**config)
                builds = True
            except TypeError:
                builds = False
            if builds:
                check_model(config, to_train=True)
                assert check_cell("probe_cell") == CHECK_ORDER
                continue
            with pytest.raises(ConfigError) as caught:
                check_model(config, to_train=True)
            with pytest.raises(CellContractError) as failed:
                check_cell("probe_cell")
            for message in (
                str(caught.value),
                dict(re.findall(r"^  (\w+): (.*)$", str(failed.value), flags=re.M))["interface"],
            ):
                assert "kernel_size" in message and __file__ in message, message
    finally:
        CELLS.restore(snapshot)


def failed_checks(cell) -> dict[str, str]:
    with pytest.raises(CellContractError) as err:
        check_cell(cell)
    return dict(re.findall(r"^  (\w+): (.*)$", str(err.value), flags=re.M))


def test_the_correct_cell_passes():
    assert check_cell(RNN) == CHECK_ORDER


@pytest.mark.parametrize(
    ("cell", "check", "says"),
    [
        (UpdatesStateInPlace, "no_in_place", "modified the state passed in"),
        (IgnoresState, "uses_state", "ignores its state"),
        (MixesTheBatch, "batch_independence", "must not mix"),
        (ForwardDiffersFromStepping, "stepping", "differs from the clip forward"),
        (BranchesOnValues, "export", "torch.export cannot capture step()"),
        (IgnoresDtype, "init_state", "must return float64"),
        (DeadParameter, "gradients", "parameter unused.weight gets no gradient"),
    ],
)
def test_a_broken_cell_fails_the_check_that_covers_it(cell, check, says):
    failed = failed_checks(cell)
    assert check in failed, failed
    assert says in failed[check]


def test_only_the_broken_property_fails():
    assert set(failed_checks(MixesTheBatch)) == {"batch_independence"}
    assert set(failed_checks(DeadParameter)) == {"gradients"}


def test_a_module_without_the_interface_stops_at_the_first_check():
    class NotACell(nn.Module):
        def forward(self, x):
            return x

    with pytest.raises(
        CellContractError, match=r"fails 1 of .*\n  interface: the cell needs an int attribute 'in_channels'"
    ):
        check_cell(NotACell())


def test_check_cell_leaves_a_built_cell_as_it_was():
    cell = RNN(3, 4)
    before = {k: v.clone() for k, v in cell.state_dict().items()}
    check_cell(cell, export=False)
    assert all(p.dtype == torch.float32 for p in cell.parameters())
    assert all(torch.equal(before[k], v) for k, v in cell.state_dict().items())
