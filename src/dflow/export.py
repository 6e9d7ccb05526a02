"""Export a trained model to ONNX (and OpenVINO IR), with the recurrent state as explicit inputs
and outputs, optionally quantized to int8.

Each file written is run beside PyTorch; for int8 the difference printed measures the quantization,
not a fault. Usage: docs/deploy.md#export-to-onnx-with-the-state; the contract: `dflow.deploy.onnx`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from dflow.data.sources import parse_size
from dflow.deploy.contract import ExportError
from dflow.deploy.folds import FOLDS, auto_fold, fold
from dflow.deploy.onnx import OPSET, export_onnx
from dflow.deploy.quantize import (
    DEFAULT_FRAMES,
    QuantizationError,
    check_int8_mode,
    quantize,
    source_sequences,
    split_sequences,
)
from dflow.deploy.runtimes import ENGINES, open_model, save_ir, verify
from dflow.deploy.segmenter import Segmenter
from dflow.deploy.specs import is_overrides
from dflow.errors import CheckpointError, at_least, user_errors


def calibration(source: str, checkpoint: Path, size: tuple[int, int], frames: int) -> list:
    """The calibration sequences `--calibration` names."""
    if source != "train":
        return source_sequences(source, size, frames)
    from dflow.evaluation.runs import run_training_sequences

    sequences = run_training_sequences(checkpoint)
    if sequences is None:
        raise QuantizationError(
            f"--calibration train reads the run's training split from {checkpoint.parent.parent}/.hydra/config.yaml, "
            "which is not there; give --calibration <video or image folder> of frames like the deployment's"
        )
    return split_sequences(sequences, size, frames)


def write_weights_only(checkpoint: str, out: Path) -> int:
    """The checkpoint less its optimiser and loop states: what a robot, a fine-tune's `init=` or a
    pretrained model in `dflow/models/weights/` needs."""
    import torch

    from dflow.models.checkpoint import read_checkpoint
    from dflow.models.pretrained import resolve, weights_only

    source = resolve(checkpoint)
    if not source.is_file():
        raise CheckpointError(str(source), "does not exist; give a .ckpt written by dflow.train")
    slim = weights_only(read_checkpoint(source))
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    torch.save(slim, partial)
    partial.replace(out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB; {source.stat().st_size / 1e6:.2f} MB with its optimiser)")
    print(json.dumps({"weights_only": str(out), "bytes": out.stat().st_size, "source": str(source)}))
    return 0


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dflow.export", description=__doc__.split("\n\n")[0])
    model_help = "a .ckpt of dflow.train, or Hydra overrides ('model=dflow cell=convlstm', untrained)"
    parser.add_argument("checkpoint", help=model_help)
    parser.add_argument("--out", help="the .onnx file (default: beside the checkpoint, <name>.<mode>.onnx)")
    parser.add_argument("--mode", default="streaming", choices=["streaming", "window"])
    parser.add_argument("--size", help="WIDTHxHEIGHT (default: the run's data size)")
    parser.add_argument("--window", type=int, help="frames per window (default: the run's clip_len)")
    # below 18 torch's exporter converts down to an invalid graph (its Split), written before the check
    parser.add_argument("--opset", type=at_least(OPSET), default=OPSET)
    parser.add_argument("--frames", type=at_least(1), default=8, help="frames to compare each export with PyTorch on")
    engine_help = "openvino: also write the OpenVINO IR (.xml, .bin)"
    parser.add_argument("--engine", default="onnxruntime", choices=ENGINES, help=engine_help)
    fold_help = "export the D-Flow rewritten by dflow.deploy.folds (the same logits): auto picks what measured faster"
    parser.add_argument("--fold", default="auto", choices=["auto", *FOLDS], help=fold_help)
    parser.add_argument("--int8", action="store_true", help="also write an int8 model (<name>.int8.onnx)")
    calibration_help = "int8 calibration frames: train (the run's training split), or a video or image folder"
    parser.add_argument("--calibration", help=calibration_help)
    parser.add_argument("--calibration-frames", type=at_least(1), default=DEFAULT_FRAMES)
    weights_help = "write the checkpoint without its optimiser state; no export"
    parser.add_argument("--weights-only", metavar="OUT", help=weights_help)
    return parser


def default_out(checkpoint: str, mode: str) -> Path:
    """Beside a checkpoint; under outputs/export/ for overrides or a pretrained model."""
    if is_overrides(checkpoint):
        return Path("outputs") / "export" / f"model.{mode}.onnx"
    if checkpoint.startswith("pretrained:"):
        return Path("outputs") / "export" / f"{checkpoint.split(':', 1)[1]}.{mode}.onnx"
    ckpt = Path(checkpoint)
    return ckpt.with_name(f"{ckpt.stem}.{mode}.onnx")


def export(args: argparse.Namespace) -> tuple[Path, dict[str, Any], dict[str, float]]:
    """Write the exports `args` asks for; (the .onnx, its metadata, each file's difference from PyTorch)."""
    if args.out and not args.out.lower().endswith(".onnx"):  # before any work: the runtimes tell an export by it
        raise ExportError(f"--out {args.out}: an export is an .onnx file; give a name ending .onnx (model.onnx)")
    if args.int8 and not args.calibration:
        raise QuantizationError("--int8 needs calibration frames: set --calibration train (or a video or folder)")
    if args.calibration and not args.int8:
        raise QuantizationError("--calibration is for --int8; add --int8 or drop --calibration")
    if args.int8:
        check_int8_mode(args.mode, "--int8 with --mode window")
    opened = Segmenter.from_overrides if is_overrides(args.checkpoint) else Segmenter.from_checkpoint
    segmenter = opened(args.checkpoint, size=parse_size(args.size), window=args.window, device="cpu", fold="none")
    # auto: the folds that measured faster in the runtimes (dflow.deploy.folds)
    level = auto_fold(segmenter.net, exported=True) if args.fold == "auto" else args.fold
    segmenter.net = fold(segmenter.net, level)
    out = Path(args.out) if args.out else default_out(args.checkpoint, args.mode)
    # the calibration frames are read before any file is written: a source that cannot be read
    # leaves the exports there as they were (not a new .onnx beside an older .int8.onnx)
    frames = args.calibration_frames
    sequences = calibration(args.calibration, Path(args.checkpoint), segmenter.size, frames) if args.int8 else None
    out.parent.mkdir(parents=True, exist_ok=True)
    # written and checked under a temporary folder beside `out`, then renamed: a failure leaves what was there
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent) as scratch:
        meta, checks = write_and_check(args, segmenter, Path(scratch) / out.name, sequences)
        for path in sorted(Path(scratch).iterdir(), key=lambda p: p.suffix == ".xml"):  # an IR's .bin first
            os.replace(path, out.with_name(path.name))
    return out, meta, {str(out.with_name(Path(path).name)): diff for path, diff in checks.items()}


def int8_path(out: Path) -> Path:
    """<name>.int8.onnx beside `out`, whatever the case of its .onnx."""
    name = out.name[: -len(".onnx")] if out.name.lower().endswith(".onnx") else out.name
    return out.with_name(name + ".int8.onnx")


def write_and_check(
    args: argparse.Namespace, segmenter: Segmenter, out: Path, sequences: list | None
) -> tuple[dict[str, Any], dict[str, float]]:
    """Write the files `args` asks for at `out` and beside it; (the metadata, each file's difference from PyTorch)."""
    meta = export_onnx(
        segmenter.net,
        out,
        size=segmenter.size,
        mode=args.mode,
        window=segmenter.window,
        threshold=segmenter.threshold,
        opset=args.opset,
    )
    written = [out]
    if args.int8:
        int8 = int8_path(out)
        quantize(out, int8, sequences, frames=args.calibration_frames, source=args.calibration)
        written.append(int8)
    if args.engine == "openvino":
        written += [save_ir(path, path.with_suffix(".xml")) for path in list(written)]
    checks = {str(path): verify(segmenter.net, open_model(path, args.engine), frames=args.frames) for path in written}
    return meta, checks


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    with user_errors("export"):
        if args.weights_only:
            return write_weights_only(args.checkpoint, Path(args.weights_only))
        out, meta, checks = export(args)
    width, height = meta["size"]
    print(f"wrote {out} ({meta['mode']}, {width}x{height}, opset {meta['opset']}, {len(meta['state'])} state tensors)")
    for path, diff in checks.items():
        kind = "int8" if ".int8." in Path(path).name else "fp32"
        print(f"{path} ({kind}) in {args.engine} vs PyTorch over {args.frames} frames: max abs difference {diff:.3g}")
    diff = checks[str(out)]
    print(json.dumps({"onnx": str(out), **meta, "max_abs_diff": diff, "engine": args.engine, "checks": checks}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
