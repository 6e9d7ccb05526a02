"""A tiny name -> builder registry, one instance per kind of plugin.

```python
CELLS = Registry("cell")

@CELLS.register("convmgu")
class ConvMGU(RecurrentCell): ...

CELLS.build("convmgu", in_channels=3, hidden_channels=40)
CELLS.get("convmgx")  # KeyError: unknown cell 'convmgx'; known: conv3d, convlstm, convmgu, ...
```
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterator
from typing import Any


class Registry:
    """Maps names to classes or builder functions of one kind (cell, model, loss, ...)."""

    def __init__(self, kind: str, entry_point_group: str | None = None):
        self.kind = kind
        self.entry_point_group = entry_point_group or f"dflow.{kind}s"
        self._items: dict[str, Callable[..., Any]] = {}
        self._origins: dict[str, str] = {}

    def register(self, name: str, obj: Callable[..., Any] | None = None, *, origin: str = "built-in"):
        """Register `obj` under `name`; usable as a decorator when `obj` is omitted."""

        def add(item: Callable[..., Any]) -> Callable[..., Any]:
            if name in self._items and self._items[name] is not item:
                raise KeyError(
                    f"{self.kind} '{name}' is already registered (from {self._origins[name]}); "
                    f"choose another name for {getattr(item, '__qualname__', item)!r}"
                )
            self._items[name] = item
            self._origins[name] = origin
            return item

        return add if obj is None else add(obj)

    def get(self, name: str) -> Callable[..., Any]:
        try:
            return self._items[name]
        except KeyError:
            close = difflib.get_close_matches(str(name), self._items, n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise KeyError(f"unknown {self.kind} '{name}'; known: {', '.join(sorted(self._items))}.{hint}") from None

    def build(self, name: str, **kwargs: Any) -> Any:
        """Instantiate the item registered as `name` with keyword arguments."""
        return self.get(name)(**kwargs)

    def origin(self, name: str) -> str:
        self.get(name)
        return self._origins[name]

    def names(self) -> list[str]:
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"


CELLS = Registry("cell")
MODELS = Registry("model")
LOSSES = Registry("loss")
DATASETS = Registry("dataset")
COLOURS = Registry("colour")
