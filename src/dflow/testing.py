"""Contract checks for plugin authors: does a cell behave as D-Flow and the deployment tools expect?

`check_cell("mycell")` (a registered name, a class, or a built cell) runs the checks of
`CHECK_ORDER` in float64, so equalities hold to 1e-10, and raises `CellContractError` naming each
failed check and what to change. Usage: docs/plugins.md#write-a-cell-plugin; from the command line:
`python -m dflow.plugins --check`.
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from dflow.cells.base import MODEL_GIVEN, step_clip, untaken_arguments


class CellContractError(AssertionError):
    """The cell breaks the contract; the message lists each failed check and what to do."""


def _cell_class(cell: Any) -> Callable[..., nn.Module]:
    if isinstance(cell, str):
        from dflow.registry import CELLS

        cell = CELLS.get(cell)
    if not callable(cell):
        raise TypeError(f"check_cell takes a registered cell name, a cell class or a built cell; got {cell!r}")
    return cell


def check_cell(
    cell: str | type | Callable[..., nn.Module] | nn.Module,
    *,
    in_channels: int = 3,
    hidden_channels: int = 6,
    kernel_size: int = 3,
    batch: int = 2,
    steps: int = 4,
    height: int = 9,
    width: int = 11,
    export: bool = True,
    atol: float = 1e-10,
    **cell_kwargs: Any,
) -> list[str]:
    """The names of the contract checks `cell` passes; CellContractError when any fails. A name or
    class is built as a model builds it (`in_channels`, `hidden_channels`, `kernel_size`) with
    `cell_kwargs`; a built cell is checked as it is."""
    torch.manual_seed(0)
    names = [n for n in CHECK_ORDER if n != "export" or export]
    if isinstance(cell, nn.Module):
        module = cell
    else:
        builder = _cell_class(cell)
        problem = untaken_arguments(builder)
        if problem:
            label = getattr(builder, "__name__", repr(builder))
            raise CellContractError(f"{label} fails 1 of {len(names)} contract checks:\n  interface: {problem}")
        given = dict(zip(MODEL_GIVEN, (in_channels, hidden_channels, kernel_size), strict=True))
        module = builder(**given, **cell_kwargs)
    label = type(module).__name__
    checks = Checks(module, batch=batch, steps=steps, height=height, width=width, atol=atol)
    passed, failed = [], []
    for name in names:
        if "interface" in dict(failed):
            break  # nothing else can run without the interface
        try:
            getattr(checks, name)()
        except Exception as err:  # noqa: BLE001  every failure is reported, not just the first
            failed.append((name, f"{type(err).__name__}: {err}" if not isinstance(err, _Broken) else str(err)))
        else:
            passed.append(name)
    if failed:
        lines = "\n".join(f"  {name}: {' '.join(why.split())}" for name, why in failed)
        raise CellContractError(f"{label} fails {len(failed)} of {len(names)} contract checks:\n{lines}")
    return passed


CHECK_ORDER = [
    "interface",
    "shapes",
    "init_state",
    "stepping",
    "carried_state",
    "uses_state",
    "no_in_place",
    "batch_independence",
    "wrong_input",
    "gradients",
    "float32",
    "export",
]


class _Broken(AssertionError):
    pass


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise _Broken(message)


def _max_diff(a: Tensor, b: Tensor) -> float:
    """The largest absolute difference; _Broken when shapes differ."""
    _require(a.shape == b.shape, f"shapes differ: {tuple(a.shape)} vs {tuple(b.shape)}")
    return float((a - b).detach().abs().max()) if a.numel() else 0.0


class Checks:
    """The contract's checks on one built cell; each method raises on a breach."""

    def __init__(self, cell: nn.Module, *, batch: int, steps: int, height: int, width: int, atol: float):
        self.cell = copy.deepcopy(cell).double()  # the caller's cell stays as it was
        self.batch, self.steps, self.height, self.width, self.atol = batch, steps, height, width, atol
        self.c_in = getattr(cell, "in_channels", None)

    def clip(self, height: int | None = None, width: int | None = None) -> Tensor:
        """The same float64 clip every call: (batch, steps, C_in, height, width)."""
        g = torch.Generator().manual_seed(1)
        shape = (self.batch, self.steps, self.c_in, height or self.height, width or self.width)
        return torch.rand(shape, generator=g, dtype=torch.double)

    def state(self, batch: int | None = None, height: int | None = None, width: int | None = None):
        return self.cell.init_state(batch or self.batch, height or self.height, width or self.width, dtype=torch.double)

    def interface(self) -> None:
        cell = self.cell
        _require(isinstance(cell, nn.Module), "the cell must be a torch.nn.Module (subclass dflow.cells.RecurrentCell)")
        for attr in ("in_channels", "out_channels"):
            _require(isinstance(getattr(cell, attr, None), int), f"the cell needs an int attribute {attr!r}")
        for method in ("init_state", "step", "forward"):
            _require(callable(getattr(cell, method, None)), f"the cell needs a method {method}()")
        params = inspect.signature(cell.init_state).parameters
        _require(
            {"device", "dtype"} <= set(params),
            "init_state(batch_size, height, width, *, device=None, dtype=None) must take device= and dtype=",
        )

    def shapes(self) -> None:
        cell = self.cell.eval()
        for height, width in ((self.height, self.width), (self.height + 3, self.width + 2)):
            x = self.clip(height=height, width=width)
            y, state = cell(x)
            want = (self.batch, self.steps, cell.out_channels, height, width)
            _require(tuple(y.shape) == want, f"forward on {tuple(x.shape)} gave {tuple(y.shape)}; want {want}")
            _require(
                isinstance(state, tuple) and all(isinstance(s, Tensor) for s in state),
                f"the state must be a tuple of tensors; forward returned {type(state).__name__}",
            )
            _require(
                all(s.shape[0] == self.batch for s in state),
                f"every state tensor's first dimension must be the batch ({self.batch}); got "
                f"{[tuple(s.shape) for s in state]}",
            )
            fresh = self.state(height=height, width=width)
            y_t, step_state = cell.step(x[:, 0], fresh)
            want_t = (self.batch, cell.out_channels, height, width)
            _require(
                tuple(y_t.shape) == want_t, f"step on {tuple(x[:, 0].shape)} gave {tuple(y_t.shape)}; want {want_t}"
            )
            _require(
                [s.shape for s in step_state] == [s.shape for s in fresh],
                "step must return a state shaped like init_state's",
            )

    def init_state(self) -> None:
        state = self.state()
        _require(
            isinstance(state, tuple) and all(isinstance(s, Tensor) for s in state),
            "init_state must return a tuple of tensors",
        )
        _require(
            all(s.dtype == torch.double for s in state), "init_state(dtype=torch.float64) must return float64 tensors"
        )
        cell = self.cell.eval()
        x = self.clip()
        default, _ = cell(x)
        explicit, _ = cell(x, self.state())
        diff = _max_diff(default, explicit)
        _require(
            diff == 0,
            f"forward(x) differs from forward(x, init_state(...)) by {diff:.3g}: a missing state must mean init_state",
        )

    def stepping(self) -> None:
        cell = self.cell.eval()
        x = self.clip()
        y_clip, state_clip = cell(x)
        y_steps, state_steps = step_clip(self.cell.step, x, self.state())  # the cell's step, not its forward
        diff = _max_diff(y_steps, y_clip)
        _require(
            diff <= self.atol,
            f"stepping frame by frame differs from the clip forward by {diff:.3g} (allowed {self.atol:g})",
        )
        for a, b in zip(state_steps, state_clip, strict=True):
            diff = _max_diff(a, b)
            _require(diff <= self.atol, f"the state after stepping differs from forward's by {diff:.3g}")

    def carried_state(self) -> None:
        cell = self.cell.eval()
        x = self.clip()
        whole, _ = cell(x)
        cut = max(1, self.steps // 2)
        first, state = cell(x[:, :cut])
        second, _ = cell(x[:, cut:], state)
        diff = _max_diff(torch.cat([first, second], 1), whole)
        _require(diff <= self.atol, f"two halves with the state carried over differ from one pass by {diff:.3g}")

    def uses_state(self) -> None:
        cell = self.cell.eval()
        x = self.clip()
        default, _ = cell(x)
        other = tuple(torch.full_like(s, 0.5) for s in self.state())
        changed, _ = cell(x, other)
        _require(
            not torch.allclose(changed, default),
            "a different initial state leaves the output unchanged: the cell ignores its state",
        )

    def no_in_place(self) -> None:
        cell = self.cell.eval()
        x = self.clip()
        state = tuple(torch.rand_like(s) for s in self.state())
        x_copy, state_copy = x.clone(), tuple(s.clone() for s in state)
        cell(x, state)
        cell.step(x[:, 0], state)
        _require(torch.equal(x, x_copy), "the cell modified its input in place")
        _require(
            all(torch.equal(a, b) for a, b in zip(state, state_copy, strict=True)),
            "the cell modified the state passed in, in place",
        )

    def batch_independence(self) -> None:
        cell = self.cell.eval()
        x = self.clip()
        together, _ = cell(x)
        alone, _ = cell(x[1:2], self.state(batch=1))
        diff = _max_diff(alone, together[1:2])
        _require(
            diff <= self.atol,
            f"clip 1's output changes by {diff:.3g} when run with clip 0 beside it: clips in a batch must not mix",
        )

    def wrong_input(self) -> None:
        cell = self.cell
        wrong = torch.rand(self.batch, self.steps, self.c_in + 1, self.height, self.width, dtype=torch.double)
        for x, what in ((wrong, f"{self.c_in + 1} channels"), (wrong[:, 0, : self.c_in], "a 4-D frame to forward()")):
            try:
                cell(x)
            except ValueError:
                continue
            except Exception as err:  # noqa: BLE001
                raise _Broken(
                    f"{what} raised {type(err).__name__}, not ValueError; check the input's shape first"
                ) from None
            raise _Broken(
                f"{what} was accepted; raise ValueError naming the expected shape (RecurrentCell._state_for does)"
            )

    def gradients(self) -> None:
        cell = self.cell.train()
        cell.zero_grad(set_to_none=True)
        x = self.clip().requires_grad_()
        y, _ = cell(x)
        y.square().mean().backward()
        for name, p in cell.named_parameters():
            if p.requires_grad:
                _require(p.grad is not None and bool(p.grad.abs().sum() > 0), f"parameter {name} gets no gradient")
                _require(bool(torch.isfinite(p.grad).all()), f"parameter {name} gets a non-finite gradient")
        _require(x.grad is not None and bool(x.grad.abs().sum() > 0), "no gradient reaches the input")
        cell.zero_grad(set_to_none=True)

    def float32(self) -> None:
        cell = copy.deepcopy(self.cell).float().eval()
        x = self.clip().float()
        y, state = cell(x)
        _require(
            y.dtype == torch.float32 and all(s.dtype == torch.float32 for s in state),
            "float32 input must give float32 output and state",
        )
        _require(bool(torch.isfinite(y).all()), "float32 output is not finite")

    def export(self) -> None:
        cell = copy.deepcopy(self.cell).float().eval()
        step = _Step(cell)
        x_t = self.clip().float()[:, 0]
        state = tuple(
            torch.rand_like(s) for s in cell.init_state(self.batch, self.height, self.width, dtype=torch.float32)
        )
        try:
            program = torch.export.export(step, (x_t, *state), strict=False)
        except Exception as err:  # noqa: BLE001
            first_line = (str(err).splitlines() or [""])[0]
            raise _Broken(
                f"torch.export cannot capture step(): {type(err).__name__}: {first_line}; "
                "avoid Python-side data-dependent control flow and in-place updates of the state"
            ) from None
        x_new = torch.rand_like(x_t)
        state_new = tuple(torch.rand_like(s) for s in state)
        with torch.no_grad():
            eager = step(x_new, *state_new)
            exported = program.module()(x_new, *state_new)
        for a, b in zip(eager, exported, strict=True):
            diff = _max_diff(a, b)
            _require(diff <= 1e-5, f"the exported step differs from the eager one by {diff:.3g}")


class _Step(nn.Module):
    """step() with the state as explicit tensors: (x_t, *state) -> (y_t, *state)."""

    def __init__(self, cell: nn.Module):
        super().__init__()
        self.cell = cell

    def forward(self, x_t: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        y_t, new_state = self.cell.step(x_t, tuple(state))
        return (y_t, *new_state)
