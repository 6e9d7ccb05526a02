"""The house rules, held from the code's own imports (AST, every import, function-level ones too):
no import cycles inside dflow, no command importing another command, library code never
importing a command, no folder importing a folder that imports it back, no source file over
600 lines, no function over 60 lines without its reason, a registry that imports nothing else from
dflow, and a package root that holds only the commands and the few names users import."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.conftest import REPO_ROOT

SRC = REPO_ROOT / "src"
MAX_LINES = 600
MAX_FUNCTION_LINES = 60
LONG_REASON = "Kept whole because"  # what a longer function's docstring says, with its reason
# the library modules a user imports by name, kept at the package root beside the commands
ROOT_LIBRARY = {"dflow", "dflow.registry", "dflow.errors", "dflow.testing", "dflow.colour"}


def modules(src: Path, package: str) -> dict[str, Path]:
    found = {}
    for path in (src / package).rglob("*.py"):
        name = ".".join(path.relative_to(src).with_suffix("").parts)
        found[name.removesuffix(".__init__")] = path
    return found


def is_command(path: Path) -> bool:
    text = path.read_text()
    return path.name == "__main__.py" or '__name__ == "__main__"' in text


def imports_of(name: str, path: Path, known: dict[str, Path], top_level_only: bool = False) -> set[str]:
    """The modules of `known` that module `name` imports (anywhere in it, or at its top level only)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    nodes = tree.body if top_level_only else ast.walk(tree)
    found = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            for alias in node.names:
                target = f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base
                if target in known:
                    found.add(target)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name in known)
    found.discard(name)
    return found


def graph(src: Path, package: str) -> tuple[dict[str, Path], dict[str, set[str]]]:
    known = modules(src, package)
    return known, {name: imports_of(name, path, known) for name, path in known.items()}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def command_of(name: str, path: Path) -> str:
    """A command's own name: a package's `__main__` is its package."""
    return name.removesuffix(".__main__") if path.name == "__main__.py" else name


def folder_of(name: str, known: dict[str, Path], package: str) -> str | None:
    """The folder (subpackage of `package`) a module lies in; None at the package root."""
    parts = name.split(".")
    top = ".".join(parts[:2])
    return top if len(parts) >= 2 and known.get(top, Path()).name == "__init__.py" else None


def folder_knots(known: dict[str, Path], edges: dict[str, set[str]], package: str) -> list[str]:
    """Pairs of folders that import each other, each with one import either way."""
    between: dict[tuple[str, str], str] = {}
    for a, targets in edges.items():
        for b in targets:
            fa, fb = folder_of(a, known, package), folder_of(b, known, package)
            if fa and fb and fa != fb:
                between.setdefault((fa, fb), f"{a} -> {b}")
    return sorted(f"{between[(fa, fb)]}; {between[(fb, fa)]}" for fa, fb in between if fa < fb and (fb, fa) in between)


def long_functions(path: Path, src: Path) -> list[str]:
    """The functions of a file over MAX_FUNCTION_LINES lines whose docstring gives no reason."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            lines = node.end_lineno - node.lineno + 1
            if lines > MAX_FUNCTION_LINES and LONG_REASON not in (ast.get_docstring(node) or ""):
                found.append(f"{path.relative_to(src)}::{node.name}: {lines}")
    return found


def violations(src: Path, package: str) -> dict[str, list[str]]:
    known, edges = graph(src, package)
    commands = {name: command_of(name, path) for name, path in known.items() if is_command(path)}
    found: dict[str, list[str]] = {"cycles": [" -> ".join(c) for c in cycles(edges)]}
    found["commands importing commands"] = sorted(
        f"{a} -> {b}"
        for a in commands
        for b in edges[a]
        if b in commands and commands[b] != commands[a] and not b.startswith(commands[a] + ".")
    )
    found["library importing a command"] = sorted(
        f"{a} -> {b}" for a in known if a not in commands for b in edges[a] if b in commands
    )
    found["folders importing each other"] = folder_knots(known, edges, package)
    found["files over 600 lines"] = sorted(
        f"{path.relative_to(src)}: {n}"
        for path in known.values()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    )
    found["functions over 60 lines"] = sorted(f for path in known.values() for f in long_functions(path, src))
    registry = f"{package}.registry"
    found["registry importing dflow"] = sorted(edges.get(registry, set()))
    return found


def test_dflow_keeps_the_house_rules():
    found = violations(SRC, "dflow")
    assert found == {key: [] for key in found}, found


def test_the_package_root_holds_only_commands_and_the_names_users_import():
    known = modules(SRC, "dflow")
    root = {name for name, path in known.items() if path.parent == SRC / "dflow"}
    library = {name for name in root if not is_command(known[name])}
    assert library == ROOT_LIBRARY, sorted(library ^ ROOT_LIBRARY)


def test_the_registry_imports_nothing_from_dflow_at_import_time():
    known = modules(SRC, "dflow")
    assert imports_of("dflow.registry", known["dflow.registry"], known, top_level_only=True) == set()


def write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_checks_find_what_they_look_for(tmp_path):
    """The rules on a package built to break each one once: the checker must see every break."""
    main = 'if __name__ == "__main__":\n    pass\n'
    write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/registry.py": "def f():\n    from pkg import helpers\n",  # a function-level import
            "pkg/helpers.py": "from pkg.registry import f\n",  # ... that closes a cycle
            "pkg/train.py": "import pkg.helpers\n" + main,
            "pkg/bench.py": "from pkg.train import x\n" + main,  # a command importing a command
            "pkg/lib/__init__.py": "",
            "pkg/lib/use.py": "from ..bench import y\n",  # library code importing a command (relative)
            "pkg/tool/__init__.py": "",
            "pkg/tool/__main__.py": "from pkg.tool import core\n",  # its own package: allowed
            "pkg/tool/core.py": "x = 1\n" * (MAX_LINES + 1),
            "pkg/tool/long.py": "def long():\n"
            + "    x = 1\n" * MAX_FUNCTION_LINES
            + f'def kept():\n    """{LONG_REASON} it is one table."""\n'
            + "    x = 1\n" * MAX_FUNCTION_LINES,
            "pkg/low/__init__.py": "",
            "pkg/low/a.py": "from pkg.high import b\n",  # folders that import each other,
            "pkg/high/__init__.py": "",
            "pkg/high/b.py": "from pkg.low import c\n",  # through different modules (no cycle)
            "pkg/low/c.py": "",
        },
    )
    found = violations(tmp_path, "pkg")
    assert found["cycles"] == ["pkg.helpers -> pkg.registry"]
    assert found["commands importing commands"] == ["pkg.bench -> pkg.train"]
    assert found["library importing a command"] == ["pkg.lib.use -> pkg.bench"]
    assert found["folders importing each other"] == ["pkg.high.b -> pkg.low.c; pkg.low.a -> pkg.high.b"]
    assert found["files over 600 lines"] == [f"{Path('pkg/tool/core.py')}: {MAX_LINES + 1}"]
    assert found["registry importing dflow"] == ["pkg.helpers"]
    assert found["functions over 60 lines"] == [f"{Path('pkg/tool/long.py')}::long: {MAX_FUNCTION_LINES + 1}"]


def test_the_readme_names_every_folder_of_the_package():
    """The README's "What it does" section names each folder under src/dflow/, and no folder
    that is not there."""
    text = (REPO_ROOT / "README.md").read_text()
    section = text.split("## What it does", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"`src/dflow/([\w/]+?)/`", section))
    folders = {
        p.relative_to(SRC / "dflow").as_posix()
        for p in (SRC / "dflow").rglob("*")
        if p.is_dir() and (p / "__init__.py").is_file()
    }
    assert named == folders, {"named, not there": sorted(named - folders), "there, not named": sorted(folders - named)}


def test_the_leaf_modules_import_nothing_heavy():
    """What every other module may import without pulling in torch, Lightning or Hydra."""
    import subprocess
    import sys

    leaves = "dflow.registry, dflow.errors, dflow.config.schema"
    script = f"import sys, {leaves}; print(sorted(m for m in ('torch', 'lightning', 'hydra') if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.stdout.strip() == "[]", result.stderr[-2000:]
