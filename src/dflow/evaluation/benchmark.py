"""The bench's plan and runner: which settings `dflow.bench` times, and timing them all interleaved.

Interleaved, round by round, because a shared machine's speed drifts over minutes by more than two
models or engines differ by: every run sees the same drift, so per-round ratios hold where one
median after another's does not. Usage: docs/deploy.md#measure-speed-dflow-bench.
"""

from __future__ import annotations

import contextlib
import copy
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from dflow.deploy.cpu import ROBOT_THREADS, bf16_native_here, can_compile, cpu_flags, hardware_class
from dflow.errors import UserError
from dflow.evaluation.engines import ExportedFiles
from dflow.evaluation.profiling import p90, time_calls
from dflow.models.base import SegmentationModel

TORCH_ENGINES = ("eager", "compiled")
EXPORTED_ENGINES = ("onnxruntime", "openvino")
ENGINES = TORCH_ENGINES + EXPORTED_ENGINES
DEPLOYABLE = ("eager", "onnxruntime", "openvino")
ENGINE_PRECISIONS = {
    "eager": ("fp32", "bf16"),
    "compiled": ("fp32", "bf16"),
    "onnxruntime": ("fp32", "int8"),
    "openvino": ("fp32", "bf16", "int8"),
}
# the frame-by-frame baseline the race is run against, where it is timed
RACE_BASELINE = "fastscnn"


class BenchError(UserError, ValueError):
    """A bench setting that cannot be run; the message names it."""


@dataclass
class Plan:
    """What a bench run times: every (engine, precision) of `pairs` at every thread count, each
    model at `size` (and `window` frames in window mode), and why each setting asked for and left
    out was left out."""

    device: torch.device
    threads: list[int]
    precisions: list[str]
    engines: list[str]
    size: tuple[int, int] = (320, 240)
    window: int = 8
    channels_last: bool = False
    skipped: list[str] = field(default_factory=list)

    @property
    def pairs(self) -> list[tuple[str, str]]:
        return [(e, p) for e in self.engines for p in self.precisions if p in ENGINE_PRECISIONS[e]]

    def drop(self, kind: list[str], item: str, why: str) -> None:
        """Leave `item` out of `kind` (plan.engines or plan.precisions), noting "item: why"."""
        if item in kind:
            kind.remove(item)
            self.skipped.append(f"{item}: {why}")


def bf16_native(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bf16_native_here()  # the hardware's, unless ONEDNN_MAX_CPU_ISA caps it away


def make_plan(asked: Plan, robot: bool, emulated: str | None) -> Plan:
    """What of `asked` can run on its device (in the class `emulated` caps it to, or the
    robot-class profile), each setting left out named with its reason."""
    plan = copy.deepcopy(asked)  # asked stays as it was
    _fit_precisions(plan, robot)
    _fit_engines(plan, emulated)
    _note_what_is_left_out(plan)
    return plan


def _fit_precisions(plan: Plan, robot: bool) -> None:
    if robot:
        if plan.device.type != "cpu":
            raise BenchError("--profile robot emulates a robot's CPU core: it runs with --device cpu only")
        if plan.threads != [ROBOT_THREADS]:
            plan.skipped.append(f"threads {','.join(map(str, plan.threads))}: the robot-class profile runs 1 thread")
        plan.threads = [ROBOT_THREADS]
        plan.drop(plan.precisions, "bf16", "the robot-class profile computes in fp32 (a robot's Atom has no bf16)")
    if "bf16" in plan.precisions and not bf16_native(plan.device):
        why = "this CPU class" if plan.device.type == "cpu" else plan.device.type
        plan.drop(plan.precisions, "bf16", f"{why} has no native bf16, so bf16 autocast would only emulate it")
    if plan.device.type == "cuda":
        plan.threads = [torch.get_num_threads()]


def _fit_engines(plan: Plan, emulated: str | None) -> None:
    if plan.device.type != "cpu":
        for e in EXPORTED_ENGINES:
            plan.drop(plan.engines, e, "the exported engines are timed on the CPU (--device cpu)")
    if emulated and emulated != hardware_class(cpu_flags()):  # a cap at the CPU's own class emulates nothing
        mlas = "its kernels (MLAS) pick their ISA from the CPU's own flags and take no cap"
        plan.drop(plan.engines, "onnxruntime", f"{mlas}, so it cannot emulate {emulated}")
    if "openvino" in plan.engines:
        import importlib.util

        if importlib.util.find_spec("openvino") is None:
            plan.drop(plan.engines, "openvino", "not installed (pip install 'dflow[openvino]')")
        elif emulated == "SSE":
            plan.drop(
                plan.engines, "openvino", "its CPU plugin does not start with oneDNN capped at SSE (the robot class)"
            )
    if "compiled" in plan.engines and not can_compile(plan.device.type):
        plan.drop(plan.engines, "compiled", "torch.compile needs a C++ compiler on the CPU")


def _note_what_is_left_out(plan: Plan) -> None:
    if "int8" in plan.precisions and not any(e in EXPORTED_ENGINES for e in plan.engines):
        plan.drop(plan.precisions, "int8", "it runs in onnxruntime or openvino, and neither is timed here")
    for p in plan.precisions:
        without = [e for e in plan.engines if p not in ENGINE_PRECISIONS[e]]
        if without:
            runs_it = [e for e, precisions_of in ENGINE_PRECISIONS.items() if p in precisions_of]
            plan.skipped.append(f"{p} in {', '.join(without)}: {p} runs in {', '.join(runs_it)}")
    if not plan.pairs:
        plan.skipped.append("nothing is left to time: every precision or engine asked for was skipped")


@dataclass
class Run:
    """One timed setting of one model; `times` holds each round's per-frame milliseconds."""

    model: str
    engine: str
    precision: str
    threads: int
    mode: str
    call: Callable[[], None]
    times: list[list[float]] = field(default_factory=list)

    @property
    def deployable(self) -> bool:
        return self.engine in DEPLOYABLE

    @property
    def setting(self) -> str:
        return f"{self.engine} {self.precision}/{self.threads}"

    def round_ms(self) -> list[float]:
        """The median ms per frame of each round."""
        return [statistics.median(frames) for frames in self.times]

    @property
    def median_ms(self) -> float:
        """The median ms over every frame of every round: the bench table's figure, which ranks the runs."""
        return statistics.median(t for frames in self.times for t in frames)

    def summary(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "precision": self.precision,
            "engine": self.engine,
            "threads": self.threads,
            "deployable": self.deployable,
            "median_ms": self.median_ms,
            "p90_ms": p90([t for frames in self.times for t in frames]),
            "round_ms": self.round_ms(),
        }


def autocast(precision: str, device: torch.device):
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


@contextlib.contextmanager
def frozen_compile():
    """torch.compile (inductor) with frozen weights while the bench runs: constants folded,
    convolution weights pre-packed, the cells' element-wise gate arithmetic fused into one kernel."""
    import torch._inductor.config as inductor

    before = inductor.freezing
    inductor.freezing = True
    try:
        yield
    finally:
        inductor.freezing = before
        torch._dynamo.reset()


def torch_caller(net: SegmentationModel, plan: Plan, mode: str, precision: str, compiled: bool) -> Callable[[], None]:
    """One new frame per call of a model or an exported one (`dflow.deploy.runtimes`): streaming, a
    recurrent step with the state carried (a model without a state: its forward on the frame);
    window, the last `window` frames through forward from a fresh state. Compiled, the first call
    compiles (the warm-up, untimed)."""
    (width, height), window, device = plan.size, plan.window, plan.device
    g = torch.Generator().manual_seed(0)
    fmt = torch.channels_last if plan.channels_last else torch.contiguous_format
    frames = max(4, window)
    video = [
        torch.rand(1, 3, height, width, generator=g).to(device).contiguous(memory_format=fmt) for _ in range(frames)
    ]
    clip = torch.stack(video[:window], dim=1) if mode == "window" else None
    wrap = torch.compile if compiled else (lambda fn: fn)
    step = wrap(net.step) if net.recurrent and mode == "streaming" else None
    forward = wrap(net.forward)
    state: Any = None
    index = 0

    def call() -> None:
        nonlocal state, index
        with torch.inference_mode(), autocast(precision, device):
            if clip is not None:
                forward(clip)
            elif step is not None:
                _, state = step(video[index % len(video)], state)
            else:
                forward(video[index % len(video)][:, None])
        index += 1

    return call


def model_runs(name: str, net: SegmentationModel, plan: Plan, scratch: Path) -> list[Run]:
    """Every run of one model the plan asks for (exported once into `scratch` where an exported
    engine is timed)."""
    exported = ExportedFiles(net, plan.size, scratch)
    modes = ["streaming", "window"] if net.recurrent else ["streaming"]
    runs = []
    for count in plan.threads:
        for engine, precision in plan.pairs:
            if engine in EXPORTED_ENGINES:
                as_exported = replace(plan, window=1, channels_last=False)  # 4 NCHW frames, as an export reads them
                call = torch_caller(exported.open(engine, precision, count), as_exported, "streaming", "fp32", False)
                runs.append(Run(name, engine, precision, count, "streaming", call))
                continue
            for mode in modes:
                call = torch_caller(net, plan, mode, precision, compiled=engine == "compiled")
                runs.append(Run(name, engine, precision, count, mode, call))
    return runs


def time_rounds(runs: list[Run], rounds: int, frames: int, warmup: int, progress: Any = None) -> None:
    """Warm every run up (a compiled one compiles here), then `rounds` rounds in which each run
    streams `frames` frames in turn; each frame's ms goes to `run.times`."""
    before = torch.get_num_threads()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")  # time_calls waits for its queue
    try:
        for run in runs:
            torch.set_num_threads(run.threads)
            for _ in range(max(warmup, 1)):
                run.call()
            if progress is not None:
                progress.advance(f"warm-up, {run.model}: {run.engine} {run.precision} {run.mode}")
        for done in range(1, rounds + 1 if runs else 1):
            for run in runs:
                torch.set_num_threads(run.threads)
                run.times.append(time_calls(run.call, 0, frames, device))
            if progress is not None:
                progress.advance(f"round {done} of {rounds}")
    finally:
        torch.set_num_threads(before)


def fold_ratios(runs: list[Run], folded: dict[str, dict[str, str]]) -> dict[str, dict[str, dict[str, float]]]:
    """{model: {"engine precision/threads": {"ms": the unfolded model's median ms, fold: the median
    over rounds of its time over the unfolded model's}}}, streaming, for every model with folds;
    `folded` maps a model to {fold level: the name its folded variant was timed under}."""
    streaming = {(r.model, r.setting): r.round_ms() for r in runs if r.mode == "streaming"}
    found: dict[str, dict[str, dict[str, float]]] = {}
    for name, variants in folded.items():
        if len(variants) < 2 or "none" not in variants:
            continue
        for (model, setting), base in streaming.items():
            if model != variants["none"]:
                continue
            entry = {"ms": statistics.median(base)}
            for level, variant in variants.items():
                if level != "none" and (variant, setting) in streaming:
                    per_round = [v / b for v, b in zip(streaming[(variant, setting)], base, strict=True)]
                    entry[level] = statistics.median(per_round)
            found.setdefault(name, {})[setting] = entry
    return found


def race(runs: list[Run], baseline: str = RACE_BASELINE) -> dict[str, Any] | None:
    """Each model's fastest deployable streaming run (by `Run.median_ms`, as the bench's targets pick
    it) and its ms, against the baseline's, round by round: in each round the best of a model's
    deployable runs over the best of the baseline's; the median of those ratios over rounds, with
    their lowest and highest. None without the baseline."""
    by_model: dict[str, list[Run]] = {}
    for run in runs:
        if run.deployable and run.mode == "streaming" and run.times:
            by_model.setdefault(run.model, []).append(run)
    if baseline not in by_model:
        return None

    def best_per_round(model: str) -> list[float]:
        return [min(values) for values in zip(*(r.round_ms() for r in by_model[model]), strict=True)]

    base = best_per_round(baseline)
    found: dict[str, Any] = {"baseline": baseline, "rounds": len(base), "models": {}}
    for model, model_runs_ in by_model.items():
        fastest = min(model_runs_, key=lambda r: r.median_ms)
        ratios = [m / b for m, b in zip(best_per_round(model), base, strict=True)]
        found["models"][model] = {
            "engine": fastest.engine,
            "precision": fastest.precision,
            "threads": fastest.threads,
            "ms": fastest.median_ms,
            "ratio": statistics.median(ratios),
            "ratio_low": min(ratios),
            "ratio_high": max(ratios),
        }
    return found
