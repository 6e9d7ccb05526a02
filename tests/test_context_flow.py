"""ContextFlow: counted by hand, streaming equal to the clip forward, an image-wide context, a
state of another size refused, and the same stream in ONNX Runtime and OpenVINO."""

from __future__ import annotations

import pytest
import torch

from dflow.deploy.specs import model_from_config
from dflow.evaluation.profiling import flops_per_frame
from dflow.models import build_model


def small(**kwargs):
    torch.manual_seed(0)
    kwargs = {"stem_channels": 4, "fine_channels": 5, "context_channels": 6, **kwargs}
    return build_model("context_flow", **kwargs).double().eval()


def test_the_shipped_config_counted_by_hand():
    """conf/model/context_flow.yaml: parameters and FLOPs by hand, layer by layer (ConvMGU with n
    channels over C inputs: 2 (9 (C + n) + 1) n weights), at 320x240 with cells at 40x30 and 20x15."""
    net = model_from_config("context_flow")
    c_in, k, s, f, c, layers = 4, 7, 16, 32, 64, 2
    assert (net.stem[0].in_channels, net.stem[0].kernel_size[0], net.stem[0].out_channels) == (c_in, k, s)  # RGB + Y
    assert (net.fine_cell.hidden_channels, net.context_cell.hidden_channels) == (f, c)
    # the four batch-normed convolutions (the stem's two, the context's and its layers') have no
    # bias and 2 parameters per channel in their batch norm
    params = c_in * k * k * s + 2 * s + 9 * s * f + 2 * f  # the stem: k x k / 4, 3x3 / 2
    params += 9 * f * c + 2 * c + layers * (9 * c * c + 2 * c)  # the context's 3x3 / 2 and its layers
    params += 2 * (9 * 2 * c + 1) * c + (c + 1) * c + (c + 1) * f  # its cell, the mean's and the fine 1x1
    params += 2 * (9 * 2 * f + 1) * f + 9 * f + 1  # the fine cell and the decoder
    assert sum(p.numel() for p in net.parameters()) == params
    # multiply-adds: the Y transform folded into the first conv's weight (W M: s x 4 x k x k by 4 x 3), then
    # per pixel of each map: the stem's first conv over RGB at 80x60, its second at 40x30, the
    # context at 20x15 (its convs, cell and 1x1), the mean's 1x1 once, the fine cell and the decoder
    # at 40x30, and the bilinear upsampling as two matrix products (240 x 30 @ 30 x 40, 240 x 40 @ 40 x 320)
    macs = s * c_in * k * k * 3 + 3 * k * k * s * 80 * 60 + s * 9 * f * 40 * 30
    macs += (f * 9 * c + layers * c * 9 * c + c * 9 * 2 * c + 2 * c * 9 * c + c * f) * 20 * 15 + c * c
    macs += (f * 9 * 2 * f + 2 * f * 9 * f + f * 9) * 40 * 30 + 240 * 30 * 40 + 240 * 40 * 320
    assert flops_per_frame(net, 240, 320) == 2 * macs
    assert [tuple(t.shape) for part in net.init_state(1, 240, 320) for t in part] == [(1, c, 15, 20), (1, f, 30, 40)]


@pytest.mark.parametrize("kwargs", [{}, {"batch_norm": True, "context_layers": 1}, {"global_context": False}])
def test_streaming_equals_the_clip_forward(kwargs):
    """Frame by frame from a zero state, each step's logits equal the clip forward's for that frame,
    and the state after the clip is the same (a frame size no stride divides: 70x45)."""
    net = small(**kwargs)
    clip = torch.rand(2, 5, 3, 45, 70, dtype=torch.double)
    with torch.no_grad():
        logits, state = net.forward_clip(clip)
        stepped, carried = [], None
        for t in range(clip.shape[1]):
            out, carried = net.step(clip[:, t], carried)
            stepped.append(out)
    assert logits.shape == (2, 5, 1, 45, 70)
    torch.testing.assert_close(torch.stack(stepped, dim=1), logits, rtol=0, atol=1e-10)
    for a, b in zip([t for part in state for t in part], [t for part in carried for t in part], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)
    torch.testing.assert_close(net(clip), logits[:, -1], rtol=0, atol=1e-10)


def test_linear_colour_spaces_are_folded_into_the_first_weight_and_others_stacked():
    """rgb + y: conv(W, [x; Y x]) computed as conv(W M, x), within rounding of the stacked
    convolution; hsv (not linear) is computed and stacked."""
    import torch.nn.functional as F

    from dflow.colour import build_colour
    from dflow.models.context_flow import ColourConv

    frame = torch.rand(2, 3, 45, 70, dtype=torch.double)
    for colours, folded in ((["rgb", "y"], True), (["rgb", "hsv"], False)):
        torch.manual_seed(0)
        conv = ColourConv(colours, 5, 7, 4, bias=True).double()
        stacked = torch.cat([build_colour(c).double()(frame) for c in colours], dim=1)
        want = F.conv2d(stacked, conv.weight, conv.bias, stride=4, padding=3)
        assert (conv.matrix is not None) == folded
        torch.testing.assert_close(conv(frame), want, rtol=0, atol=1e-12)


def test_the_image_wide_mean_reaches_the_far_corner_in_one_frame():
    """One step from a zero state at 256x256: without the mean, a logit's receptive field is the
    stem's 7 px, widened by 2 x 4 (3x3 at 1/4), 2 x 8 (at 1/8, the context's 3x3 / 2), 2 x 16 (the
    context cell's input conv), about 16 (the bilinear x2), 2 x 8 (the fine cell's input conv) and
    2 x 8 (the decoder): about 111 px, so the top-left 16x16 corner cannot move the bottom-right
    logit. With the mean, it does."""

    def reach(global_context: bool) -> float:
        net = small(global_context=global_context)
        frame = torch.rand(1, 3, 256, 256, dtype=torch.double, requires_grad=True)
        logits, _ = net.step(frame, None)
        logits[0, 0, -1, -1].backward()
        return float(frame.grad[..., :16, :16].abs().sum())

    assert reach(False) == 0.0 and reach(True) > 0.0


def test_a_state_from_frames_of_another_size_is_refused_by_name():
    net = small()
    state = net.init_state(1, 120, 160)
    with pytest.raises(ValueError, match=r"its cells are 20x15 \(fine\) and 10x8 \(context\), a 320x240 frame needs"):
        net.step(torch.rand(1, 3, 240, 320, dtype=torch.double), state)


@pytest.mark.parametrize("engine", ["onnxruntime", "openvino"])
def test_the_export_streams_like_pytorch(tmp_path, engine):
    """Exported with its state as inputs and outputs, the model streams in each runtime as in
    PyTorch: logits and every state tensor within 1e-4 over 6 frames, the state fed back."""
    from dflow.deploy.onnx import export_onnx
    from dflow.deploy.runtimes import open_model, verify

    net = small(batch_norm=True, context_layers=1).float()
    meta = export_onnx(net, tmp_path / "model.onnx", size=(64, 48))
    assert [s["shape"] for s in meta["state"]] == [[1, 6, 3, 4], [1, 5, 6, 8]]
    assert verify(net, open_model(tmp_path / "model.onnx", engine), frames=6) < 1e-4
