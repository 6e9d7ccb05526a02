"""What a plugin is: where it was found, what it adds, how loading it went; the entry-point groups."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dflow.errors import UserError
from dflow.registry import REGISTRIES, Registry

PLUGIN_PATH_VARIABLE = "DFLOW_PLUGIN_PATH"
CONFIGS_GROUP = "dflow.configs"
GROUPS: dict[str, Registry] = {registry.entry_point_group: registry for registry in REGISTRIES}
SKIPPED_MODULES = {"conftest", "setup", "conf", "tests", "test"}
BUILT_IN_MODULES = (
    "dflow.cells",
    "dflow.models",
    "dflow.losses",
    "dflow.colour",
    "dflow.data.folder",
    "dflow.data.smd",
)


class PluginError(UserError, ValueError):
    """A plugin that cannot be used, or a config that names something no plugin provides."""


@dataclass
class Plugin:
    """One plugin as found: where, what it registered, which configs it adds, and how it went."""

    name: str
    route: str  # "package" (entry points of an installed distribution) or "local" (a folder)
    location: str  # the site folder the package is installed in, or the plugin folder
    version: str | None = None
    status: str = "loaded"  # loaded | failed | skipped
    error: str | None = None  # one line: what went wrong and what to do
    details: str | None = None  # the traceback, for `python -m dflow.plugins --traceback`
    items: list[tuple[str, str]] = field(default_factory=list)  # (kind, name)
    config_dir: Path | None = None
    configs: list[tuple[str, str]] = field(default_factory=list)  # (group, option)
    adds_configs: bool = False  # whether config_dir is on Hydra's search path
    # how to load it: (group, name, value, load) entry points; or modules to import from `root`
    entries: list[tuple[str, str, str, Callable[[], Any]]] = field(default_factory=list, repr=False)
    modules: list[str] = field(default_factory=list, repr=False)
    root: Path | None = field(default=None, repr=False)

    @property
    def origin(self) -> str:
        """How registry entries of this plugin name their origin."""
        if self.route == "package":
            return f"package {self.name} {self.version}"
        return f"local plugin {self.location}"

    def fail(self, error: str, details: str | None = None) -> None:
        self.status, self.error, self.details = "failed", error, details
