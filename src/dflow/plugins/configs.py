"""A plugin's config folder: its files, their `# @package` lines, and clashes with configs already there."""

from __future__ import annotations

from pathlib import Path

import yaml
from hydra.plugins.config_source import ConfigSource

from dflow.config import config_dir
from dflow.plugins.plugin import Plugin


def config_files(folder: Path) -> list[tuple[str, str, Path]]:
    """(group, option, file) for every YAML file under a config folder (nested groups as a/b)."""
    return [
        ("/".join(path.parent.relative_to(folder).parts), path.stem, path) for path in sorted(folder.rglob("*.yaml"))
    ]


def builtin_configs() -> dict[tuple[str, str], str]:
    """(group, option) -> where it comes from, for dflow's own configs."""
    return {(g, o): f"dflow's {p}" for g, o, p in config_files(config_dir())}


def package_header(path: Path) -> str | None:
    """The `# @package X` line of a config file's header as Hydra reads it: the `# @` lines above the
    file's first other line (a plain comment above it hides it from Hydra)."""
    try:
        return ConfigSource._get_header_dict(path.read_text()).get("package")
    except ValueError:  # a malformed `# @` line: Hydra refuses the file, so it has no header
        return None


def group_headers() -> dict[str, str]:
    """For each built-in config group whose files all share one `# @package` line, that line."""
    seen: dict[str, set[str | None]] = {}
    for group, _, path in config_files(config_dir()):
        seen.setdefault(group, set()).add(package_header(path))
    return {group: next(iter(h)) for group, h in seen.items() if len(h) == 1 and None not in h}


def check_configs(plugin: Plugin, taken: dict[tuple[str, str], str]) -> str | None:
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
                f"(Hydra reads it only above any other line; without it its keys land in the wrong place); "
                "make it the file's first line"
            )
        if (group, option) in taken:
            return (
                f"config {group}={option} ({path}) clashes with {taken[(group, option)]}; "
                "rename the plugin's file (and its option) or remove one of the two plugins"
            )
    return None
