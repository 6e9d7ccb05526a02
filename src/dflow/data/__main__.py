"""`python -m dflow.data {import,check,synth,stats,preview,dump} [options] [data=NAME data.key=value ...]`

`--help` lists the subcommands and what each does. The trailing arguments are Hydra overrides of the
training config, so a data set is chosen and configured exactly as for `python -m dflow.train`
(for `check`: the data keys that shape the frames, the splits and the clips, and task.supervise).
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from torch.utils.data import DataLoader

from dflow.config import plain
from dflow.config.overrides import compose_or_explain
from dflow.data.agreement import label_agreement
from dflow.data.clips import SPLITS, ClipDataset
from dflow.data.datamodule import SegmentationDataModule, synthetic_folder
from dflow.data.folder import SPLFolder
from dflow.data.progress import StepProgress
from dflow.data.staging import output_file, output_folder, staged_files, write_image
from dflow.errors import ConfigError, DataError, at_least, user_errors
from dflow.output.figures import overlay
from dflow.registry import DATASETS


def data_config(overrides: list[str]) -> dict:
    """The data section of the training config these overrides compose (a ConfigError in one
    line, naming the override, when Hydra cannot compose it)."""
    return plain(compose_or_explain("train", overrides).data)


def datamodule(overrides: list[str]) -> SegmentationDataModule:
    """The data module of the training run these overrides compose, its training clips as task.supervise
    keeps them (training.plan sets it so): with sparse labels `every` keeps clips that `last` drops."""
    composed = compose_or_explain("train", overrides)
    module = SegmentationDataModule(**plain(composed.data))
    module.train_masks = composed.task.supervise
    return module


def cmd_synth(args, overrides: list[str]) -> dict:
    cfg = data_config(overrides)
    target = Path(args.out) if args.out else synthetic_folder(cfg["name"], cfg["synthetic"], cfg["cache_dir"])
    root = DATASETS.get(cfg["name"]).synthesize(target, **cfg["synthetic"])
    return {"dataset": cfg["name"], "root": str(root), "synthetic": cfg["synthetic"]}


def cmd_stats(args, overrides: list[str]) -> dict:
    dm = datamodule(overrides)
    dm.prepare_data()
    result = {"dataset": dm.name, "root": str(dm.data_root), "splits": {}}
    for split in SPLITS:
        ds: ClipDataset = dm.dataset(split)
        # over the labelled frames: an unlabelled frame's mask is empty, not background
        coverage = np.array([float(np.mean(s.masks[s.is_labelled])) for s in ds.sequences])
        frames = [len(s.frames) for s in ds.sequences]
        labelled = [int(s.is_labelled.sum()) for s in ds.sequences]
        loader = DataLoader(ds, batch_size=dm.batch_size, shuffle=False, num_workers=0)
        start, seen = time.perf_counter(), 0
        for clip, *_ in loader:
            seen += clip.shape[0] * clip.shape[1]
            if seen >= args.speed_frames:
                break
        seconds = time.perf_counter() - start
        result["splits"][split] = {
            "sequences": ds.sequence_names,
            "frames": int(sum(frames)),
            "labelled_frames": int(sum(labelled)),
            "clips": len(ds),
            "label_coverage_mean": round(float(np.average(coverage, weights=labelled)), 4) if frames else None,
            "label_coverage_min": round(float(coverage.min()), 4) if frames else None,
            "label_coverage_max": round(float(coverage.max()), 4) if frames else None,
            "loader_frames_per_s": round(seen / seconds, 1) if seconds > 0 else None,
            "bad_samples_skipped": len(ds.bad_samples.skipped),
        }
        if ds.has_exact:
            result["splits"][split]["labels"] = label_agreement(
                (s.masks[i] for s in ds.sequences for i in np.flatnonzero(s.is_labelled)),
                (s.exact[i] for s in ds.sequences for i in np.flatnonzero(s.is_labelled)),
            )
    for split, s in result["splits"].items():
        print(
            f"{split:5s}: {len(s['sequences']):3d} sequences {s['frames']:6d} frames {s['clips']:6d} clips  "
            f"target {s['label_coverage_mean']:.3f} "
            f"(min {s['label_coverage_min']:.3f}, max {s['label_coverage_max']:.3f})  "
            f"loader {s['loader_frames_per_s']} frames/s"
            + (
                f"  labels against exact: Dice {s['labels']['dice_vs_exact']:.3f}, "
                f"outlines {s['labels']['boundary_px_vs_exact']:.2f} px apart"
                if "labels" in s
                else ""
            )
        )
    return result


def cmd_preview(args, overrides: list[str]) -> dict:
    # an explicit --out is checked before the data load; the default name needs the set's name
    out = output_file(Path(args.out)) if args.out else None
    dm = datamodule(overrides)
    ds = dm.dataset(args.split)
    picks = []
    per_sequence = max(1, args.count // max(1, len(ds.sequences)))
    for seq in ds.sequences:
        labelled = np.flatnonzero(seq.is_labelled)
        # evenly spaced, each frame once where the share asks for more than the sequence has labelled
        for i in labelled[np.unique(np.linspace(0, len(labelled) - 1, per_sequence).round().astype(int))]:
            mask = np.asarray(seq.masks[i])  # tinted, with its outline: the figures' overlay
            picks.append((seq.name, int(i), overlay(np.asarray(seq.frames[i]), mask, label=mask)))
    picks = picks[: args.count]
    columns = min(args.columns, len(picks))
    height, width = picks[0][2].shape[:2]
    rows = -(-len(picks) // columns)
    sheet = np.full((rows * (height + 14), columns * width, 3), 32, np.uint8)
    for k, (name, i, image) in enumerate(picks):
        top, left = (k // columns) * (height + 14), (k % columns) * width
        sheet[top + 14 : top + 14 + height, left : left + width] = image
        cv2.putText(sheet, f"{name} #{i}"[:40], (left + 2, top + 11), cv2.FONT_HERSHEY_PLAIN, 0.8, (230, 230, 230), 1)
    out = out or output_file(Path(f"{dm.name}_{args.split}_preview.png"))
    if not cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise DataError(f"could not write {out}; check that its folder is writable and the name ends in .png")
    return {"preview": str(out), "frames": len(picks), "split": args.split}


def cmd_import(args, overrides: list[str]) -> dict:
    from dflow.data.own import import_recording
    from dflow.data.sources import parse_size

    if overrides:
        raise ConfigError("", f"data import takes no overrides; got {' '.join(overrides)}")
    return import_recording(
        args.source, args.out, every=args.every, size=parse_size(args.size), max_frames=args.max_frames
    )


def cmd_check(args, overrides: list[str]) -> dict:
    from dflow.data.own import CHECK_HEAD, check_root, check_rows
    from dflow.output.tables import markdown_table

    composed = compose_or_explain("train", ["data=spl", f"data.root={args.root}", *overrides])
    cfg = plain(composed.data)
    name, dataset = cfg["name"], DATASETS.get(cfg["name"])
    if not issubclass(dataset, SPLFolder):  # check_root reads the SPL layout; training reads the data set's own
        raise ConfigError(
            "data.name",
            f"dflow data check reads the SPL layout ({SPLFolder.layout}), not data={name}'s ({dataset.layout}); "
            f"check it as training reads it: dflow data stats data={name} data.root={args.root}",
        )
    keys = "label_dir width height clip_len train_clip_len val_fraction test_fraction split_seed clip_stride"
    keys += " train_label_every"
    # a key the config leaves out (a data set plugin's) takes the default the classes training builds declare
    declared = (inspect.signature(target).parameters.items() for target in (dataset, SegmentationDataModule))
    cfg = {**{k: p.default for params in declared for k, p in params if p.default is not p.empty}, **cfg}
    # the training clips as dflow.train sets them up (training.plan)
    streams = cfg["train_batches"] == "streams"
    reports, root_problems = check_root(
        args.root, **{k: cfg[k] for k in keys.split()}, train_masks=composed.task.supervise, train_streams=streams
    )
    numeric = [False, True, True, False, False, False, True]
    print(markdown_table(CHECK_HEAD, check_rows(reports), numeric))
    problems = [f"- {r.name}: {p}" for r in reports for p in r.problems] + [f"- the root: {p}" for p in root_problems]
    print("\n".join(["", "Problems, each with its fix:", *problems]) if problems else "\nNo problems found.")
    return {
        "root": args.root,
        "problems": len(problems),
        "sequences": [r.summary() for r in reports],
    }


def cmd_dump(args, overrides: list[str]) -> dict:
    out = output_folder(Path(args.out))  # a file in the way is one line, before the data load
    if any(out.iterdir()):
        raise DataError(f"--out {out} is not empty; choose a new folder so nothing is overwritten")
    dm = datamodule(overrides + ["data.augment=false"])
    ds = dm.dataset(args.split)
    total = sum(len(s.frames) for s in ds.sequences)
    # staged as import's frames and predict's masks: a failure part-way leaves --out empty, not half a dump
    with staged_files(out) as staging, StepProgress(f"dump {args.split}", total, "frames") as progress:
        for seq in ds.sequences:
            folder = staging / seq.name.replace("/", "_")
            (folder / "frames").mkdir(parents=True)
            (folder / "labels").mkdir()
            for i, frame in enumerate(seq.frames):
                write_image(folder / "frames" / f"{i:06d}.png", cv2.cvtColor(np.asarray(frame), cv2.COLOR_RGB2BGR))
                if seq.is_labelled[i]:
                    write_image(folder / "labels" / f"{i:06d}.png", np.asarray(seq.masks[i], np.uint8) * 255)
                progress.advance(seq.name)
    return {"dump": str(out), "split": args.split, "sequences": ds.sequence_names, "frames": total}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dflow.data", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    imported = sub.add_parser("import", help="a video's or image folder's frames as a sequence (SPL layout)")
    imported.set_defaults(run=cmd_import)
    imported.add_argument("source", help="a video file or a folder of images")
    imported.add_argument("--out", required=True, help="the sequence folder: <root>/<sequence>")
    imported.add_argument("--every", type=int, default=1, help="keep every N-th frame")
    imported.add_argument("--size", help="WIDTHxHEIGHT to resize to (INTER_AREA); default: the source's")
    imported.add_argument("--max-frames", type=int, help="stop after this many frames written")
    check = sub.add_parser("check", help="a root's sequences and every problem with its fix, before training")
    check.set_defaults(run=cmd_check)
    check.add_argument("root", help="the folder of sequence folders (data.root)")
    synth = sub.add_parser("synth", help="generate the synthetic stand-in of data=NAME")
    synth.set_defaults(run=cmd_synth)
    synth.add_argument("--out", help="folder to write (default: the cache folder training uses)")
    stats = sub.add_parser("stats", help="sequences, frames, label coverage, splits, loader speed")
    stats.set_defaults(run=cmd_stats)
    stats.add_argument("--speed-frames", type=int, default=400, help="frames to time the loader on per split")
    preview = sub.add_parser("preview", help="contact sheet of frames with label overlays")
    preview.set_defaults(run=cmd_preview)
    preview.add_argument("--out", help="PNG path (default: <dataset>_<split>_preview.png)")
    preview.add_argument("--split", choices=SPLITS, default="train")
    preview.add_argument("--count", type=at_least(1), default=24)
    preview.add_argument("--columns", type=at_least(1), default=6)
    dump = sub.add_parser("dump", help="the frames and masks a split feeds the model, as PNG")
    dump.set_defaults(run=cmd_dump)
    dump.add_argument("--out", required=True, help="a new or empty folder")
    dump.add_argument("--split", choices=SPLITS, default="test")
    args, overrides = parser.parse_known_args(argv)
    unknown = [o for o in overrides if o.startswith("-")]
    if unknown:
        parser.error(f"unknown option(s) {' '.join(unknown)}; Hydra overrides look like data=smd data.root=PATH")
    with user_errors(f"data {args.command}"):
        result = args.run(args, overrides)
    print(json.dumps(result))
    return 1 if result.get("problems") else 0


if __name__ == "__main__":
    sys.exit(main())
