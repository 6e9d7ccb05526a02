"""Writing the data set: the sequences rendered in parallel threads into PNG frames and labels, the
metadata and splits, and the public entry point generate_synthetic_spl."""

from __future__ import annotations

import os
import pathlib
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict
from functools import partial

import cv2
import numpy as np

from dflow.data.agreement import Agreement
from dflow.data.progress import StepProgress
from dflow.data.staging import check_int
from dflow.data.synthetic.publish import Cancelled, publish, render_in_threads
from dflow.data.synthetic.spl.annotator import ANNOTATOR, _Labeller
from dflow.data.synthetic.spl.camera import _pinhole_camera, _PinholeCamera
from dflow.data.synthetic.spl.field import _field_line_texture
from dflow.data.synthetic.spl.geometry import BORDER_STRIP_M, FIELD_LENGTH_M, FIELD_WIDTH_M, LINE_WIDTH_M
from dflow.data.synthetic.spl.look import DEFAULT, Look, look_named
from dflow.data.synthetic.spl.render import _render_radiance
from dflow.data.synthetic.spl.scene import _sample_scene, _Scene
from dflow.data.synthetic.spl.sensor import _Sensor
from dflow.data.synthetic.spl.table import (
    DATASET_TABLE,
    SEQUENCE_NAMES,
    SPLIT_ROWS,
    _check_scale,
    sequence_frame_counts,
)

SYNTHETIC_VERSION = 4

FRAMES_DIR = "frames"
LABELS_DIR = "labels"
CARPET_DIR = "carpet"
EXACT_DIR = "exact"
TARGET_VALUE = 255
BACKGROUND_VALUE = 0


def _render_frame(
    scene: _Scene, frame: int, camera: _PinholeCamera, sensor: _Sensor
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One camera frame: RGB image (H, W, 3) uint8, and the carpet and exact labels (H, W) bool."""
    radiance, carpet, exact = _render_radiance(scene, frame, camera)
    if scene.look.light_rgb != (1.0, 1.0, 1.0):
        radiance = radiance * np.asarray(scene.look.light_rgb, dtype=radiance.dtype)  # the light's colour
    return sensor.expose(scene, frame, camera, radiance), carpet, exact


def _label_png(mask: np.ndarray) -> np.ndarray:
    return np.where(mask, np.uint8(TARGET_VALUE), np.uint8(BACKGROUND_VALUE))


def _write_png(path: pathlib.Path, image: np.ndarray) -> None:
    """Write (H, W) or (H, W, 3) BGR uint8 as PNG, tuned for speed (sensor noise defeats deflate anyway)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    if not cv2.imwrite(str(path), image, params):
        raise OSError(f"could not write {path}")


def _render_sequence(
    seed: int,
    index: int,
    frames: int,
    camera: _PinholeCamera,
    out_dir: pathlib.Path,
    writer: ThreadPoolExecutor,
    stop: threading.Event,
    look: Look = DEFAULT,
) -> tuple[dict, list[Future]]:
    """Render sequence `index` into out_dir, handing the PNGs to `writer`, until `stop` is set. Returns
    its description (its labels' Agreement under "_agreement", for the splits) and the pending writes."""
    scene = _sample_scene(seed, index, frames, look)
    sensor = _Sensor(np.random.default_rng([seed, index, 2]), camera.height_px, camera.width_px)
    annotator = _Labeller(np.random.default_rng([seed, index, 3]), camera.height_px, camera.width_px)
    dirs = [out_dir / name for name in (FRAMES_DIR, LABELS_DIR, CARPET_DIR, EXACT_DIR)]
    for folder in dirs:
        folder.mkdir(parents=True)
    pending, agreement, carpet_px, keyframes = [], Agreement(), 0, 0
    for frame in range(frames):
        if stop.is_set():
            raise Cancelled
        image, carpet, exact = _render_frame(scene, frame, camera, sensor)
        carried = annotator.carried
        weak = annotator.label(carpet)
        keyframes += weak is not carried
        agreement.add(weak, exact, carpet)
        carpet_px += np.count_nonzero(carpet)
        arrays = (cv2.cvtColor(image, cv2.COLOR_RGB2BGR), _label_png(weak), _label_png(carpet), _label_png(exact))
        for folder, array in zip(dirs, arrays, strict=True):
            pending.append(writer.submit(_write_png, folder / f"{frame:06d}.png", array))
    pixels = frames * camera.width_px * camera.height_px
    return {
        "name": out_dir.name,
        "table_row": asdict(scene.spec),
        "num_frames": frames,
        "target_fraction": round(agreement.weak / pixels, 4),
        "carpet_fraction": round(carpet_px / pixels, 4),
        "exact_fraction": round(agreement.exact / pixels, 4),
        "labelled_keyframes": keyframes,
        **agreement.summary(),
        **scene.description,
        "_agreement": agreement,
    }, pending


def _render_all(
    params: dict, camera: _PinholeCamera, staging: pathlib.Path, indices: list[int] | None = None
) -> list[dict]:
    """Render the sequences `indices` (default: all) into staging; their descriptions in order.
    Sequences have their own random streams, so they render in parallel while a thread encodes PNGs."""
    indices = list(range(len(DATASET_TABLE))) if indices is None else list(indices)
    counts = sequence_frame_counts(params["scale"])
    look = look_named(params.get("look", DEFAULT.name))
    _field_line_texture()  # build the shared cache once, not in every thread
    with (
        ThreadPoolExecutor(max_workers=1) as writer,
        StepProgress("synthetic spl", len(indices), "sequences") as progress,
    ):
        jobs = [
            partial(
                _render_sequence, params["seed"], i, counts[i], camera, staging / SEQUENCE_NAMES[i], writer, look=look
            )
            for i in indices
        ]
        results = render_in_threads(jobs, lambda k: progress.advance(SEQUENCE_NAMES[indices[k]]))
        for _, writes in results:
            for write in writes:
                write.result()
    return [description for description, _ in results]


def _parameters(scale, width, height, seed, look=DEFAULT.name) -> dict:
    params = {
        "scale": _check_scale(scale),
        "width": check_int("width", width, 16),
        "height": check_int("height", height, 16),
        "seed": check_int("seed", seed, 0),
    }
    if not isinstance(look, str):
        raise ValueError(f"look must be a look's name ({DEFAULT.name} or shifted); got {look!r}")
    look_named(look)  # an unknown look: ValueError naming the known ones
    if look != DEFAULT.name:  # the default look's data set keeps the parameters it always had
        params["look"] = look
    return params


# What each label folder holds, for the metadata.
_LABEL_NOTES = {
    "target": TARGET_VALUE,
    "background": BACKGROUND_VALUE,
    LABELS_DIR: "weak: a polygon of a few jittered vertices per field outline, drawn every few frames "
    "and carried between them, objects included (dflow.data.synthetic.spl.annotator)",
    CARPET_DIR: "the pixel's ray meets the carpet rectangle on the ground plane (objects included)",
    EXACT_DIR: "exact: the visible surface is the carpet (lines and shadows included, objects excluded)",
}
_FIELD = {
    "length_m": FIELD_LENGTH_M,
    "width_m": FIELD_WIDTH_M,
    "border_strip_m": BORDER_STRIP_M,
    "line_width_m": LINE_WIDTH_M,
}


def _write_set(staging: pathlib.Path, params: dict, look: Look) -> dict:
    """Render every sequence and write splits.yaml into staging; returns the metadata."""
    camera = _pinhole_camera(params["width"], params["height"], look.hfov_deg, look.vfov_deg)
    sequences = _render_all(params, camera, staging)
    rows_of = SPLIT_ROWS if not look.test_only else {"train": (), "val": (), "test": tuple(range(len(DATASET_TABLE)))}
    splits = {split: [SEQUENCE_NAMES[i] for i in rows] for split, rows in rows_of.items()}
    (staging / "splits.yaml").write_text("".join(f"{split}: [{', '.join(names)}]\n" for split, names in splits.items()))
    agreements = {s["name"]: s.pop("_agreement") for s in sequences}
    return {
        "num_frames": sum(s["num_frames"] for s in sequences),
        "camera": {
            "hfov_deg": look.hfov_deg,
            "vfov_deg": look.vfov_deg,
            "fx_px": camera.fx_px,
            "fy_px": camera.fy_px,
            "height_m": look.camera_height_m,
        },
        "label": {**_LABEL_NOTES, "annotator": asdict(ANNOTATOR)},
        # Dice of labels/ against exact/ (pixels pooled) and labels/' mean distance to carpet/'s outline
        "label_agreement": {
            split: Agreement.pooled(agreements[name] for name in names).summary()
            for split, names in splits.items()
            if names
        },
        "field": _FIELD,
        "mean_target_fraction": round(float(np.mean([s["target_fraction"] for s in sequences])), 4),
        "mean_exact_fraction": round(float(np.mean([s["exact_fraction"] for s in sequences])), 4),
        "sequences": sequences,
        "look": look.name,
        "test_only": look.test_only,
    }


def generate_synthetic_spl(
    root: str | os.PathLike,
    *,
    scale: float = 0.25,
    width: int = 320,
    height: int = 240,
    seed: int = 0,
    look: str = DEFAULT.name,
) -> pathlib.Path:
    """Write the 20 sequences of DATASET_TABLE under root (SEQUENCE_NAMES[i] with
    sequence_frame_counts(scale)[i] frames, labels as the package docstring says), dflow_synthetic.json
    and splits.yaml, published by `publish`; returns root. look="shifted" puts every sequence in test
    and `test_only` in the metadata. Raises ValueError naming the argument when scale is not a positive
    finite number (bools refused), width or height is not an integer >= 16, seed is not an integer
    >= 0, or look is not a known look."""
    params = _parameters(scale, width, height, seed, look)
    generator = "dflow.data.synthetic.spl.generate_synthetic_spl"
    return publish(
        root, generator, SYNTHETIC_VERSION, params, lambda staging: _write_set(staging, params, look_named(look))
    )
