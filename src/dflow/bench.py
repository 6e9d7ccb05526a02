"""Inference and training speed at batch 1, with the speed targets: `python -m dflow.bench`.

    python -m dflow.bench [--models dflow_small,dflow,dflow_fast,fastscnn,fcn_vgg] [--size 320x240]
        [--frames 30] [--warmup 5] [--window 4] [--device cpu|cuda] [--threads 1,all]
        [--precisions fp32,bf16,int8] [--engines eager,compiled,onnxruntime,openvino] [--train-steps 3]
        [--out outputs/bench.json] [--cpu-class AVX-512|AVX2|SSE] [--profile robot]
        [--folds none,colour,flows]

Every result names the CPU class it ran in (`dflow.evaluation.cpu`: AMX-bf16, AVX-512, AVX2 or
SSE). `--cpu-class` emulates a narrower class than the machine's by capping oneDNN and ATen
(`ONEDNN_MAX_CPU_ISA`, `ATEN_CPU_CAPABILITY`; the bench restarts itself with them set).
`--profile robot` is the robot-class profile: the SSE class, 1 thread, fp32, as a Nao V6's Atom
computes; its output says it is an emulation. A precision or engine the machine (or the emulated
class) lacks is skipped with a note.

Engines: eager PyTorch, compiled PyTorch (`torch.compile`), ONNX Runtime and OpenVINO
(`dflow.deploy.runtimes`; the model exported once per model, streaming, at the bench size). The
precisions an engine runs: PyTorch fp32 and bf16 autocast; ONNX Runtime fp32 and int8; OpenVINO
fp32, bf16 and int8. int8 is the model quantized by `dflow.deploy.quantize`, calibrated here on
random frames (the bench times speed; `dflow.eval engines=[...-int8]` scores a model calibrated
on its training frames). Exported engines are timed in streaming mode only (their window mode is
the same steps from a fresh state). Under an emulated class ONNX Runtime is skipped (its kernels
pick their ISA from the CPU itself and take no cap, so it would be timed at this machine's
class), and OpenVINO below AVX2 (its CPU plugin does not start with oneDNN capped at SSE).

`--folds` times each model again after the rewrites of `dflow.deploy.folds` that change no
result: `colour` folds each flow's colour transform into its first convolution, `flows` also runs
the parallel flows as grouped convolutions; each is its own row, "<model> (<fold> fold)". With
`--rounds N` each model's folds are also streamed in turn, N rounds of `--frames` frames, and
their times over the unfolded model's are printed: ratios that hold on a noisy machine, where
one row's median after another's does not.

For every model (a `conf/model/<name>.yaml`, a plugin's included; a checkpoint of dflow.train; or
Hydra overrides of the training config, `model=dflow cell=convlstm`) and every precision x thread
count: per-frame latency, median and p90 over `--frames` frames after `--warmup`, on frames made
in memory (no data loading, no reloads), in streaming mode (one recurrent step with the state
carried) and window mode (the last `--window` frames through the model, the paper's way);
parameters; FLOPs per streamed frame; achieved GFLOP/s and its ratio to a convolution peak
measured in the same run (the faster of a 3x3 64 -> 64 convolution at the frame size and a 3x3
256 -> 256 one at half of it, at the same precision and threads);
training throughput (frames/s through forward, loss, backward and an Adam step, at the
training precision `precision=auto` picks). Each is timed eagerly and compiled (`torch.compile`,
inductor, frozen weights; the compile happens in an untimed warm-up call). bf16 means bf16
autocast and is run only where the device computes bf16 natively. CPU runs use channels-last
memory (`--no-channels-last` to compare).

A table goes to the terminal, then the speed targets (D-Flow_small streaming <= 19 ms and D-Flow
<= 41 ms per frame, the paper's GTX 1060 figures; the recurrent step at >= 50% of the convolution
peak; window mode about `--window` times streaming), met or missed by how much; the whole result is
written to `--out` and printed as JSON on the last line.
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
from dflow.deploy.folds import FOLDS, FoldError, fold
from dflow.deploy.specs import model_from_spec
from dflow.errors import UserError, user_errors
from dflow.evaluation.cpu import (
    CPU_CLASSES,
    ROBOT_THREADS,
    bf16_native_here,
    check_cap,
    describe_class,
    emulated_env,
)
from dflow.evaluation.engines import ExportedFiles, exported_latency
from dflow.evaluation.interleaved import fold_ratios
from dflow.evaluation.profiling import count_params, describe_device, flops_per_frame, frame_times, time_calls
from dflow.models.base import SegmentationModel

DEFAULT_MODELS = ["dflow_small", "dflow", "dflow_fast", "fastscnn", "fcn_vgg"]
TORCH_ENGINES = ("eager", "compiled")
EXPORTED_ENGINES = ("onnxruntime", "openvino")
# the precisions each engine runs
ENGINE_PRECISIONS = {
    "eager": ("fp32", "bf16"),
    "compiled": ("fp32", "bf16"),
    "onnxruntime": ("fp32", "int8"),
    "openvino": ("fp32", "bf16", "int8"),
}
# the paper's figures on a GTX 1060 (Table "Quantitative Results"): ms per frame
TARGET_MS = {"dflow_small": 19.0, "dflow": 41.0}
PEAK_SHARE_TARGET = 0.5


class BenchError(UserError, ValueError):
    """A bench setting that cannot be run; the message names it."""


def split_models(text: str) -> list[str]:
    """--models split at the commas outside brackets: "dflow_small,model=dflow model.hidden_channels=[8,8]"."""
    items, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            items.append(current)
            current = ""
        else:
            current += char
    return [item.strip() for item in [*items, current] if item.strip()]


def bf16_native(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bf16_native_here()  # the hardware's, unless ONEDNN_MAX_CPU_ISA caps it away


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


def autocast(precision: str, device: torch.device):
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def summary(times_ms: list[float]) -> dict[str, float]:
    p90 = statistics.quantiles(times_ms, n=10)[-1] if len(times_ms) > 1 else times_ms[0]
    return {"median_ms": statistics.median(times_ms), "p90_ms": p90}


# the yardstick convolutions, (channels, downscale of the frame): a 64-channel one at full size and
# a 256-channel one at half size, where a CPU's convolution kernels run closest to their peak
PEAK_CONVS = ((64, 1), (256, 2))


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


@contextlib.contextmanager
def engine(name: str):
    """eager, or torch.compile (inductor) with frozen weights: constants folded, convolution
    weights pre-packed, the cells' element-wise gate arithmetic fused into one kernel."""
    if name == "eager":
        yield lambda fn: fn
        return
    import torch._inductor.config as inductor

    before = inductor.freezing
    inductor.freezing = True
    try:
        yield torch.compile
    finally:
        inductor.freezing = before
        torch._dynamo.reset()


@torch.inference_mode()
def latency(
    net: SegmentationModel, size: tuple[int, int], mode: str, window: int, precision: str, device: torch.device,
    channels_last: bool, frames: int, warmup: int, engine_name: str = "eager",
) -> dict[str, float]:  # fmt: skip
    """Per-frame latency of one mode: frames made in memory, the state carried in streaming mode.
    A compiled engine compiles in the first warm-up call, which is not timed."""
    width, height = size
    with engine(engine_name) as wrap, autocast(precision, device):
        times = frame_times(
            net, height, width, mode, clip_len=window, frames=frames,
            warmup=max(warmup, 1) if engine_name != "eager" else warmup,
            step=wrap(net.step) if net.recurrent else None, forward=wrap(net.forward),
            channels_last=channels_last,
        )  # fmt: skip
    return summary(times)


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


def measure(
    net: SegmentationModel, name: str, args: argparse.Namespace, size: tuple[int, int], device: torch.device,
    channels_last: bool, thread_counts: list[int], pairs: list[tuple[str, str]], result: dict[str, Any],
    progress: StepProgress,
) -> dict[str, Any]:  # fmt: skip
    """One model's entry: its size, FLOPs and a run per thread count x engine x precision x mode."""
    flops = flops_per_frame(net, size[1], size[0])
    entry: dict[str, Any] = {
        "params": count_params(net),
        "flops_per_frame": flops,
        "recurrent": net.recurrent,
        "runs": [],
    }
    modes = ["streaming", "window"] if entry["recurrent"] else ["streaming"]
    with tempfile.TemporaryDirectory(prefix="dflow-bench-") as scratch:
        exported = ExportedFiles(net, size, Path(scratch))
        for count in thread_counts:
            with threads(count) if device.type == "cpu" else contextlib.nullcontext():
                for e, p in pairs:
                    if e in EXPORTED_ENGINES:
                        model = exported.open(e, p, count)
                        timings = {"streaming": exported_latency(model, size, args.frames, args.warmup)}
                    else:
                        timings = {
                            mode: latency(
                                net, size, mode, args.window, p, device, channels_last, args.frames, args.warmup, e
                            )
                            for mode in modes
                        }
                    for mode, timing in timings.items():
                        run = {"mode": mode, "precision": p, "engine": e, "threads": count, **timing}
                        if mode == "streaming":
                            run["gflops"] = flops / timing["median_ms"] / 1e6
                            peak = result["peak_gflops"].get(f"{'fp32' if p == 'int8' else p}/{count}")
                            if peak:
                                run["share_of_peak"] = run["gflops"] / peak
                        entry["runs"].append(run)
                    progress.advance(f"{name}: {e} {p}, {count} thread(s)")
    return entry


def bench(args: argparse.Namespace) -> dict[str, Any]:
    from dflow.deploy.sources import parse_size

    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    size = parse_size(args.size) or (320, 240)
    channels_last = device.type == "cpu" and args.channels_last
    all_threads = os.cpu_count() or 1
    thread_counts = sorted({1 if t == "1" else all_threads if t == "all" else int(t) for t in args.threads.split(",")})
    precisions = [p for p in args.precisions.split(",") if p]
    robot = args.profile == "robot"
    engines = [e for e in args.engines.split(",") if e]
    for e in engines:
        if e not in ENGINE_PRECISIONS:
            raise BenchError(f"--engines takes {', '.join(ENGINE_PRECISIONS)}; got {e!r}")
    for p in precisions:
        if p not in ("fp32", "bf16", "int8"):
            raise BenchError(f"--precisions takes fp32, bf16 and int8; got {p!r}")
    skipped = []
    if robot:
        if device.type != "cpu":
            raise BenchError("--profile robot emulates a robot's CPU core: it runs with --device cpu only")
        if thread_counts != [ROBOT_THREADS]:
            skipped.append(f"threads {','.join(map(str, thread_counts))}: the robot-class profile runs 1 thread")
        thread_counts = [ROBOT_THREADS]
        if "bf16" in precisions:
            precisions.remove("bf16")
            skipped.append("bf16: the robot-class profile computes in fp32 (a robot's Atom has no bf16)")
    if "bf16" in precisions and not bf16_native(device):
        precisions.remove("bf16")
        why = "this CPU class" if device.type == "cpu" else device.type
        skipped.append(f"bf16: {why} has no native bf16, so bf16 autocast would only emulate it")
    if device.type == "cuda":
        thread_counts = [torch.get_num_threads()]
    emulated = os.environ.get(CAPPED_MARK)
    if device.type != "cpu":
        for e in [e for e in engines if e in EXPORTED_ENGINES]:
            engines.remove(e)
            skipped.append(f"{e}: the exported engines are timed on the CPU (--device cpu)")
    if "onnxruntime" in engines and emulated:
        engines.remove("onnxruntime")
        skipped.append(
            f"onnxruntime: its kernels pick their ISA from the CPU and take no cap, so it cannot emulate {emulated}"
        )
    if "openvino" in engines:
        import importlib.util

        if importlib.util.find_spec("openvino") is None:
            engines.remove("openvino")
            skipped.append("openvino: not installed (pip install 'dflow[openvino]')")
        elif emulated == "SSE":
            engines.remove("openvino")
            skipped.append("openvino: its CPU plugin does not start with oneDNN capped at SSE (the robot class)")
    if "compiled" in engines:
        from dflow.training.precision import can_compile

        if not can_compile(device.type):
            engines.remove("compiled")
            skipped.append("compiled: torch.compile needs a C++ compiler on the CPU")
    if "int8" in precisions and not any(e in EXPORTED_ENGINES for e in engines):
        precisions.remove("int8")
        skipped.append("int8: it runs in onnxruntime or openvino, and neither is timed here")
    pairs = [(e, p) for e in engines for p in precisions if p in ENGINE_PRECISIONS[e]]
    for p in precisions:
        without = [e for e in engines if p not in ENGINE_PRECISIONS[e]]
        if without:
            runs_it = [e for e, precisions_of in ENGINE_PRECISIONS.items() if p in precisions_of]
            skipped.append(f"{p} in {', '.join(without)}: {p} runs in {', '.join(runs_it)}")
    cpu = describe_class(robot=robot) if device.type == "cpu" else None
    result: dict[str, Any] = {
        "device": describe_device(device).split(",")[0],
        "cpu_class": cpu,
        "profile": args.profile,
        "size": list(size),
        "window": args.window,
        "frames": args.frames,
        "warmup": args.warmup,
        "channels_last": channels_last,
        "threads": thread_counts,
        "precisions": precisions,
        "engines": engines,
        "rounds": args.rounds,
        "skipped": skipped,
        "torch": torch.__version__,
        "peak_gflops": {},
        "models": {},
    }
    if not pairs:
        skipped.append("nothing is left to time: every precision or engine asked for was skipped")
    for count in thread_counts:
        with threads(count) if device.type == "cpu" else contextlib.nullcontext():
            for p in precisions:
                if p != "int8":  # the yardstick is a PyTorch convolution; int8 runs are set against fp32's
                    result["peak_gflops"][f"{p}/{count}"] = conv_peak(size, p, device, channels_last, args.frames)
    names = split_models(args.models)
    levels = [f for f in args.folds.split(",") if f]
    for level in levels:
        if level not in FOLDS:
            raise BenchError(f"--folds takes {', '.join(FOLDS)}; got {level!r}")
    variants = []
    folded: dict[str, dict[str, nn.Module]] = {}
    for name in names:
        net = model_from_spec(name).to(device).eval()
        for level in levels:
            try:
                variants.append((name if level == "none" else f"{name} ({level} fold)", fold(net, level), level))
                folded.setdefault(name, {})[level] = variants[-1][1]
            except FoldError as err:
                skipped.append(f"{name}, {level} fold: {err}")
    total = len(variants) * len(thread_counts) * len(pairs)
    with StepProgress("bench", total, "runs") as progress:
        for name, net, level in variants:
            if channels_last:
                net = channels_last_weights(net)
            entry = measure(net, name, args, size, device, channels_last, thread_counts, pairs, result, progress)
            entry["fold"] = level
            if args.train_steps > 0 and net.trainable and level == "none":
                net = net.to(memory_format=torch.contiguous_format)
                entry["training"] = training_throughput(net, size, device, args.train_steps)
            result["models"][name] = entry
    if args.rounds > 0 and device.type != "cpu":
        skipped.append("--rounds: the interleaved fold ratios are measured on the CPU")
    elif args.rounds > 0:
        if any(e == "compiled" for e, _ in pairs):
            skipped.append("compiled in --rounds: the interleaved fold ratios time eager and exported engines")
        timed = [(e, p) for e, p in pairs if e != "compiled"]
        result["fold_ratios"] = fold_ratios(
            folded, size, timed, thread_counts, args.rounds, args.frames, args.warmup, channels_last
        )
    result["targets"] = targets(result)
    result["ratios"] = ratios(result)
    return result


def best_streaming(entry: dict[str, Any]) -> dict[str, Any] | None:
    """The fastest streaming run of a model; None where nothing was timed."""
    return min((r for r in entry["runs"] if r["mode"] == "streaming"), key=lambda r: r["median_ms"], default=None)


def targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Each speed target with the measured figure and whether it is met (and by how much not)."""
    found = []
    for name, limit in TARGET_MS.items():
        best = best_streaming(result["models"][name]) if name in result["models"] else None
        if best is not None:
            found.append({
                "target": f"{name} streaming <= {limit:g} ms/frame",
                "measured": best["median_ms"],
                "at": f"{best['engine']} {best['precision']}, {best['threads']} thread(s)",
                "met": best["median_ms"] <= limit,
                "factor": best["median_ms"] / limit,
            })  # fmt: skip
    for name, entry in result["models"].items():
        streamed = [r for r in entry["runs"] if r["mode"] == "streaming" and "share_of_peak" in r]
        if not entry["recurrent"] or not streamed:
            continue
        best = max(streamed, key=lambda r: r["share_of_peak"])
        found.append({
            "target": f"{name} step >= {PEAK_SHARE_TARGET:.0%} of the convolution peak",
            "measured": best["share_of_peak"],
            "at": f"{best['engine']} {best['precision']}, {best['threads']} thread(s)",
            "met": best["share_of_peak"] >= PEAK_SHARE_TARGET,
            "factor": PEAK_SHARE_TARGET / best["share_of_peak"],
        })  # fmt: skip
    return found


def ratios(result: dict[str, Any]) -> dict[str, Any]:
    """window / streaming per recurrent model, and each model's best streaming latency against
    D-Flow_small's (or the first model's), from the same run."""
    out: dict[str, Any] = {"window_over_streaming": {}, "latency_vs": {}}
    for name, entry in result["models"].items():
        if entry["recurrent"]:
            pairs = {}
            for r in entry["runs"]:
                pairs.setdefault((r["engine"], r["precision"], r["threads"]), {})[r["mode"]] = r["median_ms"]
            out["window_over_streaming"][name] = {
                f"{e} {p}/{t}": v["window"] / v["streaming"] for (e, p, t), v in pairs.items() if len(v) == 2
            }
    best = {n: best_streaming(e) for n, e in result["models"].items()}
    names = [n for n, b in best.items() if b is not None]
    if names:
        base = "dflow_small" if "dflow_small" in names else names[0]
        base_ms = best[base]["median_ms"]
        out["latency_vs"] = {"baseline": base, **{n: best[n]["median_ms"] / base_ms for n in names}}
    return out


def render(result: dict[str, Any]) -> str:
    from rich.console import Console
    from rich.table import Table

    width, height = result["size"]
    on = result["device"] + (f" ({result['cpu_class']})" if result.get("cpu_class") else "")
    table = Table(title=f"dflow.bench at {width}x{height}, batch 1, on {on}", show_lines=False)
    for column in (
        "model",
        "params",
        "GFLOP/frame",
        "engine",
        "precision",
        "threads",
        "mode",
        "median ms",
        "p90 ms",
        "GFLOP/s",
        "of peak",
    ):
        table.add_column(column, justify="left" if column in ("model", "engine", "precision", "mode") else "right")
    for name, entry in result["models"].items():
        for i, r in enumerate(entry["runs"]):
            first = i == 0
            table.add_row(
                name if first else "",
                f"{entry['params']:,}" if first else "",
                f"{entry['flops_per_frame'] / 1e9:.2f}" if first else "",
                r["engine"], r["precision"], str(r["threads"]), r["mode"],
                f"{r['median_ms']:.1f}", f"{r['p90_ms']:.1f}",
                f"{r['gflops']:.0f}" if "gflops" in r else "",
                f"{r['share_of_peak']:.0%}" if "share_of_peak" in r else "",
            )  # fmt: skip
    console = Console(width=140, record=True, file=open(os.devnull, "w"))  # noqa: SIM115
    console.print(table)
    lines = [console.export_text()]
    if result.get("cpu_class"):
        lines.append(f"CPU class: {result['cpu_class']}")
    peaks = ", ".join(f"{k.replace('/', ', ')} thread(s): {v:.0f}" for k, v in result["peak_gflops"].items())
    lines.append(f"convolution peak (3x3, 64 ch at full size or 256 ch at half), GFLOP/s: {peaks}")
    for name, entry in result["models"].items():
        if "training" in entry:
            t = entry["training"]
            shape = f"batch {t['batch']} x {t['clip_len']} frames"
            lines.append(f"training {name}: {t['frames_per_s']:.1f} frames/s ({t['precision']}, {shape})")
    for name, by in result["ratios"]["window_over_streaming"].items():
        lines.append(
            f"window / streaming, {name}: "
            + ", ".join(f"{k}: {v:.1f}x" for k, v in by.items())
            + f" (window {result['window']})"
        )
    vs = dict(result["ratios"]["latency_vs"])
    base = vs.pop("baseline", None)
    if base:
        lines.append(f"best streaming latency against {base}: " + ", ".join(f"{n} {v:.2f}x" for n, v in vs.items()))
    for t in result["targets"]:
        verdict = "met" if t["met"] else f"MISSED by {t['factor']:.1f}x"
        shown = f"{t['measured']:.1f} ms" if "ms" in t["target"] else f"{t['measured']:.0%}"
        lines.append(f"target {t['target']}: {shown} ({t['at']}): {verdict}")
    for name, by in result.get("fold_ratios", {}).items():
        for setting, r in by.items():
            shown = ", ".join(f"{level} {v:.2f}x" for level, v in r.items() if level != "ms")
            lines.append(
                f"folds of {name}, {setting}, interleaved over {result['rounds']} rounds: {shown} of {r['ms']:.1f} ms"
            )
    lines += [f"skipped {s}" for s in result["skipped"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dflow.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--models", default=",".join(DEFAULT_MODELS),
        help="comma-separated: config names, checkpoints (.ckpt), or Hydra overrides ('model=dflow cell=convlstm')",
    )  # fmt: skip
    parser.add_argument("--size", default="320x240", help="WIDTHxHEIGHT")
    parser.add_argument("--frames", type=int, default=30, help="timed frames per measurement")
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--window", type=int, default=4, help="frames per window-mode prediction")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    parser.add_argument("--threads", default="1,all", help="CPU thread counts: 1, all, or numbers")
    parser.add_argument("--precisions", default="fp32,bf16,int8", help="fp32, bf16, int8 (each engine runs its own)")
    parser.add_argument(
        "--engines", default="eager,compiled,onnxruntime,openvino",
        help="eager, compiled (torch.compile, frozen weights), onnxruntime, openvino",
    )  # fmt: skip
    parser.add_argument(
        "--folds", default="none",
        help="none, colour, flows: each model also timed after these rewrites (dflow.deploy.folds)",
    )  # fmt: skip
    parser.add_argument(
        "--rounds", type=int, default=0,
        help="with --folds: also time each model's folds in turn over this many rounds of --frames frames, "
        "for their speed ratios (dflow.evaluation.interleaved)",
    )  # fmt: skip
    parser.add_argument("--train-steps", type=int, default=3, help="timed training steps per model (0: none)")
    parser.add_argument("--no-channels-last", dest="channels_last", action="store_false")
    parser.add_argument(
        "--cpu-class", choices=[c for c in CPU_CLASSES if c != "AMX-bf16"], default=None,
        help="emulate a narrower CPU class than this machine's (caps oneDNN's and ATen's vector ISA)",
    )  # fmt: skip
    parser.add_argument(
        "--profile", choices=["robot"], default=None,
        help="robot: the robot-class profile, an SSE-class core on 1 thread in fp32 (a Nao V6's Atom)",
    )  # fmt: skip
    parser.add_argument("--out", default="outputs/bench.json")
    args = parser.parse_args(argv)
    wanted = "SSE" if args.profile == "robot" else args.cpu_class
    if args.profile == "robot" and args.cpu_class not in (None, "SSE"):
        parser.error(f"--profile robot is the SSE class; it cannot run as --cpu-class {args.cpu_class}")
    started = time.perf_counter()
    with user_errors("bench"):
        if wanted:
            try:
                check_cap(wanted)
            except ValueError as err:
                raise BenchError(f"--cpu-class {wanted}: {err}") from None
            if os.environ.get(CAPPED_MARK) != wanted:
                restart_capped(wanted, list(sys.argv[1:] if argv is None else argv))
        if args.frames < 2 or args.warmup < 0 or args.window < 1:
            raise BenchError("--frames must be at least 2, --warmup at least 0, --window at least 1")
        result = bench(args)
    result["bench_s"] = time.perf_counter() - started
    print(render(result))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written to {out}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
