"""Loading plugins once per process, rolling back one that fails, and the config folders they add."""

from __future__ import annotations

import importlib
import inspect
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dflow.config import config_dir, reading_configs_only
from dflow.plugins.configs import builtin_configs, check_configs
from dflow.plugins.discovery import discover, import_from
from dflow.plugins.plugin import BUILT_IN_MODULES, GROUPS, Plugin, PluginError
from dflow.registry import REGISTRIES, NameClashError, Registry, registering_as

_plugins: list[Plugin] | None = None
_loading = False


def load_plugins() -> list[Plugin]:
    """Find and load every plugin, once per process; returns what was found (loaded or not)."""
    global _plugins, _loading
    if _plugins is not None or _loading:
        return _plugins or []
    _loading = True
    try:
        for module in BUILT_IN_MODULES:  # built-ins first: a clash is then blamed on the plugin
            importlib.import_module(module)
        found = discover()
        taken = builtin_configs()
        for plugin in found:
            if plugin.status == "loaded":
                _load(plugin, taken)
        _plugins = found
    finally:
        _loading = False
    return _plugins


def failed_plugins() -> list[Plugin]:
    found = _configs_checked() if _plugins is None and reading_configs_only() else _plugins
    return [p for p in (found or []) if p.status == "failed"]


def plugin_config_dirs() -> list[tuple[str, Path]]:
    """(plugin name, folder) for each plugin whose configs go on Hydra's search path."""
    if _plugins is None and reading_configs_only():
        return [(p.name, p.config_dir) for p in _configs_checked() if p.status == "loaded" and p.config_dir]
    return [(p.name, p.config_dir) for p in load_plugins() if p.adds_configs and p.config_dir is not None]


def _configs_checked() -> list[Plugin]:
    """The plugins found, in loading order, those whose configs fail their checks failed; none loaded."""
    taken = builtin_configs()
    found = discover()
    for plugin in found:
        if plugin.status != "loaded" or plugin.config_dir is None:
            continue
        problem = check_configs(plugin, taken)
        if problem:
            plugin.fail(problem)
        else:
            taken.update({key: f"plugin {plugin.name} ({plugin.location})" for key in plugin.configs})
    return found


def config_source(group: str, option: str) -> tuple[str, Plugin | None]:
    """Where config `group=option` comes from: (description, the plugin that adds it or None)."""
    for plugin in load_plugins():
        if plugin.adds_configs and (group, option) in plugin.configs:
            return f"plugin {plugin.name} ({plugin.config_dir / group / (option + '.yaml')})", plugin
    return f"dflow's conf/{group}/{option}.yaml", None


def _config_folders() -> list[Path]:
    """dflow's config folder, then the plugins' (Hydra's search order)."""
    return [config_dir(), *(folder for _, folder in plugin_config_dirs())]


def find_config(group: str, option: str) -> Path | None:
    """The file of config `group=option`, built-in first, then the plugins'."""
    for folder in _config_folders():
        path = folder / group / f"{option}.yaml"
        if path.is_file():
            return path
    return None


def config_options(group: str) -> list[str]:
    return sorted({path.stem for folder in _config_folders() for path in (folder / group).glob("*.yaml")})


def _load(plugin: Plugin, taken: dict[tuple[str, str], str]) -> None:
    """Import a plugin's code and register its items; on any failure, undo what it registered."""
    problem = check_configs(plugin, taken)
    if problem:
        plugin.fail(problem)
        return
    snapshots = [registry.snapshot() for registry in REGISTRIES]
    try:
        with registering_as(plugin.origin):
            for module_name in plugin.modules:
                import_from(module_name, plugin.root)
            for group, name, value, load in plugin.entries:
                _register_entry(GROUPS[group], group, name, value, load)
        plugin.items = [
            (r.kind, n)
            for r, (items, _) in zip(REGISTRIES, snapshots, strict=True)
            for n in sorted(r.held().keys() - items)
        ]
        _check_kinds(plugin)
    except Exception as err:  # noqa: BLE001  any error in a plugin's code must not stop dflow
        for registry, snapshot in zip(REGISTRIES, snapshots, strict=True):
            registry.restore(snapshot)
        plugin.items = []
        plugin.fail(_explain(err, plugin), traceback.format_exc())
    # a failed plugin's configs go on the search path too: choosing one then says why its item is missing
    plugin.adds_configs = plugin.config_dir is not None
    if plugin.adds_configs and plugin.status == "loaded":
        taken.update({key: f"plugin {plugin.name} ({plugin.location})" for key in plugin.configs})


def _register_entry(registry: Registry, group: str, name: str, value: str, load: Callable[[], Any]) -> None:
    obj = load()
    if not inspect.ismodule(obj):
        registry.register(name, obj)  # the object its own module registered already is no clash
    elif name not in registry.held():
        raise PluginError(
            f"entry point {group}: {name} = {value!r} is a module that registers no {registry.kind} "
            f"'{name}'; point it at the object ('module:Class') instead"
        )


def _check_kinds(plugin: Plugin) -> None:
    from dflow.cells.base import RecurrentCell
    from dflow.colour import ColourSpace
    from dflow.data.clips import ClipDataset
    from dflow.models.base import SegmentationModel

    # each kind's base class, which declares its contract, and the words that say so
    bases = {
        "cell": ("cell", RecurrentCell, "dflow.cells.RecurrentCell", ""),
        "model": (
            "model",
            SegmentationModel,
            "dflow.models.SegmentationModel",
            " (or RecurrentModel for a model with a state), which declares the model contract",
        ),
        "colour": (
            "colour",
            ColourSpace,
            "dflow.colour.ColourSpace",
            ", which declares the channels a model's first layer reads",
        ),
        "dataset": ("data set", ClipDataset, "dflow.data.clips.ClipDataset", ", which declares the data-set contract"),
    }
    registries = {r.kind: r for r in REGISTRIES}
    for kind, name in plugin.items:
        obj = registries[kind].held()[name]
        what = getattr(obj, "__qualname__", None) or repr(obj)
        if kind in bases and not (inspect.isclass(obj) and issubclass(obj, bases[kind][1])):
            label, _, base, why = bases[kind]
            raise PluginError(f"{label} '{name}' ({what}) must be a class that subclasses {base}{why}")


def _explain(err: Exception, plugin: Plugin) -> str:
    text = " ".join(str(err).split())
    if isinstance(err, (NameClashError, PluginError)):
        return text
    frame = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    at = f" at {frame.filename}:{frame.lineno}" if frame else ""
    return f"{type(err).__name__}: {text}{at}; fix the plugin's code (python -m dflow.plugins --traceback shows it all)"
