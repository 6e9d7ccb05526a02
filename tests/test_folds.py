"""The inference folds (`dflow.deploy.folds`) against the unfolded model they came from, streamed
with the state carried, in both memory layouts and in an exported runtime."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dflow.colour import build_colour
from dflow.deploy.folds import FoldError, GroupedDFlow, Shift, auto_fold, fold, group_state, unfolded_flows
from dflow.deploy.onnx import export_onnx
from dflow.deploy.runtimes import open_model
from dflow.models import build_model

H, W = 24, 40


def trained_like(seed: int = 0, **kwargs) -> torch.nn.Module:
    """A D-Flow with weights of a trained model's scale (not the init's small ones)."""
    torch.manual_seed(seed)
    net = build_model("dflow", **kwargs).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 0.3)
    return net


def stream(net: torch.nn.Module, clip: torch.Tensor, channels_last: bool) -> torch.Tensor:
    """(T, 3, H, W) frames -> (T, 1, H, W) logits, one step per frame with the state carried."""
    state, out = None, []
    with torch.no_grad():
        for frame in clip:
            x = frame[None].contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)
            logits, state = net.step(x, state)
            out.append(logits[0])
    return torch.stack(out)


MODELS = {
    "rgb+y (D-Flow_small)": dict(colours=["rgb", "y"], hidden_channels=[8, 8]),
    "rgb+yuv (D-Flow)": dict(colours=["rgb", "yuv"], hidden_channels=[8, 8]),
    "rgb+y, stride-4 stem (D-Flow_cpu)": dict(colours=["rgb", "y"], hidden_channels=[8, 8], stem_stride=4),
    "yuv+y, one cell": dict(colours=["yuv", "y"], hidden_channels=[6]),
}


@pytest.mark.parametrize("kwargs", MODELS.values(), ids=MODELS.keys())
def test_each_fold_streams_the_unfolded_models_logits(kwargs):
    net = trained_like(**kwargs)
    clip = torch.rand(8, 3, H, W, generator=torch.Generator().manual_seed(1))
    scale = stream(net, clip, False).abs().max()
    for level in ("colour", "flows"):
        folded = fold(net, level)
        for channels_last in (False, True):
            if channels_last:
                net, folded = (m.to(memory_format=torch.channels_last) for m in (net, folded))
            want, got = stream(net, clip, channels_last), stream(folded, clip, channels_last)
            worst = (want - got).abs().max()
            print(f"{level} fold, channels_last={channels_last}: max |difference| {worst:.2e} of {scale:.1f}")
            assert worst <= 1e-5 * scale  # float rounding, and no more
            net = net.to(memory_format=torch.contiguous_format)
    # the colour fold leaves no transform but a subtraction, and the flow fold one network
    colours = [f.colour for f in fold(net, "colour").flows]
    assert all(type(c).__name__ in ("RGB", "Shift") for c in colours)
    assert isinstance(fold(net, "flows"), GroupedDFlow)


def test_the_yuv_shift_is_the_rgb_colour_whose_yuv_is_zero_as_opencv_converts_it():
    folded = fold(trained_like(colours=["yuv"], hidden_channels=[4]), "colour")
    shift = folded.flows[0].colour
    assert isinstance(shift, Shift)
    r0 = shift.r0.flatten().numpy().astype(np.float32)
    yuv = cv2.cvtColor(r0.reshape(1, 1, 3), cv2.COLOR_RGB2YUV)
    np.testing.assert_allclose(yuv.flatten(), 0.0, atol=1e-5)
    # the folded first convolution's weight is the original's times the colour matrix
    original = trained_like(colours=["yuv"], hidden_channels=[4])
    matrix = build_colour("yuv").matrix
    want = torch.einsum("ockl,cr->orkl", original.flows[0].cells[0].input_conv.weight, matrix)
    torch.testing.assert_close(folded.flows[0].cells[0].input_conv.weight, want)


def test_the_grouped_state_is_the_flows_states_side_by_side():
    net = trained_like(colours=["rgb", "yuv"], hidden_channels=[5, 7])
    grouped = fold(net, "flows")
    clip = torch.rand(3, 3, H, W)
    state_a = state_b = None
    with torch.no_grad():
        for frame in clip:
            _, state_a = net.step(frame[None], state_a)
            _, state_b = grouped.step(frame[None], state_b)
    assert [t.shape[1] for t in state_b] == [10, 14]
    for a, b in zip(group_state(state_a), state_b, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    # a grouped state carried on from the D-Flow's own continues where the D-Flow would
    frame = torch.rand(1, 3, H, W)
    with torch.no_grad():
        want, _ = net.step(frame, state_a)
        got, _ = grouped.step(frame, group_state(state_a))
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_a_fold_that_does_not_apply_is_refused_or_left_alone_with_the_reason():
    hsv = trained_like(colours=["rgb", "hsv"], hidden_channels=[4])
    colour_folded = fold(hsv, "colour")  # the RGB flow needs nothing, the HSV flow cannot fold
    assert type(colour_folded.flows[1].colour).__name__ == "HSV"
    assert any("hsv" in why and "affine" in why for why in unfolded_flows(hsv))
    with pytest.raises(FoldError, match="hsv.*not an affine"):
        fold(hsv, "flows")
    with pytest.raises(FoldError, match="fastscnn|FastSCNN"):
        fold(build_model("fastscnn"), "colour")
    with pytest.raises(FoldError, match="none, colour, flows"):
        fold(hsv, "grouped")


def test_a_folded_model_exports_and_streams_the_same_in_onnx_runtime(tmp_path):
    net = trained_like(colours=["rgb", "yuv"], hidden_channels=[6, 6])
    grouped = fold(net, "flows")
    export_onnx(grouped, tmp_path / "grouped.onnx", size=(W, H))
    model = open_model(tmp_path / "grouped.onnx", "onnxruntime")
    clip = torch.rand(5, 3, H, W, generator=torch.Generator().manual_seed(2))
    want = stream(net, clip, False)
    state, got = None, []
    for frame in clip:
        logits, state = model.step(frame[None], state)
        got.append(logits[0])
    assert (torch.stack(got) - want).abs().max() <= 1e-5 * want.abs().max()
    from dflow.deploy.segmenter import Segmenter

    with pytest.raises(ValueError, match="export the folded one: dflow.export --fold colour"):
        Segmenter(model, size=(W, H), fold="colour")  # an exported file is folded when it is exported


def test_a_segmenter_runs_the_folded_model_to_the_same_masks_and_refuses_a_file():
    from dflow.deploy.segmenter import Segmenter

    net = trained_like(colours=["rgb", "y"], hidden_channels=[6, 6])
    frames = (np.random.default_rng(3).random((4, 30, 50, 3)) * 255).astype(np.uint8)
    plain = Segmenter(net, size=(W, H), device="cpu", fold="none")
    folded = Segmenter(net, size=(W, H), device="cpu", fold="flows")
    assert isinstance(folded.net, GroupedDFlow) and folded.fold == "flows" and plain.net is net
    # by default the folds that measured faster: the colours of every D-Flow, also the flows behind
    # a stride-4 stem (D-Flow_cpu); nothing for a model without flows or colours to fold
    assert Segmenter(net, size=(W, H), device="cpu").fold == "colour"
    behind_stem = trained_like(colours=["rgb", "y"], hidden_channels=[4], stem_stride=4)
    assert auto_fold(behind_stem) == "flows" and auto_fold(behind_stem, exported=True) == "colour"
    assert auto_fold(trained_like(colours=["rgb", "y"], hidden_channels=[4], stem_stride=2)) == "colour"
    assert auto_fold(trained_like(colours=["rgb", "hsv"], hidden_channels=[4], stem_stride=4)) == "none"
    assert auto_fold(build_model("fastscnn")) == "none"
    for frame in frames:
        (_, want), (_, got) = plain.segment(frame), folded.segment(frame)
        np.testing.assert_allclose(got, want, atol=1e-5)
