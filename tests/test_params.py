"""Parameter counts: the paper's two models, and the unit estimates of eq. 3-5, counted in code."""

from __future__ import annotations

import json

import torch.nn as nn

from dflow.cells import ConvLSTM, ConvMGU, ConvMGUBlock
from dflow.summary import human_count
from tests.conftest import REPO_ROOT, run_module


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# Table "Unit Setting": m = 3, gamma = 3 inputs, kappa = n = 40.
M, GAMMA, N = 3, 3, 40


def test_two_layer_convmgu_real_count():
    stack = nn.ModuleList([ConvMGU(GAMMA, N, M), ConvMGU(N, N, M)])
    # two gates per layer, each (m^2 (C_in + n) + 1) n: 2 * (9 * 43 + 1) * 40 + 2 * (9 * 80 + 1) * 40
    assert n_params(stack) == 31_040 + 57_680 == 88_720
    # the paper's eq. 5 estimate, 2 * (m^2 (gamma + kappa) + 1) * n, is the first layer's count
    assert 2 * (M**2 * (GAMMA + N) + 1) * N == n_params(stack[0])


def test_two_layer_convlstm_real_count():
    stack = nn.ModuleList([ConvLSTM(GAMMA, N, M), ConvLSTM(N, N, M)])
    # four gates per layer: 4 * (9 * 43 + 1) * 40 + 4 * (9 * 80 + 1) * 40
    assert n_params(stack) == 62_080 + 115_360 == 177_440
    # eq. 3 estimate, 2 * 4 * (m^2 (gamma + kappa) + 1) * n, gives both layers gamma inputs
    assert 2 * 4 * (M**2 * (GAMMA + N) + 1) * N == 124_160


def test_convmgu_block_real_count():
    block = ConvMGUBlock(GAMMA, N, M, shortcut_kernel_size=3)
    # the two layers plus the shortcut (f^3 gamma + 1) n = (27 * 3 + 1) * 40 = 3,280
    assert n_params(block.shortcut) == (3**3 * GAMMA + 1) * N == 3_280
    assert n_params(block) == 88_720 + 3_280
    # the block is still about half a 2-layer ConvLSTM (the paper's estimates say 72% smaller)
    assert 0.45 < 1 - n_params(block) / 177_440 < 0.5


def test_human_count_writes_the_papers_way():
    assert human_count(177_801) == "0.178M"
    assert human_count(44_981) == "45K"
    assert human_count(1_140_000) == "1.140M"


def test_summary_reports_the_papers_table():
    """`python -m dflow.summary` for both paper models: 0.178M and 45K, FLOPs counted by hand."""
    expected = {"dflow": ("0.178M", 177_801), "dflow_small": ("45K", 44_981)}
    for model, (human, exact) in expected.items():
        result = run_module("dflow.summary", f"model={model}", cwd=REPO_ROOT)
        assert result.returncode == 0, result.stderr
        summary = json.loads(result.stdout.strip().splitlines()[-1])
        assert summary["model"] == model
        assert summary["params"] == exact
        assert summary["params_human"] == human
        assert (summary["width"], summary["height"]) == (320, 240)
        # one step costs 2 FLOPs per multiply-add; the convolutions dominate: 2 * (weights) * H * W
        conv_weights = exact - 2 * 2 * sum(summary["config"]["hidden_channels"]) - 1
        assert summary["flops_per_frame"] >= 2 * conv_weights * 320 * 240
        assert summary["flops_per_frame"] < 2.1 * conv_weights * 320 * 240


def test_summary_at_another_resolution_and_cell():
    result = run_module(
        "dflow.summary", "model=dflow", "cell=convlstm", "data.width=64", "data.height=48", cwd=REPO_ROOT
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["params"] == 2 * 177_440 + 361
    assert (summary["width"], summary["height"]) == (64, 48)


def test_summary_title_is_one_line_for_a_narrow_table():
    # an eval-only model's table has no rows: a table title wrapped to two lines at its width
    result = run_module("dflow.summary", "model=distance_transform", "data.width=32", "data.height=24", cwd=REPO_ROOT)
    assert result.returncode == 0, result.stderr
    assert "distance_transform: 0 parameters (0)" in result.stdout.splitlines()


def test_summary_profile_times_both_modes():
    result = run_module(
        "dflow.summary", "model=dflow_small", "profile=true", "data.width=64", "data.height=48", cwd=REPO_ROOT
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["ms_per_frame"] == summary["ms_per_frame_streaming"] > 0
    assert summary["ms_per_frame_window"] > 0 and summary["device"].startswith("cpu: ")


def test_both_readings_of_dflow_small_are_configs_with_their_counts(compose_config):
    """model=dflow_small (RGB + Y, 44,981 -> the paper's 45K) and model=dflow_small_yuv (D-Flow's
    RGB + YUV at half width, 45,701), which is also dflow_small with colour=rgb_yuv."""
    from dflow.models import build_model

    def built(overrides):
        cfg = compose_config(overrides).model
        kwargs = {k: v for k, v in cfg.items() if k != "name"}
        return build_model(cfg.name, **kwargs), list(cfg.colours)

    (rgb_y, colours_y), (rgb_yuv, colours_yuv) = built(["model=dflow_small"]), built(["model=dflow_small_yuv"])
    # RGB flow 2 (9 * 23 + 1) 20 + 2 (9 * 40 + 1) 20 = 22,760; Y flow 2 (9 * 21 + 1) 20 + 14,440 = 22,040;
    # the decoder 9 * 20 + 1 = 181
    assert (colours_y, n_params(rgb_y)) == (["rgb", "y"], 22_760 + 22_040 + 181)
    assert (colours_yuv, n_params(rgb_yuv)) == (["rgb", "yuv"], 2 * 22_760 + 181)
    assert human_count(n_params(rgb_yuv)) == "46K"
    swapped, _ = built(["model=dflow_small", "colour=rgb_yuv"])
    assert n_params(swapped) == 45_701
