"""Train a segmentation model: `python -m dflow.train model=dflow_small data=spl loss=focal`.

A thin task over Hydra's composed config: check it, build the data module, the LightningModule,
the callbacks and loggers, fit (or resume, `ckpt_path=last`), test the best checkpoint, and write
the final metrics to `<run dir>/metrics.json`. Returns the streaming val Dice (`val/dice_stream`;
the window-mode `val/dice` where nothing streams), so sweepers optimise what deployment sees.

Lightning is imported only once the config has passed its checks: a typo fails in about a second.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from dflow.config import config_dir, plain
from dflow.config.overrides import check_command_line
from dflow.config.validate import validate
from dflow.errors import ConfigError, UserError, user_errors
from dflow.plugins import check_names
from dflow.training.checkpoints import check_fit, check_resume, resolve_resume
from dflow.training.memory import use_allocator
from dflow.training.precision import resolve_compile, resolve_precision

log = logging.getLogger(__name__)


def callback_metrics(callbacks: list) -> dict[str, float]:
    """Figures callbacks measure outside Lightning's logging (the inference profile, a dead model's verdict)."""
    return {k: v for cb in callbacks for k, v in getattr(cb, "metrics", {}).items()}


class TrainingStopped(UserError):
    """Training stopped on a non-finite loss; the message says where and what was kept."""


def checkpoint_dir(cfg: DictConfig) -> Path:
    """Where this run's checkpoints go: the last-checkpoint callback's folder."""
    for entry in (cfg.get("callbacks") or {}).values():
        if entry is not None and entry.get("filename") == "last" and entry.get("dirpath"):
            return Path(str(entry.dirpath))
    return Path(cfg.paths.output_dir) / "checkpoints"


def built(section: str, entries: DictConfig | None) -> list:
    """Each entry of callbacks.* or logger.* instantiated; a ConfigError naming the entry when
    its class refuses its arguments (ModelCheckpoint's every_n_epochs with every_n_train_steps)."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    objects = []
    for name, entry in (entries or {}).items():
        if entry is None:
            continue
        try:
            objects.append(instantiate(entry))
        except InstantiationException as err:
            cause = err.__cause__ or err
            reason = " ".join(str(cause).split())
            raise ConfigError(f"{section}.{name}", f"{entry._target_} refuses its settings: {reason}") from None
    return objects


def planned_steps(datamodule, trainer: dict) -> int:
    """About how many optimiser steps the run will take (what `compile=auto` weighs the compile
    time against): trainer.max_steps, or max_epochs times the training batches of an epoch."""
    if int(trainer.get("max_steps") or -1) > 0:
        return int(trainer["max_steps"])
    if trainer.get("fast_dev_run"):
        return 1
    datamodule.setup("fit")
    batches = len(datamodule.train_dataloader())
    limit = trainer.get("limit_train_batches")
    if isinstance(limit, int) and not isinstance(limit, bool):
        batches = min(batches, limit)
    elif isinstance(limit, float):
        batches = int(batches * limit)
    accumulate = max(1, int(trainer.get("accumulate_grad_batches") or 1))
    epochs = trainer.get("max_epochs")
    epochs = 1000 if epochs in (None, -1) else int(epochs)
    return epochs * max(1, batches // accumulate)


def resolved_loss(loss: dict, datamodule) -> dict:
    """The loss config with every `alpha: balanced` (a combined loss's terms too) replaced by its
    number, worked out from the training split's labels."""

    def wants(entry) -> bool:
        return isinstance(entry, dict) and (
            entry.get("alpha") == "balanced" or any(wants(t) for t in entry.get("terms") or [])
        )

    if not wants(loss):
        return loss
    from dflow.data.clips import target_fraction
    from dflow.losses.focal import balanced_alpha

    fraction = target_fraction(datamodule.dataset("train").sequences)
    alpha = balanced_alpha(fraction)
    log.info(
        "loss alpha=balanced: %.4f (the target covers %.1f%% of the training labels' pixels)", alpha, 100 * fraction
    )

    def resolve(entry):
        if not isinstance(entry, dict):
            return entry
        out = {**entry, "alpha": alpha} if entry.get("alpha") == "balanced" else dict(entry)
        if entry.get("terms"):
            out["terms"] = [resolve(t) for t in entry["terms"]]
        return out

    return resolve(loss)


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit (and test) the model the config describes; returns the final metrics."""
    validate(cfg, "train")
    check_names(cfg)  # a name no plugin provides fails here, before any work
    use_allocator(str(cfg.get("allocator", "reuse")))  # before the first large tensor
    checkpoints = checkpoint_dir(cfg)
    resume = resolve_resume(cfg.get("ckpt_path"), checkpoints)
    # missing, damaged or another model's: said before the imports below
    saved = check_resume(resume, plain(cfg.model)) if resume is not None else None
    import lightning as L
    import torch

    from dflow.data.datamodule import SegmentationDataModule
    from dflow.training.checkpoint_io import AtomicCheckpointIO
    from dflow.training.task import NonFiniteLossError, SegmentationTask

    L.seed_everything(cfg.seed, workers=True)
    datamodule = SegmentationDataModule(**plain(cfg.data), seed=int(cfg.seed))
    task = SegmentationTask(
        model=plain(cfg.model),
        loss=resolved_loss(plain(cfg.loss), datamodule),
        optim=plain(cfg.optim),
        on_nonfinite=str(cfg.get("on_nonfinite", "stop")),
        seed=int(cfg.seed),
        **plain(cfg.get("task") or {}),
    )
    if cfg.get("init") and resume is None:  # a resumed run has its own weights
        from dflow.models.pretrained import init_from

        log.info("starting from the weights of %s", init_from(task.net, str(cfg.init), plain(cfg.model)))
    if resume is not None:
        check_fit(resume, saved, task.state_dict())
        max_epochs = int(cfg.trainer.get("max_epochs") or -1)
        progress = saved.get("loops", {}).get("fit_loop", {}).get("epoch_progress", {}).get("current", {})
        done = int(progress.get("completed", saved["epoch"] + 1))
        log.info("resuming from %s (step %d, %d of %s epochs done)", resume, saved["global_step"], done, max_epochs)
        if 0 < max_epochs <= done:
            log.warning("%s already holds all %d epochs: nothing is left to train", resume, max_epochs)
    datamodule.train_masks = "every" if task.supervise == "every" else "last"
    trainer_kwargs = plain(cfg.trainer)
    accelerator = str(trainer_kwargs.get("accelerator", "auto"))
    if resolve_compile(cfg.get("compile", "auto"), accelerator, task.net, planned_steps(datamodule, trainer_kwargs)):
        # a sweep runs its jobs in one process: without a reset, the compiled graphs of earlier
        # jobs' models count against dynamo's recompile limit and the third job runs eagerly
        torch._dynamo.reset()
        task.compile_net()
    callbacks = built("callbacks", cfg.get("callbacks"))
    loggers = built("logger", cfg.get("logger"))
    trainer_kwargs["precision"] = resolve_precision(trainer_kwargs.get("precision", "32-true"), accelerator)
    on_cuda = accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
    if trainer_kwargs.get("sync_batchnorm") and not on_cuda:
        log.info("trainer.sync_batchnorm needs CUDA: on CPUs each process normalises its own share of the batch")
        trainer_kwargs["sync_batchnorm"] = False
    trainer = L.Trainer(
        **trainer_kwargs,
        callbacks=callbacks,
        logger=loggers or False,
        plugins=[AtomicCheckpointIO()],
        use_distributed_sampler=False,  # the data module shares the clips among processes itself
    )

    try:
        trainer.fit(task, datamodule=datamodule, ckpt_path=str(resume) if resume else None)
    except NonFiniteLossError as err:
        kept = sorted(p.name for p in checkpoints.glob("*.ckpt")) if checkpoints.is_dir() else []
        where = f"kept in {checkpoints}: {', '.join(kept)}" if kept else "none was written yet"
        raise TrainingStopped(
            f"{err}. Checkpoints {where}; lower optim.lr or trainer.gradient_clip_val and resume with "
            "ckpt_path=last, or set on_nonfinite=skip to skip such batches"
        ) from None
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    metrics.update(callback_metrics(callbacks))
    if cfg.get("test") and not trainer.fast_dev_run:
        best = next((cb.best_model_path for cb in trainer.checkpoint_callbacks if cb.monitor), "")
        trainer.test(task, datamodule=datamodule, ckpt_path=best or None, weights_only=True)
        metrics.update({k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("test/")})
        metrics.update(callback_metrics(callbacks))
        if best:
            metrics["best_checkpoint"] = best  # type: ignore[assignment]
            chooser = next(cb for cb in trainer.checkpoint_callbacks if cb.monitor)
            if chooser.best_model_score is not None:  # None when a resumed run had nothing left to train
                # named after what chose it: best_val_dice_stream by default
                metrics[f"best_{chooser.monitor.replace('/', '_')}"] = float(chooser.best_model_score)
    if task.on_nonfinite == "skip":
        metrics["train/skipped_steps"] = float(task.skipped_steps)

    if "degenerate" in metrics:
        log.warning(
            "dflow.train: this run trained a dead model: it %s, so its figures say nothing; a lower optim.lr, "
            "loss=dice_focal or the recipes of docs/training.md may train model.name=%s",
            metrics["degenerate"],
            cfg.model.name,
        )
    if cfg.get("label"):
        metrics["label"] = cfg.label  # type: ignore[assignment]
    if trainer.is_global_zero:  # one metrics.json per run, however many processes trained it
        output_dir = Path(cfg.paths.output_dir)
        output_dir.mkdir(parents=True, exist_ok=True)
        (output_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
        log.info("metrics: %s (written to %s)", metrics, output_dir / "metrics.json")
    return metrics


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def hydra_main(cfg: DictConfig) -> float | None:
    with user_errors("train"):
        try:
            metrics = train(cfg)
        except TrainingStopped as err:
            if not in_multirun():
                raise
            # one diverged job of a sweep or search: its log says why, and the others go on (Optuna
            # counts a NaN objective as a failed trial)
            log.error("dflow.train: %s", err)
            return float("nan")
    return metrics.get("val/dice_stream", metrics.get("val/dice"))


def in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def main() -> None:
    check_command_line("train")  # a mistyped override: one line, before Hydra's own report
    hydra_main()


if __name__ == "__main__":
    main()
