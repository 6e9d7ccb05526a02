"""Evaluate trained and eval-only models on one split: `python -m dflow.eval ckpt_path=...`.

Every model is scored on the same clips with the callbacks of training's test, streamed and in
windows, so its row compares with the others, and its streaming scores with its run's own test
(the window scores take a clip at every frame, `data.eval_clip_stride`, unlike training's test).
Usage and the files written: docs/evaluation.md#dflow-eval; the metrics: docs/evaluation.md#the-metrics.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from dflow.callbacks import ChosenClips, InferenceProfiler, SegmentationQuality, StreamingQuality
from dflow.config import config_dir, model_choice, plain
from dflow.config.overrides import check_command_line
from dflow.data.datamodule import SegmentationDataModule, data_identity
from dflow.deploy.specs import model_config as model_config_values
from dflow.errors import UserError, user_errors
from dflow.evaluation.engines import parse_engine, score_engines
from dflow.evaluation.profiling import describe_device, model_device
from dflow.evaluation.runs import best_checkpoint, resolved_run_data, run_label, train_runs
from dflow.evaluation.streaming import FrameCurves
from dflow.models.checkpoint import read_checkpoint, resolve, run_data_config
from dflow.output.figures import grid, mask_image, overlay, plot_drift, write_png
from dflow.output.tables import markdown_table, table_cell, write_csv_rows
from dflow.plugins import check_names, config_options
from dflow.registry import UnknownNameError
from dflow.training.memory import use_allocator
from dflow.training.precision import resolve_precision
from dflow.training.task import SegmentationTask
from dflow.training.validate import validate

log = logging.getLogger(__name__)

# the columns of results.md: (metric key, heading, format)
COLUMNS = (
    ("dice_stream", "Dice (streaming)", "{:.3f}"),
    ("dice_stream_first", "first frames", "{:.3f}"),
    ("dice_stream_last", "last frames", "{:.3f}"),
    ("dice_stream_vs_torch", "vs PyTorch fp32", "{:+.4f}"),
    ("dice", "Dice (window)", "{:.3f}"),
    ("dice_window_first", "first frames, window", "{:.3f}"),
    ("dice_window_last", "last frames, window", "{:.3f}"),
    ("dice_exact_stream", "Dice, exact labels (streaming)", "{:.3f}"),
    ("dice_exact", "Dice, exact labels (window)", "{:.3f}"),
    ("iou", "IoU", "{:.3f}"),
    ("silhouette", "Silhouette", "{:.1%}"),
    ("temporal_agreement", "Temporal agreement", "{:.3f}"),
    ("ms_per_frame", "ms / frame", "{:.1f}"),
    ("flops_per_frame", "GFLOP / frame", "{:.2f}"),
    ("params", "Params", "{:,.0f}"),
)


DEPLOYED = ("width", "height", "clip_len")  # the data settings a checkpoint carries besides its data set's name


class EvalError(UserError, ValueError):
    """A mistake in what dflow.eval was asked to evaluate; the message says what to change."""


def find_runs(folder: str | Path) -> list[tuple[Path, Path]]:
    """(run folder, best checkpoint) of every finished training run under `folder`."""
    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise EvalError(f"runs={folder} is not a folder; give a run or sweep folder of dflow.train")
    found = []
    for run_dir in train_runs(folder):
        ckpt = best_checkpoint(run_dir)
        if ckpt is None:
            log.warning("skipping %s: its metrics.json names no best checkpoint that exists", run_dir)
            continue
        found.append((run_dir, ckpt))
    if not found:
        raise EvalError(f"runs={folder} holds no finished dflow.train run (no metrics.json with a best checkpoint)")
    return found


def check_run_data(
    run_dir: Path,
    data: dict[str, Any],
    allow_other_data: bool = False,
    ckpt: Path | None = None,
    deployed: dict[str, Any] | None = None,
) -> None:
    """Refuse a run trained on other data than it is asked to be scored on, unless that is asked for
    (`allow_other_data`); warn when its data settings (size, clip length, labels) differ. A
    checkpoint `ckpt` without its run folder (a pretrained one) is judged by the settings it
    carries (`deployed`, its task's `deployed`)."""
    trained = run_data_config(run_dir)
    if not trained and ckpt is not None:
        trained = {("name" if k == "data" else k): v for k, v in (deployed or {}).items() if k in ("data", *DEPLOYED)}
        if "name" in trained and trained["name"] != data.get("name") and not allow_other_data:
            raise EvalError(
                f"{ckpt} was trained on {trained['name']} data, and this evaluation scores {data.get('name')}: give "
                f"data={trained['name']}, or allow_other_data=true to score it on other data on purpose"
            )
    elif trained and not allow_other_data:
        ran, here = data_identity(resolved_run_data(run_dir)), data_identity(data)
        if ran != here:
            raise EvalError(
                f"{run_dir} was trained on {ran}, and this evaluation scores {here}: give the run's data "
                "(data=..., data.root=...), or allow_other_data=true to score it on other data on purpose"
            )
    differ = [k for k in ("name", *DEPLOYED, "label", "label_dir") if k in trained and trained[k] != data.get(k)]
    if differ:
        shown = ", ".join(f"data.{k}={trained[k]} (here {data.get(k)})" for k in differ)
        log.warning("%s was trained with %s; pass the same overrides to dflow.eval to match", run_dir, shown)


def model_config(name: str) -> dict[str, Any]:
    """conf/model/<name>.yaml (dflow's own, else a plugin's) as plain values."""
    values = model_config_values(name)
    if values is None:
        raise EvalError(
            f"models: no model config {name!r} in {config_dir() / 'model'} or the plugins' configs; "
            f"known: {', '.join(config_options('model'))}"
        )
    return values


def listed(value: Any) -> list:
    """runs= and models= take one name or a list of them."""
    return [value] if isinstance(value, str) else list(value or [])


def entries(cfg: DictConfig) -> list[tuple[str, dict[str, Any]]]:
    """(label, {"ckpt": path} or {"model": config}) for everything the config asks to evaluate."""
    found: list[tuple[str, dict[str, Any]]] = []
    for folder in listed(cfg.get("runs")):
        for run_dir, ckpt in find_runs(folder):
            check_run_data(run_dir, plain(cfg.data), bool(cfg.get("allow_other_data")))
            found.append((run_label(run_dir), {"ckpt": ckpt}))
    if cfg.get("ckpt_path"):
        ckpt = resolve(cfg.ckpt_path)  # pretrained:<name>, or a path
        if not ckpt.is_file():
            raise EvalError(f"ckpt_path={ckpt} does not exist; point it at a .ckpt file of dflow.train")
        run_dir = ckpt.parent.parent
        task = load_task(ckpt.stem, {"ckpt": ckpt}, cfg)  # its file read once: the data check and the scores share it
        check_run_data(run_dir, plain(cfg.data), bool(cfg.get("allow_other_data")), ckpt, task.deployed)
        label = run_label(run_dir) if (run_dir / "metrics.json").is_file() else ckpt.stem
        found.append((label, {"ckpt": ckpt, "task": task}))
    for name in listed(cfg.get("models")):
        found.append((str(name), {"model": model_config(str(name))}))
    empty = next((key for key in ("runs", "models") if cfg.get(key) is not None and not listed(cfg.get(key))), None)
    if not found and empty:  # an empty list is no request for the default model
        raise EvalError(
            f"{empty}=[] names nothing to evaluate; list one or more in it, or leave it out for the config's model"
        )
    if not found:
        model = plain(cfg.model)
        found.append((model_choice(model), {"model": model}))
    labels: dict[str, int] = {}
    unique = []
    for label, source in found:
        labels[label] = labels.get(label, 0) + 1
        unique.append((label if labels[label] == 1 else f"{label} ({labels[label]})", source))
    return unique


def load_task(label: str, source: dict[str, Any], cfg: DictConfig) -> SegmentationTask:
    if "task" in source:
        return source["task"]
    if "ckpt" in source:
        try:
            return SegmentationTask.load_from_checkpoint(source["ckpt"], map_location="cpu", weights_only=True)
        except UnknownNameError as err:  # a plugin's model, cell or loss that is not installed here
            raise EvalError(f"cannot load checkpoint {source['ckpt']}: {err}") from None
        except Exception:
            read_checkpoint(Path(source["ckpt"]))  # read again only to say in one line what is wrong with the file
            raise
    task = SegmentationTask(model=source["model"], loss=plain(cfg.loss), optim={"name": "adam"})
    if task.net.trainable:
        raise EvalError(
            f"model={label} has weights to train and none are given; pass "
            "ckpt_path=<run>/checkpoints/<best>.ckpt or runs=<run or sweep folder>, or train it with dflow.train"
        )
    return task


def check(cfg: DictConfig) -> None:
    """The config checks an evaluation passes before any work: its keys and values, then its registry names."""
    validate(cfg, "eval")  # split among the rest: one of dflow.data.clips.EVAL_SPLITS
    check_names(cfg)


def evaluate(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, dict[int, tuple]], dict[str, FrameCurves]]:
    """-> (the metrics.json content, {label: {clip index: (frame, prediction, label)}} for the
    figure, {label: its streaming counts by frame index and by sequence})."""
    check(cfg)
    use_allocator(str(cfg.get("allocator", "reuse")))
    split = str(cfg.get("split", "test"))
    todo = entries(cfg)
    engines = [str(e) for e in (cfg.get("engines") or [])]
    for spec in engines:  # a mistyped engine: one line, before any model is scored
        parse_engine(spec)
    data = plain(cfg.data)
    datamodule = SegmentationDataModule(**data)
    datamodule.setup("test" if split == "test" else "validate")
    trainer_kwargs = plain(cfg.trainer)
    trainer_kwargs["precision"] = resolve_precision(
        trainer_kwargs.get("precision", "32-true"), str(trainer_kwargs.get("accelerator", "auto"))
    )
    results: dict[str, dict[str, float]] = {}
    figure_rows: dict[str, dict[int, tuple]] = {}
    drift: dict[str, FrameCurves] = {}
    for i, (label, source) in enumerate(todo, 1):
        log.info("model %d/%d: %s", i, len(todo), label)
        L.seed_everything(int(cfg.seed), workers=True)
        task = load_task(label, source, cfg)
        scores, chosen, streaming = score(task, cfg, datamodule, trainer_kwargs, split)
        if "ckpt" in source:
            scores["checkpoint"] = str(source["ckpt"])  # type: ignore[assignment]
        results[label] = scores
        if engines and "ckpt" in source:
            rows = score_engines(
                task.net,
                engines,
                datamodule,
                split,
                task.logit_threshold,
                float(task.hparams.get("threshold", 0.5)),
                int(cfg.streaming.drift_frames),
                scores.get("dice_stream"),
                warmup=task.warmup,
                checkpoint=Path(source["ckpt"]),
            )
            results.update({f"{label} @ {spec}": {**row, "engine": spec} for spec, row in rows.items()})
        elif engines:
            log.info("engines: %s has no trained weights to export; scored in PyTorch only", label)
        figure_rows[label] = chosen.rows
        if split in streaming.curves:
            drift[label] = streaming.curves[split]
    result = {
        "split": split,
        "data": {k: data.get(k) for k in ("name", "root", "width", "height", "clip_len", "eval_clip_stride")},
        "data_root": str(datamodule.data_root),
        "precision": trainer_kwargs["precision"],
        "device": describe_device(model_device(task.net)),
        "models": results,
    }
    return result, figure_rows, drift


def score(
    task: SegmentationTask, cfg: DictConfig, datamodule: SegmentationDataModule, trainer_kwargs: dict, split: str
) -> tuple[dict[str, Any], ChosenClips, StreamingQuality]:
    """One model over the split: its scores and profile, the clips chosen for the figure, and its
    streaming counts by frame."""
    quality = SegmentationQuality(**plain(cfg.quality))
    profiler = InferenceProfiler(**plain(cfg.profile))
    chosen = ChosenClips(int(cfg.figure_frames))
    streaming = StreamingQuality(**{**plain(cfg.streaming), "frame_curves": True})  # stream_drift.csv/.png
    callbacks = [quality, streaming, profiler, chosen, instantiate(cfg.progress_bar)]
    trainer = L.Trainer(**trainer_kwargs, callbacks=callbacks, logger=False)
    run = trainer.test if split == "test" else trainer.validate
    with torch.no_grad():
        run(task, datamodule=datamodule, verbose=False)
    if split == "val":  # validate() has no on_test_end: profile here
        profiler.profile(trainer, task)
    prefix = f"{split}/"  # test or val (EVAL_SPLITS)
    scores = {k.removeprefix(prefix): float(v) for k, v in trainer.callback_metrics.items() if k.startswith(prefix)}
    scores.update({k.removeprefix("profile/"): v for k, v in profiler.metrics.items()})
    return scores, chosen, streaming


def write_streaming(drift: dict[str, FrameCurves], output_dir: Path) -> None:
    """stream_drift.csv (model, frame, dice, sequences, state_rms), stream_drift.png and
    stream_sequences.csv (model, sequence, frames, labelled_frames, dice, dice_exact, field_predicted,
    field_labelled)."""
    if not drift:
        return
    by_frame = {label: curves.rows() for label, curves in drift.items()}
    rows = ({"model": label, **row} for label, frames in by_frame.items() for row in frames)
    write_csv_rows(output_dir / "stream_drift.csv", ["model", "frame", "dice", "sequences", "state_rms"], rows)
    plot_drift(by_frame, output_dir / "stream_drift.png")
    columns = "model sequence frames labelled_frames dice dice_exact field_predicted field_labelled".split()
    rows = ({"model": label, **row} for label, curves in drift.items() for row in curves.sequence_rows())
    write_csv_rows(output_dir / "stream_sequences.csv", columns, rows)


def results_table(result: dict[str, Any]) -> str:
    models = result["models"]
    columns = [c for c in COLUMNS if any(c[0] in m for m in models.values())]
    rows = []
    for label, scores in models.items():
        flops = scores.get("flops_per_frame")
        shown = {**scores, "flops_per_frame": None if flops is None else flops / 1e9}  # GFLOP
        rows.append([label, *(table_cell(shown.get(key), fmt) for key, _, fmt in columns)])
    lines = [markdown_table(["Method", *(heading for _, heading, _ in columns)], rows)]
    first = next(iter(models.values()), {})
    notes = [
        f"{result['split']} split of {result['data']['name']} at {result['data']['width']}x{result['data']['height']}"
        f" ({result['data_root']}); precision {result['precision']}.",
        f"ms / frame: batch 1, streaming step for recurrent models, one-frame forward otherwise; {result['device']}.",
    ]
    if "label_temporal_agreement" in first:
        notes.append(f"Temporal agreement of the labels themselves: {first['label_temporal_agreement']:.3f}.")
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


def qualitative_figure(figure_rows: dict[str, dict[int, tuple]]) -> np.ndarray | None:
    """A row per chosen frame: the frame, its label, then each model's prediction over the frame."""
    labels = list(figure_rows)
    indices = sorted(set.intersection(*(set(rows) for rows in figure_rows.values()))) if labels else []
    if not indices:
        return None
    rows = []
    for index in indices:
        frame, _, label = figure_rows[labels[0]][index]
        rows.append([frame, mask_image(label), *(overlay(frame, figure_rows[name][index][1]) for name in labels)])
    return grid(rows, titles=["frame", "label", *labels])


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="eval")
def hydra_main(cfg: DictConfig) -> None:
    output_dir = Path(cfg.paths.output_dir)
    with user_errors("eval"):
        result, figure_rows, drift = evaluate(cfg)
    figure = qualitative_figure(figure_rows)
    output_dir.mkdir(parents=True, exist_ok=True)
    write_streaming(drift, output_dir)
    (output_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (output_dir / "results.md").write_text(results_table(result))
    if figure is not None:
        write_png(output_dir / "qualitative.png", figure)
    print(results_table(result))
    log.info(
        "wrote %s, %s, %s, stream_drift.csv/.png and stream_sequences.csv",
        output_dir / "metrics.json",
        output_dir / "results.md",
        output_dir / "qualitative.png",
    )
    print(json.dumps(result))


def main() -> None:
    # a mistyped override or a refused value: one line, before Hydra's own report and its run folder
    check_command_line("eval", check=check)
    hydra_main()


if __name__ == "__main__":
    main()
