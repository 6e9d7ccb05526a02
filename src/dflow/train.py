"""Train a segmentation model: `python -m dflow.train model=dflow_small data=spl loss=focal`.

A thin task over Hydra's composed config: build the data module, the LightningModule, the
callbacks and loggers, fit, test the best checkpoint, and write the final metrics to
`<run dir>/metrics.json`. Returns val Dice, so sweepers can optimise it.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import hydra
import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from dflow.config import config_dir, plain
from dflow.data.datamodule import SegmentationDataModule
from dflow.plugins import PluginError, check_names
from dflow.registry import RegistryError
from dflow.task import SegmentationTask

log = logging.getLogger(__name__)


def resolve_precision(precision: str, accelerator: str = "auto") -> str:
    """`auto`: bf16 autocast where the device computes bf16 natively (CPUs with AMX or AVX-512
    BF16, CUDA GPUs from Ampere on), 16-bit autocast on older GPUs, full fp32 otherwise."""
    if str(precision) != "auto":
        return str(precision)
    if accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available():
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_native_bf16() else "32-true"


def cpu_has_native_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(flag in flags.split() for flag in ("amx_bf16", "avx512_bf16"))


def can_compile(accelerator: str) -> bool:
    """torch.compile's CPU backend builds C++ kernels: without a compiler, say so and run eagerly."""
    on_cuda = accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
    if on_cuda or any(shutil.which(cc) for cc in ("c++", "g++", "clang++", "cl")):
        return True
    log.warning("compile=true but no C++ compiler was found for torch.compile on the CPU: running eagerly")
    return False


def callback_metrics(callbacks: list) -> dict[str, float]:
    """Figures callbacks measure outside Lightning's logging (the inference profile)."""
    return {k: v for cb in callbacks for k, v in getattr(cb, "metrics", {}).items()}


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit (and test) the model the config describes; returns the final metrics."""
    check_names(cfg)  # a name no plugin provides fails here, before any work
    L.seed_everything(cfg.seed, workers=True)
    task = SegmentationTask(model=plain(cfg.model), loss=plain(cfg.loss), optim=plain(cfg.optim))
    if not getattr(task.net, "trainable", True):
        raise ValueError(
            f"model={cfg.model.name} is eval-only (it has nothing to train); "
            f"evaluate it with: python -m dflow.eval model={cfg.model.name}"
        )
    datamodule = SegmentationDataModule(**plain(cfg.data))
    if cfg.get("compile") and can_compile(str(cfg.trainer.get("accelerator", "auto"))):
        # a sweep runs its jobs in one process: without a reset, the compiled graphs of earlier
        # jobs' models count against dynamo's recompile limit and the third job runs eagerly
        torch._dynamo.reset()
        # in place: parameter names, and so checkpoints, stay those of the plain model
        task.net.compile()
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values()]
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values()]
    trainer_kwargs = plain(cfg.trainer)
    trainer_kwargs["precision"] = resolve_precision(
        trainer_kwargs.get("precision", "32-true"), str(trainer_kwargs.get("accelerator", "auto"))
    )
    trainer = L.Trainer(**trainer_kwargs, callbacks=callbacks, logger=loggers or False)

    trainer.fit(task, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    metrics.update(callback_metrics(callbacks))
    if cfg.get("test") and not trainer.fast_dev_run:
        best = next((cb.best_model_path for cb in trainer.checkpoint_callbacks if cb.monitor), "")
        trainer.test(task, datamodule=datamodule, ckpt_path=best or None, weights_only=True)
        metrics.update({k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("test/")})
        metrics.update(callback_metrics(callbacks))
        if best:
            metrics["best_checkpoint"] = best  # type: ignore[assignment]
            best_score = next(cb.best_model_score for cb in trainer.checkpoint_callbacks if cb.monitor)
            metrics["best_val_dice"] = float(best_score)

    if cfg.get("label"):
        metrics["label"] = cfg.label  # type: ignore[assignment]
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    log.info("metrics: %s (written to %s)", metrics, output_dir / "metrics.json")
    return metrics


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def main(cfg: DictConfig) -> float | None:
    try:
        metrics = train(cfg)
    except (PluginError, RegistryError) as err:
        raise SystemExit(f"dflow.train: {err}") from None
    return metrics.get("val/dice")


if __name__ == "__main__":
    main()
