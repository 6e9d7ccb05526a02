"""The C++ streaming runtime (`runtime/`): build it, run its Python twin, time both, stream a match.

`segment` streams the frames `dflow-stream` streams through `dflow.Segmenter` on OpenVINO and
prints the same summary, so the two runtimes are compared on one model, engine and input. Usage:
docs/deploy.md#on-the-robot-in-c-runtime; figures: docs/results.md#the-c-runtime.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dflow.data.sources import parse_size
from dflow.data.staging import output_file
from dflow.deploy.contract import PRECISIONS, is_export, resize_area, to_rgb
from dflow.deploy.cpu import CPU_CLASSES, thread_counts, thread_values_joined
from dflow.deploy.native import (
    NativeError,
    binary,
    build,
    export_ir,
    limit_threads,
    memory_kb,
    openvino_cmake_dir,
    source_dir,
    stream,
    synthetic_camera,
)
from dflow.deploy.specs import split_models
from dflow.errors import at_least, listed, user_errors
from dflow.evaluation.profiling import p90
from dflow.output.tables import markdown_table

FORMATS = ("yuyv", "rgb", "bgr")
CHANNELS = {"yuyv": 2, "rgb": 3, "bgr": 3}
DEFAULT_BUILD = "build/runtime"


def read_frames(path: Path, size: tuple[int, int], fmt: str) -> np.ndarray:
    """The raw frames of a file (back to back) or a folder (one frame per file, in name order), as
    dflow-stream reads them and refused in its words: (N, H, W, C) uint8."""
    width, height = size
    shape = (height, width, CHANNELS[fmt])
    frame = math.prod(shape)
    if path.is_dir():
        files = sorted(str(p) for p in path.iterdir() if p.is_file())
        if not files:
            raise NativeError(f"{path} holds no frame files")
        for f in files:
            if (got := os.path.getsize(f)) != frame:
                raise NativeError(f"{f} is {got} bytes; one frame of the --size and --format given is {frame}")
        return np.stack([np.fromfile(f, np.uint8) for f in files]).reshape(-1, *shape)
    if not path.is_file():
        raise NativeError(f"{path} does not exist: give a raw frame file or a folder of raw frames")
    data = np.fromfile(path, np.uint8)
    if data.size == 0 or data.size % frame:
        raise NativeError(
            f"{path} is {data.size} bytes, not a whole number of {frame}-byte frames of the --size and --format given"
        )
    return data.reshape(-1, *shape)


def outputs(args: argparse.Namespace) -> list[tuple[str, str]]:
    """(kind, path) of each of --masks, --probs, --prepared and --times given."""
    return [(k, p) for k in ("masks", "probs", "prepared", "times") if (p := getattr(args, k))]


def python_stream(args: argparse.Namespace) -> dict[str, Any]:
    """Stream the frames through Segmenter (OpenVINO) as dflow-stream streams them through C++:
    frame n to stream n % --streams, each stream reset before every --reset-every-th of its frames."""
    from dflow.deploy.segmenter import Segmenter

    size = parse_size(args.size)
    if args.streams < 1 or args.reset_every < 0 or args.repeat < 1 or args.rss_every < 1:
        raise NativeError("--streams, --repeat and --rss-every are at least 1, --reset-every at least 0")
    frames = read_frames(Path(args.input), size, args.format)
    limit_threads(args.threads)
    if not is_export(args.model):  # dflow-stream's rule and words: the twin streams an export, not a checkpoint
        raise NativeError(
            f"{args.model} is not an exported model: give the .xml or .onnx that python -m dflow.export writes"
        )
    # streaming, as dflow-stream: a window-mode export is refused, not run in window mode
    options = {"precision": args.precision, "threads": args.threads, "colour_order": args.format}
    first = Segmenter.load(args.model, engine="openvino", mode="streaming", **options)
    segs = [first, *(first.stream() for _ in range(args.streams - 1))]  # one model, a state per stream
    ms, rss = [], []
    total = len(frames) * args.repeat
    with contextlib.ExitStack() as files:
        # "-": standard output, as dflow-stream takes it
        outs = {k: sys.stdout.buffer if p == "-" else files.enter_context(open(p, "wb")) for k, p in outputs(args)}
        for n in range(total):
            frame, seg, own = frames[n % len(frames)], segs[n % args.streams], n // args.streams
            start = time.perf_counter()
            if args.reset_every and own % args.reset_every == 0:
                seg.reset()
            mask, prob = seg.segment(frame)
            took = (time.perf_counter() - start) * 1000
            ms.append(took)
            if n % args.rss_every == 0:
                rss.append(memory_kb()[0])
            if "masks" in outs:
                outs["masks"].write((mask.astype(np.uint8) * 255).tobytes())
            if "probs" in outs:
                outs["probs"].write(prob.astype(np.float32).tobytes())
            if "prepared" in outs:
                outs["prepared"].write(resize_area(to_rgb(frame, args.format), seg.size).tobytes())
            if "times" in outs:
                outs["times"].write(np.float32(took).tobytes())
        for out in outs.values():
            out.flush()  # stdout's too, before the summary
    now, peak = memory_kb()
    return {
        "frames": total,
        "median_ms": statistics.median(ms),
        "p90_ms": p90(ms),
        "rss_kb": now,
        "peak_rss_kb": peak,
        "precision": segs[0].precision,
        "stateful": segs[0].net.stateful,
        "rss_kb_every": rss,
    }


def bench(args: argparse.Namespace) -> dict[str, Any]:
    """C++ against Python per model, class and thread count, in interleaved rounds."""
    from dflow.deploy.cpu import check_cap, cpu_class

    build_dir = Path(args.build)
    binary(build_dir)
    camera = parse_size(args.camera)
    for c in args.classes:
        if c != "own":
            try:
                check_cap(c)
            except ValueError as err:
                raise NativeError(f"--classes {c}: {err}") from None
    threads = args.threads
    own = cpu_class()
    classes = list(dict.fromkeys("own" if c == own else c for c in args.classes))  # the own class runs uncapped, once
    with tempfile.TemporaryDirectory(prefix="dflow-runtime-bench-") as scratch:
        folder = Path(scratch)
        frames = folder / f"frames.{args.format}"
        synthetic_camera(camera, args.frames, args.format).tofile(frames)
        models = exported_models(args.models, folder)
        settings = [(m, c, t) for m in models for c in classes for t in threads]
        results = time_both(args, build_dir, models, settings, frames, camera)
    return {
        "camera": list(camera),
        "format": args.format,
        "frames": args.frames,
        "rounds": args.rounds,
        "precision": args.precision,
        "machine_class": own,
        "rows": [bench_row(m, own if c == "own" else f"{c} (capped)", t, got) for (m, c, t), got in results.items()],
    }


def exported_models(models: str, folder: Path) -> dict[str, Path]:
    """--models, each exported in a folder of its own: two overrides of one model config share a file name."""
    return {m: export_ir(m, folder / str(i)) for i, m in enumerate(split_models(models))}


def time_both(
    args: argparse.Namespace, build_dir: Path, models: dict, settings: list, frames: Path, camera
) -> dict[tuple, dict[str, list]]:
    """Each (model, class, threads) streamed by dflow-stream and by `dflow runtime segment` in
    turn, round after round, so both see the same drift of a shared machine."""
    from dflow.deploy.cpu import emulated_env

    results: dict[tuple, dict[str, list]] = {s: {"cpp": [], "python": []} for s in settings}
    for round_ in range(args.rounds):
        for m, c, t in settings:
            env = dict(os.environ) if c == "own" else emulated_env(c)
            for side in ("cpp", "python"):
                options = {"env": env, "twin": side == "python", "threads": t, "precision": args.precision}
                results[(m, c, t)][side].append(stream(build_dir, models[m], frames, camera, args.format, **options))
        print(f"round {round_ + 1}/{args.rounds} done", file=sys.stderr)
    return results


def bench_row(model: str, cpu: str, threads: int, got: dict[str, list]) -> dict[str, Any]:
    """One setting's medians over rounds, and the per-round C++ / Python ratio with its range."""
    ratios = [a["median_ms"] / b["median_ms"] for a, b in zip(got["cpp"], got["python"], strict=True)]
    return {
        "model": model,
        "class": cpu,
        "threads": threads,
        "cpp_ms": statistics.median(r["median_ms"] for r in got["cpp"]),
        "cpp_p90_ms": statistics.median(r["p90_ms"] for r in got["cpp"]),
        "python_ms": statistics.median(r["median_ms"] for r in got["python"]),
        "python_p90_ms": statistics.median(r["p90_ms"] for r in got["python"]),
        "ratio": statistics.median(ratios),
        "ratio_range": [min(ratios), max(ratios)],
        "cpp_peak_mib": max(r["peak_rss_kb"] for r in got["cpp"]) / 1024,
        "python_peak_mib": max(r["peak_rss_kb"] for r in got["python"]) / 1024,
    }


def bench_table(result: dict[str, Any]) -> str:
    head = ["model", "class", "threads", "C++ ms (p90)", "Python ms (p90)", "C++ / Python", "C++ MiB", "Python MiB"]
    body = [
        [
            r["model"],
            r["class"],
            r["threads"],
            f"{r['cpp_ms']:.2f} ({r['cpp_p90_ms']:.2f})",
            f"{r['python_ms']:.2f} ({r['python_p90_ms']:.2f})",
            f"{r['ratio']:.2f}x ({r['ratio_range'][0]:.2f}-{r['ratio_range'][1]:.2f})",
            f"{r['cpp_peak_mib']:.0f}",
            f"{r['python_peak_mib']:.0f}",
        ]
        for r in result["rows"]
    ]
    return markdown_table(head, body)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dflow runtime", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    config = sub.add_parser("config", help="the OpenVINO CMake folder and the runtime's sources")
    config.add_argument("--cmake", action="store_true", help="print only the OpenVINO CMake folder")
    config.add_argument("--source", action="store_true", help="print only the runtime's source folder")
    built = sub.add_parser("build", help="build the runtime with CMake against the openvino wheel")
    built.add_argument("--out", default=DEFAULT_BUILD)
    built.add_argument("--checks", action="store_true", help="also build dflow-runtime-checks (the tests run it)")
    seg = sub.add_parser("segment", help="dflow-stream's twin: the same frames through dflow.Segmenter")
    seg.add_argument("model")
    seg.add_argument("--input", required=True)
    seg.add_argument("--size", required=True)
    seg.add_argument("--format", default="yuyv", type=str.lower, choices=FORMATS)
    seg.add_argument("--masks")
    seg.add_argument("--probs")
    seg.add_argument("--prepared", help="the model-size RGB of each frame")
    seg.add_argument("--times")
    seg.add_argument("--threads", type=int, default=0)
    seg.add_argument("--precision", default="fp32", choices=PRECISIONS, help="int8 runs an int8 file, as dflow-stream")
    seg.add_argument("--streams", type=int, default=1, help="frame n goes to stream n %% N, each with its own state")
    seg.add_argument("--reset-every", type=int, default=0, help="reset each stream before every K-th of its frames")
    seg.add_argument("--repeat", type=int, default=1)
    seg.add_argument("--rss-every", type=int, default=1000)
    ben = sub.add_parser("bench", help="C++ against Python: ms per frame and resident memory")
    ben.add_argument("--models", default="dflow_cpu,fastscnn", help="names, checkpoints, .xml files or Hydra overrides")
    ben.add_argument("--camera", default="640x480")
    ben.add_argument("--format", default="yuyv", type=str.lower, choices=FORMATS)
    ben.add_argument("--frames", type=at_least(1), default=300)
    ben.add_argument("--rounds", type=at_least(1), default=3)
    classes_help = "own (the machine's), or classes to cap OpenVINO at"
    ben.add_argument("--classes", type=listed(("own", *CPU_CLASSES)), default="own,AVX2", help=classes_help)
    threads_help = "thread counts, comma-separated: numbers or all (0 or less: OpenVINO's choice, as dflow-stream's)"
    ben.add_argument("--threads", type=thread_counts(runtime_choice=True), default="2,1", help=threads_help)
    ben.add_argument("--precision", default="fp32", choices=PRECISIONS, help="int8: list int8 files in --models")
    ben.add_argument("--build", default=DEFAULT_BUILD)
    ben.add_argument("--out", default="outputs/runtime/bench.json")
    mat = sub.add_parser("match", help="a match without a reset, C++ and Segmenter: flat or not")
    mat.add_argument(
        "checkpoint", help="a .ckpt of dflow.train or an export beside it (its run's test split is streamed)"
    )
    mat.add_argument("--frames", type=int, default=36000)
    mat.add_argument("--threads", type=int, default=2)
    mat.add_argument(
        "--precision", default="fp32", choices=PRECISIONS, help="int8 runs an int8 export, as dflow-stream"
    )
    mat.add_argument("--agree", type=float, default=0.95, help="mask agreement with a fresh state that ends recovery")
    mat.add_argument("--build", default=DEFAULT_BUILD)
    mat.add_argument("--out", default="outputs/runtime/match.json")
    return parser


def show_config(args: argparse.Namespace) -> None:
    if args.cmake or args.source:
        print(openvino_cmake_dir() if args.cmake else source_dir())
        return
    cmake = openvino_cmake_dir()
    print(f"runtime sources: {source_dir()}\nOpenVINO CMake:  {cmake}")
    print(f"build: cmake -S {source_dir()} -B {DEFAULT_BUILD} -DOpenVINO_DIR={cmake}")
    print(f"       cmake --build {DEFAULT_BUILD}")


def measured(args: argparse.Namespace) -> None:
    """`bench` or `match`: its table on stdout, its result as JSON in --out and on stdout."""
    out = output_file(Path(args.out), NativeError)
    if args.command == "bench":
        result = bench(args)
        print(bench_table(result))
    else:
        from dflow.evaluation.match import match, match_table

        result = match(args)
        print(match_table(result))
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result))


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(thread_values_joined(argv))
    with user_errors("runtime"):
        if args.command == "config":
            show_config(args)
        elif args.command == "build":
            print(f"built {binary(build(args.out, checks=args.checks))}")
        elif args.command == "segment":
            summary = json.dumps(python_stream(args))
            # as dflow-stream: the summary on stderr where the frames' outputs take stdout
            print(summary, file=sys.stderr if any(p == "-" for _, p in outputs(args)) else sys.stdout)
        else:
            measured(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
