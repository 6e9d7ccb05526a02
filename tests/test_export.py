"""ONNX export with the recurrent state as explicit inputs and outputs, checked against PyTorch by
running the exported file with onnxruntime directly (the deployment guide's loop, the state fed
back by hand, as a robot's runtime would), and the commands that export, predict, evaluate and
bench a checkpoint. The state's names and the streamed logits and state of every engine against
PyTorch: tests/test_engines.py."""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import torch

from dflow import Segmenter
from dflow.deploy.onnx import ExportError, export_onnx, read_metadata
from dflow.deploy.runtimes import verify
from dflow.errors import DataError
from dflow.evaluation.engines import EngineError, parse_engine
from dflow.models import build_model
from dflow.models.checkpoint import net_from_checkpoint
from tests.conftest import run_module
from tests.test_predict import copy_frames, last_json

W, H = 40, 32


def dflow_net():
    torch.manual_seed(0)
    return build_model("dflow", colours=["rgb", "yuv"], hidden_channels=[6, 6]).eval()


@pytest.fixture(scope="module")
def window_export(tmp_path_factory):
    """(the net, its window-mode export of 3 frames), exported once for the tests below."""
    net, path = dflow_net(), tmp_path_factory.mktemp("window") / "window.onnx"
    export_onnx(net, path, size=(W, H), mode="window", window=3)
    return net, path


def test_window_export_equals_the_clip_forward(window_export):
    net, path = window_export
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    clip = torch.rand(1, 3, 3, H, W, generator=torch.Generator().manual_seed(4))
    (logits,) = session.run(None, {"clip": clip.numpy(), "valid": np.ones((1, 3), bool)})
    # two frames so far: padded at the start with a frame marked not valid, which leaves no trace
    (short,) = session.run(None, {"clip": clip.numpy(), "valid": np.array([[False, True, True]])})
    with torch.no_grad():
        want, want_short = net(clip), net(clip[:, 1:])
    assert np.abs(logits - want.numpy()).max() < 1e-4
    assert np.abs(short - want_short.numpy()).max() < 1e-4


def test_fast_scnn_exports(tmp_path):
    torch.manual_seed(0)
    net = build_model("fastscnn").eval()
    meta = export_onnx(net, tmp_path / "fastscnn.onnx", size=(128, 96))
    assert meta["mode"] == "single_frame" and meta["state"] == []
    session = ort.InferenceSession(str(tmp_path / "fastscnn.onnx"), providers=["CPUExecutionProvider"])
    frame = torch.rand(1, 3, 96, 128, generator=torch.Generator().manual_seed(5))
    (logits,) = session.run(None, {"frame": frame.numpy()})
    with torch.no_grad():
        want = net(frame[:, None])
    assert np.abs(logits - want.numpy()).max() < 1e-4


def test_an_eval_only_model_is_refused_in_one_line_before_anything_is_written(tmp_path, capsys):
    """model=adaptive_mean (OpenCV on the frame) ended in torch.export's traceback."""
    from dflow.export import main as export_main

    with pytest.raises(SystemExit) as stopped:
        export_main(["model=adaptive_mean data.width=32 data.height=24", "--out", str(tmp_path / "m.onnx")])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and line.startswith("dflow.export: AdaptiveMean is an eval-only model"), line
    assert not list(tmp_path.iterdir())


def test_cli_export_then_predict_gives_the_masks_of_the_checkpoint(trained, tmp_path):
    _, ckpt, images = trained
    onnx_path = tmp_path / "model.onnx"
    # exported after the flow fold (dflow.deploy.folds): one grouped network whose state is, per
    # depth, both flows' 20 channels side by side; its masks must still be the checkpoint's
    result = run_module("dflow.export", str(ckpt), "--out", str(onnx_path), "--fold", "flows", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = last_json(result)
    assert summary["mode"] == "streaming" and summary["size"] == [64, 48] and summary["max_abs_diff"] < 1e-4
    assert [s["shape"] for s in summary["state"]] == [[1, 40, 48, 64]] * 2
    assert "max abs difference" in result.stdout
    from_ckpt = Segmenter.load(ckpt, colour_order="bgr", device="cpu")
    from_onnx = Segmenter.load(onnx_path, colour_order="bgr")
    assert from_onnx.size == from_ckpt.size and from_onnx.window == from_ckpt.window
    agree = []
    for image in images:
        frame = cv2.imread(str(image))
        (mask_ckpt, prob_ckpt), (mask_onnx, prob_onnx) = from_ckpt.segment(frame), from_onnx.segment(frame)
        assert np.abs(prob_ckpt - prob_onnx).max() < 1e-4
        agree.append(float((mask_ckpt == mask_onnx).mean()))
    assert min(agree) == 1.0, agree
    folder = copy_frames(images, tmp_path / "frames")
    out = run_module("dflow.predict", str(onnx_path), str(folder), "--out", str(tmp_path / "pred"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1])["frames"] == len(images)
    assert len(list((tmp_path / "pred" / "masks").glob("*.png"))) == len(images)


@pytest.mark.parametrize("engine", ["onnxruntime", "openvino"])
def test_a_window_export_runs_in_the_segmenter_and_cannot_stream(window_export, engine):
    net, path = window_export
    seg = Segmenter.load(path, engine=engine)
    torch_seg = Segmenter(net, size=(W, H), mode="window", window=3, device="cpu")
    assert seg.mode == "window" and seg.window == 3
    rng = np.random.default_rng(0)
    video = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(5)]
    for _ in range(2):  # every frame, the first two (fewer than 3 so far) too, and again after a reset
        for frame in video:
            np.testing.assert_allclose(seg.segment(frame)[1], torch_seg.segment(frame)[1], atol=1e-5)
        seg.reset()
        torch_seg.reset()
    assert verify(net, seg.net, frames=4) < 1e-4  # its windows from one frame up
    with pytest.raises(ValueError, match="exported in window mode"):
        Segmenter.load(path, mode="streaming").segment(video[0])


def test_an_export_runs_at_its_own_size_and_window_and_refuses_others(window_export, tmp_path, capsys):
    """An export's size and window are its metadata's (the C++ runtime always runs a file at them):
    Segmenter.load and dflow predict --size refuse another in one line, exit code 2, not a runtime's
    shape error on the first frame."""
    from dflow.deploy.contract import ExportError
    from dflow.predict import main as predict

    _, path = window_export
    assert Segmenter.load(path, size=(W, H), window=3).size == (W, H)  # the file's own: as without them
    with pytest.raises(ExportError, match=f"exported at size {W}x{H}.*--size {2 * W}x{2 * H}"):
        Segmenter.load(path, size=(2 * W, 2 * H))
    with pytest.raises(ExportError, match="exported at window 3.*--window 5"):
        Segmenter.load(path, engine="openvino", window=5)
    cv2.imwrite(str(tmp_path / "0.png"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(SystemExit) as stopped:
        predict([str(path), str(tmp_path), "--size", f"{2 * W}x{2 * H}", "--out", str(tmp_path / "out")])
    assert stopped.value.code == 2
    assert f"exported at size {W}x{H}" in capsys.readouterr().err.strip().splitlines()[-1]


def test_the_readmes_onnxruntime_loop_streams_like_pytorch(tmp_path):
    """The deployment guide's streaming loop (docs/deploy.md), run as written on an export, against
    PyTorch's step."""
    import re

    from tests.conftest import REPO_ROOT

    (loop,) = [
        b
        for b in re.findall(r"```python\n(.*?)```", (REPO_ROOT / "docs" / "deploy.md").read_text(), flags=re.S)
        if "custom_metadata_map" in b
    ]
    net = dflow_net()
    export_onnx(net, tmp_path / "dflow_small.onnx", size=(W, H))
    g = torch.Generator().manual_seed(6)
    frames = [torch.rand(1, 3, H, W, generator=g) for _ in range(4)]
    scope = {"frames": [f.numpy() for f in frames]}
    exec(loop.replace('"dflow_small.onnx"', repr(str(tmp_path / "dflow_small.onnx"))), scope)  # noqa: S102
    state = None
    with torch.no_grad():
        for frame in frames:
            want, state = net.step(frame, state)
    np.testing.assert_allclose(scope["logits"], want.numpy(), atol=1e-4)
    np.testing.assert_array_equal(scope["mask"], want[0, 0].numpy() > 0)


def test_cli_int8_and_openvino_export_calibrated_on_the_training_split(trained, tmp_path):
    """--engine openvino --int8 --calibration train: the fp32 and int8 models as .onnx and as
    OpenVINO IR, the int8 one calibrated on the run's training frames; each loads in the
    Segmenter and gives the checkpoint's probabilities (int8: closely)."""
    _, ckpt, images = trained
    out = tmp_path / "model.onnx"
    args = ["--out", str(out), "--engine", "openvino", "--int8", "--calibration", "train", "--calibration-frames", "8"]
    result = run_module("dflow.export", str(ckpt), *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = last_json(result)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["model.bin", "model.int8.bin", "model.int8.onnx", "model.int8.xml", "model.onnx", "model.xml"]
    assert summary["checks"][str(out)] < 1e-4 and summary["checks"][str(tmp_path / "model.xml")] < 1e-4
    meta = read_metadata(tmp_path / "model.int8.onnx")
    assert meta["precision"] == "int8" and meta["calibration"] == {"frames": 8, "sequences": 1, "source": "train"}
    torch_seg = Segmenter.load(ckpt, colour_order="bgr", device="cpu")
    for path, engine, tolerance in (
        (tmp_path / "model.xml", "openvino", 1e-4),
        (tmp_path / "model.int8.xml", "openvino", None),
        (tmp_path / "model.int8.onnx", "onnxruntime", None),
    ):
        seg = Segmenter.load(path, colour_order="bgr")
        assert seg.engine == engine and seg.size == torch_seg.size
        assert seg.precision == ("int8" if ".int8." in path.name else "fp32")
        torch_seg.reset()
        got, want = [], []
        for image in images:
            frame = cv2.imread(str(image))
            got.append(seg.segment(frame)[1])
            want.append(torch_seg.segment(frame)[1])
        got, want = np.stack(got), np.stack(want)
        if tolerance is not None:
            assert np.abs(got - want).max() < tolerance
        else:  # int8: the same probabilities up to rounding, over the streamed sequence
            print(f"{path.name}: correlation with PyTorch fp32 {np.corrcoef(got.ravel(), want.ravel())[0, 1]:.4f}")
            assert np.corrcoef(got.ravel(), want.ravel())[0, 1] > 0.98 and np.abs(got - want).max() > 0


def test_int8_without_calibration_stops_before_writing_anything(trained, tmp_path):
    _, ckpt, _ = trained
    result = run_module("dflow.export", str(ckpt), "--out", str(tmp_path / "m.onnx"), "--int8", cwd=tmp_path)
    assert result.returncode != 0 and "--calibration" in result.stderr and "Traceback" not in result.stderr
    assert not list(tmp_path.glob("m*"))


def test_int8_of_a_window_export_is_refused_before_the_export_is_written(tmp_path, capsys):
    """quantize's own refusal of a window-mode export, said before the fp32 export would replace the file there."""
    from dflow.export import main as export_main

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((24, 32, 3), 9 * i, np.uint8))
    out = tmp_path / "out" / "m.onnx"
    out.parent.mkdir()
    out.write_bytes(b"an older export")
    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        export_main([spec, "--mode", "window", "--out", str(out), "--int8", "--calibration", str(tmp_path)])
    assert [p.name for p in out.parent.iterdir()] == ["m.onnx"] and out.read_bytes() == b"an older export"
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and line.startswith("dflow.export: --int8 with --mode window: ")
    assert "int8 quantizes streaming or single-frame exports" in line


def test_int8_whose_calibration_cannot_be_read_leaves_the_exports_as_they_were(tmp_path, capsys):
    """The calibration source is read before the fp32 export is written: a new .onnx beside an
    older .int8.onnx (of another model) would be a set no one exported."""
    from dflow.export import main as export_main

    out = tmp_path / "m.streaming.onnx"
    for path in (out, tmp_path / "m.streaming.int8.onnx"):
        path.write_bytes(b"the export already there")
    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        export_main([spec, "--out", str(out), "--int8", "--calibration", str(tmp_path / "no_such.mp4")])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert stopped.value.code == 2 and last.startswith("dflow.export: ") and "no_such.mp4 is neither" in last
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == {
        "m.streaming.onnx": b"the export already there",
        "m.streaming.int8.onnx": b"the export already there",
    }


def test_a_failed_check_against_pytorch_leaves_the_earlier_export_intact(tmp_path, capsys, monkeypatch):
    """Each file is checked under a temporary name, then renamed: a check that fails leaves the file there."""
    import dflow.export

    def failing(*args, **kwargs):
        raise ExportError("the check failed")

    monkeypatch.setattr(dflow.export, "verify", failing)
    out = tmp_path / "m.onnx"
    out.write_bytes(b"the export already there")
    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        dflow.export.main([spec, "--out", str(out)])
    assert stopped.value.code == 2 and "the check failed" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == {"m.onnx": b"the export already there"}


def test_the_int8_file_of_an_upper_case_onnx_is_named_int8_onnx(tmp_path):
    """--out m.ONNX --int8 wrote m.ONNX.int8.onnx: the suffix was matched case-sensitively."""
    from dflow.export import main as export_main

    (tmp_path / "frames").mkdir()
    cv2.imwrite(str(tmp_path / "frames" / "0.png"), np.full((24, 32, 3), 90, np.uint8))
    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    calibration = ["--calibration", str(tmp_path / "frames"), "--calibration-frames", "4", "--frames", "1"]
    assert export_main([spec, "--out", str(tmp_path / "m.ONNX"), "--int8", *calibration]) == 0
    assert sorted(p.name for p in tmp_path.glob("m*")) == ["m.ONNX", "m.int8.onnx"]


@pytest.mark.parametrize("flag", ["--calibration-frames", "--frames"])
def test_a_count_below_one_is_refused_before_the_exports_are_written(tmp_path, capsys, flag):
    """--calibration-frames 0 was refused only after the new .onnx had replaced the one beside an
    older .int8.onnx, naming --calibration; --frames 0 checked nothing and printed a difference of 0."""
    from dflow.export import main as export_main

    (tmp_path / "frames").mkdir()
    cv2.imwrite(str(tmp_path / "frames" / "0.png"), np.zeros((24, 32, 3), np.uint8))
    out = tmp_path / "m.onnx"
    for path in (out, tmp_path / "m.int8.onnx"):
        path.write_bytes(b"the export already there")
    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        export_main([spec, "--out", str(out), "--int8", "--calibration", str(tmp_path / "frames"), flag, "0"])
    assert stopped.value.code == 2 and f"{flag}: 0: give a whole number, 1 or more" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.glob("m*")} == {
        "m.onnx": b"the export already there",
        "m.int8.onnx": b"the export already there",
    }


@pytest.mark.parametrize("name", ["m", "m.xml", "out/"])
def test_an_out_without_the_onnx_suffix_is_refused_before_anything_is_written(tmp_path, capsys, name):
    """--out m wrote an ONNX file named m, which no runtime takes by name (they tell an export by .onnx)."""
    from dflow.export import main as export_main

    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        export_main([spec, "--out", str(tmp_path / name)])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and "an export is an .onnx file; give a name ending .onnx" in line
    assert not list(tmp_path.iterdir())


def test_an_opset_below_the_pinned_one_is_refused_before_anything_is_written(tmp_path, capsys):
    """--opset 17 wrote an invalid model under the real name, then ended in ONNX Runtime's traceback."""
    from dflow.export import main as export_main

    spec = "model=dflow_small model.hidden_channels=[4,4] data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        export_main([spec, "--out", str(tmp_path / "m.onnx"), "--opset", "17"])
    assert stopped.value.code == 2 and "--opset: 17: give a whole number, 18 or more" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_a_checkpoint_runs_in_each_engine_with_the_checkpoints_masks(trained, tmp_path):
    """Segmenter.load(ckpt, engine=...) exports on loading; predict --engine does the same."""
    _, ckpt, images = trained
    torch_seg = Segmenter.load(ckpt, colour_order="bgr", device="cpu")
    engines = {e: Segmenter.load(ckpt, engine=e, colour_order="bgr", threads=1) for e in ("onnxruntime", "openvino")}
    for frame in (cv2.imread(str(image)) for image in images):
        want = torch_seg.segment(frame)[1]
        for seg in engines.values():
            assert np.abs(seg.segment(frame)[1] - want).max() < 1e-4
    with pytest.raises(ValueError, match="--int8 --calibration train"):
        Segmenter.load(ckpt, engine="onnxruntime", precision="int8")
    folder = copy_frames(images, tmp_path / "frames")
    args = [str(ckpt), str(folder), "--out", str(tmp_path / "pred"), "--engine", "openvino"]
    result = run_module("dflow.predict", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert last_json(result)["engine"] == "openvino" and "(openvino fp32)" in result.stdout
    torch_seg.reset()
    for image in images:
        want = torch_seg.segment(cv2.imread(str(image)))[0]
        found = cv2.imread(str(tmp_path / "pred" / "masks" / f"{image.stem}.png"), cv2.IMREAD_GRAYSCALE) > 0
        assert (found == want).mean() > 0.999  # a probability exactly at the threshold may round either way


def test_eval_scores_each_engine_beside_pytorch(trained, tmp_path):
    """dflow.eval engines=[...]: a row per engine, its streaming Dice against PyTorch fp32's
    (the fp32 engine within 0.005, int8 within 0.02), and the same counts as PyTorch's."""
    base, ckpt, _ = trained
    paths = [f"paths.log_dir={tmp_path / 'logs'}", f"paths.cache_dir={base / 'cache'}"]
    args = [f"ckpt_path={ckpt}", "debug=smoke", "engines=[onnxruntime,openvino-int8]", "run_name=engines", *paths]
    result = run_module("dflow.eval", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    models = last_json(result)["models"]
    (label,) = [k for k in models if "@" not in k]
    torch_row, fp32, int8 = models[label], models[f"{label} @ onnxruntime"], models[f"{label} @ openvino-int8"]
    assert fp32["engine"] == "onnxruntime" and int8["engine"] == "openvino-int8"
    counted = ("stream_sequences", "stream_frames")
    for row in (fp32, int8):
        assert row["dice_stream_vs_torch"] == pytest.approx(row["dice_stream"] - torch_row["dice_stream"], abs=1e-12)
        assert row["ms_per_frame"] > 0
        assert [row[k] for k in counted] == [torch_row[k] for k in counted]
    assert abs(fp32["dice_stream_vs_torch"]) <= 0.005
    # int8 flips only pixels near the threshold (a few thousandths of Dice); 0.02: room for other CPUs' int8 kernels
    assert abs(int8["dice_stream_vs_torch"]) <= 0.02
    assert fp32["dice_stream_first"] == pytest.approx(torch_row["dice_stream_first"], abs=0.005)
    results = (tmp_path / "logs" / "eval" / "runs" / "engines" / "results.md").read_text()
    assert "vs PyTorch fp32" in results and f"{label} @ openvino-int8" in results
    # what engines=[tensorrt] or engines=[onnxruntime-bf16] stop dflow.eval with, before any work
    with pytest.raises(EngineError, match="'tensorrt' is not an engine; use onnxruntime"):
        parse_engine("tensorrt")
    with pytest.raises(EngineError, match="bf16 runs in openvino only"):
        parse_engine("onnxruntime-bf16")


def test_eval_engines_score_the_shipped_export_calibrated_on_the_runs_training_split(trained, monkeypatch):
    """The engine rows score what dflow export ships: the D-Flow colour-folded (dflow_small's Y flow
    then reads the RGB frame), int8 calibrated on the run's own training split, also where the data
    scored has none (a test-only set such as spl_shifted)."""
    import dflow.deploy.onnx as onnx_module
    from dflow.evaluation.engines import score_engines
    from dflow.evaluation.runs import run_datamodule

    _, ckpt, _ = trained
    net, _ = net_from_checkpoint(ckpt)
    exported, export = [], onnx_module.export_onnx
    monkeypatch.setattr(
        onnx_module, "export_onnx", lambda model, *a, **k: exported.append(model) or export(model, *a, **k)
    )
    run = run_datamodule(ckpt.parent.parent)

    def test_only(split):
        if split != "test":
            raise DataError(f"no {split} split: a test-only data set")
        return run.dataset("test")

    data = SimpleNamespace(width=run.width, height=run.height, dataset=test_only)
    rows = score_engines(net, ["onnxruntime-int8"], data, "test", 0.0, 0.5, 1, None, 8, checkpoint=ckpt)
    assert rows["onnxruntime-int8"]["stream_sequences"] == len(run.dataset("test").sequences)
    assert [f.colour_name for f in net.flows] == ["rgb", "y"]
    assert [f.colour_name for f in exported[0].flows] == ["rgb", "rgb"]  # Y is RGB's luma row: no offset left


def test_bench_times_a_checkpoint(trained, tmp_path):
    _, ckpt, _ = trained
    out = tmp_path / "bench.json"
    args = ["--models", str(ckpt), "--size", "64x48", "--frames", "2", "--warmup", "0", "--threads", "1"]
    args += ["--precisions", "fp32", "--engines", "eager", "--train-steps", "0", "--out", str(out)]
    result = run_module("dflow.bench", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    entry = json.loads(out.read_text())["models"][str(ckpt)]
    net, _ = net_from_checkpoint(ckpt)  # the checkpoint's own model was timed
    assert entry["params"] == sum(p.numel() for p in net.parameters())
    assert {r["mode"] for r in entry["runs"]} == {"streaming", "window"}


def test_export_and_predict_take_hydra_overrides_as_bench_does(tmp_path):
    """'model=... cell=...' instead of a checkpoint: the untrained model those overrides compose,
    at the composed data size, said to be untrained; the export streams like that model."""
    spec = "model=dflow_small cell=convlstm model.hidden_channels=[4,4] data.width=32 data.height=24"
    out = tmp_path / "untrained.onnx"
    result = run_module("dflow.export", spec, "--out", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = last_json(result)
    assert summary["size"] == [32, 24] and summary["max_abs_diff"] < 1e-4 and "untrained weights" in result.stderr
    assert [s["shape"] for s in summary["state"]] == [[1, 4, 24, 32]] * 8  # 2 flows x 2 ConvLSTMs x (h, c)
    rng = np.random.default_rng(0)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 256, (30, 40, 3), dtype=np.uint8))
    ran = run_module("dflow.predict", spec, str(folder), "--out", str(tmp_path / "pred"), cwd=tmp_path)
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert last_json(ran)["size"] == [32, 24] and len(list((tmp_path / "pred" / "masks").glob("*.png"))) == 3


def test_a_fold_that_does_not_apply_is_one_line_before_the_export_is_written(tmp_path, capsys):
    """`--fold flows` on a D-Flow of ConvLSTM flows: fold's own refusal (tests/test_folds.py), said as a user error."""
    from dflow.export import main as export_main

    spec = "model=dflow_small model.hidden_channels=[4,4] cell=convlstm data.width=32 data.height=24"
    with pytest.raises(SystemExit) as stopped:
        export_main([spec, "--fold", "flows", "--out", str(tmp_path / "m.onnx")])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and line.startswith("dflow.export: the flow fold needs ConvMGU flows"), line
    assert "its cells are not all ConvMGU" in line and not list(tmp_path.iterdir())
