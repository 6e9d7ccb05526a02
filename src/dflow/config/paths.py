"""Where the Hydra configs live, and turning composed configs into plain values."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

_PACKAGE_DIR = Path(__file__).resolve().parents[1]  # src/dflow, or dflow/ in an installed wheel
_configs_only: ContextVar[bool] = ContextVar("dflow_configs_only", default=False)


@contextmanager
def configs_only() -> Iterator[None]:
    """Within it, the plugins' config folders are found without importing their code (or torch),
    so a command line is checked in a fraction of a second (`dflow.config.overrides`)."""
    token = _configs_only.set(True)
    try:
        yield
    finally:
        _configs_only.reset(token)


def reading_configs_only() -> bool:
    return _configs_only.get()


def config_dir() -> Path:
    """The `conf/` folder: inside an installed wheel, or at the top of a source checkout."""
    for candidate in (_PACKAGE_DIR / "conf", _PACKAGE_DIR.parents[1] / "conf"):
        if (candidate / "train.yaml").is_file():
            return candidate
    raise FileNotFoundError(
        f"dflow's configs are missing: looked for train.yaml in {_PACKAGE_DIR / 'conf'} and "
        f"{_PACKAGE_DIR.parents[1] / 'conf'}; reinstall dflow (pip install -e .)"
    )


def source_checkout() -> Path | None:
    """The top of the dflow source checkout this package runs from, or None for an installed wheel."""
    root = _PACKAGE_DIR.parents[1]
    pyproject = root / "pyproject.toml"
    if pyproject.is_file() and (root / "src" / "dflow").is_dir() and 'name = "dflow"' in pyproject.read_text():
        return root
    return None


def plain(cfg: DictConfig | dict | None) -> dict[str, Any]:
    """A resolved config node as plain dicts, lists, strings and numbers (safe in checkpoints)."""
    if cfg is None:
        return {}
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)


def model_choice(model: Any) -> str:
    """The model config the run chose (model=dflow_small) where Hydra composed it, else its builder's `name`."""
    from hydra.core.hydra_config import HydraConfig

    choice = HydraConfig.get().runtime.choices.get("model") if HydraConfig.initialized() else None
    return str(choice or model["name"])
