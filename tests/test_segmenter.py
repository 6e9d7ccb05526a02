"""dflow.Segmenter: streaming equals the clip forward where the maths says it must, window mode is
the paper's, reset restores a fresh state, and masks come back at the frame's own size."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dflow import Segmenter
from dflow.models import build_model

W, H = 32, 24  # the model's size
FRAME_W, FRAME_H = 45, 37  # the camera's


def dflow_net():
    torch.manual_seed(0)
    return build_model("dflow", colours=["rgb", "yuv"], hidden_channels=[4, 4])


def frames(n: int = 7, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (FRAME_H, FRAME_W, 3), dtype=np.uint8) for _ in range(n)]


def prepared(frame: np.ndarray) -> torch.Tensor:
    """The data sets' preparation, written out: INTER_AREA on uint8, then [0, 1]."""
    resized = cv2.resize(frame, (W, H), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(resized).permute(2, 0, 1).float().div(255)


def model_probability(net, clip: list[np.ndarray]) -> np.ndarray:
    """The clip forward from a zero state, its last frame's probability at the model's size."""
    with torch.no_grad():
        logits = net(torch.stack([prepared(f) for f in clip])[None])
    return torch.sigmoid(logits)[0, 0].numpy()


def test_streaming_equals_the_clip_forward_over_the_whole_history():
    net = dflow_net()
    seg = Segmenter(net, size=(W, H), device="cpu")
    video = frames()
    for t, frame in enumerate(video):
        _, prob = seg.segment(frame)
        want = cv2.resize(model_probability(net, video[: t + 1]), (FRAME_W, FRAME_H), interpolation=cv2.INTER_LINEAR)
        np.testing.assert_allclose(prob, want, atol=2e-6)


def test_window_mode_reruns_the_last_k_frames_from_a_fresh_state():
    net = dflow_net()
    window = Segmenter(net, size=(W, H), mode="window", window=3, device="cpu")
    streaming = Segmenter(net, size=(W, H), device="cpu")
    video = frames()
    for t, frame in enumerate(video):
        _, prob = window.segment(frame)
        _, streamed = streaming.segment(frame)
        want = cv2.resize(model_probability(net, video[max(0, t - 2) : t + 1]), (FRAME_W, FRAME_H))
        np.testing.assert_allclose(prob, want, atol=2e-6)
        if t < 3:  # the window still holds the whole history: the two modes agree
            np.testing.assert_allclose(prob, streamed, atol=2e-6)
    assert np.abs(prob - streamed).max() > 1e-4  # after it fills, they differ


def test_reset_restores_a_fresh_state():
    seg = Segmenter(dflow_net(), size=(W, H), device="cpu")
    video = frames()
    first = [seg.segment(f)[1] for f in video]
    seg.reset()
    again = [seg.segment(f)[1] for f in video]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    # without the reset, the carried state changes the first frame's answer
    assert np.abs(seg.segment(video[0])[1] - first[0]).max() > 1e-4


def test_a_second_stream_shares_the_model_and_keeps_its_own_state():
    """seg.stream(): the loaded model again with a fresh state; two streams interleaved give what
    each gives alone."""
    net = dflow_net()
    first = Segmenter(net, size=(W, H), device="cpu")
    second = first.stream()
    assert second.net is first.net
    a, b = frames(4, seed=1), frames(4, seed=2)
    both = [(first.segment(x)[1], second.segment(y)[1]) for x, y in zip(a, b, strict=True)]
    for own, video in enumerate((a, b)):
        alone = Segmenter(net, size=(W, H), device="cpu")
        for pair, frame in zip(both, video, strict=True):
            np.testing.assert_array_equal(pair[own], alone.segment(frame)[1])


def test_masks_come_back_at_the_frame_size_thresholded():
    seg = Segmenter(dflow_net(), size=(W, H), threshold=0.5, device="cpu")
    mask, prob = seg.segment(frames(1)[0])
    assert mask.shape == prob.shape == (FRAME_H, FRAME_W) and mask.dtype == bool and prob.dtype == np.float32
    np.testing.assert_array_equal(mask, prob > 0.5)
    assert 0 <= prob.min() and prob.max() <= 1


def test_bgr_frames_give_the_rgb_answer():
    net = dflow_net()
    frame = frames(1)[0]
    rgb = Segmenter(net, size=(W, H), device="cpu").segment(frame)[1]
    bgr = Segmenter(net, size=(W, H), colour_order="bgr", device="cpu").segment(frame[..., ::-1].copy())[1]
    np.testing.assert_array_equal(rgb, bgr)


def test_a_model_without_state_sees_the_newest_frame_only():
    torch.manual_seed(0)
    net = build_model("fastscnn")
    seg = Segmenter(net, size=(64, 64), device="cpu")
    video = [np.random.default_rng(i).integers(0, 256, (64, 64, 3), dtype=np.uint8) for i in range(3)]
    for frame in video:
        _, prob = seg.segment(frame)
    with torch.no_grad():
        want = torch.sigmoid(net.eval()(torch.from_numpy(video[-1]).permute(2, 0, 1).float().div(255)[None, None]))
    np.testing.assert_allclose(prob, want[0, 0].numpy(), atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"mode": "batch"}, "^mode: 'batch' is not allowed; it must be one of streaming, window$"),
        ({"window": 0}, r"^window: 0 is not allowed; it must be an integer >= 1 \(frames\)$"),
        ({"colour_order": "yuv"}, "^colour_order: 'yuv' is not allowed; it must be one of rgb, bgr, yuyv$"),
    ],
)
def test_bad_settings_are_refused(kwargs, says):
    with pytest.raises(ValueError, match=says):
        Segmenter(dflow_net(), size=(W, H), device="cpu", **kwargs)


def test_overrides_refuse_window_0_as_a_checkpoint_does():
    """window=0 of Hydra overrides (dflow predict and export --window 0) is refused as Segmenter's
    own window >= 1 refuses it, as from_checkpoint's; it silently became clip_len. None: clip_len."""
    spec = f"model=fastscnn data.width={W} data.height={H} data.clip_len=3"
    with pytest.raises(ValueError, match=r"^window: 0 is not allowed; it must be an integer >= 1 \(frames\)$"):
        Segmenter.from_overrides(spec, window=0, device="cpu")
    assert Segmenter.from_overrides(spec, device="cpu").window == 3


def test_bad_frames_are_refused():
    seg = Segmenter(dflow_net(), size=(W, H), device="cpu")
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        seg.segment(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        seg.segment(np.zeros((10, 10, 3), np.float64))


def test_bf16_autocast_stays_close_to_fp32():
    net = dflow_net()
    video = frames()
    fp32 = Segmenter(net, size=(W, H), device="cpu")
    bf16 = Segmenter(net, size=(W, H), device="cpu", precision="bf16")
    worst = max(float(np.abs(fp32.segment(f)[1] - bf16.segment(f)[1]).max()) for f in video)
    assert 0 < worst < 0.02  # bf16 really ran (not bit-equal), and stayed within bf16's precision


@pytest.mark.parametrize("native", [True, False])
def test_bf16_on_a_cpu_without_native_bf16_warns_as_training_does(monkeypatch, caplog, native):
    """PyTorch bf16 autocast on a CPU without AMX or AVX512-BF16 is emulated, many times slower:
    kept as asked, with one warning naming fp32; fp32 says nothing."""
    from dflow.deploy import segmenter

    monkeypatch.setattr(segmenter, "bf16_native_here", lambda: native)
    with caplog.at_level("WARNING", logger="dflow.deploy.segmenter"):
        assert Segmenter(dflow_net(), size=(W, H), device="cpu", precision="bf16").precision == "bf16"
        Segmenter(dflow_net(), size=(W, H), device="cpu")
    said = [r.getMessage() for r in caplog.records]
    if native:
        assert said == []
        return
    (line,) = said
    assert line.startswith("precision bf16: this CPU has no native bf16") and "use precision fp32" in line


def test_on_a_cpu_it_streams_channels_last_with_the_models_own_result():
    """On a CPU the Segmenter runs the fast layout: channels-last weights, frames and (from the
    first step on) state; the probabilities are the NCHW clip forward's."""
    import copy

    from dflow.cells.base import is_channels_last

    net = dflow_net().eval()
    reference = copy.deepcopy(net)
    seg = Segmenter(net, size=(W, H), device="cpu")
    assert is_channels_last(seg.net.decoder.weight)
    video = frames(4, seed=5)
    for t, frame in enumerate(video):
        assert is_channels_last(seg.prepare(frame))
        want = model_probability(reference, video[: t + 1])
        prob = cv2.resize(want, (FRAME_W, FRAME_H), interpolation=cv2.INTER_LINEAR)
        np.testing.assert_allclose(seg.segment(frame)[1], prob, atol=1e-5)
        assert all(is_channels_last(s) for s in torch.utils._pytree.tree_leaves(seg.state))


@pytest.mark.parametrize("cell", [{"name": "conv3d"}, {"name": "convmgu_block"}])
def test_cells_with_3d_convolutions_stream_on_a_cpu(cell):
    """The conv3d cell and the ConvMGU block hold 5-D weights (and a 5-D frame buffer as state),
    which have no channels-last layout: the Segmenter keeps them as they are, turns the 2D
    convolutions channels-last, and streams the NCHW clip forward's probabilities."""
    import copy

    from dflow.cells.base import is_channels_last

    torch.manual_seed(0)
    net = build_model("dflow", colours=["rgb", "yuv"], hidden_channels=[4, 4], cell=cell).eval()
    reference = copy.deepcopy(net)
    seg = Segmenter(net, size=(W, H), device="cpu")
    assert is_channels_last(seg.net.decoder.weight)
    assert any(p.dim() == 5 for p in seg.net.parameters())
    video = frames(4, seed=3)
    for t, frame in enumerate(video):
        want = model_probability(reference, video[: t + 1])
        want = cv2.resize(want, (FRAME_W, FRAME_H), interpolation=cv2.INTER_LINEAR)
        np.testing.assert_allclose(seg.segment(frame)[1], want, atol=1e-5)
