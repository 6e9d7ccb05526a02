"""python -m dflow.bench: the figures it prints are measured and consistent (no timing is asserted)."""

from __future__ import annotations

import json

from tests.conftest import run_module


def test_bench_measures_every_model_mode_and_setting(tmp_path):
    out = tmp_path / "bench.json"
    args = ["--models", "dflow_small,fastscnn", "--size", "32x24", "--frames", "3", "--warmup", "1"]
    args += ["--threads", "1", "--precisions", "fp32", "--engines", "eager", "--train-steps", "1", "--out", str(out)]
    result = run_module("dflow.bench", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    printed = json.loads(result.stdout.strip().splitlines()[-1])
    assert json.loads(out.read_text()) == printed
    small, fast_scnn = printed["models"]["dflow_small"], printed["models"]["fastscnn"]
    # FLOPs of one streamed frame, by hand: per pixel, the RGB flow's ConvMGUs 2 * 22,680, the Y
    # flow's 2 * 21,960, the decoder 2 * 180 and the Y transform 2 * 3
    assert small["flops_per_frame"] == 2 * (22_680 + 21_960 + 180 + 3) * 32 * 24
    assert small["params"] == 44_981 and fast_scnn["params"] == 1_135_473
    assert {(r["mode"], r["precision"], r["threads"]) for r in small["runs"]} == {
        ("streaming", "fp32", 1),
        ("window", "fp32", 1),
    }
    assert [r["mode"] for r in fast_scnn["runs"]] == ["streaming"]  # no state: one mode
    for run in small["runs"] + fast_scnn["runs"]:
        assert 0 < run["median_ms"] <= run["p90_ms"]
    stream = next(r for r in small["runs"] if r["mode"] == "streaming")
    assert abs(stream["gflops"] - small["flops_per_frame"] / stream["median_ms"] / 1e6) < 1e-9
    assert abs(stream["share_of_peak"] - stream["gflops"] / printed["peak_gflops"]["fp32/1"]) < 1e-9
    window = next(r for r in small["runs"] if r["mode"] == "window")
    assert (
        printed["ratios"]["window_over_streaming"]["dflow_small"]["eager fp32/1"]
        == window["median_ms"] / stream["median_ms"]
    )
    assert small["training"]["frames_per_s"] > 0
    target = next(t for t in printed["targets"] if t["target"].startswith("dflow_small streaming"))
    assert target["measured"] == stream["median_ms"] and target["met"] == (stream["median_ms"] <= 19)
    assert "dflow_small streaming <= 19 ms/frame" in result.stdout and "convolution peak" in result.stdout


def test_bench_names_an_unknown_model(tmp_path):
    result = run_module(
        "dflow.bench", "--models", "dflow_smal", "--frames", "2", "--out", str(tmp_path / "b.json"), cwd=tmp_path
    )
    assert result.returncode == 2 and "no model config 'dflow_smal'" in result.stderr and "dflow_small" in result.stderr
    assert not (tmp_path / "b.json").exists()
