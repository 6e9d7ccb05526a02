"""Plugins: cells, models (flow compositions), losses, data sets and colour spaces from outside dflow.

Two routes, both run before Hydra composes a config, so a plugin's config files become options
(`cell=convgru`) like the built-in ones:

* **Installed packages**, through entry points. A package declares what it adds in its
  `pyproject.toml`:

      [project.entry-points."dflow.cells"]
      convgru = "dflow_convgru.cell:ConvGRU"        # registered as cell 'convgru'
      [project.entry-points."dflow.configs"]
      convgru = "dflow_convgru.conf"                # a folder of config groups: cell/convgru.yaml

  The groups are `dflow.cells`, `dflow.models`, `dflow.losses`, `dflow.datasets`, `dflow.colours`
  (each entry: name = "module:object") and `dflow.configs` (name = "package.folder").

* **Local folders**: `plugins/` at the top of a dflow checkout, `plugins/` in the working
  directory, and the folders listed in `DFLOW_PLUGIN_PATH` (separated by `os.pathsep`). Each is a
  plugin folder or a folder of plugin folders. A plugin folder is either
    - a package project (it has a `pyproject.toml`): its entry points are read from that file and
      loaded from `src/` (or the folder itself), exactly as if it were installed; or
    - a plain folder: every module in it (`*.py` except `_*`, `test_*`, `conftest.py`, `setup.py`,
      and packages with an `__init__.py`) is imported, so its `@CELLS.register(...)` lines run, and
      its `conf/` folder, when there is one, adds config groups.

A plugin that fails (an import error, a name or config that clashes with one already there, a
config file that is not valid or lacks its group's `# @package` line) is rolled back, reported
with where it was found and what to do, and does not stop commands that do not need it.
`python -m dflow.plugins` lists everything registered with its origin.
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
