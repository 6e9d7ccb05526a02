"""D-Flow as a composition: flows added, one decoder, and streaming equal to the clip forward."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from dflow.models import DFlow, build_model
from dflow.registry import MODELS


def small_dflow(**kwargs) -> DFlow:
    torch.manual_seed(0)
    kwargs.setdefault("hidden_channels", [5, 6])
    return build_model("dflow", **kwargs).double().eval()


def test_registered():
    assert MODELS.get("dflow") is DFlow


def test_features_of_the_flows_are_added_then_decoded():
    model = small_dflow(colours=["rgb", "yuv", "hsv"])
    clip = torch.rand(2, 3, 3, 10, 12, dtype=torch.double)
    features = [flow(clip)[0][:, -1] for flow in model.flows]
    expected = F.conv2d(sum(features), model.decoder.weight, model.decoder.bias, padding=1)
    torch.testing.assert_close(model(clip), expected, rtol=0, atol=1e-12)
    assert [f.colour_name for f in model.flows] == ["rgb", "yuv", "hsv"]


def test_each_flow_reads_its_own_colour_space_of_the_frames():
    """Fig. 1 written out: the RGB flow's ConvMGU (eq. 1-2, tests.test_cells.mgu_reference) reads the
    frames as given, the YUV flow's reads OpenCV's YUV of them; their last states added, decoded."""
    import cv2
    import numpy as np

    from tests.test_cells import mgu_reference

    model = small_dflow(colours=["rgb", "yuv"], hidden_channels=[4])
    frames = np.random.default_rng(0).random((3, 6, 7, 3), dtype=np.float32)  # (T, H, W, RGB)
    yuv = np.stack([cv2.cvtColor(frame, cv2.COLOR_RGB2YUV) for frame in frames])
    features = 0
    for flow, seen in zip(model.flows, (frames, yuv), strict=True):
        (cell,) = flow.cells
        h = torch.zeros(1, 4, 6, 7, dtype=torch.double)
        for t in range(3):
            h = mgu_reference(cell, torch.from_numpy(seen[t]).permute(2, 0, 1)[None].double(), h)
        features = features + h
    expected = F.conv2d(features, model.decoder.weight, model.decoder.bias, padding=1)
    clip = torch.from_numpy(frames).permute(0, 3, 1, 2)[None].double()
    torch.testing.assert_close(model(clip), expected, rtol=0, atol=1e-6)  # OpenCV's YUV is float32


@pytest.mark.parametrize(
    "cell", [{"name": "convmgu"}, {"name": "convlstm"}, {"name": "conv3d"}, {"name": "convmgu_block"}]
)
def test_streaming_equals_the_clip_forward(cell):
    model = small_dflow(cell=cell)
    clip = torch.rand(1, 5, 3, 10, 12, dtype=torch.double)
    per_frame, _ = model.forward_clip(clip)
    state = None
    for t in range(clip.shape[1]):
        logits, state = model.step(clip[:, t], state)
        torch.testing.assert_close(logits, per_frame[:, t], rtol=0, atol=1e-10)
    torch.testing.assert_close(model(clip), per_frame[:, -1], rtol=0, atol=1e-10)


def test_state_carries_across_calls():
    model = small_dflow()
    clip = torch.rand(1, 6, 3, 10, 12, dtype=torch.double)
    _, state = model.encode(clip[:, :4])
    torch.testing.assert_close(model(clip[:, 4:], state), model(clip), rtol=0, atol=1e-10)


def test_any_resolution_and_one_logit_channel():
    model = small_dflow()
    for height, width in [(24, 32), (17, 29)]:
        assert model(torch.rand(1, 2, 3, height, width, dtype=torch.double)).shape == (1, 1, height, width)


def test_bad_compositions_are_explained():
    with pytest.raises(ValueError, match=r"^model.colours: \[\] is not allowed; it must be a non-empty list"):
        build_model("dflow", colours=[])
    with pytest.raises(ValueError, match="^model.stem_kernel_size: 4 is not allowed; it must be an odd integer >= 1"):
        build_model("dflow", stem_kernel_size=4)
    with pytest.raises(KeyError, match="unknown colour 'lab'"):
        build_model("dflow", colours=["rgb", "lab"])
    with pytest.raises(KeyError, match="unknown cell 'gru'"):
        build_model("dflow", cell={"name": "gru"})


# --- D-Flow_fast: a strided stem before the flows -----------------------------------------------


def fast_net(**kwargs):
    torch.manual_seed(0)
    return build_model("dflow", colours=["rgb", "y"], hidden_channels=[4, 4], stem_stride=2, stem_channels=5, **kwargs)


def test_dflow_fast_predicts_at_the_frame_size_with_cells_at_the_stems():
    net = fast_net().double()
    clip = torch.rand(2, 3, 3, 37, 45, dtype=torch.double)
    assert net(clip).shape == (2, 1, 37, 45)
    (cell_state,) = net.init_state(2, 37, 45)[0][0]
    assert cell_state.shape == (2, 4, 19, 23)  # ceil(37 / 2), ceil(45 / 2)


def test_dflow_fast_streaming_equals_the_clip_forward():
    net = fast_net().double().eval()
    clip = torch.rand(1, 4, 3, 24, 32, dtype=torch.double)
    state = None
    for t in range(4):
        logits, state = net.step(clip[:, t], state)
        torch.testing.assert_close(logits, net(clip[:, : t + 1]), rtol=0, atol=1e-12)


def test_dflow_fast_upsamples_the_low_resolution_logits_bilinearly():
    net = fast_net().double().eval()
    clip = torch.rand(1, 2, 3, 24, 32, dtype=torch.double)
    features, _ = net.encode(clip)
    low = net.decoder(features[:, -1])
    assert low.shape[-2:] == (12, 16)
    torch.testing.assert_close(net(clip), F.interpolate(low, size=(24, 32), mode="bilinear"), rtol=0, atol=1e-12)


def test_dflow_cpu_is_dflow_small_behind_a_stride_4_stem_counted_by_hand():
    """conf/model/dflow_cpu.yaml: the parameters and FLOPs its derivation states, cells at 1/16
    of the pixels behind 7x7 stems."""
    from dflow.deploy.specs import model_from_config
    from dflow.evaluation.profiling import flops_per_frame

    net = model_from_config("dflow_cpu")
    assert sum(p.numel() for p in net.parameters()) == (1_184 + 10_120 + 14_440) + (400 + 10_120 + 14_440) + 181
    assert [tuple(h.shape) for h in net.init_state(1, 240, 320)[0][0]] == [(1, 20, 60, 80)]
    # multiply-adds per cell pixel (80 x 60): each flow's ConvMGUs 2 (9 * 28 * 20) + 2 (9 * 40 * 20),
    # the decoder 9 * 20, the stems 8 * 49 * 3 and 8 * 49; the Y transform 3 per frame pixel; the
    # bilinear upsampling as two matrix products, rows (240 x 60 @ 60 x 80) then columns (240 x 80 @ 80 x 320)
    per_cell_pixel = 2 * (2 * 9 * 28 * 20 + 2 * 9 * 40 * 20) + 9 * 20 + 8 * 147 + 8 * 49
    upsampling = 240 * 60 * 80 + 240 * 80 * 320
    assert flops_per_frame(net, 240, 320) == 2 * (per_cell_pixel * 80 * 60 + 3 * 320 * 240 + upsampling) == 501_849_600


def test_a_stem_wider_than_its_stride_reads_every_pixel():
    """At stride 4 over 16 rows (cells i = 0..3), a k x k stem with padding k // 2 reads rows
    4i - k // 2 .. 4i + k // 2: for 3x3 never the rows 2 mod 4 nor the last (15); for 5x5 all but
    row 15; for 7x7 all. Columns alike."""

    def unread(kernel):
        torch.manual_seed(0)
        net = build_model("dflow", colours=["y"], hidden_channels=[2], stem_stride=4, stem_kernel_size=kernel).double()
        frame = torch.rand(1, 1, 3, 16, 16, dtype=torch.double, requires_grad=True)
        net(frame).sum().backward()
        seen = frame.grad.abs().sum(dim=(0, 1, 2)) > 0
        return sorted({int(r) for r in torch.nonzero(~seen.any(dim=1))}), seen.shape

    assert unread(3) == ([2, 6, 10, 14, 15], (16, 16))
    assert unread(5) == ([15], (16, 16))
    assert unread(7) == ([], (16, 16))
    with pytest.raises(ValueError, match="stem_kernel_size"):
        build_model("dflow", stem_stride=4, stem_kernel_size=4)


def test_stem_parameters_counted_by_hand():
    # stem per flow: (9 * C_colour + 1) * 5; the first ConvMGU then reads 5 channels
    net = fast_net()
    rgb_stem, y_stem = (9 * 3 + 1) * 5, (9 * 1 + 1) * 5
    cells = 2 * (2 * (9 * (5 + 4) + 1) * 4 + 2 * (9 * (4 + 4) + 1) * 4)
    assert sum(p.numel() for p in net.parameters()) == rgb_stem + y_stem + cells + (9 * 4 + 1)
