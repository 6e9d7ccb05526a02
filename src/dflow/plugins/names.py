"""Checking the names a composed config uses against the registries, and describing what is registered."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from typing import Any

import yaml

from dflow.plugins.discovery import local_plugin_paths
from dflow.plugins.loading import config_source, failed_plugins, find_config, load_plugins
from dflow.plugins.plugin import CONFIGS_GROUP, GROUPS, Plugin, PluginError
from dflow.registry import CELLS, COLOURS, DATASETS, LOSSES, MODELS, REGISTRIES, Registry

_warned: set[str] = set()  # the failed plugins a warning named already (train checks before Hydra and in its job)


def _choices() -> dict[str, str]:
    """{config group: the option Hydra chose}, empty outside a Hydra job."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return {}
    return {g: str(v) for g, v in HydraConfig.get().runtime.choices.items() if v not in (None, "null")}


def check_names(cfg: Any) -> None:
    """Every registry name a composed train/eval config uses must be registered; otherwise a
    PluginError says which config named it, where that config came from, and what to do."""
    load_plugins()
    model = cfg.get("model") or {}
    wanted: list[tuple[Registry, Any, str]] = [(MODELS, model.get("name"), "model")]
    cell = model.get("cell") or {}
    if cell.get("name"):
        wanted.append((CELLS, cell.get("name"), "cell"))
    wanted += [(COLOURS, colour, "model") for colour in (model.get("colours") or [])]  # the model config names it
    wanted.append((COLOURS, (cfg.get("quality") or {}).get("features"), "quality"))  # dflow.eval's silhouette
    loss = cfg.get("loss") or {}
    if loss.get("name"):
        wanted.append((LOSSES, loss["name"], "loss"))
    wanted += [(LOSSES, term.get("name"), "loss") for term in (loss.get("terms") or []) if isinstance(term, Mapping)]
    if cfg.get("data") and cfg.data.get("name"):
        wanted.append((DATASETS, cfg.data.name, "data"))
    for registry, name, group in wanted:
        if name is None or name in registry.held():
            continue
        option = _choices().get(group) or (str(name) if registry is not COLOURS else None)
        path = find_config(group, option) if option is not None else None
        message = f"{registry.kind} '{name}' is not registered"
        config = (yaml.safe_load(path.read_text()) or {}) if path is not None else {}
        # blame the chosen config only when it is the one that names this item
        if name == config.get("name") or (registry is COLOURS and name in (config.get("colours") or [])):
            where, plugin = config_source(group, option)
            message += f"; config {group}={option} ({where}) names it"
            if plugin is not None and plugin.status == "failed":
                raise PluginError(
                    f"{message}, but plugin {plugin.name} ({plugin.location}) failed to load: {plugin.error}"
                )
            if plugin is not None:
                registers = ", ".join(f"{k} {n}" for k, n in plugin.items) or "nothing"
                raise PluginError(
                    f"{message}, but the plugin registers {registers}; make the config's name match the registered one"
                )
        raise PluginError(registry.unknown_message(name))
    # a failed plugin's config may name a registered item (a clash with a built-in): it must not run that one instead
    for group, option in _choices().items():
        where, plugin = config_source(group, option)
        if plugin is not None and plugin.status == "failed":
            raise PluginError(f"config {group}={option} comes from {where}, which failed to load: {plugin.error}")
    # the command goes on without the plugins that failed: one line each on stderr, whatever the
    # command's logging (one it needs stopped it above, in its own line)
    for plugin in failed_plugins():
        if plugin.location not in _warned:
            _warned.add(plugin.location)
            print(f"dflow plugin {plugin.name} ({plugin.location}) failed to load: {plugin.error}", file=sys.stderr)


def describe(plugins_: Iterable[Plugin] | None = None) -> dict[str, Any]:
    """Everything registered and every plugin found, as plain values (`dflow.plugins --json`)."""
    found = list(plugins_ if plugins_ is not None else load_plugins())
    return {
        # keyed by the plural of the entry-point group: cells, models, losses, datasets, colours
        "registered": {r.entry_point_group.split(".")[1]: {n: r.origin(n) for n in r.names()} for r in REGISTRIES},
        "plugins": [
            {
                "name": p.name,
                "route": p.route,
                "location": p.location,
                "version": p.version,
                "status": p.status,
                "error": p.error,
                "items": [f"{k} {n}" for k, n in p.items],
                "config_dir": str(p.config_dir) if p.config_dir else None,
                "configs": [f"{g}={o}" if g else o for g, o in p.configs],
            }
            for p in found
        ],
        "searched": {
            "entry_point_groups": [*GROUPS, CONFIGS_GROUP],
            "folders": [str(p) for p in local_plugin_paths()],
        },
    }
