"""python -m dflow.predict on an image folder, a video file and a camera index, from a trained
checkpoint, as a user runs it."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from dflow import Segmenter
from tests.conftest import run_module


def copy_frames(images, folder):
    """The frames as an image folder of their own; returns the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    for image in images:
        (folder / image.name).write_bytes(image.read_bytes())
    return folder


def write_video(path, images, size):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, size)
    for image in images:
        writer.write(cv2.resize(cv2.imread(str(image)), size))
    writer.release()


def last_json(result) -> dict:
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_image_folder_gives_one_mask_per_frame_equal_to_the_streaming_api(trained, tmp_path):
    base, ckpt, images = trained
    folder = copy_frames(images, tmp_path / "frames")
    result = run_module("dflow.predict", str(ckpt), str(folder), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = last_json(result)
    assert summary["frames"] == len(images) and summary["mode"] == "streaming"
    assert summary["size"] == [64, 48]  # read from the run's config: debug=smoke trains at 64x48
    assert summary["model_fps"] > 0 and "frames/s" in result.stdout
    segmenter = Segmenter.from_checkpoint(ckpt, colour_order="bgr", device="cpu")
    for image in images:
        frame = cv2.imread(str(image))
        written = cv2.imread(str(tmp_path / "out" / "masks" / f"{image.stem}.png"), cv2.IMREAD_GRAYSCALE)
        assert written.shape == frame.shape[:2]
        np.testing.assert_array_equal(written > 127, segmenter.segment(frame)[0])


def test_video_gives_an_overlay_video_at_the_input_size(trained, tmp_path):
    _, ckpt, images = trained
    video = tmp_path / "clip.mp4"
    write_video(video, images, (96, 72))
    args = [str(ckpt), str(video), "--out", str(tmp_path / "out"), "--overlay", "--no-masks"]
    result = run_module("dflow.predict", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert last_json(result)["frames"] == len(images) and last_json(result)["mode"] == "streaming"
    assert not (tmp_path / "out" / "masks").exists()
    # the overlay is in the first browser codec this OpenCV build writes (H.264, else VP8)
    probe = tmp_path / "probe"
    probe.mkdir()
    opens = {}
    for codec, suffix in (("avc1", ".mp4"), ("VP80", ".webm")):
        writer = cv2.VideoWriter(str(probe / f"p{suffix}"), cv2.VideoWriter_fourcc(*codec), 10, (96, 72))
        opens[codec] = writer.isOpened()
        writer.release()
    expected = next((c for c in ("avc1", "VP80") if opens[c]), "mp4v")
    written = last_json(result)["overlay"]
    assert last_json(result)["overlay_codec"] == expected
    assert written == str(tmp_path / "out" / ("overlay.webm" if expected == "VP80" else "overlay.mp4"))
    capture = cv2.VideoCapture(written)
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(images)
    ok, frame = capture.read()
    assert ok and frame.shape == (72, 96, 3)
    # the tint is the figures' magenta, RGB (255, 0, 200) at 45%: where the target is predicted,
    # red rises against blue by 0.45 * (255 - 200) = 24.75 (a tint mixed up as BGR would lower it)
    segmenter = Segmenter.from_checkpoint(ckpt, colour_order="bgr", device="cpu")
    source, overlay = cv2.VideoCapture(str(video)), cv2.VideoCapture(written)
    shifts = []
    for _ in images:
        (ok_in, bgr_in), (ok_out, bgr_out) = source.read(), overlay.read()
        assert ok_in and ok_out
        mask = segmenter.segment(bgr_in)[0]
        red_minus_blue = [f[..., 2].astype(float) - f[..., 0].astype(float) for f in (bgr_in, bgr_out)]
        shifts.append((red_minus_blue[1] - red_minus_blue[0])[mask])
    shift = np.concatenate(shifts)
    assert shift.size > 500 and abs(float(shift.mean()) - 24.75) < 8, (shift.size, float(shift.mean()))


def test_window_mode_gives_the_masks_of_the_window_api(trained, tmp_path):
    _, ckpt, images = trained
    folder = copy_frames(images[:5], tmp_path / "frames")
    args = [str(ckpt), str(folder), "--out", str(tmp_path / "out"), "--mode", "window", "--window", "2"]
    result = run_module("dflow.predict", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert last_json(result)["mode"] == "window"
    segmenter = Segmenter.from_checkpoint(ckpt, mode="window", window=2, colour_order="bgr", device="cpu")
    for image in images[:5]:
        written = cv2.imread(str(tmp_path / "out" / "masks" / f"{image.stem}.png"), cv2.IMREAD_GRAYSCALE)
        np.testing.assert_array_equal(written > 127, segmenter.segment(cv2.imread(str(image)))[0])


@pytest.mark.parametrize(
    ("source", "extra", "says"),
    [
        ("7", [], "camera 7 could not be opened"),
        ("no_such_file.mp4", [], "neither a video file, an image folder nor a camera index"),
        ("empty", [], "holds no images"),
        ("frames", ["--no-masks"], "nothing to write"),
    ],
)
def test_bad_inputs_fail_in_one_line(trained, tmp_path, monkeypatch, capsys, source, extra, says):
    """In this process, through the command's own main (the exit code and stderr of a real
    process: `test_existing_masks_are_not_written_over`)."""
    from dflow.predict import main

    _, ckpt, images = trained
    (tmp_path / "empty").mkdir()
    copy_frames(images[:1], tmp_path / "frames")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stopped:
        main([str(ckpt), str(tmp_path / source) if source != "7" else "7", *extra])
    assert stopped.value.code == 2
    stderr = capsys.readouterr().err
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("dflow.predict: ") and says in last
    assert "Traceback" not in stderr


def test_a_camera_writes_under_camera_n_and_a_folder_named_as_one_under_its_name(tmp_path, monkeypatch):
    """--help and docs/deploy.md: the default --out of camera N is outputs/predict/camera<N>; a folder
    named 0 is read as a folder (open_source), so its masks go under its own name, as any folder's."""
    import argparse

    from dflow.predict import output_folders

    monkeypatch.chdir(tmp_path)

    def out(source):
        args = argparse.Namespace(source=source, out=None, masks=True, overlay=False, as_labels=False, overwrite=False)
        return output_folders(args)[0]

    assert out("0") == Path("outputs/predict/camera0") and out("3") == Path("outputs/predict/camera3")
    (tmp_path / "0").mkdir()
    assert out("0") == Path("outputs/predict/0")
    assert out(".") == Path("outputs/predict") / tmp_path.name


def test_existing_masks_are_not_written_over(trained, tmp_path):
    _, ckpt, images = trained
    copy_frames(images[:1], tmp_path / "frames")
    masks = tmp_path / "out" / "masks"
    masks.mkdir(parents=True)
    (masks / "keep.png").write_bytes(b"precious")
    result = run_module(
        "dflow.predict", str(ckpt), str(tmp_path / "frames"), "--out", str(tmp_path / "out"), cwd=tmp_path
    )
    assert result.returncode == 2 and "--overwrite" in result.stderr
    assert (masks / "keep.png").read_bytes() == b"precious" and len(list(masks.iterdir())) == 1


def test_an_existing_overlay_is_not_written_over(tmp_path, capsys):
    """--overlay into an --out holding an overlay is refused as existing masks are, before any model
    loads (the codec probe removed overlay.mp4 and wrote overlay.webm over the user's own)."""
    from dflow.predict import main

    copy = tmp_path / "frames"
    copy.mkdir()
    assert cv2.imwrite(str(copy / "0.png"), np.zeros((48, 64, 3), np.uint8))
    out = tmp_path / "out"
    out.mkdir()
    for name in ("overlay.mp4", "overlay.webm"):
        (out / name).write_bytes(b"precious")
    args = ["model=dflow cell=convmgu", str(copy), "--out", str(out), "--overlay", "--no-masks", "--size", "64x48"]
    with pytest.raises(SystemExit) as stopped:
        main(args)
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert stopped.value.code == 2 and last == (
        f"dflow.predict: an overlay is already at {out / 'overlay.mp4'}; pass --overwrite or choose another --out"
    )
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {"overlay.mp4": b"precious", "overlay.webm": b"precious"}
    assert main([*args, "--overwrite", "--device", "cpu"]) == 0


def test_ctrl_c_ends_a_camera_stream_with_its_masks_kept(tmp_path, monkeypatch):
    """The masks are published when the stream ends; Ctrl-C ends a camera's stream as --max-frames
    does, so the masks of the frames seen are kept (an error part-way, or Ctrl-C on a video, keeps none)."""
    import dflow.predict

    def camera(*_):
        def frames():
            for index in range(2):
                yield f"frame{index:06d}", np.zeros((48, 64, 3), np.uint8)
            raise KeyboardInterrupt

        return frames(), None, 30.0

    monkeypatch.setattr(dflow.predict, "open_source", camera)
    out = tmp_path / "out"
    assert dflow.predict.main(["model=dflow cell=convmgu", "0", "--out", str(out), "--size", "64x48"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["masks"]
    assert sorted(p.name for p in (out / "masks").iterdir()) == ["frame000000.png", "frame000001.png"]
    # a video has an end: Ctrl-C before it stops the run and writes nothing
    video = tmp_path / "video"
    with pytest.raises(KeyboardInterrupt):
        dflow.predict.main(["model=dflow cell=convmgu", "clip.mp4", "--out", str(video), "--size", "64x48"])
    assert not [p for p in video.rglob("*")]


def test_a_camera_opens_after_the_model_loads_and_a_folder_is_checked_before(tmp_path, monkeypatch):
    """A camera buffers frames from the moment it opens: opened before the model loaded, its first
    frames were seconds old. A folder is still listed (its stems refused) before the model loads."""
    import dflow.predict

    monkeypatch.chdir(tmp_path)
    from dflow.deploy.segmenter import Segmenter as Loaded

    order = []
    load = Loaded.load.__func__
    monkeypatch.setattr(Loaded, "load", classmethod(lambda cls, *a, **k: order.append("model") or load(cls, *a, **k)))

    def camera(*_):
        order.append("camera")
        return iter([("frame000000", np.zeros((48, 64, 3), np.uint8))]), None, 30.0

    monkeypatch.setattr(dflow.predict, "open_source", camera)
    untrained = ["model=dflow cell=convmgu", "--size", "64x48", "--device", "cpu"]
    assert dflow.predict.main([untrained[0], "0", "--out", str(tmp_path / "out"), *untrained[1:]]) == 0
    assert order == ["model", "camera"]
    order.clear()
    (tmp_path / "frames").mkdir()
    for name in ("0001.png", "0001.jpg"):
        assert cv2.imwrite(str(tmp_path / "frames" / name), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(SystemExit):
        dflow.predict.main([untrained[0], str(tmp_path / "frames"), *untrained[1:]])
    assert order == []


def test_the_overlay_draws_on_a_frame_of_any_memory_layout():
    """A validation frame is a (3, H, W) tensor permuted to (H, W, 3): a strided array OpenCV cannot
    draw into (a loader with workers hands such frames to the TensorBoard images). The overlay
    copes, and its outline is where OpenCV's contour of the label runs."""
    import torch

    from dflow.output.figures import LABEL_RGB, frame_to_uint8, overlay

    frame = frame_to_uint8(torch.zeros(3, 12, 16))
    assert not frame.flags["C_CONTIGUOUS"]
    label = np.zeros((12, 16), bool)
    label[3:9, 4:12] = True
    out = overlay(frame, np.zeros_like(label), label)
    outline = np.zeros((12, 16), np.uint8)
    contours, _ = cv2.findContours(label.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(outline, contours, -1, 1, 1)
    assert np.array_equal(np.all(out == LABEL_RGB, axis=-1), outline.astype(bool))


def test_a_checkpoint_copied_alone_deploys_at_its_training_size(trained, tmp_path, caplog):
    """The checkpoint carries the data settings a deployment needs: copied into an empty folder,
    without its run's config, it loads at the size and window it was trained at, with no warning,
    and segments as it does in its run folder."""
    import logging
    import shutil

    import torch
    import yaml

    _, ckpt, images = trained
    data = yaml.safe_load((ckpt.parent.parent / ".hydra" / "config.yaml").read_text())["data"]
    alone = tmp_path / "robot" / "model.ckpt"
    alone.parent.mkdir()
    shutil.copy(ckpt, alone)
    saved = torch.load(alone, map_location="cpu", weights_only=True)["dflow"]["deploy"]
    assert saved == {
        "frame_order": "rgb",
        "threshold": 0.5,
        "width": data["width"],
        "height": data["height"],
        "clip_len": data["clip_len"],
        "data": data["name"],
    }
    with caplog.at_level(logging.WARNING, logger="dflow"):
        seg = Segmenter.load(alone, colour_order="bgr", device="cpu")
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
    assert seg.size == (data["width"], data["height"]) == (64, 48) and seg.window == data["clip_len"]
    home = Segmenter.load(ckpt, colour_order="bgr", device="cpu")
    for image in images[:3]:
        frame = cv2.imread(str(image))
        np.testing.assert_array_equal(seg.segment(frame)[1], home.segment(frame)[1])


def test_an_overlay_writer_that_no_codec_opens_names_the_codecs_and_paths(tmp_path):
    from dflow.predict import PredictError, overlay_writer

    writer, path, codec = overlay_writer(tmp_path, 10, (32, 24), codecs=(("XXXX", ".mp4"), ("mp4v", ".mp4")))
    assert codec == "mp4v" and path == tmp_path / "overlay.mp4" and writer.isOpened()  # the fallback
    writer.release()
    with pytest.raises(PredictError) as err:
        overlay_writer(tmp_path / "missing" / "folder", 10, (32, 24), codecs=(("mp4v", ".mp4"),))
    assert f"mp4v ({tmp_path / 'missing' / 'folder' / 'overlay.mp4'})" in str(err.value)


def test_the_cvat_archive_holds_every_label_the_loader_reads(tmp_path):
    """A label named 1.PNG (the suffix in any case, as training reads labels) is in the CVAT archive too."""
    import zipfile

    from dflow.predict import write_cvat_masks

    for name in ("0.png", "1.PNG"):
        cv2.imwrite(str(tmp_path / name), np.full((4, 6), 255, np.uint8))
    write_cvat_masks(tmp_path, tmp_path / "cvat.zip")
    with zipfile.ZipFile(tmp_path / "cvat.zip") as archive:
        assert archive.read("ImageSets/Segmentation/default.txt").decode() == "0\n1\n"
        assert "SegmentationClass/1.png" in archive.namelist()


def test_precision_takes_int8_as_dflow_stream_and_its_twin_do(tmp_path, monkeypatch, capsys):
    """`--precision int8` (dflow-stream's usage lists it) runs an int8 file; of an fp32 file it is
    refused in the line its twin `dflow runtime segment` prints, of a model to build in one line."""
    import re

    import torch

    from dflow.deploy import native
    from dflow.deploy.onnx import export_onnx
    from dflow.deploy.quantize import quantize
    from dflow.models import build_model
    from dflow.predict import main
    from dflow.runtime import main as twin

    usage = (native.source_dir() / "tools" / "dflow_stream.cpp").read_text()
    assert "int8" in re.search(r"--precision ([a-z0-9|]+)\]", usage).group(1).split("|")
    monkeypatch.chdir(tmp_path)
    torch.manual_seed(0)
    export_onnx(
        build_model("dflow", colours=["rgb"], hidden_channels=[4, 4]).eval(), tmp_path / "m.onnx", size=(32, 24)
    )
    quantize(tmp_path / "m.onnx", tmp_path / "m.int8.onnx", [[torch.rand(1, 3, 24, 32) for _ in range(4)]], frames=4)
    (tmp_path / "frames").mkdir()
    for i in range(2):
        cv2.imwrite(str(tmp_path / "frames" / f"{i}.png"), np.full((24, 32, 3), 60 * i, np.uint8))
    assert main(["m.int8.onnx", "frames", "--precision", "int8", "--out", "int8"]) == 0
    assert last_json(SimpleNamespace(stdout=capsys.readouterr().out))["precision"] == "int8"
    np.full((24, 32, 3), 9, np.uint8).tofile(tmp_path / "frame.rgb")
    segment = ["segment", "m.onnx", "--input", "frame.rgb", "--size", "32x24", "--format", "rgb"]
    runs = {
        "predict": lambda: main(["m.onnx", "frames", "--precision", "int8", "--out", "fp32"]),
        "runtime": lambda: twin([*segment, "--precision", "int8"]),
        "built": lambda: main(["model=dflow data.width=32 data.height=24", "frames", "--precision", "int8"]),
    }
    said = {}
    for name, run in runs.items():
        with pytest.raises(SystemExit) as stopped:
            run()
        err = capsys.readouterr().err
        assert stopped.value.code == 2 and "Traceback" not in err
        said[name] = err.strip().splitlines()[-1]
    assert said["predict"].removeprefix("dflow.predict: ") == said["runtime"].removeprefix("dflow.runtime: ")
    assert "m.onnx is an fp32 export" in said["predict"]
    assert said["built"].startswith("dflow.predict: int8 runs an int8 file")


def test_two_frames_of_one_stem_are_refused_as_the_loader_refuses_them(tmp_path, capsys):
    """0001.png and 0001.jpg would take one mask (one label): predict refuses the folder in one line, as
    training does, before it writes a label (it wrote one, then training refused the sequence)."""
    from dflow.data.folder import find_sequences
    from dflow.errors import DataError
    from dflow.predict import main

    frames = tmp_path / "seq" / "frames"
    frames.mkdir(parents=True)
    for name in ("0001.png", "0001.jpg", "0002.png"):
        assert cv2.imwrite(str(frames / name), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(DataError, match="share the stem '0001'"):
        find_sequences(tmp_path)
    with pytest.raises(SystemExit) as stopped:
        main(["model=dflow cell=convmgu", str(frames), "--as-labels", "--size", "64x48", "--device", "cpu"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert stopped.value.code == 2 and last.startswith("dflow.predict: frames ") and "share the stem '0001'" in last
    assert str(tmp_path / "seq" / "labels" / "0001.png") in last and not (tmp_path / "seq" / "labels").exists()


def test_the_overlay_has_a_frame_for_every_frame_of_any_size(tmp_path):
    """A folder of frames of two sizes: one overlay frame per mask, at the first frame's size (OpenCV's
    writer dropped the frame of the other size without a word)."""
    from dflow.predict import main

    frames = tmp_path / "frames"
    frames.mkdir()
    for i, (width, height) in enumerate([(64, 48), (80, 60), (64, 48)]):
        assert cv2.imwrite(str(frames / f"{i}.png"), np.zeros((height, width, 3), np.uint8))
    out = tmp_path / "out"
    args = [str(frames), "--out", str(out), "--overlay", "--size", "64x48", "--device", "cpu"]
    assert main(["model=dflow cell=convmgu", *args]) == 0
    capture, shown = cv2.VideoCapture(str(next(out.glob("overlay.*")))), []
    while (read := capture.read())[0]:
        shown.append(read[1].shape[:2])
    assert len(list((out / "masks").iterdir())) == 3 and shown == [(48, 64)] * 3
