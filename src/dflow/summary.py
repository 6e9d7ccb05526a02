"""Parameters per module and FLOPs per frame: `python -m dflow.summary model=NAME [overrides]`.

FLOPs are those of one new frame as deployed (`dflow.evaluation.profiling.flops_per_frame`);
`profile=true` also times the model at batch 1. The last line printed is a JSON object.
"""

from __future__ import annotations

import json

import hydra
from omegaconf import DictConfig
from rich.console import Console
from rich.table import Column, Table
from torch import nn

from dflow.config import config_dir, model_choice, plain
from dflow.config.overrides import check_command_line
from dflow.errors import user_errors
from dflow.evaluation.profiling import count_params, describe_device, flops_per_frame, profile_model
from dflow.models import build_model
from dflow.plugins import check_names
from dflow.training.validate import validate


def human_count(n: float) -> str:
    """177801 -> '0.178M', 44981 -> '45K': the paper's way of writing parameter counts."""
    if n >= 100_000:
        return f"{n / 1e6:.3f}M"
    if n >= 1_000:
        return f"{n / 1e3:.0f}K"
    return str(int(n))


def module_rows(model: nn.Module, max_depth: int = 4) -> list[tuple[str, str, int]]:
    """(qualified name, class name, parameters) for modules down to `max_depth`, skipping
    containers and modules without parameters."""
    rows = []
    for name, module in model.named_modules():
        if not name or name.count(".") >= max_depth or isinstance(module, (nn.ModuleList, nn.ModuleDict)):
            continue
        params = count_params(module)
        if params:
            rows.append((name, type(module).__name__, params))
    return rows


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="summary")
def hydra_main(cfg: DictConfig) -> None:
    with user_errors("summary"):
        validate(cfg, "summary")
        check_names(cfg)
        model_cfg = plain(cfg.model)
        height, width = int(cfg.data.height), int(cfg.data.width)
        model = build_model(**model_cfg).eval()
        params, flops = count_params(model), flops_per_frame(model, height, width)
    choice = model_choice(model_cfg)

    console = Console()
    title = f"{choice}: {human_count(params)} parameters ({params:,})"
    console.print(title)  # its own line: as a table title it wraps at a narrow table's width
    table = Table("module", "type", Column("params", justify="right"))
    for name, kind, n in module_rows(model):
        table.add_row(name, kind, f"{n:,}")
    console.print(table)
    console.print(f"FLOPs per frame at {width}x{height}: {flops / 1e9:.3f} GFLOP")
    summary = {
        "model": choice,
        "builder": model_cfg["name"],
        "config": model_cfg,
        "params": params,
        "params_human": human_count(params),
        "flops_per_frame": flops,
        "height": height,
        "width": width,
    }
    if cfg.get("profile"):
        timing = profile_model(model, height, width, int(cfg.data.clip_len))
        summary.update({k: v for k, v in timing.items() if k.startswith("ms_")})
        summary["device"] = describe_device()
        console.print(
            f"ms per frame at batch 1 ({summary['device']}): {timing['ms_per_frame']:.1f}"
            + (f" streaming, {timing['ms_per_frame_window']:.1f} window" if "ms_per_frame_window" in timing else "")
        )
    print(json.dumps(summary))


def main() -> None:
    check_command_line("summary")  # a mistyped override: one line, before Hydra's own report
    hydra_main()


if __name__ == "__main__":
    main()
