"""What a class or function takes, with its declared hints, read from its source where importing
it would import Lightning: a config mistake then fails in a fraction of the time (figures:
docs/results.md#the-config-check-and-the-allocator).

Re-exports and module-level aliases (`Reduction = Literal[...]`) are followed to their
definitions; annotations are evaluated with `dflow.config.schema.ANNOTATION_NAMES` only (anything
else counts as any type). A class whose source does not tell is imported instead.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import sys
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from dflow.config.schema import ANNOTATION_NAMES
from dflow.errors import ConfigError

_MAX_DEPTH = 6  # re-exports and aliases followed through at most this many modules


@dataclass
class Signature:
    """A class's or function's parameter names with their hints, and whether it takes **kwargs."""

    params: dict[str, Any]
    any_keyword: bool

    @classmethod
    def of(cls, target: Any, skip: Sequence[str] = ()) -> Signature:
        """From an imported class or function (its hints with their Annotated constraints)."""
        init = target.__init__ if inspect.isclass(target) else target
        try:
            hints = typing.get_type_hints(init, include_extras=True)
        except Exception:  # an annotation that does not resolve: check names, not types
            hints = {}
        params: dict[str, Any] = {}
        any_keyword = False
        for name, parameter in inspect.signature(target).parameters.items():
            if parameter.kind is inspect.Parameter.VAR_KEYWORD:
                any_keyword = True
            elif parameter.kind is not inspect.Parameter.VAR_POSITIONAL and name not in skip:
                params[name] = hints.get(name, inspect.Parameter.empty)
        return cls(params, any_keyword)

    def without(self, *names: str) -> Signature:
        return Signature({k: v for k, v in self.params.items() if k not in names}, self.any_keyword)


def module_file(module_name: str) -> Path | None:
    """The source file of a module, found without importing it or its packages."""
    if module_name in sys.modules:
        return Path(getattr(sys.modules[module_name], "__file__", "") or "") or None
    top, *rest = module_name.split(".")
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    if not rest:
        return Path(spec.origin) if spec.origin else None
    *packages, last = rest
    folder = Path(next(iter(spec.submodule_search_locations or []), "")).joinpath(*packages)
    for candidate in (folder / f"{last}.py", folder / last / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


@cache
def _parsed(module_name: str) -> tuple[Path, ast.Module] | None:
    path = module_file(module_name)
    if path is None or path.suffix != ".py" or not path.is_file():
        return None
    return path, ast.parse(path.read_text(encoding="utf-8"))


def _module_of(target: str, depth: int) -> tuple[str, str, Path, ast.Module] | None:
    """(module name, the name in it, its file, its parsed source) of "package.module.Name"."""
    module_name, _, name = target.rpartition(".")
    parsed = _parsed(module_name) if module_name and depth <= _MAX_DEPTH else None
    return None if parsed is None else (module_name, name, *parsed)


def _reexported(node: ast.stmt, name: str, module_name: str, path: Path) -> str | None:
    """Where `name` comes from ("package.module.Original") when `node`, a statement of module
    `module_name`, is a `from X import ...` that imports it; else None."""
    if not isinstance(node, ast.ImportFrom):
        return None
    original = next((a.name for a in node.names if (a.asname or a.name) == name), None)
    if original is None:
        return None
    package = module_name if path.name == "__init__.py" else module_name.rpartition(".")[0]
    return f"{importlib.util.resolve_name('.' * node.level + (node.module or ''), package)}.{original}"


def _evaluate(node: ast.expr, names: dict[str, Any]) -> Any:
    try:
        code = compile(ast.Expression(body=node), "<annotation>", "eval")
        return eval(code, {"__builtins__": {}}, names)  # the schema's names and the aliases only
    except Exception:
        return Any


def _declares_values(hint: Any) -> bool:
    """Whether a hint says which values are allowed (a Literal, Annotated constraints), not only a type."""
    if typing.get_origin(hint) in (typing.Literal, typing.Annotated):
        return True
    return any(_declares_values(arg) for arg in typing.get_args(hint))


@cache
def alias(target: str, depth: int = 0) -> Any:
    """The value of a module-level alias `target` ("package.module.Name") that declares allowed
    values (`Reduction = Literal[...]`, Lightning's `_PRECISION_INPUT`), from source; Any when the
    source does not tell, or when the alias only names types (`_PATH = Union[str, Path]`: a config
    value may reach them through an interpolation the validator cannot judge)."""
    found_module = _module_of(target, depth)
    if found_module is None:
        return Any
    module_name, name, path, tree = found_module
    for node in tree.body:
        if isinstance(node, ast.Assign | ast.AnnAssign) and node.value is not None:  # `Name: hint` has no value
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                found = _evaluate(node.value, _names(module_name, node.value, depth))
                return found if _declares_values(found) else Any
        source = _reexported(node, name, module_name, path)
        if source is not None:
            return alias(source, depth + 1)
    return Any


def _names(module_name: str, expression: ast.expr, depth: int) -> dict[str, Any]:
    """The schema's names, and the module's aliases that `expression` uses."""
    names = dict(ANNOTATION_NAMES)
    for node in ast.walk(expression):
        if isinstance(node, ast.Name) and node.id not in names:
            names[node.id] = alias(f"{module_name}.{node.id}", depth + 1)
    return names


def source_signature(target: str, depth: int = 0) -> Signature | None:
    """The parameters of the class or function `target` ("package.module.Name"), read from its
    source; None when the source does not tell."""
    found_module = _module_of(target, depth)
    if found_module is None:
        return None
    module_name, name, path, tree = found_module
    for node in tree.body:
        if isinstance(node, ast.ClassDef | ast.FunctionDef) and node.name == name:
            inits = (n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == "__init__")
            function = node if isinstance(node, ast.FunctionDef) else next(inits, None)
            if function is None:
                return None
            args = function.args
            positional = args.posonlyargs + args.args + args.kwonlyargs
            params = {
                a.arg: _evaluate(a.annotation, _names(module_name, a.annotation, depth)) if a.annotation else Any
                for a in positional
                if a.arg not in ("self", "cls")
            }
            return Signature(params, args.kwarg is not None)
        source = _reexported(node, name, module_name, path)
        if source is not None:
            return source_signature(source, depth + 1)
    return None


def import_target(target: str) -> Any:
    """The object a `_target_` names, imported; a ConfigError naming it when it cannot be."""
    module_name, _, attribute = target.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError) as err:
        raise ConfigError("_target_", f"{target} cannot be imported ({err}); check the name") from None


def signature_of(target: str) -> Signature:
    """`target`'s parameters, from its source where it tells, else by importing it."""
    found = source_signature(target)
    if found is not None:
        return found
    return Signature.of(import_target(target))
