"""A match without a reset (`dflow runtime match`): a checkpoint's test sequences chained, cuts
included, streamed through the C++ runtime and through `Segmenter`, both on OpenVINO, the state
never reset.

A sequence's Dice is taken on its second pass, not its first: on the first, the first sequence
starts from a fresh state, not after a cut. Figures: docs/results.md#a-match-without-a-reset.
"""

from __future__ import annotations

import math
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dflow.deploy.native import (
    NativeError,
    binary,
    export_ir,
    limit_threads,
    memory_kb,
    stream,
    stream_command,
    summary_of,
)
from dflow.evaluation.runs import run_datamodule
from dflow.evaluation.streaming import dice as stream_dice
from dflow.output.tables import markdown_table

WINDOW = 1000  # frames at each end compared for flatness (a quarter of a shorter match)
FLAT = 0.05
DICE_DRIFT = 0.005


def dice(counts: np.ndarray) -> float:
    """`dflow eval`'s streaming Dice over the frames of `counts` (rows: tp, predicted, labelled)."""
    tp, pred, lab = counts.sum(axis=0)
    return float(stream_dice(tp, pred - tp, lab - tp))


def frame_counts(mask: np.ndarray, label: np.ndarray) -> tuple[int, int, int]:
    return int(np.count_nonzero(mask & label)), int(np.count_nonzero(mask)), int(np.count_nonzero(label))


OFFSETS = (0, 1, 2, 5, 10, 20)  # frames after a cut at which the agreement with a fresh state is reported


def agreement(carried: np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """Per frame, the share of pixels whose mask is the same from the carried and from a fresh state."""
    return (carried == fresh).reshape(len(carried), -1).mean(axis=1)


def recovery(agree_per_frame: np.ndarray, agree: float) -> int:
    """Frames after a cut until the agreement with a fresh state stays at `agree` or more for the
    rest of the sequence (its length: never)."""
    below = np.flatnonzero(agree_per_frame < agree)
    return 0 if below.size == 0 else int(below[-1]) + 1


class Recorder:
    """What one runtime's pass over the chained frames gives: counts per frame, times, memory, and
    the masks of the first and the last pass."""

    def __init__(self, labels: np.ndarray, total: int, labelled: np.ndarray | None = None):
        self.labels, self.total, self.length = labels, total, len(labels)
        # an unlabelled frame (sparse labels) is streamed and counts nothing
        self.labelled = np.ones(len(labels), bool) if labelled is None else labelled
        self.counts = np.zeros((total, 3), np.int64)
        self.last = np.zeros(labels.shape, bool)
        self.last_start = (total // self.length - 1) * self.length

    def add(self, n: int, mask: np.ndarray) -> None:
        i = n % self.length
        if self.labelled[i]:
            self.counts[n] = frame_counts(mask, self.labels[i])
        if n >= self.last_start:
            self.last[i] = mask


def flat(first: float, last: float) -> dict[str, Any]:
    return {"first": first, "last": last, "ratio": last / first, "flat": abs(last / first - 1) <= FLAT}


def window_and_every(total: int) -> tuple[int, int]:
    """Frames compared at each end, and frames between memory samples (ten samples per window)."""
    window = min(WINDOW, total // 4)
    return window, max(1, window // 10)


def summarize(rec: Recorder, ms: np.ndarray, rss_kb: list[int], fresh: np.ndarray, spans: list[tuple], agree: float):
    window, every = window_and_every(rec.total)
    per_window = max(1, window // every)
    per_sequence, fresh_all = [], []
    for s, (a, b) in enumerate(spans):
        first = dice(rec.counts[rec.length + a : rec.length + b])  # the second pass: every sequence after a cut
        last = dice(rec.counts[rec.last_start + a : rec.last_start + b])
        labelled = rec.labelled[a:b]
        pairs = zip(fresh[a:b][labelled], rec.labels[a:b][labelled], strict=True)
        fresh_counts = np.array([frame_counts(m, lab) for m, lab in pairs], np.int64).reshape(-1, 3)
        fresh_all.append(fresh_counts)
        agrees = agreement(rec.last[a:b], fresh[a:b])
        per_sequence.append(
            {
                "sequence": s,
                "frames": b - a,
                "dice_fresh": dice(fresh_counts),
                "dice_second_pass": first,
                "dice_last_pass": last,
                "recovery_frames": recovery(agrees, agree),
                "agreement_after_cut": {k: float(agrees[k]) for k in OFFSETS if k < b - a},
            }
        )
    drifts = [abs(s["dice_last_pass"] - s["dice_second_pass"]) for s in per_sequence]
    drift = max((d for d in drifts if not math.isnan(d)), default=math.nan)
    recoveries = [s["recovery_frames"] for s in per_sequence]
    return {
        "frames": rec.total,
        "passes": rec.total // rec.length,
        "window": window,
        "ms": flat(float(np.median(ms[:window])), float(np.median(ms[-window:]))),
        "ms_per_window": [float(np.median(ms[i : i + window])) for i in range(0, len(ms) - window + 1, window)],
        "rss_mib": flat(statistics.mean(rss_kb[:per_window]) / 1024, statistics.mean(rss_kb[-per_window:]) / 1024),
        # pooled over every sequence's frames, as eval's streaming Dice
        "dice_fresh": dice(np.concatenate(fresh_all)),
        "dice_second_pass": dice(rec.counts[rec.length : 2 * rec.length]),
        "dice_last_pass": dice(rec.counts[rec.last_start : rec.last_start + rec.length]),
        "dice_drift_max": drift,
        "dice_steady": drift <= DICE_DRIFT,
        "recovery_mean": statistics.mean(recoveries),
        "recovery_max": max(recoveries),
        "agreement_after_cut": {
            k: statistics.mean(found)
            for k in OFFSETS
            if (found := [s["agreement_after_cut"][k] for s in per_sequence if k in s["agreement_after_cut"]])
        },
        "never_recovered": sum(r == s["frames"] for r, s in zip(recoveries, per_sequence, strict=True)),
        "sequences": per_sequence,
    }


def run_cpp(args, model: Path, folder: Path, frames: np.ndarray, rec: Recorder, spans: list[tuple[int, int]]):
    height, width = frames.shape[1:3]
    chained = folder / "pass.rgb"
    frames.tofile(chained)
    every = window_and_every(rec.total)[1]
    same = {"threads": args.threads, "precision": args.precision}  # each fresh pass runs as the chained one
    repeat = rec.total // rec.length
    options = {"masks": "-", "times": folder / "times.f32", **same, "repeat": repeat, "rss_every": every}
    command = stream_command(args.build, model, chained, (width, height), "rgb", **options)
    log = folder / "cpp.log"
    with log.open("w") as err, subprocess.Popen(command, stdout=subprocess.PIPE, stderr=err) as proc:
        for n in range(rec.total):
            data = proc.stdout.read(width * height)
            if len(data) != width * height:
                break
            rec.add(n, np.frombuffer(data, np.uint8).reshape(height, width) > 0)
    if proc.returncode != 0:
        raise NativeError(f"dflow-stream failed: {log.read_text()[-2000:]}")
    summary = summary_of(log.read_text())
    fresh = []  # each sequence alone from a fresh state, for the recovery after each cut
    for a, b in spans:
        one = folder / "sequence.rgb"
        frames[a:b].tofile(one)
        stream(args.build, model, one, (width, height), "rgb", masks=folder / "fresh.raw", **same)
        fresh.append(np.fromfile(folder / "fresh.raw", np.uint8).reshape(b - a, height, width) > 0)
    ms = np.fromfile(folder / "times.f32", np.float32)
    return rec, ms, summary["rss_kb_every"], np.concatenate(fresh)


def run_python(args, model: Path, frames: np.ndarray, rec: Recorder, spans: list[tuple[int, int]]):
    from dflow.deploy.segmenter import Segmenter

    limit_threads(args.threads)
    seg = Segmenter.load(model, engine="openvino", precision=args.precision, threads=args.threads)
    ms, rss, every = np.zeros(rec.total), [], window_and_every(rec.total)[1]
    for n in range(rec.total):
        start = time.perf_counter()
        mask, _ = seg.segment(frames[n % len(frames)])
        ms[n] = (time.perf_counter() - start) * 1000
        if n % every == 0:
            rss.append(memory_kb()[0])
        rec.add(n, mask)
    fresh = []
    for a, b in spans:
        seg.reset()
        fresh += [seg.segment(frame)[0] for frame in frames[a:b]]
    return rec, ms, rss, np.stack(fresh)


def match(args) -> dict[str, Any]:
    binary(args.build)
    ckpt = Path(args.checkpoint)
    datamodule = run_datamodule(ckpt.parent.parent)
    if datamodule is None:
        raise NativeError(f"{ckpt}: no .hydra/config.yaml in {ckpt.parent.parent}, so no test split to stream")
    sequences = datamodule.dataset("test").sequences
    frames = np.concatenate([s.frames for s in sequences])
    labels = np.concatenate([s.masks for s in sequences]).astype(bool)
    labelled = np.concatenate([s.is_labelled for s in sequences])
    ends = np.cumsum([len(s.frames) for s in sequences]).tolist()
    spans = list(zip([0, *ends[:-1]], ends, strict=True))  # each sequence's frames [a, b) in one pass
    total = len(frames) * max(2, math.ceil(args.frames / len(frames)))  # at least two passes
    with tempfile.TemporaryDirectory(prefix="dflow-match-") as scratch:
        folder = Path(scratch)
        model = export_ir(str(ckpt), folder)
        cpp = run_cpp(args, model, folder, frames, Recorder(labels, total, labelled), spans)
        python = run_python(args, model, frames, Recorder(labels, total, labelled), spans)
    result = {
        "checkpoint": str(ckpt),
        "size": [int(frames.shape[2]), int(frames.shape[1])],
        "sequences": len(sequences),
        "pass_frames": len(frames),
        "threads": args.threads,
        "precision": args.precision,
        "agree": args.agree,
    }
    for name, (rec, ms, rss, fresh) in (("cpp", cpp), ("python", python)):
        result[name] = summarize(rec, ms, rss, fresh, spans, args.agree)
    result["cpp_python_mask_agreement"] = float((cpp[0].last == python[0].last).mean())
    return result


def match_table(result: dict[str, Any]) -> str:
    head = [
        "runtime",
        "frames",
        "ms first / last window",
        "RSS MiB first / last",
        "Dice pass 2 / last",
        "max per-sequence drift",
        "Dice from a fresh state",
        "recovery frames mean / max",
    ]
    rows = []
    for name, label in (("cpp", "C++"), ("python", "Python Segmenter")):
        r = result[name]
        rows.append(
            [
                label,
                r["frames"],
                f"{r['ms']['first']:.2f} / {r['ms']['last']:.2f} ({r['ms']['ratio']:.3f}x)",
                f"{r['rss_mib']['first']:.1f} / {r['rss_mib']['last']:.1f} ({r['rss_mib']['ratio']:.3f}x)",
                f"{r['dice_second_pass']:.4f} / {r['dice_last_pass']:.4f}",
                f"{r['dice_drift_max']:.4f}",
                f"{r['dice_fresh']:.4f}",
                f"{r['recovery_mean']:.1f} / {r['recovery_max']}",
            ]
        )
    cpp = result["cpp"]["agreement_after_cut"]
    after = ", ".join(f"{k}: {v:.3f}" for k, v in cpp.items())
    return (
        markdown_table(head, rows) + f"\n\nC++ mask agreement with a fresh state, frames after a cut: {after}; "
        f"recovery = frames until it stays at {result['agree']} or more"
    )
