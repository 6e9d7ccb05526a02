"""Inference and training speed at batch 1, with the race and the speed targets: `python -m dflow.bench`.

Only the deployable engines (what `dflow.Segmenter` runs: eager, ONNX Runtime, OpenVINO) count in
the race and the targets; compiled PyTorch is a bench row only. Usage:
docs/deploy.md#measure-speed-dflow-bench; figures: docs/results.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dflow.cells.base import channels_last_weights
from dflow.data.progress import StepProgress
from dflow.data.staging import output_file
from dflow.deploy.contract import PRECISIONS
from dflow.deploy.cpu import (
    CPU_CLASSES,
    check_cap,
    describe_class,
    device_flag,
    emulated_env,
    thread_counts,
    thread_values_joined,
)
from dflow.deploy.folds import FOLDS, FoldError, fold
from dflow.deploy.specs import model_from_spec, split_models
from dflow.errors import at_least, listed, user_errors
from dflow.evaluation.benchmark import (
    ENGINES,
    BenchError,
    Plan,
    autocast,
    fold_ratios,
    frozen_compile,
    make_plan,
    model_runs,
    race,
    time_rounds,
)
from dflow.evaluation.profiling import count_params, describe_device, flops_per_frame, time_calls
from dflow.models.base import SegmentationModel
from dflow.output.tables import markdown_table

DEFAULT_MODELS = ["context_flow", "dflow_cpu", "dflow_small", "fastscnn"]
# the paper's ms per frame (Table "Quantitative Results"): docs/results.md
TARGET_MS = {"dflow_small": 19.0, "dflow": 41.0}
PEAK_SHARE_TARGET = 0.5  # a recurrent step's share of the convolution peak (PEAK_CONVS)


# set in the restarted process's environment: the cap it was started with is in place
CAPPED_MARK = "DFLOW_BENCH_CAPPED"


def restart_capped(cpu: str, argv: list[str]) -> None:
    """Start the bench again, in this process, with the environment of CPU class `cpu`: oneDNN and
    ATen read their ISA caps once, at their first use, so only a fresh process takes them."""
    env = emulated_env(cpu)
    env[CAPPED_MARK] = cpu
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, "-m", "dflow.bench", *argv], env)


@contextlib.contextmanager
def threads(count: int):
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# the yardstick convolutions, (channels, downscale of the frame): a CPU's convolution kernels run
# closest to their peak at one of these; narrow (SSE) kernels only at the cache-sized 1/8 map
PEAK_CONVS = ((64, 1), (256, 2), (64, 8))


@torch.inference_mode()
def conv_peak(size: tuple[int, int], precision: str, device: torch.device, channels_last: bool, repeats: int) -> float:
    """GFLOP/s of the fastest of the 3x3 yardstick convolutions (PEAK_CONVS) at this precision."""
    best = 0.0
    for channels, down in PEAK_CONVS:
        width, height = size[0] // down, size[1] // down
        conv = nn.Conv2d(channels, channels, 3, padding=1).to(device)
        x = torch.rand(1, channels, height, width, device=device)
        if channels_last:
            conv, x = conv.to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
        with autocast(precision, device):
            ms = statistics.median(time_calls(lambda: conv(x), 3, repeats, device))  # noqa: B023
        best = max(best, 2 * 9 * channels * channels * height * width / ms / 1e6)
    return best


def training_throughput(
    net: SegmentationModel, size: tuple[int, int], device: torch.device, steps: int, batch: int = 4, clip_len: int = 4
) -> dict[str, Any]:
    """Frames per second through forward, BCE loss, backward and an Adam step (the clips' frames)."""
    from dflow.training.precision import resolve_precision

    precision = resolve_precision("auto", device.type)
    width, height = size
    net.train()
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    clips = torch.rand(batch, clip_len, 3, height, width, device=device)
    masks = (torch.rand(batch, 1, height, width, device=device) > 0.5).float()
    use_bf16 = precision.startswith("bf16")

    def step() -> None:
        optimiser.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
            logits = net(clips)
        loss = nn.functional.binary_cross_entropy_with_logits(logits.float(), masks)
        loss.backward()
        optimiser.step()

    ms = statistics.median(time_calls(step, 1, steps, device))
    net.eval()
    return {
        "frames_per_s": batch * clip_len / ms * 1e3,
        "ms_per_step": ms,
        "batch": batch,
        "clip_len": clip_len,
        "precision": precision,
    }


def variants_of(names: list[str], levels: list[str], device: torch.device, skipped: list[str]):
    """[(name it is timed under, network, fold level)] for every model and fold, and {model: {fold
    level: the name of that variant}}; a fold a model cannot take is a note in `skipped`."""
    variants, folded = [], {}
    for name in names:
        net = model_from_spec(name).to(device).eval()
        for level in levels:
            try:
                shown = name if level == "none" else f"{name} ({level} fold)"
                variants.append((shown, fold(net, level), level))
                folded.setdefault(name, {})[level] = shown
            except FoldError as err:
                skipped.append(f"{name}, {level} fold: {err}")
    return variants, folded


def bench(args: argparse.Namespace) -> dict[str, Any]:
    """Plan what can run here, time every model's runs interleaved, then sum them up."""
    from dflow.data.sources import parse_size

    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    asked = Plan(
        device,
        sorted(args.threads),
        args.precisions,
        args.engines,
        size=parse_size(args.size) or (320, 240),
        window=args.window,
        channels_last=device.type == "cpu" and args.channels_last,
    )
    plan = make_plan(asked, args.profile == "robot", os.environ.get(CAPPED_MARK))
    result = header(args, plan)
    variants, folded = variants_of(split_models(args.models), args.folds, device, plan.skipped)
    with tempfile.TemporaryDirectory(prefix="dflow-bench-") as scratch, frozen_compile():
        runs = prepare(variants, plan, args.train_steps, result, Path(scratch))
        with StepProgress("bench", len(runs) + (args.rounds if runs else 0), "steps") as progress:
            time_rounds(runs, args.rounds, args.frames, args.warmup, progress)
    summarise(runs, result)
    if any(len(v) > 1 for v in folded.values()):
        result["fold_ratios"] = fold_ratios(runs, folded)
    result["race"] = race(runs)
    result["targets"] = targets(result)
    result["ratios"] = ratios(result)
    return result


def header(args: argparse.Namespace, plan: Plan) -> dict[str, Any]:
    """The result's settings, and the convolution peak each precision is measured against."""
    robot = args.profile == "robot"
    result: dict[str, Any] = {
        "device": describe_device(plan.device).split(",")[0],
        "cpu_class": describe_class(robot=robot) if plan.device.type == "cpu" else None,
        "profile": args.profile,
        "size": list(plan.size),
        "window": plan.window,
        "frames": args.frames,
        "rounds": args.rounds,
        "warmup": args.warmup,
        "channels_last": plan.channels_last,
        "threads": plan.threads,
        "precisions": plan.precisions,
        "engines": plan.engines,
        "skipped": plan.skipped,
        "torch": torch.__version__,
        "peak_gflops": {},
        "models": {},
    }
    for count in plan.threads:
        with threads(count) if plan.device.type == "cpu" else contextlib.nullcontext():
            for p in plan.precisions:
                if p != "int8":  # the yardstick is a PyTorch convolution; int8 runs are set against fp32's
                    peak = conv_peak(plan.size, p, plan.device, plan.channels_last, args.frames)
                    result["peak_gflops"][f"{p}/{count}"] = peak
    return result


def prepare(variants: list, plan: Plan, train_steps: int, result: dict[str, Any], scratch: Path) -> list:
    """Each model's entry in `result` (and its training throughput), and its runs to time."""
    runs = []
    for i, (name, net, level) in enumerate(variants):
        if plan.channels_last:
            net = channels_last_weights(net)
        result["models"][name] = {
            "params": count_params(net),
            "flops_per_frame": flops_per_frame(net, plan.size[1], plan.size[0]),
            "recurrent": net.recurrent,
            "fold": level,
            "runs": [],
        }
        folder = scratch / str(i)
        folder.mkdir()
        print(f"bench: preparing {name}", file=sys.stderr, flush=True)
        runs += model_runs(name, net, plan, folder)
        if train_steps > 0 and net.trainable and level == "none":
            trained = net.to(memory_format=torch.contiguous_format)
            result["models"][name]["training"] = training_throughput(trained, plan.size, plan.device, train_steps)
    return runs


def summarise(runs: list, result: dict[str, Any]) -> None:
    """Each run's summary under its model, with its GFLOP/s and share of the convolution peak."""
    for run in runs:
        entry = result["models"][run.model]
        summary = run.summary()
        if run.mode == "streaming":
            summary["gflops"] = entry["flops_per_frame"] / summary["median_ms"] / 1e6
            peak = result["peak_gflops"].get(f"{'fp32' if run.precision == 'int8' else run.precision}/{run.threads}")
            if peak:
                summary["share_of_peak"] = summary["gflops"] / peak
        entry["runs"].append(summary)


def best_streaming(entry: dict[str, Any]) -> dict[str, Any] | None:
    """The fastest deployable streaming run of a model (by `Run.median_ms`, as the race picks it); None
    where none was timed."""
    return min(
        (r for r in entry["runs"] if r["mode"] == "streaming" and r["deployable"]),
        key=lambda r: r["median_ms"],
        default=None,
    )


def target(text: str, measured: float, run: dict[str, Any], met: bool, factor: float) -> dict[str, Any]:
    """One speed target's entry: what it asks, the measured figure and the run that gave it."""
    at = f"{run['engine']} {run['precision']}, {run['threads']} thread(s)"
    return {"target": text, "measured": measured, "at": at, "met": met, "factor": factor}


def targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Each speed target with the measured figure (deployable runs only) and whether it is met."""
    found = []
    for name, limit in TARGET_MS.items():
        best = best_streaming(result["models"][name]) if name in result["models"] else None
        if best is not None:
            ms = best["median_ms"]
            found.append(target(f"{name} streaming <= {limit:g} ms/frame", ms, best, ms <= limit, ms / limit))
    for name, entry in result["models"].items():
        streamed = [r for r in entry["runs"] if r["mode"] == "streaming" and r["deployable"] and "share_of_peak" in r]
        if not entry["recurrent"] or not streamed:
            continue
        best = max(streamed, key=lambda r: r["share_of_peak"])
        share = best["share_of_peak"]
        text = f"{name} step >= {PEAK_SHARE_TARGET:.0%} of the convolution peak"
        found.append(target(text, share, best, share >= PEAK_SHARE_TARGET, PEAK_SHARE_TARGET / share))
    return found


def ratios(result: dict[str, Any]) -> dict[str, Any]:
    """window / streaming per recurrent model, and each model's best deployable streaming latency
    against D-Flow_small's (or the first model's), from the same run."""
    out: dict[str, Any] = {"window_over_streaming": {}, "latency_vs": {}}
    for name, entry in result["models"].items():
        if entry["recurrent"]:
            pairs: dict[tuple, dict[str, float]] = {}
            for r in entry["runs"]:
                pairs.setdefault((r["engine"], r["precision"], r["threads"]), {})[r["mode"]] = r["median_ms"]
            out["window_over_streaming"][name] = {
                f"{e} {p}/{t}": v["window"] / v["streaming"] for (e, p, t), v in pairs.items() if len(v) == 2
            }
    best = {n: b for n, e in result["models"].items() if (b := best_streaming(e)) is not None}
    if best:
        base = "dflow_small" if "dflow_small" in best else next(iter(best))
        base_ms = best[base]["median_ms"]
        out["latency_vs"] = {"baseline": base, **{n: b["median_ms"] / base_ms for n, b in best.items()}}
    return out


TABLE = ("model", "params", "GFLOP/frame", "engine", "precision", "threads", "mode", "deployable")
TABLE += ("median ms", "p90 ms", "GFLOP/s", "of peak")


def runs_table(result: dict[str, Any]) -> str:
    """One markdown row per timed run (model, engine, precision, threads, mode), under TABLE."""
    width, height = result["size"]
    on = result["device"] + (f" ({result['cpu_class']})" if result.get("cpu_class") else "")
    rows = []
    for name, entry in result["models"].items():
        for i, r in enumerate(entry["runs"]):
            lead = [name, f"{entry['params']:,}", f"{entry['flops_per_frame'] / 1e9:.2f}"] if i == 0 else ["", "", ""]
            rows.append(
                [
                    *lead,
                    r["engine"],
                    r["precision"],
                    r["threads"],
                    r["mode"],
                    "yes" if r["deployable"] else "bench only",
                    f"{r['median_ms']:.1f}",
                    f"{r['p90_ms']:.1f}",
                    f"{r['gflops']:.0f}" if "gflops" in r else "",
                    f"{r['share_of_peak']:.0%}" if "share_of_peak" in r else "",
                ]
            )
    numeric = [c not in ("model", "engine", "precision", "mode", "deployable") for c in TABLE]
    return f"dflow.bench at {width}x{height}, batch 1, on {on}\n\n" + markdown_table(TABLE, rows, numeric) + "\n"


def render(result: dict[str, Any]) -> str:
    lines = [runs_table(result)]
    if result.get("cpu_class"):
        lines.append(f"CPU class: {result['cpu_class']}")
    peaks = ", ".join(f"{k.replace('/', ', ')} thread(s): {v:.0f}" for k, v in result["peak_gflops"].items())
    lines.append(f"convolution peak (3x3: 64 ch at full size, 256 at 1/2, 64 at 1/8), GFLOP/s: {peaks}")
    if result.get("race"):
        race_ = result["race"]
        lines.append(
            f"race against {race_['baseline']}, each model's fastest deployable streaming run, "
            f"median over {race_['rounds']} interleaved round(s) (its range):"
        )
        for name, r in race_["models"].items():
            lines.append(
                f"  {name}: {r['ms']:.1f} ms ({r['engine']} {r['precision']}, {r['threads']} thread(s)), "
                f"{r['ratio']:.2f}x {race_['baseline']} ({r['ratio_low']:.2f}-{r['ratio_high']:.2f})"
            )
    for name, entry in result["models"].items():
        if "training" in entry:
            t = entry["training"]
            shape = f"batch {t['batch']} x {t['clip_len']} frames"
            lines.append(f"training {name}: {t['frames_per_s']:.1f} frames/s ({t['precision']}, {shape})")
    for name, by in result["ratios"]["window_over_streaming"].items():
        shown = ", ".join(f"{k}: {v:.1f}x" for k, v in by.items())
        lines.append(f"window / streaming, {name}: {shown} (window {result['window']})")
    vs = dict(result["ratios"]["latency_vs"])
    base = vs.pop("baseline", None)
    if base:
        shown = ", ".join(f"{n} {v:.2f}x" for n, v in vs.items())
        lines.append(f"best deployable streaming latency against {base}: {shown}")
    for t in result["targets"]:
        verdict = "met" if t["met"] else f"MISSED by {t['factor']:.1f}x"
        shown = f"{t['measured']:.1f} ms" if "ms" in t["target"] else f"{t['measured']:.0%}"
        lines.append(f"target {t['target']}: {shown} ({t['at']}): {verdict}")
    for name, by in result.get("fold_ratios", {}).items():
        for setting, r in by.items():
            shown = ", ".join(f"{level} {v:.2f}x" for level, v in r.items() if level != "ms")
            rounds = result["rounds"]
            lines.append(f"folds of {name}, {setting}, interleaved over {rounds} rounds: {shown} of {r['ms']:.1f} ms")
    lines += [f"skipped {s}" for s in result["skipped"]]
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dflow.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--models",
        default=",".join(DEFAULT_MODELS),
        help="comma-separated: config names, checkpoints (.ckpt or pretrained:<name>), or Hydra overrides "
        "('model=dflow cell=convlstm')",
    )
    parser.add_argument("--size", default="320x240", help="WIDTHxHEIGHT")
    parser.add_argument("--frames", type=at_least(1), default=10, help="timed frames per run and round")
    parser.add_argument(
        "--rounds", type=at_least(1), default=5, help="rounds in which every run streams --frames in turn"
    )
    parser.add_argument("--warmup", type=at_least(0), default=3, help="untimed frames per run before the rounds")
    parser.add_argument("--window", type=at_least(1), default=4, help="frames per window-mode prediction")
    parser.add_argument("--device", type=device_flag, metavar="{cpu,cuda}", help="default: cuda when present")
    parser.add_argument(
        "--threads", type=thread_counts(), default="all", help="CPU thread counts: 1, all, or numbers (comma-separated)"
    )
    parser.add_argument(
        "--precisions",
        type=listed(PRECISIONS),
        default="fp32,bf16,int8",
        help="comma-separated, of fp32, bf16, int8 (each engine runs its own)",
    )
    parser.add_argument(
        "--engines",
        type=listed(ENGINES),
        default="eager,onnxruntime,openvino",
        help="comma-separated, of eager, compiled (torch.compile, frozen weights: a bench row only), onnxruntime, "
        "openvino",
    )
    parser.add_argument(
        "--folds",
        type=listed(FOLDS),
        default="none",
        help="comma-separated, of none, colour, flows: each model also timed after these rewrites (dflow.deploy.folds)",
    )
    parser.add_argument("--train-steps", type=int, default=0, help="timed training steps per model (0: none)")
    parser.add_argument("--no-channels-last", dest="channels_last", action="store_false")
    parser.add_argument(
        "--cpu-class",
        choices=[c for c in CPU_CLASSES if c != "AMX-bf16"],
        help="emulate a narrower CPU class than this machine's (caps oneDNN's and ATen's vector ISA)",
    )
    parser.add_argument(
        "--profile",
        choices=["robot"],
        help="robot: the robot-class profile, an SSE-class core on 1 thread in fp32 (a Nao V6's Atom)",
    )
    parser.add_argument("--out", default="outputs/bench.json")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = thread_values_joined(argv)
    args = parser().parse_args(argv)
    wanted = "SSE" if args.profile == "robot" else args.cpu_class
    if args.profile == "robot" and args.cpu_class not in (None, "SSE"):
        parser().error(f"--profile robot is the SSE class; it cannot run as --cpu-class {args.cpu_class}")
    started = time.perf_counter()
    with user_errors("bench"):
        if wanted:
            try:
                check_cap(wanted)
            except ValueError as err:
                raise BenchError(f"--cpu-class {wanted}: {err}") from None
            if os.environ.get(CAPPED_MARK) != wanted:
                restart_capped(wanted, argv)
        if args.frames * args.rounds < 2:
            raise BenchError("--frames x --rounds must be at least 2 frames to give a median and a p90")
        out = output_file(Path(args.out), BenchError)
        result = bench(args)
    result["bench_s"] = time.perf_counter() - started
    print(render(result))
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written to {out}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
