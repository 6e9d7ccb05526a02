"""Export a trained model to ONNX, with the recurrent state as explicit inputs and outputs.

    python -m dflow.export <checkpoint> [--out model.onnx] [--mode streaming|window] [--size WxH]
        [--window K] [--opset 18] [--frames 8]

The exported contract (inputs, outputs, the state fed back, the `dflow` metadata) is described in
`dflow.deploy.onnx`. After writing, the export is run with onnxruntime over `--frames` frames (the
state fed back) beside PyTorch, and the largest absolute difference is printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dflow.deploy.onnx import OPSET, export_onnx, verify
from dflow.deploy.segmenter import Segmenter
from dflow.deploy.sources import parse_size
from dflow.errors import user_errors


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dflow.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a .ckpt file written by dflow.train")
    parser.add_argument("--out", help="the .onnx file (default: beside the checkpoint, <name>.<mode>.onnx)")
    parser.add_argument("--mode", default="streaming", choices=["streaming", "window"])
    parser.add_argument("--size", help="WIDTHxHEIGHT (default: the run's data size)")
    parser.add_argument("--window", type=int, default=None, help="frames per window (default: the run's clip_len)")
    parser.add_argument("--opset", type=int, default=OPSET)
    parser.add_argument("--frames", type=int, default=8, help="frames to compare PyTorch and onnxruntime on")
    args = parser.parse_args(argv)
    with user_errors("export"):
        segmenter = Segmenter.from_checkpoint(
            args.checkpoint, size=parse_size(args.size), window=args.window, device="cpu"
        )
        ckpt = Path(args.checkpoint)
        out = Path(args.out) if args.out else ckpt.with_name(f"{ckpt.stem}.{args.mode}.onnx")
        meta = export_onnx(
            segmenter.net,
            out,
            size=segmenter.size,
            mode=args.mode,
            window=segmenter.window,
            threshold=segmenter.threshold,
            opset=args.opset,
        )
        diff = verify(segmenter.net, out, frames=args.frames)
    width, height = meta["size"]
    states = len(meta["state"])
    print(f"wrote {out} ({meta['mode']}, {width}x{height}, opset {meta['opset']}, {states} state tensors)")
    print(f"onnxruntime vs PyTorch over {args.frames} frames: max abs difference {diff:.3g}")
    print(json.dumps({"onnx": str(out), **meta, "max_abs_diff": diff}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
