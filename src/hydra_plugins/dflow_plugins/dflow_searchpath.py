"""Puts the config folders of dflow's plugins on Hydra's search path, so their files are options.

Hydra finds this class in the `hydra_plugins` namespace package and calls it for every app before
composing; it acts only when the app's configs are dflow's own. Plugins are loaded here (once per
process), so `cell=convgru` resolves on the command line, in `--help` and in multirun sweeps.
"""

from __future__ import annotations

from pathlib import Path

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin


class DflowPluginSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        from dflow.config import config_dir

        ours = config_dir().resolve()
        # the primary folder shows as a plain path or as file://path; pkg:// and the like are not ours
        folders = [(e.path or "").removeprefix("file://") for e in search_path.get_path()]
        if not any("://" not in f and f and Path(f).resolve() == ours for f in folders):
            return
        from dflow.plugins import plugin_config_dirs

        for name, folder in plugin_config_dirs():
            search_path.append(provider=f"dflow-plugin:{name}", path=f"file://{folder}")
