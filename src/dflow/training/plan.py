"""A training run's plan (`RunPlan`), worked out from its config before anything trains: the
resume checked, the task with its loss resolved, its starting weights and its compile policy, the
precision policy applied, and the Trainer built. `dflow.train` fits, tests and writes what the plan holds.
Lightning is imported only inside `plan_run`, once the config has passed its checks.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from dflow.config import plain
from dflow.deploy.cpu import on_cuda
from dflow.errors import ConfigError
from dflow.models.checkpoint import checkpoint_at
from dflow.models.pretrained import check_init
from dflow.training.checkpoints import check_fit, check_resume, resolve_resume
from dflow.training.memory import use_allocator
from dflow.training.precision import resolve_precision

log = logging.getLogger(__name__)


@dataclass
class RunPlan:
    trainer: Any  # lightning.Trainer
    task: Any  # dflow.training.task.SegmentationTask
    datamodule: Any  # dflow.data.datamodule.SegmentationDataModule
    callbacks: list
    checkpoints: Path  # paths.checkpoint_dir
    resume: Path | None  # the checkpoint fit resumes from


def plan_run(cfg: DictConfig) -> RunPlan:
    """The run `cfg` describes, ready to fit; a resume that cannot continue is refused here."""
    use_allocator(str(cfg.get("allocator", "reuse")))  # before the first large tensor
    checkpoints = Path(str(cfg.paths.checkpoint_dir))
    resume, saved = checked_start(cfg)  # said before the imports below
    import lightning as L
    from lightning.pytorch.callbacks import Checkpoint

    from dflow.data.datamodule import SegmentationDataModule
    from dflow.training.checkpoint_io import AtomicCheckpointIO
    from dflow.training.task import SegmentationTask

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
        log_resume(resume, saved, int(cfg.trainer.get("max_epochs") or -1))
    datamodule.train_masks = task.supervise
    trainer_kwargs = plain(cfg.trainer)
    accelerator = str(trainer_kwargs.get("accelerator", "auto"))
    task.compile_plan = (cfg.get("compile", "auto"), accelerator)
    callbacks = built("callbacks", cfg.get("callbacks"))
    # checkpoints are the callbacks config's, in paths.checkpoint_dir: with none configured,
    # Lightning would add its own and write it into the logger's folder
    trainer_kwargs.setdefault("enable_checkpointing", any(isinstance(cb, Checkpoint) for cb in callbacks))
    trainer_kwargs["precision"] = resolve_precision(trainer_kwargs.get("precision", "32-true"), accelerator)
    if trainer_kwargs.get("sync_batchnorm") and not on_cuda(accelerator):
        log.info("trainer.sync_batchnorm needs CUDA: on CPUs each process normalises its own share of the batch")
        trainer_kwargs["sync_batchnorm"] = False
    trainer = L.Trainer(
        **trainer_kwargs,
        callbacks=callbacks,
        logger=built("logger", cfg.get("logger")) or False,
        plugins=[AtomicCheckpointIO()],
        use_distributed_sampler=False,  # the data module shares the clips among processes itself
    )
    return RunPlan(trainer, task, datamodule, callbacks, checkpoints, resume)


def checked_start(cfg: DictConfig, init: bool = False) -> tuple[Path | None, dict | None]:
    """The checkpoint `cfg` resumes from and its contents, checked (a missing, damaged or another model's
    is refused), else (None, None); with `init`, a fresh run's `cfg.init` is checked against the model
    too (`init_from` checks it anyway as it loads it). Needs no training stack, so a single run's
    command-line check runs it before Hydra makes the run's folder."""
    resume = resolve_resume(cfg.get("ckpt_path"), Path(str(cfg.paths.checkpoint_dir)))
    if resume is not None:
        return resume, check_resume(resume, plain(cfg.model), cfg.loss.get("name"), plain(cfg.optim))
    if init and cfg.get("init"):
        check_init(str(cfg.init), checkpoint_at(str(cfg.init))[1], plain(cfg.model))
    return None, None


def log_resume(resume: Path, saved: dict, max_epochs: int) -> None:
    progress = saved.get("loops", {}).get("fit_loop", {}).get("epoch_progress", {}).get("current", {})
    # Lightning's count (fit_loop.done): `processed` is raised before the epoch-end checkpoint, `completed` after it
    done = int(progress.get("processed", saved["epoch"] + 1))
    log.info("resuming from %s (step %d, %d of %s epochs done)", resume, saved["global_step"], done, max_epochs)
    if 0 < max_epochs <= done:
        log.warning("%s already holds all %d epochs: nothing is left to train", resume, max_epochs)


def callback_metrics(callbacks: list) -> dict[str, float]:
    """Figures callbacks measure outside Lightning's logging (the inference profile, a dead model's verdict)."""
    return {k: v for cb in callbacks for k, v in getattr(cb, "metrics", {}).items()}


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
            reason = " ".join(str(err.__cause__ or err).split())
            raise ConfigError(f"{section}.{name}", f"{entry._target_} refuses its settings: {reason}") from None
    return objects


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
