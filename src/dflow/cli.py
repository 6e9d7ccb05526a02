"""`dflow <command> [arguments]`: one entry point for every dflow command.

`dflow X ...` runs exactly what `python -m dflow.X ...` runs, with the same arguments: Hydra
overrides for train, eval and summary, flags for the others.
"""

from __future__ import annotations

import importlib
import sys

# command -> (the module it runs, one line of what it does)
COMMANDS = {
    "train": ("dflow.train", "train a model: Hydra overrides such as model=dflow_small data=spl loss=focal"),
    "eval": ("dflow.eval", "score checkpoints and eval-only models on one split, streaming and in windows"),
    "predict": ("dflow.predict", "run a model over a video, an image folder or a camera; masks and an overlay"),
    "export": ("dflow.export", "export a checkpoint to ONNX and OpenVINO IR, the state as inputs; optionally int8"),
    "runtime": ("dflow.runtime", "the C++ runtime: build it, time it against Python, stream a match without a reset"),
    "bench": ("dflow.bench", "latency per model, engine, precision and CPU class, and training throughput"),
    "data": ("dflow.data.__main__", "synthetic data sets, split statistics, previews and dumps"),
    "plugins": ("dflow.plugins.__main__", "what is registered, from which plugin; --check runs the cell contract"),
    "summary": ("dflow.summary", "parameters per module and FLOPs per frame of a configured model"),
    "report": ("dflow.report", "gather training runs into one table (mean ± std over seeds) and learning curves"),
}


def usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: dflow <command> [arguments]   (or python -m dflow <command> ...)", "", "commands:"]
    lines += [f"  {name:<{width}}  {line}" for name, (_, line) in COMMANDS.items()]
    lines += ["", "dflow <command> --help shows the command's own usage (for train, eval and summary:"]
    lines += ["Hydra's, with every config group and its options)."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        from dflow.config.schema import did_you_mean

        hint = did_you_mean(name, COMMANDS)
        print(f"dflow: no command {name!r}; {hint}the commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    # the command reads its arguments as `python -m dflow.<name>` would (Hydra reads sys.argv)
    sys.argv = [f"dflow {name}", *rest]
    return int(module.main() or 0)


if __name__ == "__main__":
    sys.exit(main())
