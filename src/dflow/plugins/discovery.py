"""Finding plugins, nothing imported: installed packages' entry points and local plugin folders."""

from __future__ import annotations

import importlib
import importlib.metadata as metadata
import importlib.util
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from dflow.config import source_checkout
from dflow.plugins.plugin import CONFIGS_GROUP, GROUPS, PLUGIN_PATH_VARIABLE, SKIPPED_MODULES, Plugin


def local_plugin_paths() -> list[Path]:
    """The folders searched for local plugins, in order."""
    paths: list[Path] = []
    checkout = source_checkout()
    for folder in ([checkout / "plugins"] if checkout else []) + [Path.cwd() / "plugins"]:
        if folder.is_dir() and folder.resolve() not in [p.resolve() for p in paths]:
            paths.append(folder)
    for entry in os.environ.get(PLUGIN_PATH_VARIABLE, "").split(os.pathsep):
        if entry.strip():
            paths.append(Path(entry.strip()).expanduser())
    return paths


def discover() -> list[Plugin]:
    """Every plugin found, installed packages first, in loading order; nothing imported."""
    packages = _package_plugins()
    return [*packages, *_local_plugins({_normalise(p.name) for p in packages})]


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _package_plugins() -> list[Plugin]:
    """One Plugin per installed distribution that declares dflow entry points."""
    by_dist: dict[str, list[metadata.EntryPoint]] = {}
    for group in [*GROUPS, CONFIGS_GROUP]:
        for ep in metadata.entry_points(group=group):
            by_dist.setdefault(ep.dist.name if ep.dist is not None else ep.module.split(".")[0], []).append(ep)
    found = []
    for name, points in sorted(by_dist.items(), key=lambda item: _normalise(item[0])):
        dist = points[-1].dist
        place, version = (str(dist.locate_file("")), dist.version) if dist is not None else ("?", "?")
        plugin = Plugin(name=name, route="package", location=place, version=version)
        plugin.entries = [(ep.group, ep.name, ep.value, ep.load) for ep in points if ep.group in GROUPS]
        configs = [ep for ep in points if ep.group == CONFIGS_GROUP]
        try:
            plugin.config_dir = _package_folder(configs[0].value) if configs else None
        except (ImportError, ValueError) as err:
            plugin.fail(f"its {CONFIGS_GROUP} entry {configs[0].value!r} does not name a folder ({err}); fix the entry")
        found.append(plugin)
    return found


def _package_folder(dotted: str) -> Path:
    """The folder a dotted name `package.sub.folder` points at, found without importing anything
    (a plugin's code runs only in `_load`, where its failures are caught and rolled back)."""
    top, *rest = dotted.strip().split(".")
    spec = importlib.util.find_spec(top)
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(f"no installed package {top!r}")
    return Path(list(spec.submodule_search_locations)[0]).joinpath(*rest)


def _is_plugin_folder(folder: Path) -> bool:
    return (folder / "pyproject.toml").is_file() or (folder / "conf").is_dir() or bool(_plain_modules(folder))


def _plain_modules(folder: Path) -> list[str]:
    names = []
    for path in sorted(folder.iterdir()):
        if path.name.startswith(("_", ".")) or path.stem in SKIPPED_MODULES or path.name.startswith("test_"):
            continue
        if path.suffix == ".py" and path.is_file():
            names.append(path.stem)
        elif path.is_dir() and (path / "__init__.py").is_file():
            names.append(path.name)
    return names


def _local_plugins(installed: set[str]) -> list[Plugin]:
    found: list[Plugin] = []
    for entry in local_plugin_paths():
        if not entry.is_dir():
            where = f"{PLUGIN_PATH_VARIABLE} entry {entry}"
            plugin = Plugin(name=entry.name or str(entry), route="local", location=str(entry))
            plugin.fail(f"{where} is not a folder; fix the path or remove it from {PLUGIN_PATH_VARIABLE}")
            found.append(plugin)
            continue
        folders = (
            [entry]
            if _is_plugin_folder(entry)
            else [d for d in sorted(entry.iterdir()) if d.is_dir() and _is_plugin_folder(d)]
        )
        for folder in folders:
            if any(Path(p.location) == folder.resolve() for p in found if p.route == "local"):
                continue  # the same folder reached twice (plugins/ and DFLOW_PLUGIN_PATH)
            found.append(_local_plugin(folder.resolve(), installed))
    return found


def _local_plugin(folder: Path, installed: set[str]) -> Plugin:
    pyproject = folder / "pyproject.toml"
    if not pyproject.is_file():
        plugin = Plugin(name=folder.name, route="local", location=str(folder), root=folder)
        plugin.modules = _plain_modules(folder)
        plugin.config_dir = folder / "conf" if (folder / "conf").is_dir() else None
        return plugin
    plugin = Plugin(name=folder.name, route="local", location=str(folder))
    try:
        project = tomllib.loads(pyproject.read_text()).get("project", {})
    except tomllib.TOMLDecodeError as err:
        plugin.fail(f"{pyproject} is not valid TOML ({err}); fix the file")
        return plugin
    plugin.name = project.get("name", folder.name)
    plugin.version = project.get("version")
    if _normalise(plugin.name) in installed:
        plugin.status = "skipped"
        plugin.error = f"package {plugin.name} is installed; its installed entry points are used instead of this folder"
        return plugin
    root = folder / "src" if (folder / "src").is_dir() else folder
    points = project.get("entry-points", {})
    entries = [
        (group, name, value, _loader(value, root)) for group in GROUPS for name, value in points.get(group, {}).items()
    ]
    plugin.root, plugin.entries = root, entries
    configs = points.get(CONFIGS_GROUP, {})
    if configs:
        plugin.config_dir = root.joinpath(*next(iter(configs.values())).split("."))
    elif (folder / "conf").is_dir():
        plugin.config_dir = folder / "conf"
    if not entries and not plugin.config_dir:
        plugin.fail(
            f'{pyproject} declares no dflow entry points; add e.g. [project.entry-points."dflow.cells"] '
            'mycell = "mypackage.cell:MyCell"'
        )
    return plugin


def _loader(value: str, root: Path) -> Callable[[], Any]:
    """What an entry point's load() does, for an entry point read from a local pyproject.toml."""

    def load() -> Any:
        module_name, _, attr = value.partition(":")
        obj: Any = import_from(module_name.strip(), root)
        for part in filter(None, attr.strip().split(".")):
            obj = getattr(obj, part)
        return obj

    return load


def import_from(module_name: str, root: Path) -> Any:
    """Import `module_name` and make sure it is the one under `root`, not a namesake elsewhere."""
    if str(root) not in sys.path:
        sys.path.append(str(root))
    module = importlib.import_module(module_name)
    top = sys.modules[module_name.split(".")[0]]
    where = getattr(top, "__file__", None) or next(iter(getattr(top, "__path__", [])), None)
    if where is not None and root.resolve() not in Path(where).resolve().parents:
        raise ImportError(f"the module name '{top.__name__}' is already taken by {where}; rename the plugin's module")
    return module
