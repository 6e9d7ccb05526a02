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

from __future__ import annotations

import importlib
import importlib.metadata as metadata
import importlib.util
import inspect
import logging
import os
import re
import sys
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from dflow.config import config_dir, source_checkout
from dflow.registry import CELLS, COLOURS, DATASETS, LOSSES, MODELS, REGISTRIES, Registry, registering_as

log = logging.getLogger(__name__)

PLUGIN_PATH_VARIABLE = "DFLOW_PLUGIN_PATH"
CONFIGS_GROUP = "dflow.configs"
# entry-point group -> registry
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


class PluginError(ValueError):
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


_plugins: list[Plugin] | None = None
_loading = False


def load_plugins(*, warn: bool = True) -> list[Plugin]:
    """Find and load every plugin, once per process; returns what was found (loaded or not)."""
    global _plugins, _loading
    if _plugins is not None or _loading:
        return _plugins or []
    _loading = True
    try:
        for module in BUILT_IN_MODULES:  # built-ins first: a clash is then blamed on the plugin
            importlib.import_module(module)
        found = _discover()
        taken = builtin_configs()
        for plugin in found:
            if plugin.status == "loaded":
                _load(plugin, taken)
        _plugins = found
    finally:
        _loading = False
    if warn:
        for plugin in failed_plugins():
            log.warning("dflow plugin %s (%s) failed to load: %s", plugin.name, plugin.location, plugin.error)
    return _plugins


def failed_plugins() -> list[Plugin]:
    return [p for p in (_plugins or []) if p.status == "failed"]


_configs_only = False


@contextmanager
def configs_only() -> Iterator[None]:
    """Within it, plugin_config_dirs() finds the plugins' config folders without importing their
    code (or torch): `dflow.config.overrides` checks a command line this way in a fraction of a second. The
    folders are those loading would put on the search path, which keeps a plugin's configs there
    even when its code fails to import."""
    global _configs_only
    before, _configs_only = _configs_only, True
    try:
        yield
    finally:
        _configs_only = before


def plugin_config_dirs() -> list[tuple[str, Path]]:
    """(plugin name, folder) for each plugin whose configs go on Hydra's search path."""
    if _plugins is None and _configs_only:
        return [(p.name, p.config_dir) for p in _plugins_with_configs()]
    return [(p.name, p.config_dir) for p in load_plugins() if p.adds_configs and p.config_dir is not None]


def _plugins_with_configs() -> list[Plugin]:
    """The plugins found whose configs pass their checks, in loading order, none of them loaded."""
    taken = builtin_configs()
    found = []
    for plugin in _discover():
        if plugin.status != "loaded" or plugin.config_dir is None or _check_configs(plugin, taken):
            continue
        taken.update({key: f"plugin {plugin.name} ({plugin.location})" for key in plugin.configs})
        found.append(plugin)
    return found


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


# --- configs ---------------------------------------------------------------------------------------


def config_files(folder: Path) -> list[tuple[str, str, Path]]:
    """(group, option, file) for every YAML file under a config folder (nested groups as a/b)."""
    found = []
    for path in sorted(folder.rglob("*.yaml")):
        group = path.parent.relative_to(folder).as_posix()
        found.append(("" if group == "." else group, path.stem, path))
    return found


def builtin_configs() -> dict[tuple[str, str], str]:
    """(group, option) -> where it comes from, for dflow's own configs."""
    return {(g, o): f"dflow's {p}" for g, o, p in config_files(config_dir())}


def package_header(path: Path) -> str | None:
    """The `# @package X` line of a config file's leading comments, if any."""
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            break
        match = re.match(r"#\s*@package\s+(\S+)", stripped)
        if match:
            return match.group(1)
    return None


def group_headers() -> dict[str, str]:
    """For each built-in config group whose files all share one `# @package` line, that line."""
    seen: dict[str, set[str | None]] = {}
    for group, _, path in config_files(config_dir()):
        seen.setdefault(group, set()).add(package_header(path))
    return {group: next(iter(h)) for group, h in seen.items() if len(h) == 1 and None not in h}


def config_source(group: str, option: str) -> tuple[str, Plugin | None]:
    """Where config `group=option` comes from: (description, the plugin that adds it or None)."""
    for plugin in load_plugins():
        if plugin.adds_configs and (group, option) in plugin.configs:
            return f"plugin {plugin.name} ({plugin.config_dir / group / (option + '.yaml')})", plugin
    return f"dflow's conf/{group}/{option}.yaml", None


def find_config(group: str, option: str) -> Path | None:
    """The file of config `group=option`, built-in first, then the plugins' (Hydra's order)."""
    for folder in [config_dir()] + [path for _, path in plugin_config_dirs()]:
        path = folder / group / f"{option}.yaml"
        if path.is_file():
            return path
    return None


def config_options(group: str) -> list[str]:
    return sorted(
        {
            p.stem
            for folder in [config_dir()] + [d for _, d in plugin_config_dirs()]
            for p in (folder / group).glob("*.yaml")
        }
    )


def _check_configs(plugin: Plugin, taken: dict[tuple[str, str], str]) -> str | None:
    """Why the plugin's configs cannot be added (None when they can); fills `plugin.configs`."""
    if plugin.config_dir is None:
        return None
    if not plugin.config_dir.is_dir():
        return f"its config folder {plugin.config_dir} does not exist; create it or drop the dflow.configs entry"
    headers = group_headers()
    for group, option, path in config_files(plugin.config_dir):
        plugin.configs.append((group, option))
        try:
            yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            return f"config {path} is not valid YAML ({' '.join(str(err).split())}); fix the file"
        wanted = headers.get(group)
        if wanted and package_header(path) != wanted:
            return (
                f"config {path} lacks the line '# @package {wanted}' that every {group} config starts with "
                f"(without it its keys land in the wrong place); add it as the file's first line"
            )
        if (group, option) in taken:
            return (
                f"config {group}={option} ({path}) clashes with {taken[(group, option)]}; "
                "rename the plugin's file (and its option) or remove one of the two plugins"
            )
    return None


# --- discovery ------------------------------------------------------------------------------------


def _discover() -> list[Plugin]:
    """Every plugin found, installed packages first, in loading order; nothing imported."""
    packages = _package_plugins()
    return [*packages, *_local_plugins({_normalise(p.name) for p in packages})]


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _package_plugins() -> list[Plugin]:
    """One Plugin per installed distribution that declares dflow entry points."""
    by_dist: dict[str, list[metadata.EntryPoint]] = {}
    versions: dict[str, str] = {}
    places: dict[str, str] = {}
    for group in [*GROUPS, CONFIGS_GROUP]:
        for ep in metadata.entry_points(group=group):
            dist = ep.dist.name if ep.dist is not None else ep.module.split(".")[0]
            by_dist.setdefault(dist, []).append(ep)
            versions[dist] = ep.dist.version if ep.dist is not None else "?"
            places[dist] = str(ep.dist.locate_file("")) if ep.dist is not None else "?"
    found = []
    for dist in sorted(by_dist, key=_normalise):
        plugin = Plugin(name=dist, route="package", location=places[dist], version=versions[dist])
        plugin.entries = [(ep.group, ep.name, ep.value, ep.load) for ep in by_dist[dist] if ep.group in GROUPS]
        configs = [ep for ep in by_dist[dist] if ep.group == CONFIGS_GROUP]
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
    entries = []
    for group in GROUPS:
        for name, value in points.get(group, {}).items():
            entries.append((group, name, value, _loader(value, root)))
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
        obj: Any = _import_from(module_name.strip(), root)
        for part in filter(None, attr.strip().split(".")):
            obj = getattr(obj, part)
        return obj

    return load


def _import_from(module_name: str, root: Path) -> Any:
    """Import `module_name` and make sure it is the one under `root`, not a namesake elsewhere."""
    if str(root) not in sys.path:
        sys.path.append(str(root))
    module = importlib.import_module(module_name)
    top = sys.modules[module_name.split(".")[0]]
    where = getattr(top, "__file__", None) or next(iter(getattr(top, "__path__", [])), None)
    if where is not None and root.resolve() not in Path(where).resolve().parents:
        raise ImportError(f"the module name '{top.__name__}' is already taken by {where}; rename the plugin's module")
    return module


# --- loading --------------------------------------------------------------------------------------


def _load(plugin: Plugin, taken: dict[tuple[str, str], str]) -> None:
    """Import a plugin's code and register its items; on any failure, undo what it registered."""
    problem = _check_configs(plugin, taken)
    if problem:
        plugin.fail(problem)
        return
    snapshots = [registry.snapshot() for registry in REGISTRIES]
    try:
        with registering_as(plugin.origin):
            for module_name in plugin.modules:
                _import_from(module_name, plugin.root)
            for group, name, value, load in plugin.entries:
                _register_entry(GROUPS[group], group, name, value, load)
        plugin.items = [
            (r.kind, n)
            for r, (items, _) in zip(REGISTRIES, snapshots, strict=True)
            for n in sorted(r._items.keys() - items)
        ]
        _check_kinds(plugin)
    except Exception as err:  # noqa: BLE001  any error in a plugin's code must not stop dflow
        for registry, snapshot in zip(REGISTRIES, snapshots, strict=True):
            registry.restore(snapshot)
        plugin.items = []
        plugin.fail(_explain(err, plugin), traceback.format_exc())
        # its configs still go on the search path: choosing one then says why its item is missing
        plugin.adds_configs = plugin.config_dir is not None
        return
    plugin.adds_configs = plugin.config_dir is not None
    if plugin.adds_configs:
        taken.update({key: f"plugin {plugin.name} ({plugin.location})" for key in plugin.configs})


def _register_entry(registry: Registry, group: str, name: str, value: str, load: Callable[[], Any]) -> None:
    obj = load()
    if inspect.ismodule(obj):
        if name not in registry._items:
            raise PluginError(
                f"entry point {group}: {name} = {value!r} is a module that registers no {registry.kind} "
                f"'{name}'; point it at the object ('module:Class') instead"
            )
        return
    if registry._items.get(name) is not obj:
        registry.register(name, obj)


def _check_kinds(plugin: Plugin) -> None:
    from torch import nn

    from dflow.cells.base import RecurrentCell

    for kind, name in plugin.items:
        obj = {r.kind: r for r in REGISTRIES}[kind]._items[name]
        if kind == "cell" and inspect.isclass(obj) and not issubclass(obj, RecurrentCell):
            raise PluginError(f"cell '{name}' ({obj.__qualname__}) must subclass dflow.cells.RecurrentCell")
        if kind == "model" and inspect.isclass(obj) and not issubclass(obj, nn.Module):
            raise PluginError(f"model '{name}' ({obj.__qualname__}) must be a torch.nn.Module")


def _explain(err: Exception, plugin: Plugin) -> str:
    from dflow.registry import NameClashError

    text = " ".join(str(err).split())
    if isinstance(err, (NameClashError, PluginError)):
        return text
    frame = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    at = f" at {frame.filename}:{frame.lineno}" if frame else ""
    return f"{type(err).__name__}: {text}{at}; fix the plugin's code (python -m dflow.plugins --traceback shows it all)"


# --- checking a composed config -------------------------------------------------------------------


def _chosen(group: str) -> str | None:
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    value = HydraConfig.get().runtime.choices.get(group)
    return None if value in (None, "null") else str(value)


def check_names(cfg: Any) -> None:
    """Every registry name a composed train/eval config uses must be registered; otherwise a
    PluginError says which config named it, where that config came from, and what to do."""
    load_plugins()
    model = cfg.get("model") or {}
    wanted: list[tuple[Registry, Any, str]] = [(MODELS, model.get("name"), "model")]
    cell = model.get("cell") or {}
    if cell.get("name"):
        wanted.append((CELLS, cell.get("name"), "cell"))
    wanted += [(COLOURS, colour, "colour") for colour in (model.get("colours") or [])]
    if cfg.get("loss") and cfg.loss.get("name"):
        wanted.append((LOSSES, cfg.loss.name, "loss"))
    if cfg.get("data") and cfg.data.get("name"):
        wanted.append((DATASETS, cfg.data.name, "data"))
    for registry, name, group in wanted:
        if name is None or name in registry._items:
            continue
        option = _chosen(group) or (str(name) if group != "colour" else None)
        path = find_config(group, option) if option is not None else None
        message = f"{registry.kind} '{name}' is not registered"
        # blame the chosen config only when it is the one that names this item
        if path is not None and (yaml.safe_load(path.read_text()) or {}).get("name") == name:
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
