"""Plugins: cells, models (flow compositions), losses, data sets and colour spaces from outside dflow.

Loaded before Hydra composes a config, so a plugin's config files become options like the built-in
ones. A plugin that fails is rolled back and reported, and stops only the commands that need it.
Where plugins are found: docs/plugins.md#where-plugins-are-found.
"""

from dflow.plugins.loading import (
    config_options,
    config_source,
    failed_plugins,
    find_config,
    load_plugins,
    plugin_config_dirs,
)
from dflow.plugins.names import check_names, describe
from dflow.plugins.plugin import PLUGIN_PATH_VARIABLE, Plugin, PluginError

__all__ = [
    "PLUGIN_PATH_VARIABLE",
    "Plugin",
    "PluginError",
    "check_names",
    "config_options",
    "config_source",
    "describe",
    "failed_plugins",
    "find_config",
    "load_plugins",
    "plugin_config_dirs",
]
