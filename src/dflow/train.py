"""Train a segmentation model: `python -m dflow.train model=dflow_small data=spl loss=focal`.

Validate, plan (`dflow.training.plan`), fit, test the best checkpoint, write `metrics.json`.
Returns the best epoch's streaming val Dice, so sweepers optimise what deployment sees. Lightning
is imported only after the config passed its checks, so a mistake fails fast.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from dflow.config import config_dir, model_choice
from dflow.config.overrides import check_command_line
from dflow.errors import UserError, user_errors
from dflow.plugins import check_names
from dflow.training.validate import validate

log = logging.getLogger(__name__)


class TrainingStopped(UserError):
    """Training stopped on a non-finite loss; the message says where and what was kept."""


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit (and test) the model the config describes; returns the final metrics."""
    check(cfg)
    from dflow.training.plan import plan_run

    plan = plan_run(cfg)
    fit(plan, restart(cfg))
    written = Path(cfg.paths.output_dir) / "metrics.json"
    # a finished run restarted (a sweep's restart) trains and logs nothing: the figures it recorded stand
    # over those measured again (its latency, retimed on a machine busy with the sweep's other jobs)
    rerun = plan.resume is not None and not plan.trainer.callback_metrics and written.is_file()
    metrics = {**tested(plan, bool(cfg.get("test"))), **(json.loads(written.read_text()) if rerun else {})}
    if "degenerate" in metrics:
        log.warning(
            "dflow.train: this run trained a dead model: it %s, so its figures say nothing; a lower optim.lr, "
            "loss=dice_focal or the recipes of docs/training.md may train model=%s",
            metrics["degenerate"],
            model_choice(cfg.model),
        )
    if cfg.get("label") is not None:
        metrics["label"] = str(cfg.label)  # type: ignore[assignment]
    if plan.trainer.is_global_zero:  # one metrics.json per run, however many processes trained it
        written.parent.mkdir(parents=True, exist_ok=True)
        written.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
        log.info("metrics: %s (written to %s)", metrics, written)
    return metrics


def check(cfg: DictConfig) -> None:
    """The config checks a run passes before any work: its keys and values, then its registry names."""
    validate(cfg, "train")
    check_names(cfg)  # a name no plugin provides fails here


def precheck(cfg: DictConfig) -> None:
    """`check`, and the checkpoints the run starts from: a single run's command-line check (Hydra makes
    its folder, and rewrites a named run's overrides, only after it)."""
    check(cfg)
    from dflow.training.plan import checked_start

    checked_start(cfg, init=True)


def restart(cfg: DictConfig) -> str:
    """The overrides that resume this run from its last checkpoint: ckpt_path=last looks in the folder
    run_name names, for a sweep's job the sweep's folder (whose name a job's own run_name need not be)."""
    from dflow.training.checkpoints import LAST

    if in_multirun():
        from hydra.core.hydra_config import HydraConfig

        return f"the sweep's command (-m) and run_name={Path(HydraConfig.get().sweep.dir).name} ckpt_path={LAST}"
    return f"run_name={cfg.run_name} ckpt_path={LAST}"


def fit(plan, restart: str) -> None:
    from dflow.training.task import NonFiniteLossError

    try:
        plan.trainer.fit(plan.task, datamodule=plan.datamodule, ckpt_path=str(plan.resume) if plan.resume else None)
    except NonFiniteLossError as err:
        folder = plan.checkpoints
        kept = sorted(p.name for p in folder.glob("*.ckpt")) if folder.is_dir() else []
        where = f"kept in {folder}: {', '.join(kept)}" if kept else "none was written yet"
        raise TrainingStopped(
            f"{err}. Checkpoints {where}; lower optim.lr or trainer.gradient_clip_val and resume with "
            f"{restart}, or set on_nonfinite=skip to skip such batches"
        ) from None


def tested(plan, test: bool) -> dict[str, float]:
    """The fit's final metrics, and with `test` the best checkpoint's test metrics."""
    from dflow.training.plan import callback_metrics

    trainer, callbacks = plan.trainer, plan.callbacks
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    metrics.update(callback_metrics(callbacks))
    chooser = next((cb for cb in trainer.checkpoint_callbacks if cb.monitor), None)
    # None when a resumed run had nothing left to train; kept with test=false too, as sweeps score it
    if chooser is not None and chooser.best_model_score is not None:
        # named after what chose it: best_val_dice_stream by default
        metrics[f"best_{chooser.monitor.replace('/', '_')}"] = float(chooser.best_model_score)
    if test and not trainer.fast_dev_run:
        best = chooser.best_model_path if chooser is not None else ""
        trainer.test(plan.task, datamodule=plan.datamodule, ckpt_path=best or None, weights_only=True)
        metrics.update({k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("test/")})
        metrics.update(callback_metrics(callbacks))
        if best:
            metrics["best_checkpoint"] = best  # type: ignore[assignment]
    if plan.task.on_nonfinite == "skip":
        metrics["train/skipped_steps"] = float(plan.task.skipped_steps)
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
    return sweep_score(metrics)


def sweep_score(metrics: dict[str, float]) -> float | None:
    """What a sweep or search maximises: the streaming val Dice (window Dice where nothing streams)
    of the epoch whose checkpoint was kept where it chose by it, else of the last validation."""
    for key in ("val/dice_stream", "val/dice"):
        best = metrics.get(f"best_{key.replace('/', '_')}")
        if best is not None:
            return best
        if key in metrics:
            return metrics[key]
    return None


def in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def main() -> None:
    # a mistyped override or a refused value: one line, before Hydra's own report and its run folder
    check_command_line("train", check=precheck)
    hydra_main()


if __name__ == "__main__":
    main()
