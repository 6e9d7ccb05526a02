"""The vocabulary a class declares its config keys with, in its own signature via `typing.Annotated`
(`alpha: Annotated[float, Range(0, 1)] | None = 0.25`), and the validator's two questions of a
declaration: does a value fit it (`fits`), and how a message says it (`describe`: `a number >= 0
and <= 1 or null`).

`dflow.training.validate` reads the hints from source where importing the class would import
Lightning; the owner checks its own arguments with `check_arguments`, so a rule is written once
whether the value comes from a config or from code. Imports nothing from dflow but its errors, nor
torch: every class can use it.
"""

from __future__ import annotations

import difflib
import inspect
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal

from dflow.errors import ConfigError


@dataclass(frozen=True)
class Range:
    """Bounds of a number, or of every item of a list of numbers: minimum <= v <= maximum,
    v > above, v < below (each optional)."""

    minimum: float | None = None
    maximum: float | None = None
    above: float | None = None
    below: float | None = None

    def check(self, value: Any) -> bool:
        return (
            (self.minimum is None or value >= self.minimum)
            and (self.maximum is None or value <= self.maximum)
            and (self.above is None or value > self.above)
            and (self.below is None or value < self.below)
        )

    def describe(self) -> str:
        bounds = ((">", self.above), (">=", self.minimum), ("<=", self.maximum), ("<", self.below))
        return " and ".join(f"{sign} {bound}" for sign, bound in bounds if bound is not None)


@dataclass(frozen=True)
class Odd:
    """An odd integer (a kernel size that keeps the frame size with padding k // 2)."""

    def check(self, value: Any) -> bool:
        return value % 2 == 1


@dataclass(frozen=True)
class NonEmpty:
    """A list with at least one item, or a string with at least one character."""

    def check(self, value: Any) -> bool:
        return len(value) > 0


@dataclass(frozen=True)
class Note:
    """What the key means, shown in brackets after what it allows: `(frames per clip)`."""

    text: str

    def check(self, value: Any) -> bool:
        return True


# the names an annotation read from source may use (dflow.config.signatures evaluates them)
_TYPE_NAMES = (int, float, str, bool, dict, list, tuple, Path, Sequence, Mapping, Range, Odd, NonEmpty, Note)
_FORMS = {"Optional": typing.Optional, "Union": typing.Union, "Literal": Literal, "Annotated": Annotated}
ANNOTATION_NAMES: dict[str, Any] = {"None": None, "Any": Any, **_FORMS, **{t.__name__: t for t in _TYPE_NAMES}}


def is_int(value: Any) -> bool:
    """An int that is not a bool (YAML's true is not a count)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    finite = isinstance(value, int | float) and value == value and abs(value) != float("inf")
    return finite and not isinstance(value, bool)


def _is_list(value: Any) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, str)


def _split(hint: Any) -> tuple[Any, tuple[Any, ...]]:
    """(the type, its constraints) of an Annotated hint; (hint, ()) otherwise."""
    if typing.get_origin(hint) is Annotated:
        base, *constraints = typing.get_args(hint)
        return base, tuple(constraints)
    return hint, ()


def _options(hint: Any) -> list[Any]:
    """The members of a Union (Optional included), else [hint]."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return list(typing.get_args(hint))
    return [hint]


def _item_hint(hint: Any) -> Any:
    args = [a for a in typing.get_args(hint) if a is not Ellipsis]
    return args[0] if len(args) == 1 or (typing.get_origin(hint) is tuple and args) else Any


def _is_sequence_hint(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    return origin in (list, tuple, Sequence, typing.Sequence) or hint in (list, tuple, Sequence)


def fits(value: Any, hint: Any) -> bool:
    """Whether a config value can be given to a parameter annotated `hint` (hints it cannot read fit)."""
    if hint is Any or hint is inspect.Parameter.empty:
        return True
    base, constraints = _split(hint)
    if constraints:
        if not fits(value, base):
            return False
        items = value if _is_list(value) else [value]
        try:
            return all(
                c.check(value) if not isinstance(c, Range) else all(c.check(v) for v in items)
                for c in constraints
                if hasattr(c, "check")
            )
        except (TypeError, ValueError):
            return False
    if len(_options(hint)) > 1:
        return any(fits(value, option) for option in _options(hint))
    if hint is None or hint is type(None):
        return value is None
    if typing.get_origin(hint) is Literal:
        return any(value == v and type(value) is type(v) for v in typing.get_args(hint))
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return is_int(value)
    if hint is float:
        return _is_number(value)
    if hint is str:
        return isinstance(value, str)
    if hint is Path:
        return isinstance(value, str | Path)
    if _is_sequence_hint(hint):
        return _is_list(value) and all(fits(v, _item_hint(hint)) for v in value)
    if typing.get_origin(hint) in (dict, Mapping, typing.Mapping) or hint in (dict, Mapping):
        return isinstance(value, Mapping)
    return True


_NOUNS = {bool: ("true or false", "booleans"), int: ("an integer", "integers"), float: ("a number", "numbers")}


def describe(hint: Any) -> str:
    """What a hint allows, as a message says it: `an integer >= 1 (frames per clip)`."""
    options = _options(hint)
    if len(options) > 1:
        shown = [describe(o) for o in options if o not in (None, type(None))]
        literals = [o for o in options if typing.get_origin(o) is Literal]
        if literals and len(literals) == len(shown):  # Literal unions read as one list of choices
            shown = ["one of " + ", ".join(str(v) for lit in literals for v in typing.get_args(lit))]
        return " or ".join(shown) + (" or null" if len(shown) < len(options) else "")
    base, constraints = _split(hint)
    bounds = " and ".join(c.describe() for c in constraints if isinstance(c, Range))
    notes = [c.text for c in constraints if isinstance(c, Note)]
    odd = any(isinstance(c, Odd) for c in constraints)
    non_empty = any(isinstance(c, NonEmpty) for c in constraints)
    if typing.get_origin(base) is Literal:
        text = "one of " + ", ".join(str(v) for v in typing.get_args(base))
    elif _is_sequence_hint(base):
        item = _item_hint(base)
        noun = _NOUNS.get(item, (None, "strings" if item is str else "values"))[1]
        text = ("a non-empty list of " if non_empty else "a list of ") + noun + (f" {bounds}" if bounds else "")
    elif base is int and odd:
        text = "an odd integer" + (f" {bounds}" if bounds else "")
    elif base in _NOUNS:
        text = _NOUNS[base][0] + (f" {bounds}" if bounds else "")
    elif base is str:
        text = "a non-empty string" if non_empty else "a string"
    elif base is None or base is type(None):
        text = "null"
    else:
        text = f"of type {getattr(base, '__name__', str(base).replace('typing.', ''))}"
    return text + "".join(f" ({n})" for n in notes)


def choices(hint: Any) -> tuple[Any, ...]:
    """The values a Literal hint (or a Literal inside Annotated) allows: `SPLITS = choices(Split)`."""
    base, _ = _split(hint)
    return typing.get_args(base)


def bad_value(key: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(key, f"{_shown(value)} is not allowed; it must be {allowed}")


def _shown(value: Any) -> str:
    shown = repr(value)
    return shown if len(shown) <= 60 else shown[:57] + "..."


def did_you_mean(word: str, options: Iterable[str], prefix: str = "") -> str:
    """`did you mean <prefix><option>? ` for the option closest to a mistyped `word`, else ''."""
    close = difflib.get_close_matches(word, list(options), n=1)
    return f"did you mean {prefix}{close[0]}? " if close else ""


def check_value(key: str, value: Any, hint: Any) -> None:
    if not fits(value, hint):
        raise bad_value(key, value, describe(hint))


@cache
def _hints(function: Any) -> dict[str, Any]:
    return typing.get_type_hints(function, include_extras=True)


def check_arguments(function: Any, prefix: str = "", **values: Any) -> None:
    """Each of `values` against its parameter's hint in `function`'s signature; a ConfigError in
    the validator's own words (`<prefix><name>: <value> is not allowed; it must be ...`)."""
    hints = _hints(function)
    for name, value in values.items():
        check_value(prefix + name, value, hints[name])
