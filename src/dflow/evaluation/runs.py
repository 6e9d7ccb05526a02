"""Run folders of dflow.train (their layout: docs/training.md), as dflow.eval and dflow.report find them."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import yaml

log = logging.getLogger(__name__)


def read_metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


def train_runs(folder: Path) -> list[Path]:
    """Folders under `folder` (itself included) whose metrics.json is a training run's, in name order.
    (dflow.eval writes a metrics.json too, keyed by model: that is no training run.)"""
    found = []
    for metrics_file in sorted(Path(folder).rglob("metrics.json")):
        try:
            metrics = json.loads(metrics_file.read_text())
        except (OSError, json.JSONDecodeError):
            log.warning("skipping %s: not readable JSON", metrics_file)
            continue
        if isinstance(metrics, dict) and "models" not in metrics:
            found.append(metrics_file.parent)
    return found


def resolved_run_data(run_dir: Path) -> dict:
    """The run's `data` section with its interpolations resolved (`${data.smoke_synthetic}`,
    `${paths.cache_dir}`), as the run itself read them; {} without a config."""
    from omegaconf import OmegaConf

    path = Path(run_dir) / ".hydra" / "config.yaml"
    if not path.is_file():
        return {}
    cfg = OmegaConf.load(path)
    if "paths" in cfg:
        cfg.paths.output_dir = str(run_dir)  # the only value that needs Hydra's runtime
    return OmegaConf.to_container(cfg.data, resolve=True) if "data" in cfg else {}


def overrides_of(run_dir: Path, leave_out: tuple[str, ...] = ("hydra.", "paths.")) -> list[str]:
    """The run's command-line overrides (and a sweep's own), less those starting with `leave_out`."""
    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return []
    return [o for o in (yaml.safe_load(path.read_text()) or []) if not o.startswith(leave_out)]


def run_model(run_dir: Path) -> str | None:
    """The model config a dflow.train run chose (`model=<name>`, Hydra's runtime choice), or None."""
    path = Path(run_dir) / ".hydra" / "hydra.yaml"
    if not path.is_file():
        return None
    hydra = (yaml.safe_load(path.read_text()) or {}).get("hydra") or {}
    return ((hydra.get("runtime") or {}).get("choices") or {}).get("model")


def run_label(run_dir: Path) -> str:
    """The run's `label` (experiments set one), else its command-line overrides, else its folder name."""
    if (run_dir / "metrics.json").is_file() and (label := read_metrics(run_dir).get("label")):
        return str(label)
    shown = overrides_of(run_dir, ("hydra.", "paths.", "debug="))
    return " ".join(shown) if shown else run_dir.name


def best_checkpoint(run_dir: Path) -> Path | None:
    """The run's best checkpoint (found under the run folder if the folder was moved), or None."""
    best = read_metrics(run_dir).get("best_checkpoint")
    if not best:
        return None
    found = (Path(best), run_dir / "checkpoints" / Path(best).name)  # where it was written, else where it moved to
    return next((path for path in found if path.is_file()), None)


def run_datamodule(run_dir: Path):
    """The data module of a dflow.train run, built from its `.hydra/config.yaml` (its paths
    resolved here, relative to this working directory as the run's were); None without one."""
    from dflow.data.datamodule import SegmentationDataModule

    data = resolved_run_data(run_dir)
    return SegmentationDataModule(**data) if data else None


def run_training_sequences(checkpoint: Path) -> list | None:
    """The training split's sequences of the run a checkpoint of dflow.train is in
    (<run>/checkpoints/<name>.ckpt); None where that folder holds no run config."""
    datamodule = run_datamodule(Path(checkpoint).parent.parent)
    return None if datamodule is None else datamodule.dataset("train").sequences
