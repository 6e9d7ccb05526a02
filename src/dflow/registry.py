"""Name -> builder registries, one per kind of plugin (cell, model, loss, data set, colour).

A name a registry does not hold loads the plugins once (built-ins first), so a plugin's name works
in any script. The package root hands in the loader (`use_plugin_loader`): the registry imports
nothing from dflow, so every folder and every plugin can import it without a cycle.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

_loading_origin: ContextVar[str | None] = ContextVar("dflow_plugin_origin", default=None)


@contextmanager
def registering_as(origin: str) -> Iterator[None]:
    """Record everything registered inside the block as coming from `origin` (a plugin)."""
    token = _loading_origin.set(origin)
    try:
        yield
    finally:
        _loading_origin.reset(token)


class PluginLoader:
    """How the registries reach the plugins: `load()` finds and loads them all (once per process,
    the built-ins first); `failures()` says, one line each, which plugins failed to load."""

    def __init__(self, load: Callable[[], object] = lambda: None, failures: Callable[[], list[str]] = list):
        self.load, self.failures = load, failures


_loader = PluginLoader()


def use_plugin_loader(load: Callable[[], object], failures: Callable[[], list[str]]) -> None:
    """Make every registry call `load` before it answers a name it does not hold."""
    global _loader
    _loader = PluginLoader(load, failures)


def plugin_failures() -> list[str]:
    """Each plugin that failed to load, one line each: one may have been meant to add the name or
    config asked for."""
    return _loader.failures()


class RegistryError(KeyError):
    """A registry lookup or registration that cannot be done; its text says what to do."""

    def __str__(self) -> str:  # KeyError's own str() quotes the message
        return str(self.args[0])


class NameClashError(RegistryError):
    """Two items of one kind registered under the same name."""


class UnknownNameError(RegistryError):
    """A name no built-in item and no loaded plugin provides."""


class Registry:
    """Maps names to classes or builder functions of one kind (cell, model, loss, ...)."""

    def __init__(self, kind: str, entry_point_group: str | None = None):
        self.kind = kind
        self.entry_point_group = entry_point_group or f"dflow.{kind}s"
        self._items: dict[str, Callable[..., Any]] = {}
        self._origins: dict[str, str] = {}

    def register(self, name: str, obj: Callable[..., Any] | None = None, *, origin: str | None = None):
        """Register `obj` under `name` (a decorator when `obj` is omitted); `origin` defaults to
        the plugin being loaded, else "built-in"."""
        where = origin or _loading_origin.get() or "built-in"

        def add(item: Callable[..., Any]) -> Callable[..., Any]:
            if name in self._items and self._items[name] is not item:
                other = self._origins[name]
                fix = f"register {getattr(item, '__qualname__', item)!r} under another name"
                if other != "built-in":
                    fix += ", or remove one of the two plugins"
                raise NameClashError(
                    f"{self.kind} '{name}' from {where} clashes with the {self.kind} '{name}' already "
                    f"registered from {other}; {fix}"
                )
            self._items[name] = item
            self._origins.setdefault(name, where)
            return item

        return add if obj is None else add(obj)

    def get(self, name: str) -> Callable[..., Any]:
        if name not in self:  # loads the plugins first
            raise UnknownNameError(self.unknown_message(name))
        return self._items[name]

    def unknown_message(self, name: str) -> str:
        """The known names, the closest one, and the plugins that failed to load (one of them
        may have been meant to provide `name`)."""
        close = difflib.get_close_matches(str(name), self._items, n=1)
        message = (
            f"unknown {self.kind} '{name}'; known: {', '.join(sorted(self._items))} "
            "(python -m dflow.plugins lists them with their origins; plugins add more)."
        )
        if close:
            message += f" Did you mean '{close[0]}'?"
        failed = plugin_failures()
        if failed:
            message += " Plugins that failed to load: " + "; ".join(failed)
        return message

    def build(self, name: str, **kwargs: Any) -> Any:
        return self.get(name)(**kwargs)

    def origin(self, name: str) -> str:
        self.get(name)
        return self._origins[name]

    def names(self) -> list[str]:
        _loader.load()
        return sorted(self._items)

    def held(self) -> dict[str, Callable[..., Any]]:
        """The items registered so far (a copy), without loading any plugin."""
        return dict(self._items)

    def snapshot(self) -> tuple[dict[str, Callable[..., Any]], dict[str, str]]:
        return dict(self._items), dict(self._origins)

    def restore(self, snapshot: tuple[dict[str, Callable[..., Any]], dict[str, str]]) -> None:
        """Undo every registration made since `snapshot()` (a plugin that failed half-way)."""
        self._items, self._origins = dict(snapshot[0]), dict(snapshot[1])

    def __contains__(self, name: object) -> bool:
        if name not in self._items:
            _loader.load()
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"


CELLS = Registry("cell")
MODELS = Registry("model")
LOSSES = Registry("loss", entry_point_group="dflow.losses")
DATASETS = Registry("dataset")
COLOURS = Registry("colour")
REGISTRIES = (CELLS, MODELS, LOSSES, DATASETS, COLOURS)
