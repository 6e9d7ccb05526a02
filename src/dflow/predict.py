"""Run a trained model over a video, an image folder or a camera, frame by frame.

Usage: docs/deploy.md; `--as-labels`, draft labels to correct: docs/data.md#your-own-recordings.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from dflow.data.folder import FRAME_SUFFIXES, label_files, list_frames, refuse_shared_stems
from dflow.data.sources import IMAGE_SUFFIXES, camera_index, open_images, open_source, parse_size
from dflow.data.staging import staged_files, write_image
from dflow.deploy.contract import PRECISIONS
from dflow.deploy.cpu import device_flag
from dflow.errors import UserError, user_errors


class PredictError(UserError, ValueError):
    """Bad input to dflow.predict; the message names it and what would fix it."""


# the overlay's codecs, first choice first: H.264 in MP4 and VP8 in WebM play in browsers; MPEG-4
# Part 2 (mp4v) is the fallback every OpenCV build writes, which desktop players open
OVERLAY_CODECS = (("avc1", ".mp4"), ("VP80", ".webm"), ("mp4v", ".mp4"))


def overlay_writer(out: Path, fps: float, size: tuple[int, int], codecs=OVERLAY_CODECS):
    """(writer, path, codec) of the first codec this OpenCV build opens, checked with isOpened()."""
    tried = []
    for codec, suffix in codecs:
        path = out / f"overlay{suffix}"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, size)
        if writer.isOpened():
            return writer, path, codec
        writer.release()
        path.unlink(missing_ok=True)
        tried.append(f"{codec} ({path})")
    raise PredictError(
        f"OpenCV could not open a video writer for the overlay with any codec: tried {', '.join(tried)}; "
        "check that the folder is writable and that this OpenCV build has FFmpeg, or drop --overlay"
    )


def write_cvat_masks(labels: Path, archive: Path) -> None:
    """The draft labels as CVAT's Segmentation Mask import (labelmap.txt, ImageSets/Segmentation/default.txt,
    SegmentationClass/<frame>.png in the label's colour), to correct there and export back."""
    import zipfile

    found = label_files(labels)  # the suffix in any case, as training reads them
    names = sorted(found)
    partial = archive.with_name(archive.name + ".partial")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("labelmap.txt", "# label:color_rgb:parts:actions\nbackground:0,0,0::\ntarget:250,50,83::\n")
        z.writestr("ImageSets/Segmentation/default.txt", "".join(f"{name}\n" for name in names))
        for name in names:
            mask = cv2.imread(str(found[name]), cv2.IMREAD_GRAYSCALE) > 0
            colour = np.zeros((*mask.shape, 3), np.uint8)
            colour[mask] = (83, 50, 250)  # BGR of the label map's 250,50,83
            z.writestr(f"SegmentationClass/{name}.png", cv2.imencode(".png", colour)[1].tobytes())
    partial.replace(archive)


def output_folders(args: argparse.Namespace) -> tuple[Path, Path]:
    """(the output folder, the folder the masks go to), refused before any model loads where
    they would overwrite masks or an overlay, or write nothing."""
    if not args.masks and not args.overlay:
        raise PredictError("nothing to write: --no-masks without --overlay; drop --no-masks or add --overlay")
    source = Path(args.source)
    if args.as_labels and not args.out and source.name == "frames":  # a sequence's frames: labels/ beside them
        out = source.parent
    else:
        camera = camera_index(str(args.source))
        name = source.absolute().stem if camera is None else f"camera{camera}"  # absolute: "." has no stem
        out = Path(args.out or Path("outputs") / "predict" / name)
    mask_dir = out / ("labels" if args.as_labels else "masks")
    if not args.overwrite and args.masks and mask_dir.is_dir() and any(mask_dir.iterdir()):
        raise PredictError(f"{mask_dir} already holds masks; pass --overwrite or choose another --out")
    # an overlay there is kept as masks are: each codec tried writes (or removes) its own file
    held = [path for path in (out / f"overlay{suffix}" for _, suffix in OVERLAY_CODECS) if path.exists()]
    if not args.overwrite and args.overlay and held:
        raise PredictError(f"an overlay is already at {held[0]}; pass --overwrite or choose another --out")
    if args.as_labels and not args.masks:
        raise PredictError("--as-labels writes the masks as labels; drop --no-masks")
    return out, mask_dir


def open_frames(args: argparse.Namespace, mask_dir: Path):
    """open_source of the source; for draft labels from a folder only the loader's frames, listed
    once, since a label without a frame it reads stops training; the others skipped in a one-line note.
    Two images of a folder with one stem are refused, as the loader refuses them: both would take one mask."""
    folder = Path(args.source).expanduser()
    if not folder.is_dir():
        return open_source(str(args.source))
    listed = list_frames(folder, IMAGE_SUFFIXES)
    skipped = [p.name for p in listed if p.suffix.lower() not in FRAME_SUFFIXES] if args.as_labels else []
    if skipped:
        shown = ", ".join(skipped[:5]) + (", ..." if len(skipped) > 5 else "")
        print(
            f"dflow.predict: --as-labels skips {len(skipped)} image(s) in {folder} that training does not read "
            f"({shown}); save them as .png to label them",
            file=sys.stderr,
        )
    suffixes = FRAME_SUFFIXES if args.as_labels else IMAGE_SUFFIXES
    images = [p for p in listed if p.suffix.lower() in suffixes]
    if args.masks:  # each mask is named by its frame's stem, as the loader names its label
        refuse_shared_stems(images, mask_dir, "mask")
    return open_images(folder, images, suffixes)


def overlay_frame(frame: np.ndarray, mask: np.ndarray, video_size: tuple[int, int]) -> np.ndarray:
    """A BGR frame tinted where its mask is set (in RGB, as dflow.eval's figures), at the video's size."""
    from dflow.output.figures import overlay

    tinted = cv2.cvtColor(overlay(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), mask), cv2.COLOR_RGB2BGR)
    if tinted.shape[1::-1] != video_size:  # OpenCV's writer drops a frame of another size silently
        tinted = cv2.resize(tinted, video_size, interpolation=cv2.INTER_AREA)
    return tinted


def predict(args: argparse.Namespace) -> dict:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from dflow.deploy.segmenter import Segmenter

    out, mask_dir = output_folders(args)
    options = {"size": parse_size(args.size), "window": args.window, "mode": args.mode, "device": args.device}
    options.update(precision=args.precision, engine=args.engine, threads=args.threads, fold=args.fold)
    # a folder or video is checked before the model loads; a camera opens after it, so its first frames are not stale
    camera = camera_index(str(args.source)) is not None
    opened = None if camera else open_frames(args, mask_dir)
    segmenter = Segmenter.load(args.checkpoint, colour_order="bgr", **options)
    frames, count, fps = opened or open_frames(args, mask_dir)
    if args.max_frames is not None:
        count = min(count or args.max_frames, args.max_frames)

    # the masks are published when every frame has its mask: a failure part-way leaves mask_dir as it was
    staged = staged_files(mask_dir) if args.masks else contextlib.nullcontext()
    writer, overlay_path, codec = None, None, None
    model_s: list[float] = []
    started = time.perf_counter()
    n = 0
    columns = [TextColumn("predict"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()]
    with staged as staging, Progress(*columns, transient=False) as progress:
        bar = progress.add_task("frames", total=count)
        try:
            for name, frame in frames:
                if args.max_frames is not None and n >= args.max_frames:
                    break
                t0 = time.perf_counter()
                mask, _ = segmenter.segment(frame)
                model_s.append(time.perf_counter() - t0)
                if staging is not None:
                    write_image(staging / f"{name}.png", mask.astype(np.uint8) * 255, PredictError)
                if args.overlay:
                    if writer is None:
                        out.mkdir(parents=True, exist_ok=True)
                        video_size = frame.shape[1::-1]
                        writer, overlay_path, codec = overlay_writer(out, fps, video_size)
                    writer.write(overlay_frame(frame, mask, video_size))
                n += 1
                progress.advance(bar)
        except KeyboardInterrupt:  # Ctrl-C ends a camera's stream as --max-frames does: its masks are kept
            if not camera:
                raise  # a file or folder has an end: stopped before it, nothing is written
        if n == 0:
            raise PredictError(f"{args.source} gave no frames")
    if writer is not None:
        writer.release()
    if args.as_labels:
        write_cvat_masks(mask_dir, out / "cvat_segmentation_mask.zip")
    elapsed = time.perf_counter() - started
    found = {"frames": n, "mode": segmenter.mode, "size": list(segmenter.size), "device": str(segmenter.device)}
    found.update(engine=segmenter.engine, precision=segmenter.precision, model_fps=n / sum(model_s))
    found.update(ms_per_frame_median=1000 * float(np.median(model_s)), end_to_end_fps=n / elapsed)
    found["masks"] = str(mask_dir) if args.masks else None
    found["overlay"], found["overlay_codec"] = (str(overlay_path), codec) if writer is not None else (None, None)
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dflow.predict", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "checkpoint",
        help="a .ckpt file written by dflow.train, a .onnx or .xml from dflow.export, or Hydra "
        "overrides ('model=dflow cell=convlstm': untrained weights, for timing)",
    )
    parser.add_argument("source", help="a video file, a folder of images, or a camera index (0, 1, ...)")
    parser.add_argument("--out", help="output folder (default: outputs/predict/<input name>, camera<N> for camera N)")
    parser.add_argument("--overlay", action="store_true", help="also write <out>/overlay.mp4 or .webm")
    parser.add_argument("--no-masks", dest="masks", action="store_false", help="do not write mask PNGs")
    parser.add_argument("--mode", choices=["streaming", "window"], help="default: streaming (an ONNX model: its own)")
    parser.add_argument("--window", type=int, help="frames per window-mode prediction (default: clip_len)")
    parser.add_argument("--size", help="WIDTHxHEIGHT the model runs at (default: the run's data size; an export's own)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames (cameras)")
    parser.add_argument("--device", type=device_flag, metavar="{cpu,cuda}", help="default: cuda when present")
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        help="bf16: bf16 autocast, or OpenVINO's bf16; int8: an int8 file, as dflow-stream (default fp32; an int8 "
        "file: int8)",
    )
    parser.add_argument(
        "--engine",
        choices=["torch", "onnxruntime", "openvino"],
        help="the runtime (default: torch for a checkpoint, onnxruntime for .onnx, openvino for .xml)",
    )
    parser.add_argument("--threads", type=int, help="CPU threads the model runs on (0 or less: the runtime's choice)")
    parser.add_argument(
        "--fold",
        choices=["auto", "none", "colour", "flows"],
        help="the D-Flow rewritten by dflow.deploy.folds (the same masks; default auto: what measured faster)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="write over masks already in <out>/masks and an overlay in <out>"
    )
    parser.add_argument(
        "--as-labels",
        action="store_true",
        help="write the masks as draft labels: <sequence>/labels/ beside a <sequence>/frames source (or <out>/labels), "
        "and cvat_segmentation_mask.zip for CVAT",
    )
    args = parser.parse_args(argv)
    with user_errors("predict"):
        result = predict(args)
    width, height = result["size"]
    print(
        f"{result['frames']} frames, {result['mode']} at {width}x{height} on {result['device']} "
        f"({result['engine']} {result['precision']}): "
        f"model {result['model_fps']:.1f} frames/s ({result['ms_per_frame_median']:.1f} ms median), "
        f"end to end {result['end_to_end_fps']:.1f} frames/s"
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
