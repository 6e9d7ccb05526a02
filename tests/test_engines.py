"""Exported models in ONNX Runtime and OpenVINO, fp32 and int8, checked against the PyTorch model
they came from, streamed with the state carried (`dflow.deploy.runtimes`, `dflow.deploy.quantize`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import onnx
import pytest
import torch

from dflow.data.clips import DecodedSequence
from dflow.deploy.onnx import OPSET, ExportError, export_onnx, read_metadata, write_metadata
from dflow.deploy.quantize import QuantizationError, quantize
from dflow.deploy.runtimes import OpenVinoState, open_model, save_ir, state_arrays, verify
from dflow.evaluation.engines import score_engines
from dflow.evaluation.streaming import count_sequences
from dflow.models import build_model

W, H = 40, 32


def small_dflow():
    torch.manual_seed(0)
    return build_model("dflow", colours=["rgb", "yuv"], hidden_channels=[6, 6]).eval()


def frames(n: int, seed: int) -> list[torch.Tensor]:
    """Frames with structure (a bright rectangle that moves) rather than noise alone."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for t in range(n):
        frame = 0.2 * torch.rand(1, 3, H, W, generator=g)
        frame[:, 1, 10 + t % 5 :, 4 + t : 30 + t] += 0.6
        out.append(frame.clamp(0, 1))
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("engines")
    net = small_dflow()
    meta = export_onnx(net, folder / "model.onnx", size=(W, H))
    assert sorted(p.name for p in folder.iterdir()) == ["model.onnx"]  # no .partial left behind
    assert meta["opset"] == OPSET and read_metadata(folder / "model.onnx") == meta
    return net, folder


def test_the_streaming_export_takes_and_gives_the_state_by_name(exported):
    """The frame and one state_in_i per state tensor in, the logits and the state_out_i out, in the
    order of the metadata's state entries (here 2 flows x 2 ConvMGU cells)."""
    import onnxruntime as ort

    _, folder = exported
    session = ort.InferenceSession(str(folder / "model.onnx"), providers=["CPUExecutionProvider"])
    states = read_metadata(folder / "model.onnx")["state"]
    assert [(s["input"], s["output"]) for s in states] == [(f"state_in_{i}", f"state_out_{i}") for i in range(4)]
    assert [i.name for i in session.get_inputs()] == ["frame", *[f"state_in_{i}" for i in range(4)]]
    assert [o.name for o in session.get_outputs()] == ["logits", *[f"state_out_{i}" for i in range(4)]]


@pytest.mark.parametrize("engine", ["onnxruntime", "openvino"])
def test_each_runtime_streams_the_state_like_pytorch(exported, engine):
    net, folder = exported
    model = open_model(folder / "model.onnx", engine)
    assert model.engine == engine and model.recurrent and model.precision == "fp32"
    worst = verify(net, model, frames=6)  # logits and every state tensor, the state fed back
    print(f"{engine} vs PyTorch over 6 streamed frames: max abs difference {worst:.3g}")
    assert worst < 1e-4
    # a fresh state after a sequence: the first frame again gives the first frame's logits
    video = frames(4, seed=1)
    first, state = model.step(video[0], None)
    for frame in video[1:]:
        _, state = model.step(frame, state)
    again, _ = model.step(video[0], None)
    with torch.no_grad():
        want, _ = net.step(video[0], None)
    assert torch.allclose(first, want, atol=1e-4) and torch.allclose(again, want, atol=1e-4)


def test_openvino_keeps_a_float_state_inside_and_an_ir_runs_the_same(exported, tmp_path):
    net, folder = exported
    model = open_model(folder / "model.onnx", "openvino")
    _, state = model.step(frames(1, seed=2)[0], None)
    assert isinstance(state, OpenVinoState) and model.stateful
    with torch.no_grad():
        _, want = net.step(frames(1, seed=2)[0], None)
    from dflow.deploy.onnx import flatten_state

    found = state_arrays(state)
    assert [a.shape for a in found] == [tuple(t.shape) for t in flatten_state(want)]
    assert max(float(np.abs(a - t.numpy()).max()) for a, t in zip(found, flatten_state(want), strict=True)) < 1e-4
    ir = save_ir(folder / "model.onnx", tmp_path / "model.xml")
    assert ir.is_file() and ir.with_suffix(".bin").is_file() and not list(tmp_path.glob("*.partial*"))
    assert verify(net, open_model(ir), frames=5) < 1e-4  # an .xml opens in OpenVINO by default


def test_a_file_whose_state_inputs_differ_from_its_metadata_is_refused(exported, tmp_path):
    _, folder = exported
    meta = read_metadata(folder / "model.onnx")
    wrong = tmp_path / "wrong.onnx"
    wrong.write_bytes((folder / "model.onnx").read_bytes())
    meta["state"][1]["shape"] = [1, 7, H, W]  # the file's state_in_1 is (1, 6, H, W)
    write_metadata(wrong, meta)
    for engine in ("onnxruntime", "openvino"):
        with pytest.raises(ExportError) as err:
            open_model(wrong, engine)
        says = str(err.value)
        print(says)
        assert str(wrong) in says and "state_in_1 (1, 7, 32, 40)" in says and "state_in_1 (1, 6, 32, 40)" in says
    ir = save_ir(wrong, tmp_path / "wrong.xml")  # the IR carries the same (wrong) metadata
    with pytest.raises(ExportError, match=r"expected .*state_in_1 \(1, 7, 32, 40\)"):
        open_model(ir)


def test_int8_is_quantized_streams_with_its_state_and_stays_close(exported, tmp_path):
    net, folder = exported
    calibration = [frames(5, seed=s) for s in range(3)]
    meta = quantize(folder / "model.onnx", tmp_path / "model.int8.onnx", calibration, frames=10, per_sequence=5)
    # 10 frames asked, 15 there, taken in whole chunks of 4: 8 frames, from the first 2 sequences
    assert meta["precision"] == "int8" and meta["calibration"]["frames"] == 8
    assert meta["calibration"]["sequences"] == 2
    graph = onnx.load(str(tmp_path / "model.int8.onnx")).graph
    ops = {node.op_type for node in graph.node}
    assert {"QuantizeLinear", "DequantizeLinear", "Conv"} <= ops
    # every convolution (what int8 quantizes: each cell's, the decoder's) takes int8 weights
    convs = [node for node in graph.node if node.op_type == "Conv"]
    made_by = {out: node for node in graph.node for out in node.output}
    int8 = {t.name for t in graph.initializer if t.data_type == onnx.TensorProto.INT8}
    fp32_convs = [node for node in onnx.load(str(folder / "model.onnx")).graph.node if node.op_type == "Conv"]
    assert len(convs) == len(fp32_convs) > 0  # here 13: 2 flows x 2 cells x 3, and the decoder
    weights = {conv.name: made_by.get(conv.input[1]) for conv in convs}
    dequantized = {n for n, w in weights.items() if w and w.op_type == "DequantizeLinear" and w.input[0] in int8}
    float_weights = [n for n in weights if n not in dequantized]
    assert not float_weights, f"convolutions whose weights are not int8: {float_weights}"
    fp32 = read_metadata(folder / "model.onnx")
    assert [s["input"] for s in meta["state"]] == [s["input"] for s in fp32["state"]]
    for engine in ("onnxruntime", "openvino"):
        model = open_model(tmp_path / "model.int8.onnx", engine)
        assert model.precision == "int8"
        state, torch_state, corr, diff = None, None, [], []
        for frame in frames(8, seed=9):
            logits, state = model.step(frame, state)
            with torch.no_grad():
                want, torch_state = net.step(frame, torch_state)
            corr.append(float(np.corrcoef(logits.numpy().ravel(), want.numpy().ravel())[0, 1]))
            diff.append(float((logits - want).abs().max()))
        assert len(state) == len(fp32["state"])  # the int8 model streams the explicit state back
        print(f"{engine} int8 against PyTorch fp32, per frame: correlation {np.round(corr, 4)}, max |diff| {diff}")
        assert min(corr) > 0.98  # the same logits, 8 frames into the sequence too
        assert max(diff) > 1e-5  # and not the fp32 computation: int8 rounds


def test_an_int8_file_streams_through_lite_as_through_the_segmenter(exported, tmp_path):
    """`dflow.deploy.lite.Model` takes precision int8 as the Segmenter and dflow-stream do: an int8
    file streams its state back the same way, and int8 asked of an fp32 file is refused in their words."""
    from dflow.deploy.lite import Model
    from dflow.deploy.native import synthetic_camera
    from dflow.deploy.segmenter import Segmenter

    _, folder = exported
    int8 = tmp_path / "model.int8.onnx"
    quantize(folder / "model.onnx", int8, [frames(4, seed=s) for s in range(2)], frames=8, per_sequence=4)
    camera = synthetic_camera((2 * W, 2 * H), 6, "rgb")
    seg = Segmenter.load(int8, engine="openvino", precision="int8", threads=1)
    assert seg.precision == "int8"
    want = np.stack([seg.segment(frame)[1] for frame in camera])
    for precision in ("int8", "fp32"):  # an int8 file runs int8 whatever is asked
        stream = Model(int8, threads=1, precision=precision).stream("rgb")
        got = np.stack([stream.segment(frame)[1] for frame in camera])
        assert np.abs(got - want).max() <= 1e-5, precision
    with pytest.raises(ExportError) as segmenter_side:
        Segmenter.load(folder / "model.onnx", engine="openvino", precision="int8")
    with pytest.raises(ExportError) as lite_side:
        Model(folder / "model.onnx", precision="int8")
    assert str(lite_side.value) == str(segmenter_side.value) and "int8 runs an int8 file" in str(lite_side.value)


def test_a_quantization_without_calibration_frames_stops_before_any_work(exported, tmp_path):
    _, folder = exported
    out = tmp_path / "model.int8.onnx"
    with pytest.raises(QuantizationError, match="set --calibration"):
        quantize(folder / "model.onnx", out, [])
    with pytest.raises(QuantizationError, match="set engines"):
        quantize(folder / "model.onnx", out, [[]], key="engines")
    assert not list(tmp_path.iterdir())
    with pytest.raises(ExportError, match="int8 runs an int8 file"):
        open_model(folder / "model.onnx", "onnxruntime", precision="int8")


def test_engine_scores_stream_the_sequences_the_pytorch_row_streams():
    """dflow.eval's engine rows leave out the sequences its PyTorch row leaves out: those not past
    the task's warm-up (task.warmup=2: the 2-frame sequence), so their Dice compare like for like."""
    rng = np.random.default_rng(0)
    lengths = {"two": 2, "three": 3, "five": 5}
    sequences = [
        DecodedSequence(name, rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8), rng.random((n, H, W)) < 0.5)
        for name, n in lengths.items()
    ]
    datamodule = SimpleNamespace(width=W, height=H, dataset=lambda split: SimpleNamespace(sequences=sequences))
    net = small_dflow()
    kept = count_sequences(net, sequences[1:], drift_frames=1).metrics()
    assert (kept["stream_sequences"], kept["stream_frames"]) == (2, 3 + 5)
    row = score_engines(net, ["onnxruntime"], datamodule, "test", 0.0, 0.5, 1, kept["dice_stream"], warmup=2)
    found = row["onnxruntime"]
    assert (found["stream_sequences"], found["stream_frames"]) == (2, 3 + 5)
    assert abs(found["dice_stream_vs_torch"]) <= 1e-3
    every = score_engines(net, ["onnxruntime"], datamodule, "test", 0.0, 0.5, 1, None)["onnxruntime"]
    assert (every["stream_sequences"], every["stream_frames"]) == (3, 2 + 3 + 5)


def test_an_engine_rows_ms_per_frame_is_the_median_of_its_frames_as_the_pytorch_rows(monkeypatch):
    """results.md's "ms / frame" is a median of frames at batch 1 (docs/evaluation.md), on the
    engine rows too: a clock that only steps advance, 200 ms for the first call (an engine's
    first inference) and 2 ms for each of the other 7, gives 2.0 (the mean would be 26.75)."""
    import dflow.deploy.runtimes as runtimes
    import dflow.evaluation.engines as engines

    clock = SimpleNamespace(now=0.0, calls=0)
    real_open = runtimes.open_model

    class SlowFirstCall:
        def __init__(self, model):
            self.model, self.recurrent = model, model.recurrent

        def step(self, frame, state):
            clock.now += 0.2 if clock.calls == 0 else 0.002
            clock.calls += 1
            return self.model.step(frame, state)

    monkeypatch.setattr(runtimes, "open_model", lambda *args, **kw: SlowFirstCall(real_open(*args, **kw)))
    monkeypatch.setattr(engines, "time", SimpleNamespace(perf_counter=lambda: clock.now))
    rng = np.random.default_rng(0)
    sequences = [DecodedSequence("s", rng.integers(0, 256, (8, H, W, 3), dtype=np.uint8), rng.random((8, H, W)) < 0.5)]
    datamodule = SimpleNamespace(width=W, height=H, dataset=lambda split: SimpleNamespace(sequences=sequences))
    row = score_engines(small_dflow(), ["onnxruntime"], datamodule, "test", 0.0, 0.5, 1, None)["onnxruntime"]
    assert clock.calls == 8
    assert row["ms_per_frame"] == pytest.approx(2.0)
