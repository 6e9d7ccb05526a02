"""Callbacks the tests add to a training run (`+callbacks.<name>._target_=tests.helpers...`, with
the checkout on PYTHONPATH: `tests.conftest.WITH_TEST_HELPERS`): kill it or feed it a bad batch at
a chosen point, record weights, or report which process trained it and from which step; and the
in-process CPU Trainer that writes and prints nothing (`quiet_trainer`)."""

from __future__ import annotations

import os
import signal

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback


def quiet_trainer(*callbacks: Callback, **options) -> L.Trainer:
    """A CPU Trainer in this process that logs, checkpoints and prints nothing; `options` add to it."""
    return L.Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=list(callbacks),
        **options,
    )


def _kill_now() -> None:
    os.kill(os.getpid(), signal.SIGKILL)  # what a scheduler's pre-emption or the OOM killer does


class KillAtStep(Callback):
    """SIGKILL the training process as the batch of global step `step` begins."""

    def __init__(self, step: int):
        self.step = int(step)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            _kill_now()


class KillDuringCheckpointWrite(Callback):
    """SIGKILL the process halfway through writing the `nth` checkpoint file named `name`: the
    bytes written so far are flushed to disk first, as a kill at that moment would leave them."""

    def __init__(self, name: str = "last", nth: int = 2):
        self.name, self.nth, self.seen = name, int(nth), 0

    def setup(self, trainer, pl_module, stage: str) -> None:
        import dflow.training.checkpoints

        callback = self

        class HalfWriter:
            def __init__(self, path, mode):
                self.handle = open(path, mode)  # noqa: SIM115  closed by __exit__
                self.dying = os.path.basename(path).startswith(callback.name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.handle.close()

            def write(self, data):
                if self.dying:
                    callback.seen += 1
                if self.dying and callback.seen == callback.nth:
                    self.handle.write(data[: len(data) // 2])
                    self.handle.flush()
                    os.fsync(self.handle.fileno())
                    _kill_now()
                return self.handle.write(data)

            def __getattr__(self, attribute):
                return getattr(self.handle, attribute)

        dflow.training.checkpoints.open = HalfWriter  # the module's own name for open, the one its writer calls


class NaNBatch(Callback):
    """Fill the clips of the batch of global step `step` with NaN (a corrupt input)."""

    def __init__(self, step: int):
        self.step = int(step)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            batch[0].fill_(float("nan"))


class WeightsAroundStep(Callback):
    """Records the weights before and after the batch of global step `step`."""

    def __init__(self, step: int):
        self.step = int(step)
        self.before: dict[str, torch.Tensor] | None = None
        self.after: dict[str, torch.Tensor] | None = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            self.before = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.before is not None and self.after is None:
            self.after = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}


class ProcessProbe(Callback):
    """Which process fitted a job (and its parent), with how many torch threads, as `probe/*` in
    `self.metrics` (dflow.train copies a callback's metrics into the job's metrics.json)."""

    def __init__(self) -> None:
        self.metrics: dict[str, int] = {}

    def on_fit_start(self, trainer, pl_module) -> None:
        self.metrics = {
            "probe/pid": os.getpid(),
            "probe/parent_pid": os.getppid(),
            "probe/torch_threads": torch.get_num_threads(),
        }


class InitialWeights(Callback):
    """Saves the weights the fit starts from to `path` (the first process's, before any step)."""

    def __init__(self, path: str):
        self.path = path

    def on_fit_start(self, trainer, pl_module) -> None:
        if trainer.is_global_zero:
            torch.save({k: v.detach().clone() for k, v in pl_module.state_dict().items()}, self.path)


class FirstStep(Callback):
    """The global step of the first batch this process trains, as `probe/first_step` in
    `self.metrics` (in metrics.json): where a resumed run really began."""

    def __init__(self) -> None:
        self.metrics: dict[str, int] = {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.metrics.setdefault("probe/first_step", trainer.global_step)
