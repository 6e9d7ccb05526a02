"""The paper's baselines: Fast-SCNN and FCN(VGG) train a step at their counted sizes; the
handcrafted methods equal direct OpenCV calls."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dflow.config import plain
from dflow.evaluation.profiling import count_params
from dflow.models import build_model
from dflow.models.fastscnn import adaptive_avg_pool
from dflow.models.handcrafted import LOGIT
from dflow.training.task import SegmentationTask


def conv_params(c_in: int, c_out: int, k: int, bias: bool = True, groups: int = 1) -> int:
    return c_out * (c_in // groups) * k * k + (c_out if bias else 0)


def test_fcn_vgg_counts_by_hand():
    # VGG16's 13 convolutions: the published 14,714,688
    widths = [(3, 64), (64, 64), (64, 128), (128, 128), (128, 256), (256, 256), (256, 256)]
    widths += [(256, 512), (512, 512), (512, 512), (512, 512), (512, 512), (512, 512)]
    vgg = sum(conv_params(a, b, 3) for a, b in widths)
    assert vgg == 14_714_688
    fc = conv_params(512, 4096, 1) + conv_params(4096, 4096, 1)
    scores = conv_params(4096, 1, 1) + conv_params(512, 1, 1) + conv_params(256, 1, 1)
    batch_norm = 2 * sum(b for _, b in widths)
    assert count_params(build_model("fcn_vgg", batch_norm=False)) == vgg + fc + scores  # 33.6M: nearest to 32M
    assert count_params(build_model("fcn_vgg")) == vgg + fc + scores + batch_norm
    fc7x7 = conv_params(512, 4096, 7) + conv_params(4096, 4096, 1)
    assert count_params(build_model("fcn_vgg", batch_norm=False, fc_kernel=7)) == vgg + fc7x7 + scores  # 134M


def test_fastscnn_about_the_papers_size():
    params = count_params(build_model("fastscnn"))
    assert 1.10e6 <= params <= 1.16e6  # the paper's 1.1M; FACTS: about 1.14M with a binary head
    # the classifier's last layer: 128 -> 1 logit
    assert build_model("fastscnn").classifier[-1].out_channels == 1


@pytest.mark.parametrize("bins", [1, 2, 3, 6])
@pytest.mark.parametrize("size", [(8, 10), (15, 20), (6, 6)])
def test_matrix_pooling_equals_adaptive_pooling(bins, size):
    x = torch.randn(2, 4, *size)
    assert torch.allclose(adaptive_avg_pool(x, bins), F.adaptive_avg_pool2d(x, bins), atol=1e-6)


def test_fastscnn_at_the_papers_resolution_has_no_adaptive_pooling_op():
    model = build_model("fastscnn").eval()
    x = torch.rand(1, 1, 3, 240, 320)
    program = torch.export.export(model, (x,))
    ops = {str(node.target) for node in program.graph.nodes if node.op == "call_function"}
    assert not any("adaptive" in op for op in ops), sorted(ops)
    assert program.module()(x).shape == (1, 1, 240, 320)


@pytest.mark.parametrize("option", ["fastscnn", "fcn_vgg"])
def test_baseline_trains_a_step(compose_config, option):
    cfg = compose_config([f"model={option}"])
    task = SegmentationTask(model=plain(cfg.model), loss=plain(cfg.loss), optim={"name": "adam", "lr": 1e-3})
    optimizer = task.configure_optimizers()
    clip = torch.rand(2, 2, 3, 64, 96)
    mask = (torch.rand(2, 1, 64, 96) > 0.5).float()
    before = [p.detach().clone() for p in task.net.parameters()]
    loss = task.loss_fn(task(clip), mask)
    loss.backward()
    optimizer.step()
    assert torch.isfinite(loss)
    changed = sum(not torch.equal(b, p) for b, p in zip(before, task.net.parameters(), strict=True))
    assert changed == len(before)  # every weight received a gradient


def test_single_frame_baselines_see_the_last_frame_only():
    model = build_model("fastscnn").eval()
    clip = torch.rand(1, 3, 3, 64, 96)
    other = clip.clone()
    other[:, :2] = torch.rand(1, 2, 3, 64, 96)
    with torch.no_grad():
        assert torch.equal(model(clip), model(other))


def test_a_cell_override_on_a_model_without_cells_is_refused():
    with pytest.raises(ValueError, match="model=fastscnn has no recurrent cell, so cell=convlstm"):
        build_model("fastscnn", cell={"name": "convlstm"})
    with pytest.raises(ValueError, match="takes no model.colours"):
        build_model("fcn_vgg", colours=["rgb"])


def field_frame(seed: int = 0) -> np.ndarray:
    """A 120x160 RGB frame: dark green field with white lines below, a bright wall above, noise."""
    rng = np.random.default_rng(seed)
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[:50] = (200, 190, 180)
    frame[50:] = (40, 110, 50)
    frame[80:83, 10:150] = 240
    noise = rng.normal(0, 12, frame.shape)
    return np.clip(frame + noise, 0, 255).astype(np.uint8)


def run_handcrafted(name: str, frame: np.ndarray, **kwargs) -> np.ndarray:
    clip = torch.from_numpy(frame).permute(2, 0, 1).float().div(255)[None, None]
    logits = build_model(name, **kwargs)(clip)
    assert set(logits.unique().tolist()) <= {-LOGIT, LOGIT}
    return (logits[0, 0] > 0).numpy()


@pytest.mark.parametrize(
    "name, method",
    [("adaptive_mean", cv2.ADAPTIVE_THRESH_MEAN_C), ("adaptive_gaussian", cv2.ADAPTIVE_THRESH_GAUSSIAN_C)],
)
def test_adaptive_threshold_equals_opencv(name, method):
    frame = field_frame()
    y = cv2.cvtColor(frame, cv2.COLOR_RGB2YUV)[..., 0]
    expected = cv2.adaptiveThreshold(y, 255, method, cv2.THRESH_BINARY_INV, 51, 5) > 0
    got = run_handcrafted(name, frame, block_size=51, offset=5, relative_offset=0)
    assert np.array_equal(got, expected)


def test_adaptive_mean_relative_offset_is_runswifts_rule():
    # dark when Y <= 0.8 * (mean of the 51x51 window), the window mean from an integral image
    frame = field_frame(1)
    y = cv2.cvtColor(frame, cv2.COLOR_RGB2YUV)[..., 0].astype(np.float64)
    padded = np.pad(y, 25, mode="edge")
    integral = cv2.integral(padded, sdepth=cv2.CV_64F)
    h, w = y.shape
    window_sum = integral[51 : 51 + h, 51 : 51 + w] - integral[:h, 51 : 51 + w] - integral[51 : 51 + h, :w]
    window_sum += integral[:h, :w]
    expected = y <= 0.8 * window_sum / 51**2
    got = run_handcrafted("adaptive_mean", frame)
    # float32 box filter against a float64 integral: equal but for ties at the threshold
    assert (got != expected).mean() < 1e-3
    assert expected.sum() > 0 and (~expected).sum() > 0


def test_distance_transform_equals_the_watershed_steps():
    frame = field_frame(2)
    y = cv2.cvtColor(frame, cv2.COLOR_RGB2YUV)[..., 0]
    _, binary = cv2.threshold(y, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    opened = cv2.morphologyEx(binary, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8), iterations=2)
    distance = cv2.distanceTransform(opened, cv2.DIST_L2, 5)
    expected = distance > 0.7 * distance.max()
    assert np.array_equal(run_handcrafted("distance_transform", frame), expected)
    assert expected.any()


def test_handcrafted_models_are_eval_only(tmp_path):
    from tests.test_train import train_in

    result = train_in(tmp_path, "model=adaptive_mean", "debug=smoke")
    assert result.returncode != 0
    assert "model=adaptive_mean is eval-only" in result.stderr
    assert "python -m dflow.eval model=adaptive_mean" in result.stderr


def test_fcn_vgg_trains_in_bf16_autocast_on_the_cpu(tmp_path):
    # in a subprocess: the failure this guards against is a heap corruption that aborts Python
    script = (
        "import torch\n"
        "from dflow.models import build_model\n"
        "model = build_model('fcn_vgg')\n"
        "x = torch.rand(4, 1, 3, 120, 160)\n"
        "for _ in range(2):\n"
        "    with torch.autocast('cpu', dtype=torch.bfloat16):\n"
        "        logits = model(x)\n"
        "    logits.float().mean().backward()\n"
        "print('finite', bool(torch.isfinite(logits).all()))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "finite True" in result.stdout
