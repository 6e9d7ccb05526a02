"""`python -m dflow.plugins [--check] [--traceback] [--json]`: what is registered, from where
(docs/plugins.md#where-plugins-are-found).

Every registered cell, model, loss, data set and colour space with its origin, then every plugin
found with what it adds. Exits with 1 when a plugin failed to load or a cell its check, so a
plugin's own CI can run it.
"""

from __future__ import annotations

import argparse
import json
import sys

from dflow.plugins import PLUGIN_PATH_VARIABLE, describe, load_plugins


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dflow.plugins", description=__doc__.split("\n\n")[1])
    parser.add_argument("--check", action="store_true", help="run the cell contract on every registered cell")
    parser.add_argument("--traceback", action="store_true", help="print the full error of each failed plugin")
    parser.add_argument("--json", action="store_true", help="print the listing as JSON")
    args = parser.parse_args(argv)

    found = load_plugins()
    info = describe(found)
    checks = run_checks(info["registered"]["cells"]) if args.check else {}
    if args.json:
        print(json.dumps({**info, **({"checks": checks} if args.check else {})}, indent=2))
    else:
        print(render(info, checks))
        if args.traceback:
            for plugin in found:
                if plugin.details:
                    print(f"\n--- {plugin.name} ({plugin.location}) ---\n{plugin.details}")
    failed = [p for p in found if p.status == "failed"]
    broken = [name for name, result in checks.items() if result != "ok"]
    if failed or broken:
        what = [f"{len(failed)} plugin(s) failed to load"] if failed else []
        what += [f"cell(s) {', '.join(broken)} failed the contract check"] if broken else []
        print(f"\n{' and '.join(what)}; see above", file=sys.stderr)
        return 1
    return 0


def run_checks(cells: dict[str, str]) -> dict[str, str]:
    from dflow.testing import CellContractError, check_cell

    results = {}
    for name in cells:
        try:
            check_cell(name)
            results[name] = "ok"
        except CellContractError as err:
            results[name] = str(err)
        except Exception as err:  # noqa: BLE001  a cell that cannot even be built is a failed check
            results[name] = f"cannot build {name} as check_cell does: {type(err).__name__}: {err}"
    return results


def render(info: dict, checks: dict[str, str]) -> str:
    lines = []
    for kinds, items in info["registered"].items():
        lines.append(f"{kinds}:")
        width = max((len(n) for n in items), default=0)
        for name, origin in items.items():
            check = f"   contract: {'ok' if checks[name] == 'ok' else 'FAILED'}" if name in checks else ""
            lines.append(f"  {name:<{width}}  {origin}{check}")
    lines.append("")
    lines.append("plugins:" if info["plugins"] else "plugins: none found")
    for p in info["plugins"]:
        route = "installed package" if p["route"] == "package" else "local folder"
        lines.append(f"  {p['name']} {p['version'] or ''}".rstrip() + f"  [{route}: {p['location']}]  {p['status']}")
        if p["error"]:
            lines.append(f"    {'why' if p['status'] == 'skipped' else 'error'}: {p['error']}")
        if p["items"]:
            lines.append(f"    registers: {', '.join(p['items'])}")
        if p["configs"]:
            lines.append(f"    configs:   {', '.join(p['configs'])}  (from {p['config_dir']})")
    lines += [f"\ncell {name}: {result}" for name, result in checks.items() if result != "ok"]
    searched = info["searched"]
    lines.append("")
    lines.append(f"searched: entry points {', '.join(searched['entry_point_groups'])}")
    folders = ", ".join(searched["folders"]) or "none"
    lines.append(f"          folders {folders} (plugins/ here and in the checkout, then ${PLUGIN_PATH_VARIABLE})")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
