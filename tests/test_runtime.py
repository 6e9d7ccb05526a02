"""The C++ runtime (`runtime/`): built here with CMake against the openvino wheel, and held to
`dflow.Segmenter` on the same exported model, with OpenCV as the oracle of its frame preparation."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys

import cv2
import numpy as np
import onnx
import pytest
import torch

from dflow.deploy import native
from dflow.deploy.contract import ExportError
from dflow.deploy.native import NativeError, synthetic_camera
from dflow.deploy.onnx import export_onnx, read_metadata, write_metadata
from dflow.deploy.runtimes import save_ir
from dflow.deploy.segmenter import Segmenter
from dflow.deploy.specs import model_from_overrides

W, H = 64, 48  # the models' size
CAMERA = (128, 96)  # the camera's: twice the model's
FRAMES = 32


@pytest.fixture(scope="module")
def runtime(tmp_path_factory):
    """The built runtime and two exported models: D-Flow_cpu (a state) and Fast-SCNN (none)."""
    base = tmp_path_factory.mktemp("runtime")
    build = native.build(base / "build", checks=True)
    models = {}
    for name in ("dflow_cpu", "fastscnn"):
        torch.manual_seed(0)
        net, _ = model_from_overrides(f"model={name}")
        export_onnx(net.eval(), base / f"{name}.onnx", size=(W, H))
        models[name] = save_ir(base / f"{name}.onnx", base / f"{name}.xml")
    return build, models, base


def cpp(build, model, frames: np.ndarray, fmt: str, tmp_path, **options) -> dict[str, np.ndarray]:
    """Stream `frames` (N, H, W, C) through dflow-stream; its masks, probabilities and prepared frames."""
    n, height, width = frames.shape[:3]
    raw = tmp_path / f"frames.{fmt}"
    frames.tofile(raw)
    outs = {key: tmp_path / f"{key}.raw" for key in ("masks", "probs", "prepared")}
    summary = native.stream(build, model, raw, (width, height), fmt, threads=2, **outs, **options)
    assert summary["frames"] == n
    return {
        "masks": np.fromfile(outs["masks"], np.uint8).reshape(n, height, width) > 0,
        "probs": np.fromfile(outs["probs"], np.float32).reshape(n, height, width),
        "prepared": np.fromfile(outs["prepared"], np.uint8).reshape(n, H, W, 3),
    }


def python(model, frames: np.ndarray, fmt: str, precision: str = "fp32") -> tuple[np.ndarray, np.ndarray]:
    seg = Segmenter.load(model, engine="openvino", threads=2, colour_order=fmt, precision=precision)
    masks, probs = zip(*[seg.segment(frame) for frame in frames], strict=True)
    return np.stack(masks), np.stack(probs)


@pytest.mark.parametrize(
    ("name", "fmt", "camera"),
    [("dflow_cpu", "rgb", CAMERA), ("dflow_cpu", "bgr", (100, 75)), ("fastscnn", "rgb", CAMERA)],
)
def test_the_runtime_streams_as_the_segmenter_does(runtime, tmp_path, name, fmt, camera):
    build, models, _ = runtime
    frames = synthetic_camera(camera, FRAMES, fmt)
    got = cpp(build, models[name], frames, fmt, tmp_path)
    masks, probs = python(models[name], frames, fmt)
    assert (got["masks"] == masks).mean() >= 0.999
    assert np.abs(got["probs"] - probs).max() <= 1e-4
    if name == "dflow_cpu":  # the state is carried: a reset before every frame gives other probabilities
        alone = cpp(build, models[name], frames, fmt, tmp_path, reset_every=1)
        assert np.abs(alone["probs"][1:] - probs[1:]).max() > 1e-3


def test_the_python_twin_takes_the_runtimes_flags_and_streams_the_same(runtime, tmp_path):
    """`dflow runtime segment`, which `dflow runtime bench` times beside dflow-stream with the same
    command line, writes the masks and probabilities dflow-stream writes (and needs no build)."""
    build, models, _ = runtime
    frames = synthetic_camera(CAMERA, 8, "rgb")
    got = cpp(build, models["dflow_cpu"], frames, "rgb", tmp_path)
    outs = {key: tmp_path / f"twin_{key}.raw" for key in ("masks", "probs")}
    raw = tmp_path / "frames.rgb"
    summary = native.stream(tmp_path / "no-build", models["dflow_cpu"], raw, CAMERA, "rgb", twin=True, **outs)
    assert summary["frames"] == len(frames)
    masks = np.fromfile(outs["masks"], np.uint8).reshape(got["masks"].shape) > 0
    assert (masks == got["masks"]).mean() >= 0.999
    assert np.abs(np.fromfile(outs["probs"], np.float32).reshape(got["probs"].shape) - got["probs"]).max() <= 1e-4
    # one summary on both sides: the same keys, and the median and p90 as numpy takes them from the times
    ran = native.stream(build, models["dflow_cpu"], raw, CAMERA, "rgb", times=tmp_path / "times.f32", threads=2)
    ms = np.fromfile(tmp_path / "times.f32", np.float32)
    assert set(summary) == set(ran) and summary["stateful"] == ran["stateful"]
    assert ran["median_ms"] == pytest.approx(np.median(ms), rel=1e-4)
    assert ran["p90_ms"] == pytest.approx(np.quantile(ms, 0.9), rel=1e-4)


def test_the_python_twin_takes_the_state_flags_and_refuses_what_the_runtime_refuses(runtime, tmp_path, capsys):
    """`dflow runtime segment` takes dflow-stream's --streams, --reset-every, --prepared and any-case
    --format, and refuses the frames and files dflow-stream refuses, in its words and with exit code 2."""
    from dflow.runtime import main as twin

    build, models, _ = runtime
    a, b = synthetic_camera(CAMERA, 5, "yuyv", seed=1), synthetic_camera(CAMERA, 5, "yuyv", seed=2)
    frames = np.stack([frame for pair in zip(a, b, strict=True) for frame in pair])
    state = {"streams": 2, "reset_every": 3}
    got = cpp(build, models["dflow_cpu"], frames, "yuyv", tmp_path, **state)
    outs = {key: tmp_path / f"twin_{key}.raw" for key in ("masks", "probs", "prepared")}
    native.stream(
        tmp_path / "no-build",
        models["dflow_cpu"],
        tmp_path / "frames.yuyv",
        CAMERA,
        "YUYV",
        twin=True,
        threads=2,
        **outs,
        **state,
    )
    assert np.array_equal(np.fromfile(outs["prepared"], np.uint8).reshape(got["prepared"].shape), got["prepared"])
    assert np.abs(np.fromfile(outs["probs"], np.float32).reshape(got["probs"].shape) - got["probs"]).max() <= 1e-4
    assert ((np.fromfile(outs["masks"], np.uint8).reshape(got["masks"].shape) > 0) == got["masks"]).mean() >= 0.999

    torch.manual_seed(0)
    net, _ = model_from_overrides("model=dflow_cpu")
    export_onnx(net.eval(), tmp_path / "window.onnx", size=(W, H), mode="window", window=2)
    (tmp_path / "empty").mkdir()
    (tmp_path / "two").mkdir()
    frames[:2].tofile(tmp_path / "two" / "both.yuyv")  # a folder holds one frame per file
    np.zeros((2, H, W + 1, 2), np.uint8).tofile(tmp_path / "odd.yuyv")
    onnx_file = models["dflow_cpu"].with_suffix(".onnx")
    (tmp_path / "threshold.onnx").write_bytes(onnx_file.read_bytes())
    write_metadata(tmp_path / "threshold.onnx", {**read_metadata(onnx_file), "threshold": "0.5"})  # not a number
    raw, model = tmp_path / "frames.yuyv", models["dflow_cpu"]
    cases = {
        "window": (tmp_path / "window.onnx", raw, CAMERA, {}),
        "empty": (model, tmp_path / "empty", CAMERA, {}),
        "two_frames_a_file": (model, tmp_path / "two", CAMERA, {}),
        "odd_yuyv": (model, tmp_path / "odd.yuyv", (W + 1, H), {}),
        "repeat": (model, raw, CAMERA, {"repeat": 0}),
        "threshold": (tmp_path / "threshold.onnx", raw, CAMERA, {}),
        "int8_of_an_fp32_file": (model, raw, CAMERA, {"precision": "int8"}),
        "signed_size": (model, raw, ("+128", 96), {}),  # parse_size's rule: digits x digits, each at least 1
        "zero_size": (model, raw, (0, 96), {}),
        "side_past_an_int": (model, raw, (2**31, 96), {}),  # one bound: dflow-stream reads a side into an int
    }
    for name, (path, frames_in, size, options) in cases.items():
        command = native.stream_command(build, path, frames_in, size, "yuyv", **options)
        done = subprocess.run(command, capture_output=True, text=True)
        assert done.returncode == 2, (name, done.stdout)
        said = done.stderr.strip().removeprefix("dflow-stream: ")
        with pytest.raises(SystemExit) as stopped:
            twin(native.stream_command(build, path, frames_in, size, "yuyv", twin=True, **options)[4:])
        assert stopped.value.code == 2, name
        twin_said = capsys.readouterr().err.strip().splitlines()[-1].removeprefix("dflow.runtime: ")
        if name == "window":
            assert "export with --mode streaming" in said and "export with --mode streaming" in twin_said
        elif name == "odd_yuyv":
            assert "even" in said and "even W" in twin_said
        else:
            assert twin_said == said, name


def test_bf16_runs_as_the_segmenters_bf16_where_the_cpu_has_it(runtime, tmp_path):
    import openvino as ov

    build, models, _ = runtime
    frames = synthetic_camera(CAMERA, 8, "rgb")
    if "BF16" not in ov.Core().get_property("CPU", "OPTIMIZATION_CAPABILITIES"):
        said = refused(build, models["dflow_cpu"], tmp_path, frames=frames, precision="bf16")
        assert "native bf16" in said and "run fp32" in said
        with pytest.raises(ExportError) as python_side:  # the Python twin refuses it in the same words
            python(models["dflow_cpu"], frames, "rgb", precision="bf16")
        assert str(python_side.value) in said
        return
    got = cpp(build, models["dflow_cpu"], frames, "rgb", tmp_path, precision="bf16")
    masks, probs = python(models["dflow_cpu"], frames, "rgb", precision="bf16")
    assert (got["masks"] == masks).mean() >= 0.999
    assert np.abs(got["probs"] - probs).max() <= 1e-4


@pytest.mark.parametrize("camera", [CAMERA, (100, 75), (334, 250), (W, H), (256, 192)])
def test_frames_are_prepared_as_opencv_prepares_them(runtime, tmp_path, camera):
    build, models, _ = runtime
    frames = synthetic_camera(camera, 2, "yuyv", seed=3)
    got = cpp(build, models["fastscnn"], frames, "yuyv", tmp_path)
    rgb = [cv2.cvtColor(frame, cv2.COLOR_YUV2RGB_YUYV) for frame in frames]
    want = np.stack([cv2.resize(frame, (W, H), interpolation=cv2.INTER_AREA) for frame in rgb])
    assert np.array_equal(got["prepared"], want)


def test_yuyv_streams_as_the_rgb_opencv_decodes_from_it(runtime, tmp_path):
    build, models, _ = runtime
    yuyv = synthetic_camera(CAMERA, FRAMES, "yuyv")
    rgb = np.stack([cv2.cvtColor(frame, cv2.COLOR_YUV2RGB_YUYV) for frame in yuyv])
    (tmp_path / "yuyv").mkdir()
    from_yuyv = cpp(build, models["dflow_cpu"], yuyv, "yuyv", tmp_path / "yuyv")
    from_rgb = cpp(build, models["dflow_cpu"], rgb, "rgb", tmp_path)
    assert np.array_equal(from_yuyv["prepared"], from_rgb["prepared"])
    assert np.abs(from_yuyv["probs"] - from_rgb["probs"]).max() <= 1e-6
    masks, probs = python(models["dflow_cpu"], yuyv, "yuyv")  # the Segmenter takes YUYV too
    with pytest.raises(ValueError, match="YUYV frame must be"):
        Segmenter.load(models["dflow_cpu"], engine="openvino", colour_order="yuyv").segment(rgb[0])
    assert (from_yuyv["masks"] == masks).mean() >= 0.999
    assert np.abs(from_yuyv["probs"] - probs).max() <= 1e-4


def test_a_reset_between_sequences_equals_two_fresh_streams(runtime, tmp_path):
    build, models, _ = runtime
    a, b = synthetic_camera(CAMERA, 16, "rgb", seed=1), synthetic_camera(CAMERA, 16, "rgb", seed=2)[::-1]
    (tmp_path / "alone").mkdir()
    chained = cpp(build, models["dflow_cpu"], np.concatenate([a, b]), "rgb", tmp_path, reset_every=16)
    first = cpp(build, models["dflow_cpu"], a, "rgb", tmp_path / "alone")
    second = cpp(build, models["dflow_cpu"], b, "rgb", tmp_path / "alone")
    assert np.abs(chained["probs"] - np.concatenate([first["probs"], second["probs"]])).max() <= 1e-6
    carried = cpp(build, models["dflow_cpu"], np.concatenate([a, b]), "rgb", tmp_path)
    assert np.abs(carried["probs"][16:] - second["probs"]).max() > 1e-3  # without the reset it differs


def test_two_streams_interleaved_equal_each_stream_alone(runtime, tmp_path):
    build, models, _ = runtime
    a, b = synthetic_camera(CAMERA, 12, "yuyv", seed=1), synthetic_camera(CAMERA, 12, "yuyv", seed=2)
    interleaved = np.stack([frame for pair in zip(a, b, strict=True) for frame in pair])
    (tmp_path / "alone").mkdir()
    both = cpp(build, models["dflow_cpu"], interleaved, "yuyv", tmp_path, streams=2)
    first = cpp(build, models["dflow_cpu"], a, "yuyv", tmp_path / "alone")
    second = cpp(build, models["dflow_cpu"], b, "yuyv", tmp_path / "alone")
    assert np.abs(both["probs"][0::2] - first["probs"]).max() <= 1e-6
    assert np.abs(both["probs"][1::2] - second["probs"]).max() <= 1e-6


def test_bad_frames_are_errors_naming_what_was_expected(runtime):
    build, models, _ = runtime
    done = subprocess.run(
        [str(native.binary(build, native.CHECKS)), str(models["dflow_cpu"])], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    said = dict(line.split(": ", 1) for line in done.stdout.strip().splitlines())
    assert "null" in said["null"] and "RGB" in said["null"]
    assert f"{W * H * 3} bytes; got {W * H * 3 - 1}" in said["short"]
    assert "width must be even" in said["odd_yuyv"] and str(W + 1) in said["odd_yuyv"]
    assert "smaller than the model's 64x48" in said["smaller"]
    from dflow.deploy.lite import Model

    small = np.zeros((H, W - 1, 3), np.uint8)  # the Python runtimes refuse it in the C++ runtime's words
    for python_side in (Segmenter.load(models["dflow_cpu"], engine="openvino"), Model(models["dflow_cpu"]).stream()):
        with pytest.raises(ExportError) as refused:  # a user's error: one line from dflow predict
            python_side.segment(small)
        assert str(refused.value).split("smaller", 1)[1] == said["smaller"].split("smaller", 1)[1]
    assert "positive" in said["zero_size"]
    assert "nv12" in said["format"] and "yuyv" in said["format"]
    assert "fp16" in said["precision"] and "fp32" in said["precision"]
    assert said["after"] == f"{W * H} pixels"  # the stream still streams after refusing bad frames


def refused(build, model, tmp_path, size=CAMERA, fmt="rgb", frames=None, **options) -> str:
    raw = tmp_path / "frames.raw"
    (frames if frames is not None else synthetic_camera(size, 2, fmt)).tofile(raw)
    command = native.stream_command(build, model, raw, size, fmt, **options)
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 2, done.stdout
    return done.stderr


def refused_alike(build, path, tmp_path, capsys, want: str, engines=("onnxruntime", "openvino")) -> None:
    """dflow-stream, its twin and `Segmenter` on each engine refuse `path` with the same line `want`."""
    from dflow.runtime import main as twin

    assert refused(build, path, tmp_path).strip() == f"dflow-stream: {want}"
    with pytest.raises(SystemExit) as stopped:
        twin(native.stream_command(build, path, tmp_path / "frames.raw", CAMERA, "rgb", twin=True)[4:])
    assert stopped.value.code == 2 and capsys.readouterr().err.strip().splitlines()[-1] == f"dflow.runtime: {want}"
    for engine in engines:
        with pytest.raises(ExportError) as in_segmenter:
            Segmenter.load(path, engine=engine)
        assert str(in_segmenter.value) == want, engine


def test_a_model_file_that_does_not_match_its_metadata_is_refused_by_name(runtime, tmp_path):
    build, models, base = runtime
    onnx_file = base / "dflow_cpu.onnx"
    meta = read_metadata(onnx_file)
    bare = onnx.load(str(onnx_file))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    assert "bare.onnx has no dflow metadata" in refused(build, tmp_path / "bare.onnx", tmp_path)
    cases = {
        "state": {**meta, "state": [{**meta["state"][0], "shape": [1, 7, 12, 16]}, *meta["state"][1:]]},
        "window": {**meta, "mode": "window"},
        "input": {**meta, "input": {**meta["input"], "colour_order": "bgr"}},
        "mean": {**meta, "input": {**meta["input"], "mean": [0.5, 0.5, 0.5]}},  # an entry it would not apply
    }
    for name, changed in cases.items():
        path = tmp_path / f"{name}.onnx"
        path.write_bytes(onnx_file.read_bytes())
        write_metadata(path, changed)
        said = refused(build, path, tmp_path)
        assert str(path) in said
        if name == "state":
            assert "expected" in said and "state_in_0 (1, 7, 12, 16)" in said and "state_in_0 (1, 20, 12, 16)" in said
    assert "export with --mode streaming" in refused(build, tmp_path / "window.onnx", tmp_path)
    assert "rgb, nchw, area resize, 1/255" in refused(build, tmp_path / "input.onnx", tmp_path)
    with pytest.raises(ExportError, match="its input is"):  # the Python engines refuse it too
        Segmenter.load(tmp_path / "mean.onnx", engine="openvino")
    assert "its input has 'mean'" in refused(build, tmp_path / "mean.onnx", tmp_path)
    # the frames: not a whole number of frames of the size given
    assert "not a whole number of" in refused(build, models["fastscnn"], tmp_path, frames=np.zeros(1000, np.uint8))


def test_a_file_openvino_cannot_read_is_refused_by_name_on_both_sides(runtime, tmp_path, capsys):
    """A damaged file, or an .xml copied without its .bin: dflow-stream refuses it in one line naming
    the file, OpenVINO's reason and the fix; its twin, `Segmenter` and `lite.Model` in the same line
    (they stopped with OpenVINO's traceback, exit code 1)."""
    from dflow.deploy.lite import Model
    from dflow.runtime import main as twin

    build, models, _ = runtime
    (tmp_path / "damaged.xml").write_text("not a model")
    (tmp_path / "alone.xml").write_bytes(models["fastscnn"].read_bytes())  # its .bin left behind
    synthetic_camera(CAMERA, 1, "rgb").tofile(tmp_path / "frames.rgb")
    for name, reason in (("damaged.xml", "Unable to read the model"), ("alone.xml", "bin file cannot be found")):
        path = tmp_path / name
        command = native.stream_command(build, path, tmp_path / "frames.rgb", CAMERA, "rgb")
        done = subprocess.run(command, capture_output=True, text=True)
        said = done.stderr.strip().splitlines()[-1]  # OpenVINO's own log lines may come before it
        assert done.returncode == 2 and said.startswith(f"dflow-stream: {path} cannot be read by OpenVINO ("), said
        assert reason in said and said.endswith("); export it again with python -m dflow.export")
        with pytest.raises(SystemExit) as stopped:
            twin(native.stream_command(build, path, tmp_path / "frames.rgb", CAMERA, "rgb", twin=True)[4:])
        twin_said = capsys.readouterr().err.strip().splitlines()[-1]
        assert stopped.value.code == 2 and twin_said.removeprefix("dflow.runtime: ") == said.removeprefix(
            "dflow-stream: "
        )
        with pytest.raises(ExportError) as in_segmenter:
            Segmenter.load(path, engine="openvino")
        with pytest.raises(ExportError) as in_lite:
            Model(path)
        assert str(in_segmenter.value) == str(in_lite.value) == said.removeprefix("dflow-stream: ")


def test_a_missing_model_file_is_refused_in_dflow_streams_words_on_both_sides(runtime, tmp_path, capsys):
    """dflow-stream, its twin, `Segmenter` and `lite.Model` say a missing export in one line; the
    Segmenter (and so the twin) said it in other words."""
    from dflow.deploy.lite import Model

    build, _, _ = runtime
    path = tmp_path / "none.xml"
    want = f"{path} does not exist; write it with python -m dflow.export"
    refused_alike(build, path, tmp_path, capsys, want)
    with pytest.raises(ExportError) as in_lite:
        Model(path)
    assert str(in_lite.value) == want


def test_metadata_missing_an_entry_or_of_another_type_is_refused_in_dflow_streams_words(runtime, tmp_path, capsys):
    """An entry the runtimes read (mode, size, state, a state's shape; the threshold above) missing or
    not of its JSON type, or metadata that is not an object: dflow-stream names it in one line, and
    its twin and both Python engines in the same line (they stopped with a KeyError or AttributeError)."""
    build, _, base = runtime
    onnx_file = base / "dflow_cpu.onnx"
    meta = read_metadata(onnx_file)
    first, *others = meta["state"]
    cases = {
        "mode": {k: v for k, v in meta.items() if k != "mode"},
        "size": {**meta, "size": "64x48"},
        "state": {k: v for k, v in meta.items() if k != "state"},
        "shape": {**meta, "state": [{**first, "shape": "1,20,12,16"}, *others]},
        "object": [meta],
    }
    for name, changed in cases.items():
        path = tmp_path / f"{name}.onnx"
        path.write_bytes(onnx_file.read_bytes())
        write_metadata(path, changed)
        what = "is not a JSON object" if name == "object" else f"has no valid '{name}' entry"
        refused_alike(
            build,
            path,
            tmp_path,
            capsys,
            f"{path}: its dflow metadata {what}; export the model again with python -m dflow.export",
        )


def test_an_export_without_an_input_entry_streams_as_the_same_file_with_it(runtime, tmp_path):
    """A file written before the contract recorded its "input" was prepared as the contract says:
    dflow-stream reads it so, as `check_contract` does, and streams it as the file with the entry."""
    build, _, base = runtime
    onnx_file = base / "dflow_cpu.onnx"
    old = tmp_path / "old.onnx"
    old.write_bytes(onnx_file.read_bytes())
    write_metadata(old, {k: v for k, v in read_metadata(onnx_file).items() if k != "input"})
    frames = synthetic_camera(CAMERA, 6, "yuyv")
    (tmp_path / "with").mkdir()
    got = cpp(build, old, frames, "yuyv", tmp_path)
    want = cpp(build, onnx_file, frames, "yuyv", tmp_path / "with")
    assert np.array_equal(got["prepared"], want["prepared"]) and np.array_equal(got["probs"], want["probs"])
    masks, probs = python(old, frames, "yuyv")
    assert (got["masks"] == masks).mean() >= 0.999
    assert np.abs(got["probs"] - probs).max() <= 1e-4


def test_an_upper_case_suffix_is_an_export_as_the_python_engines_take_it(runtime, tmp_path):
    """MODEL.ONNX and MODEL.XML (with MODEL.bin) stream as the same files do under lower-case names."""
    build, models, base = runtime
    frames = synthetic_camera(CAMERA, 2, "rgb")
    (tmp_path / "UP.bin").write_bytes(models["fastscnn"].with_suffix(".bin").read_bytes())
    for lower, upper in ((base / "fastscnn.onnx", "UP.ONNX"), (models["fastscnn"], "UP.XML")):
        (tmp_path / upper).write_bytes(lower.read_bytes())
        want = cpp(build, lower, frames, "rgb", tmp_path)["probs"]
        assert np.array_equal(cpp(build, tmp_path / upper, frames, "rgb", tmp_path)["probs"], want)
        Segmenter.load(tmp_path / upper, engine="openvino")  # the Python engines take it as well


def test_the_build_stops_naming_what_to_install(runtime, tmp_path, monkeypatch):
    source = native.source_dir()
    cmake = native.tool("cmake")
    no_openvino = subprocess.run(
        [cmake, "-S", str(source), "-B", str(tmp_path / "a"), f"-DOpenVINO_DIR={tmp_path}"],
        capture_output=True,
        text=True,
    )
    assert no_openvino.returncode != 0 and "pip install openvino" in no_openvino.stderr.replace("\n", " ")
    no_compiler = subprocess.run(
        [cmake, "-S", str(source), "-B", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        env={**os.environ, "CXX": str(tmp_path / "no-such-c++")},
    )
    assert no_compiler.returncode != 0 and "apt install g++" in no_compiler.stderr.replace("\n", " ")
    monkeypatch.setattr(native.shutil, "which", lambda name, path=None: None)
    with pytest.raises(NativeError, match="pip install cmake"):
        native.build(tmp_path / "c")


def test_the_readme_example_feeds_a_camera_buffer_and_reads_the_mask(runtime, tmp_path):
    build, models, _ = runtime
    frames = synthetic_camera(CAMERA, 5, "yuyv")
    frames.tofile(tmp_path / "camera.yuyv")
    example = native.binary(build, "dflow-camera-example")
    done = subprocess.run(
        [str(example), str(models["dflow_cpu"]), str(tmp_path / "camera.yuyv"), *map(str, CAMERA)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 5 and all("target pixels" in line for line in lines)
    # a dflow::Error (frames smaller than the model) and a missing file: one line, exit 2, as dflow-stream's
    small, missing = (W // 2, H // 2), tmp_path / "none.yuyv"
    smaller = refused(build, models["dflow_cpu"], tmp_path, size=small, fmt="yuyv").removeprefix("dflow-stream: ")
    unread = f"{missing} cannot be read ({os.strerror(errno.ENOENT)})\n"
    for frames, size, want in ((tmp_path / "camera.yuyv", small, smaller), (missing, CAMERA, unread)):
        command = [str(example), str(models["dflow_cpu"]), str(frames), *map(str, size)]
        done = subprocess.run(command, capture_output=True, text=True)
        assert (done.returncode, done.stderr) == (2, f"dflow-camera-example: {want}")


def test_an_installed_runtime_starts_and_a_consumer_project_finds_it(runtime, tmp_path):
    """`cmake --install` into a prefix: its dflow-stream starts (it could not find libopenvino, exit 127),
    and a robot project's find_package(dflow_runtime) builds the camera example as the runtime's build does."""
    build, models, _ = runtime
    cmake, env = native.tool("cmake"), {**os.environ, "PATH": native.tool_path()}
    prefix = tmp_path / "prefix"
    subprocess.run([cmake, "--install", str(build), "--prefix", str(prefix)], check=True, capture_output=True)
    done = subprocess.run([str(prefix / "bin" / "dflow-stream"), "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("usage: dflow-stream"), done.stderr
    project = tmp_path / "robot"
    project.mkdir()
    (project / "camera.cpp").write_bytes((native.source_dir() / "examples" / "camera.cpp").read_bytes())
    (project / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.16)\nproject(robot CXX)\nfind_package(dflow_runtime 1 REQUIRED)\n"
        "add_executable(camera camera.cpp)\ntarget_link_libraries(camera PRIVATE dflow::runtime)\n"
    )
    configure = [cmake, "-S", str(project), "-B", str(project / "build"), f"-DCMAKE_PREFIX_PATH={prefix}"]
    for step in (configure, [cmake, "--build", str(project / "build")]):
        done = subprocess.run(step, capture_output=True, text=True, env=env)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    synthetic_camera(CAMERA, 2, "yuyv").tofile(tmp_path / "camera.yuyv")
    args = [str(models["dflow_cpu"]), str(tmp_path / "camera.yuyv"), *map(str, CAMERA)]
    ours = subprocess.run([str(project / "build" / "camera"), *args], capture_output=True, text=True)
    want = subprocess.run([str(native.binary(build, "dflow-camera-example")), *args], capture_output=True, text=True)
    assert ours.returncode == 0 and ours.stdout == want.stdout and "target pixels" in want.stdout, ours.stderr


def test_runtime_config_names_the_openvino_cmake_folder():
    done = subprocess.run(
        [sys.executable, "-m", "dflow", "runtime", "config", "--cmake"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert (native.Path(done.stdout.strip()) / "OpenVINOConfig.cmake").is_file()


def test_a_short_match_streams_without_a_reset_and_stays_flat(runtime, trained, tmp_path):
    build, _, _ = runtime
    base, ckpt, _ = trained
    out = tmp_path / "match.json"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "dflow",
            "runtime",
            "match",
            str(ckpt),
            "--frames",
            "300",
            "--build",
            str(build),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=base,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["cpp"]["frames"] >= 300 and result["cpp"]["passes"] >= 2
    assert result["cpp_python_mask_agreement"] >= 0.999
    assert result["cpp"]["dice_drift_max"] == pytest.approx(result["python"]["dice_drift_max"], abs=1e-6)
    for side in ("cpp", "python"):
        # the smoke model (one epoch at 64x48, Dice under 0.1) drifts by a few thousandths; a state
        # that grows or is lost between passes moves its Dice by more
        assert result[side]["dice_drift_max"] <= 0.02
        assert abs(result[side]["rss_mib"]["ratio"] - 1) <= 0.05
        assert all(0 <= s["recovery_frames"] <= s["frames"] for s in result[side]["sequences"])
    assert "| C++ |" in done.stdout


def test_the_readmes_cpp_compiles_against_the_header():
    readme = (native.source_dir().parent / "README.md").read_text()
    (snippet,) = [block.split("```", 1)[0] for block in readme.split("```cpp\n")[1:]]
    done = subprocess.run(
        [
            native.compiler(),
            "-std=c++17",
            "-fsyntax-only",
            "-Wall",
            "-Werror",
            "-I",
            str(native.source_dir() / "include"),
            "-x",
            "c++",
            "-",
        ],
        input=snippet,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr


def test_the_torch_free_python_path_streams_as_the_cpp_runtime(runtime, tmp_path):
    build, models, _ = runtime
    frames = synthetic_camera(CAMERA, 12, "yuyv")
    got = cpp(build, models["dflow_cpu"], frames, "yuyv", tmp_path)
    np.save(tmp_path / "frames.npy", frames)
    script = f"""
import sys, numpy as np
from dflow.deploy.lite import Model
stream = Model({str(models["dflow_cpu"])!r}, threads=2).stream("yuyv")
probs = [stream.segment(frame)[1] for frame in np.load({str(tmp_path / "frames.npy")!r})]
np.save({str(tmp_path / "probs.npy")!r}, np.stack(probs))
print("torch imported" if "torch" in sys.modules else "no torch")
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "no torch"
    assert np.abs(np.load(tmp_path / "probs.npy") - got["probs"]).max() <= 1e-4


def test_a_folder_of_raw_frames_streams_as_one_file_of_them(runtime, tmp_path):
    build, models, _ = runtime
    frames = synthetic_camera(CAMERA, 6, "yuyv")
    folder = tmp_path / "capture"
    folder.mkdir()
    for i, frame in enumerate(frames):
        frame.tofile(folder / f"frame_{i:04d}.yuyv")
    (tmp_path / "file").mkdir()
    from_file = cpp(build, models["dflow_cpu"], frames, "yuyv", tmp_path / "file")
    probs = tmp_path / "folder.probs"
    summary = native.stream(build, models["dflow_cpu"], folder, CAMERA, "yuyv", probs=probs, threads=2)
    assert summary["frames"] == 6
    assert np.array_equal(np.fromfile(probs, np.float32).reshape(from_file["probs"].shape), from_file["probs"])


def test_runtime_bench_exports_each_listed_model_in_its_own_file(tmp_path):
    """runtime bench --models: a list value's commas stay inside its overrides, and two overrides of
    one model config are two IR files (one name would have overwritten the other)."""
    from dflow.runtime import exported_models

    wide, narrow = (f"model=dflow_small model.hidden_channels=[{n},{n}]" for n in (8, 4))
    models = exported_models(f"{wide}, {narrow}", tmp_path)
    assert list(models) == [wide, narrow] and len(set(models.values())) == 2
    for spec, width in ((wide, 8), (narrow, 4)):
        assert models[spec].is_file()
        weights = {i.name: tuple(i.dims) for i in onnx.load(models[spec].with_suffix(".onnx")).graph.initializer}
        assert weights["net.decoder.weight"] == (1, width, 3, 3)  # the decoder reads the last cell's n channels


def test_each_runtime_command_takes_the_precisions_dflow_stream_takes():
    """segment, bench and match take dflow-stream's --precision list (its usage line), int8 included."""
    import re

    from dflow.runtime import parser

    usage = (native.source_dir() / "tools" / "dflow_stream.cpp").read_text()
    (listed,) = set(re.findall(r"--precision ([a-z0-9|]+)\]", usage))
    subcommands = next(a for a in parser()._actions if a.dest == "command").choices
    for name in ("segment", "bench", "match"):
        (flag,) = (a for a in subcommands[name]._actions if "--precision" in a.option_strings)
        assert list(flag.choices) == listed.split("|"), name


def test_the_python_twin_writes_a_dash_output_to_stdout_as_dflow_stream_does(tmp_path, monkeypatch, capfdbinary):
    """`--masks -` (and the other outputs): the frames' bytes on standard output and the summary on
    stderr, as dflow-stream's usage says; the twin wrote a file named '-' and its summary on stdout."""
    from dflow.runtime import main as twin

    monkeypatch.chdir(tmp_path)
    torch.manual_seed(0)
    net, _ = model_from_overrides("model=dflow_cpu")
    export_onnx(net.eval(), tmp_path / "m.onnx", size=(W, H))
    model = save_ir(tmp_path / "m.onnx", tmp_path / "m.xml")
    synthetic_camera(CAMERA, 3, "rgb").tofile(tmp_path / "frames.rgb")
    command = [str(model), "--input", "frames.rgb", "--size", f"{CAMERA[0]}x{CAMERA[1]}", "--format", "rgb"]
    twin(["segment", *command, "--masks", "masks.raw"])
    capfdbinary.readouterr()
    twin(["segment", *command, "--masks", "-"])
    out, err = capfdbinary.readouterr()
    assert out == (tmp_path / "masks.raw").read_bytes()  # 3 frames of 0 or 255 per pixel
    assert json.loads(err.decode().strip().splitlines()[-1])["frames"] == 3
    assert not (tmp_path / "-").exists()


def test_the_python_twin_refuses_a_checkpoint_in_dflow_streams_words(tmp_path, capsys):
    """dflow-stream streams an export only (runtime.cpp); its twin exported a .ckpt on loading and streamed it."""
    from dflow.runtime import main as twin

    synthetic_camera(CAMERA, 1, "rgb").tofile(tmp_path / "frames.rgb")
    ckpt = tmp_path / "last.ckpt"
    ckpt.write_bytes(b"a checkpoint")
    with pytest.raises(SystemExit) as stopped:
        twin(["segment", str(ckpt), "--input", str(tmp_path / "frames.rgb"), "--size", "128x96", "--format", "rgb"])
    said = capsys.readouterr().err.strip().splitlines()[-1].removeprefix(f"dflow.runtime: {ckpt}")
    assert (
        stopped.value.code == 2
        and said == " is not an exported model: give the .xml or .onnx that python -m dflow.export writes"
    )
    assert f'path + "{said}"' in (native.source_dir() / "src" / "runtime.cpp").read_text()


def test_the_python_twins_streams_share_one_loaded_model_and_keep_a_state_each(tmp_path, monkeypatch):
    """`--streams 2` compiles the model once, as dflow-stream does (`model.stream()` per stream), and
    each stream gives what a Segmenter loaded for it alone gives, --reset-every included."""
    from dflow.deploy import lite
    from dflow.runtime import main as twin

    torch.manual_seed(0)
    net, _ = model_from_overrides("model=dflow_cpu")
    export_onnx(net.eval(), tmp_path / "m.onnx", size=(W, H))
    model = save_ir(tmp_path / "m.onnx", tmp_path / "m.xml")
    a, b = synthetic_camera(CAMERA, 5, "yuyv", seed=1), synthetic_camera(CAMERA, 5, "yuyv", seed=2)
    np.stack([frame for pair in zip(a, b, strict=True) for frame in pair]).tofile(tmp_path / "frames.yuyv")
    compiles = []
    compile_openvino = lite.compile_openvino
    monkeypatch.setattr(lite, "compile_openvino", lambda *a, **k: compiles.append(1) or compile_openvino(*a, **k))
    size = f"{CAMERA[0]}x{CAMERA[1]}"
    command = [str(model), "--input", str(tmp_path / "frames.yuyv"), "--size", size, "--probs", str(tmp_path / "p")]
    twin(["segment", *command, "--streams", "2", "--reset-every", "3", "--threads", "1"])
    assert len(compiles) == 1
    probs = np.fromfile(tmp_path / "p", np.float32).reshape(10, CAMERA[1], CAMERA[0])
    for own, frames in enumerate((a, b)):
        alone = Segmenter.load(model, engine="openvino", threads=1, colour_order="yuyv")
        want = []
        for i, frame in enumerate(frames):
            if i % 3 == 0:
                alone.reset()
            want.append(alone.segment(frame)[1])
        assert np.abs(probs[own::2] - np.stack(want)).max() <= 1e-6, own


def test_match_leaves_a_sequence_without_target_out_of_its_dice_as_eval_does():
    """A sequence with no target labelled or predicted has no Dice in `dflow eval`'s
    stream_sequences.csv (NaN); match scored it 1.0 and took it into its means. Oracle, by hand:
    the other sequence's 2 TP / (predicted + labelled) = 2 * 2 / (3 + 3)."""
    from dflow.evaluation.match import Recorder, summarize
    from dflow.evaluation.streaming import FrameCurves

    labels = np.zeros((4, 2, 3), bool)  # sequence 0: frames 0-1; sequence 1: frames 2-3, no target
    labels[0, 0, :2] = labels[1, 0, 0] = True
    masks = np.zeros_like(labels)
    masks[0, 0, 0] = masks[1, 0, 0] = masks[1, 1, 2] = True
    rec = Recorder(labels, total=8)
    for n in range(8):  # two passes, the same masks on each
        rec.add(n, masks[n % 4])
    found = summarize(rec, np.ones(8), [1024] * 8, masks, [(0, 2), (2, 4)], agree=0.95)
    curves = FrameCurves()  # eval's rows over the same masks
    for t in range(4):
        tp = float((masks[t] & labels[t]).sum())
        curves.add_to_sequence(str(t // 2), (tp, masks[t].sum() - tp, labels[t].sum() - tp), None, masks[t].size)
    evaluated = [row["dice"] for row in curves.sequence_rows()]
    assert evaluated == pytest.approx([2 / 3, float("nan")], nan_ok=True)
    for key in ("dice_fresh", "dice_second_pass", "dice_last_pass"):
        assert [s[key] for s in found["sequences"]] == pytest.approx(evaluated, nan_ok=True)
        assert found[key] == pytest.approx(2 / 3)
    assert found["dice_drift_max"] == 0.0 and found["dice_steady"]


def test_match_pools_its_headline_dice_over_the_sequences_frames_as_eval_does():
    """Eval's streaming Dice adds the pixel counts of every sequence; match averaged per-sequence Dice.
    By hand: sequence 0 has TP 2 of 3 predicted and 3 labelled (Dice 2/3), sequence 1 TP 12 of 12 and 12
    (Dice 1): pooled, 2 x 14 / (15 + 15) = 14/15, not their mean 5/6."""
    from dflow.evaluation.match import Recorder, summarize

    labels = np.zeros((4, 2, 3), bool)
    labels[0, 0, :2] = labels[1, 0, 0] = labels[2:] = True
    masks = labels.copy()
    masks[0, 0, 1], masks[1, 1, 2] = False, True
    rec = Recorder(labels, total=8)
    for n in range(8):
        rec.add(n, masks[n % 4])
    found = summarize(rec, np.ones(8), [1024] * 8, masks, [(0, 2), (2, 4)], agree=0.95)
    assert [s["dice_second_pass"] for s in found["sequences"]] == pytest.approx([2 / 3, 1.0])
    for key in ("dice_fresh", "dice_second_pass", "dice_last_pass"):
        assert found[key] == pytest.approx(14 / 15)


@pytest.mark.parametrize("command", [["bench"], ["match", "run.ckpt"]])
def test_an_out_folder_behind_a_file_stops_bench_and_match_before_they_run(tmp_path, monkeypatch, capsys, command):
    """A file where --out's folder would be: one line naming the folder, before anything streams."""
    import dflow.evaluation.match
    import dflow.runtime

    (tmp_path / "results").write_text("x")
    for module, name in ((dflow.runtime, "bench"), (dflow.evaluation.match, "match")):
        monkeypatch.setattr(module, name, lambda args: pytest.fail(f"{command[0]} ran before --out was checked"))
    with pytest.raises(SystemExit) as stopped:
        dflow.runtime.main([*command, "--out", str(tmp_path / "results" / "sub" / "out.json")])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and (tmp_path / "results").read_text() == "x"
    assert line.startswith(f"dflow.runtime: cannot write into {tmp_path / 'results' / 'sub'} (Not a directory)")
    with pytest.raises(SystemExit) as stopped:  # a folder where the file would be
        dflow.runtime.main([*command, "--out", str(tmp_path)])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert (
        stopped.value.code == 2
        and line == f"dflow.runtime: --out {tmp_path} is a folder; give the path of a file to write"
    )


@pytest.mark.parametrize("threads", ["0", "-3"])
def test_threads_at_or_under_0_are_the_runtimes_choice_as_dflow_streams(tmp_path, threads):
    """dflow-stream's --threads sets a count above 0 only (runtime.cpp; 0 or less: OpenVINO's choice):
    its twin `dflow runtime segment`, `dflow predict` on an .xml and a torch Segmenter take it so,
    leaving torch's thread count as it was; a negative count stopped them with a traceback."""
    from dflow.predict import main as predict
    from dflow.runtime import main as twin

    torch.manual_seed(0)
    net, _ = model_from_overrides("model=fastscnn")
    export_onnx(net.eval(), tmp_path / "m.onnx", size=(W, H))
    model = str(save_ir(tmp_path / "m.onnx", tmp_path / "m.xml"))
    frames = synthetic_camera((W, H), 2, "bgr")
    frames.tofile(tmp_path / "frames.bgr")
    (tmp_path / "frames").mkdir()
    for i, frame in enumerate(frames):
        cv2.imwrite(str(tmp_path / "frames" / f"{i:03d}.png"), frame)
    before = torch.get_num_threads()
    size = f"{W}x{H}"
    assert twin(["segment", model, "--input", str(tmp_path / "frames.bgr"), "--size", size, "--threads", threads]) == 0
    assert predict([model, str(tmp_path / "frames"), "--out", str(tmp_path / "out"), "--threads", threads]) == 0
    Segmenter.load(f"model=fastscnn data.width={W} data.height={H}", threads=int(threads), device="cpu")
    assert torch.get_num_threads() == before


@pytest.mark.parametrize(("flags", "caps"), [({"avx2", "fma"}, [None]), ({"avx2", "fma", "avx512f"}, [None, "AVX2"])])
def test_runtime_bench_runs_the_machines_own_class_once_and_uncapped(monkeypatch, flags, caps):
    """--classes own,AVX2 (the default) on an AVX2 CPU: AVX2 is the machine's own class, streamed
    once without a cap and labelled as its class, not a second "AVX2 (capped)" row of the same run."""
    import dflow.deploy.cpu
    import dflow.runtime

    seen = []

    def stream(build, model, frames, camera, fmt, env, **options):
        seen.append(env.get("ONEDNN_MAX_CPU_ISA"))
        return {"median_ms": 1.0, "p90_ms": 1.0, "peak_rss_kb": 1024}

    monkeypatch.setattr(dflow.deploy.cpu, "cpu_flags", lambda cpuinfo=None: set(flags))
    monkeypatch.setattr(dflow.runtime, "binary", lambda build: build)
    monkeypatch.setattr(dflow.runtime, "exported_models", lambda models, folder: {models: folder / "m.xml"})
    monkeypatch.setattr(dflow.runtime, "stream", stream)
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    args = dflow.runtime.parser().parse_args(["bench", "--models", "fastscnn", "--rounds", "1", "--threads", "1"])
    args.frames = 1
    rows = dflow.runtime.bench(args)["rows"]
    own = "AVX2" if caps == [None] else "AVX-512"
    assert [r["class"] for r in rows] == [own, *(["AVX2 (capped)"] if len(caps) == 2 else [])]
    assert seen == [cap for cap in caps for _ in ("cpp", "python")]
