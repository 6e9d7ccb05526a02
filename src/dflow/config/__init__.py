"""Configuration, the lowest layer: where the Hydra configs live, the value schema and a mistyped
override as one line; `dflow.training.validate` checks a composed config against its owners."""

from dflow.config.paths import config_dir, configs_only, model_choice, plain, reading_configs_only, source_checkout

__all__ = ["config_dir", "configs_only", "model_choice", "plain", "reading_configs_only", "source_checkout"]
