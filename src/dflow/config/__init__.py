"""Configuration: where the Hydra configs live, command-line overrides, and checking a composed config.

- `paths`: the `conf/` folder (`config_dir`) and composed configs as plain values (`plain`);
- `overrides`: a mistyped command-line override as one line, before torch is imported;
- `validate`: a composed config checked against the classes that take it, before any work.
"""

from dflow.config.paths import config_dir, plain, source_checkout

__all__ = ["config_dir", "plain", "source_checkout"]
