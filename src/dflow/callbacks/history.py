"""EpochHistory: one row per epoch (losses, metrics, elapsed time) in history.csv, kept across a resume."""

from __future__ import annotations

import csv
import time
from pathlib import Path

from lightning.pytorch.callbacks import Callback


class EpochHistory(Callback):
    """Writes `path` (CSV) after every epoch: epoch, step and every epoch-level metric (train and
    val loss and Dice, ...), one row per epoch, whatever the loggers; dflow.report plots it. An
    epoch that was not validated (trainer.check_val_every_n_epoch) has no val figures in its row."""

    def __init__(self, path: str):
        self.path = Path(path)
        self.rows: list[dict[str, float]] = []
        self.started = time.perf_counter()
        self.elapsed_before = 0.0  # seconds of earlier sessions of a resumed run
        self.validated_epoch = -1  # the last epoch whose validation ran

    def on_fit_start(self, trainer, pl_module) -> None:
        self.started = time.perf_counter()

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not trainer.sanity_checking:
            self.validated_epoch = trainer.current_epoch

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        elapsed_s = self.elapsed_before + time.perf_counter() - self.started
        row: dict[str, float] = {"epoch": trainer.current_epoch, "step": trainer.global_step, "elapsed_s": elapsed_s}
        for key, value in sorted(trainer.callback_metrics.items()):
            if key.endswith("_step") or not key.startswith(("train/", "val/")):
                continue
            if key.startswith("val/") and self.validated_epoch != trainer.current_epoch:
                continue  # the figures of an earlier epoch's validation
            row[key.removesuffix("_epoch")] = float(value)
        self.rows = [r for r in self.rows if r["epoch"] != row["epoch"]] + [row]
        columns = list(dict.fromkeys(k for r in self.rows for k in r))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=columns)
            writer.writeheader()
            writer.writerows(self.rows)
        tmp.replace(self.path)

    def state_dict(self) -> dict:
        return {"rows": self.rows}

    def load_state_dict(self, state_dict: dict) -> None:
        self.rows = list(state_dict.get("rows", []))
        self.elapsed_before = max((r.get("elapsed_s", 0.0) for r in self.rows), default=0.0)
