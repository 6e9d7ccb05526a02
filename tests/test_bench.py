"""python -m dflow.bench: the figures it prints are measured and consistent (no timing is asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from tests.conftest import run_module


def test_bench_measures_every_model_mode_and_setting(tmp_path):
    out = tmp_path / "bench.json"
    args = ["--models", "dflow_small,fastscnn", "--size", "32x24", "--frames", "3", "--warmup", "1"]
    args += ["--threads", "1", "--precisions", "fp32", "--engines", "eager", "--train-steps", "1", "--out", str(out)]
    result = run_module("dflow.bench", *args, "--folds", "none,flows", "--rounds", "2", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    printed = json.loads(result.stdout.strip().splitlines()[-1])
    assert json.loads(out.read_text()) == printed
    small, fast_scnn = printed["models"]["dflow_small"], printed["models"]["fastscnn"]
    # FLOPs of one streamed frame, by hand: per pixel, the RGB flow's ConvMGUs 2 * 22,680, the Y
    # flow's 2 * 21,960, the decoder 2 * 180 and the Y transform 2 * 3
    assert small["flops_per_frame"] == 2 * (22_680 + 21_960 + 180 + 3) * 32 * 24
    assert fast_scnn["params"] == 1_135_473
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
    # the flow fold is its own row: per pixel both flows' W_f, W_h on RGB (the Y flow's 1 input
    # channel becomes 3) 2 * 9 * 3 * 40, the grouped U_f, U_h and second cell 3 * 2 * 9 * 20 * 40,
    # the decoder over both flows 9 * 40, no Y transform; it is not trained, and Fast-SCNN has no flows
    grouped = printed["models"]["dflow_small (flows fold)"]
    assert grouped["fold"] == "flows" and small["fold"] == "none" and "training" not in grouped
    assert grouped["flops_per_frame"] == 2 * (2 * 9 * 3 * 40 + 3 * 2 * 9 * 20 * 40 + 9 * 40) * 32 * 24
    assert {(r["mode"], r["precision"]) for r in grouped["runs"]} == {("streaming", "fp32"), ("window", "fp32")}
    assert "fastscnn (flows fold)" not in printed["models"]
    assert any(s.startswith("fastscnn, flows fold:") and "no flows" in s for s in printed["skipped"])
    # the folds streamed in turn: each fold's time over the unfolded model's, per engine setting
    (setting,) = printed["fold_ratios"]["dflow_small"]
    interleaved = printed["fold_ratios"]["dflow_small"][setting]
    assert setting == "eager fp32/1" and set(interleaved) == {"ms", "flows"} and interleaved["ms"] > 0
    assert 0 < interleaved["flows"] and "fastscnn" not in printed["fold_ratios"]
    assert f"folds of dflow_small, eager fp32/1, interleaved over 2 rounds: flows {interleaved['flows']:.2f}x" in (
        result.stdout
    )
    target = next(t for t in printed["targets"] if t["target"].startswith("dflow_small streaming"))
    assert target["measured"] == stream["median_ms"] and target["met"] == (stream["median_ms"] <= 19)
    assert "dflow_small streaming <= 19 ms/frame" in result.stdout and "convolution peak" in result.stdout


def test_bench_names_an_unknown_model(tmp_path):
    result = run_module(
        "dflow.bench", "--models", "dflow_smal", "--frames", "2", "--out", str(tmp_path / "b.json"), cwd=tmp_path
    )
    assert result.returncode == 2 and "no model config 'dflow_smal'" in result.stderr and "dflow_small" in result.stderr
    assert not (tmp_path / "b.json").exists()


def test_the_cpu_class_is_the_hardwares_capped_by_the_libraries_isa_settings():
    """Flags as /proc/cpuinfo lists them (a Sapphire Rapids Xeon, a Skylake-SP Xeon without
    bf16, a Haswell desktop, a Nao V6's Atom E3845), and the environment caps."""
    from dflow.deploy.cpu import bf16_native_here, cpu_class, cpu_flags, describe_class

    spr = cpu_flags("processor: 0\nflags\t\t: fpu sse4_1 avx avx2 fma avx512f avx512_bf16 amx_bf16 amx_tile\n")
    skx = {"sse4_1", "avx", "avx2", "fma", "avx512f"}
    hsw = {"sse4_1", "avx", "avx2", "fma"}
    atom = {"sse4_1", "sse4_2"}
    assert [cpu_class(f, {}) for f in (spr, skx, hsw, atom)] == ["AMX-bf16", "AVX-512", "AVX2", "SSE"]
    capped = {"ONEDNN_MAX_CPU_ISA": "AVX512_CORE", "ATEN_CPU_CAPABILITY": "avx512"}
    assert cpu_class(spr, capped) == "AVX-512" and not bf16_native_here(spr, capped)
    assert bf16_native_here(spr, {}) and not bf16_native_here(skx, {})
    assert cpu_class(spr, {"ATEN_CPU_CAPABILITY": "default"}) == "SSE"  # either library caps the class
    assert cpu_class(hsw, {"ONEDNN_MAX_CPU_ISA": "AVX512_CORE_AMX"}) == "AVX2"  # a cap never widens
    assert describe_class(spr, capped) == (
        "AVX-512, emulated on an AMX-bf16 CPU (ONEDNN_MAX_CPU_ISA=AVX512_CORE, ATEN_CPU_CAPABILITY=avx512)"
    )
    assert describe_class(atom, {}, robot=True) == "robot-class profile (SSE, 1 thread, fp32)"


@pytest.mark.skipif(not torch.backends.mkl.is_available(), reason="this torch has no MKL")
def test_the_sse_cap_reaches_mkl_whose_gemm_serves_1x1_convolutions():
    """MKL picks its code path from the CPU itself; under the SSE cap its own verbose log reports
    the compatible (SSE2) path it was told to take, and without the cap it does not."""
    from dflow.deploy.cpu import emulated_env

    gemm = "import torch; a = torch.rand(64, 64); a @ a"
    logs = []
    for env in (emulated_env("SSE"), {k: v for k, v in os.environ.items() if not k.startswith("MKL_CBWR")}):
        env["MKL_VERBOSE"] = "1"
        done = subprocess.run([sys.executable, "-c", gemm], env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        logs.append(done.stdout + done.stderr)
    assert "SGEMM" in logs[0] and "CNR:COMPATIBLE" in logs[0]
    assert "SGEMM" in logs[1] and "CNR:COMPATIBLE" not in logs[1]


def test_the_robot_profile_runs_one_fp32_thread_at_sse_and_says_so(tmp_path):
    """--profile robot restarts the bench capped at SSE4.1, on 1 thread, in fp32, and skips what
    was asked beyond that with a note; the JSON and the table name the emulation."""
    from dflow.deploy.cpu import cpu_flags, hardware_class

    out = tmp_path / "bench.json"
    args = ["--models", "dflow_small", "--size", "32x24", "--frames", "2", "--warmup", "0", "--threads", "1,all"]
    args += ["--precisions", "fp32,bf16", "--engines", "eager,onnxruntime,openvino", "--train-steps", "0"]
    result = run_module("dflow.bench", *args, "--out", str(out), "--profile", "robot", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    printed = json.loads(out.read_text())
    assert printed["profile"] == "robot" and printed["cpu_class"].startswith("robot-class profile (SSE, 1 thread")
    assert printed["threads"] == [1] and printed["precisions"] == ["fp32"]
    assert any(s.startswith("bf16: the robot-class profile computes in fp32") for s in printed["skipped"])
    # neither exported runtime can be capped to the robot's ISA here: skipped, each with its reason
    assert printed["engines"] == ["eager"]
    assert any(s.startswith("onnxruntime: its kernels (MLAS) pick their ISA") for s in printed["skipped"])
    assert any(s.startswith("openvino: its CPU plugin does not start") for s in printed["skipped"])
    if hardware_class(cpu_flags()) != "SSE":
        assert "emulated on an" in printed["cpu_class"] and "ONEDNN_MAX_CPU_ISA=SSE41" in printed["cpu_class"]
    assert {r["threads"] for r in printed["models"]["dflow_small"]["runs"]} == {1}
    assert "CPU class: robot-class profile" in result.stdout


def test_a_precision_the_cpu_lacks_is_skipped_with_a_note_not_a_crash(tmp_path):
    """Only bf16 asked for, in a CPU class without it (SSE, which any x86 machine can be capped
    to): nothing is timed, the note says why, and the bench ends normally."""
    out = tmp_path / "bench.json"
    args = ["--models", "dflow_small", "--size", "32x24", "--frames", "2", "--threads", "1", "--precisions", "bf16"]
    args += ["--engines", "eager", "--train-steps", "0", "--out", str(out), "--cpu-class", "SSE"]
    result = run_module("dflow.bench", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    printed = json.loads(out.read_text())
    assert printed["precisions"] == [] and printed["models"]["dflow_small"]["runs"] == []
    assert any("no native bf16" in s for s in printed["skipped"]) and any(
        "nothing is left" in s for s in printed["skipped"]
    )
    assert printed["cpu_class"].startswith("SSE") and printed["targets"] == []


@pytest.mark.parametrize(
    ("flags", "cap", "refused"),
    [
        ({"avx", "avx2", "fma"}, "AVX-512", True),
        ({"avx", "avx2", "fma"}, "AVX2", False),
        ({"sse4_1"}, "AVX2", True),
        ({"avx2", "fma", "avx512f", "avx512_bf16"}, "AMX-bf16", True),
        ({"avx2", "fma", "avx512f", "avx512_bf16"}, "AVX2", False),
        ({"avx2", "fma", "avx512f", "amx_bf16", "amx_tile"}, "AVX-512", False),
    ],
)
def test_a_cap_wider_than_the_cpu_is_refused_in_one_line_naming_both_classes(monkeypatch, capsys, flags, cap, refused):
    """On an AVX2 CPU, --cpu-class AVX-512 would run AVX-512 kernels (SIGILL): the bench refuses it
    before restarting, in one line naming the CPU's class and the cap; a narrower cap goes on."""
    import dflow.bench
    import dflow.deploy.cpu
    from dflow.deploy.cpu import check_cap, hardware_class

    monkeypatch.setattr(dflow.deploy.cpu, "cpu_flags", lambda cpuinfo=None: set(flags))
    if not refused:
        check_cap(cap)
        return
    if cap == "AMX-bf16":  # not a --cpu-class choice (nothing is wider), but the check says it too
        with pytest.raises(ValueError, match="AVX-512 class"):
            check_cap(cap)
        return
    restarted = []
    monkeypatch.setattr(dflow.bench, "restart_capped", lambda *a: restarted.append(a))
    with pytest.raises(SystemExit) as exit_:
        dflow.bench.main(["--models", "dflow_small", "--frames", "2", "--cpu-class", cap])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and not restarted and len(err.splitlines()) == 1
    assert err.startswith(f"dflow.bench: --cpu-class {cap}:") and hardware_class(set(flags)) in err


@pytest.mark.parametrize(("flags", "kept"), [({"avx2", "fma"}, True), ({"avx2", "fma", "avx512f"}, False)])
def test_a_cap_at_the_cpus_own_class_keeps_onnx_runtime(monkeypatch, flags, kept):
    """--cpu-class AVX2 on an AVX2 CPU emulates nothing (the class line says plain AVX2), so ONNX
    Runtime, which takes no cap, is timed; below the CPU's class it is left out."""
    import dflow.evaluation.benchmark
    from dflow.evaluation.benchmark import Plan, make_plan

    monkeypatch.setattr(dflow.evaluation.benchmark, "cpu_flags", lambda cpuinfo=None: set(flags))
    plan = make_plan(Plan(torch.device("cpu"), [1], ["fp32"], ["eager", "onnxruntime"]), False, "AVX2")
    assert ("onnxruntime" in plan.engines) == kept
    assert any(s.startswith("onnxruntime: its kernels (MLAS)") for s in plan.skipped) != kept


def test_the_exported_engines_stream_in_fp32_and_int8(tmp_path):
    """ONNX Runtime and OpenVINO, fp32 and int8, beside eager PyTorch: each pair an engine runs is
    timed in streaming mode (window mode is PyTorch's), the pair it does not run is named."""
    out = tmp_path / "bench.json"
    args = ["--models", "dflow_small", "--size", "32x24", "--frames", "3", "--warmup", "1", "--threads", "1"]
    args += ["--precisions", "fp32,int8", "--engines", "eager,onnxruntime,openvino", "--train-steps", "0"]
    result = run_module("dflow.bench", *args, "--out", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    printed = json.loads(out.read_text())
    runs = printed["models"]["dflow_small"]["runs"]
    assert {(r["engine"], r["precision"], r["mode"]) for r in runs} == {
        ("eager", "fp32", "streaming"),
        ("eager", "fp32", "window"),
        ("onnxruntime", "fp32", "streaming"),
        ("onnxruntime", "int8", "streaming"),
        ("openvino", "fp32", "streaming"),
        ("openvino", "int8", "streaming"),
    }
    assert "int8 in eager: int8 runs in onnxruntime, openvino" in printed["skipped"]
    flops = printed["models"]["dflow_small"]["flops_per_frame"]
    for run in runs:
        assert 0 < run["median_ms"] <= run["p90_ms"]
        if run["mode"] == "streaming":  # int8 set against the fp32 convolution peak
            assert abs(run["share_of_peak"] - flops / run["median_ms"] / 1e6 / printed["peak_gflops"]["fp32/1"]) < 1e-9
    assert "onnxruntime" in result.stdout and "openvino" in result.stdout
    assert "bench: 11/11 steps (round 5 of 5)" in result.stderr  # the progress, in a log


def test_models_are_config_names_or_hydra_overrides(tmp_path, compose_config):
    """--models takes Hydra overrides of the training config as well as config names: a cell swap
    and a list value (its commas inside brackets) time the model those overrides compose. The cell
    is the ConvMGU block, whose 5-D shortcut weight has no channels-last layout: the bench keeps it."""
    from dflow.config import plain
    from dflow.deploy.specs import model_from_spec, split_models
    from dflow.errors import ConfigError
    from dflow.models import build_model

    spec = "model=dflow_small cell=convmgu_block model.hidden_channels=[6,6]"
    assert split_models(f"fastscnn, {spec},dflow_cpu") == ["fastscnn", spec, "dflow_cpu"]
    out = tmp_path / "bench.json"
    args = ["--models", spec, "--size", "32x24", "--frames", "2", "--warmup", "0", "--threads", "1"]
    args += ["--precisions", "fp32", "--engines", "eager", "--train-steps", "0", "--out", str(out)]
    result = run_module("dflow.bench", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    printed = json.loads(out.read_text())
    assert list(printed["models"]) == [spec]
    kwargs = plain(compose_config(spec.split()).model)
    expected = build_model(kwargs.pop("name"), **kwargs)
    assert kwargs["cell"]["name"] == "convmgu_block"
    assert printed["models"][spec]["params"] == sum(p.numel() for p in expected.parameters())
    with pytest.raises(ConfigError, match="convlstm"):  # a cell that does not exist: the known ones named
        model_from_spec("model=dflow cell=gru")


def test_a_pretrained_model_is_benched_as_its_checkpoint():
    """--models pretrained:<name> takes the trained network that predict, export and eval load from
    that checkpoint (dflow.models.checkpoint), not a config name of that spelling."""
    from dflow.deploy.specs import model_from_spec
    from dflow.models.checkpoint import net_from_checkpoint, resolve

    spec = "pretrained:context_flow_spl"
    benched = model_from_spec(spec)
    loaded = net_from_checkpoint(resolve(spec))[0]
    assert type(benched) is type(loaded)
    expected = loaded.state_dict()
    assert benched.state_dict().keys() == expected.keys()
    for name, tensor in benched.state_dict().items():
        assert torch.equal(tensor, expected[name]), name


def test_an_out_that_is_a_folder_stops_the_bench_before_it_runs(tmp_path, monkeypatch, capsys):
    import dflow.bench

    monkeypatch.setattr(dflow.bench, "bench", lambda args: pytest.fail("the bench ran before --out was checked"))
    with pytest.raises(SystemExit) as exit_:
        dflow.bench.main(["--models", "dflow_small", "--frames", "2", "--out", str(tmp_path)])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert (
        exit_.value.code == 2 and line == f"dflow.bench: --out {tmp_path} is a folder; give the path of a file to write"
    )


@pytest.mark.parametrize("out", ["results/bench.json", "results/sub/bench.json"])
def test_an_out_folder_behind_a_file_stops_the_bench_before_it_runs(tmp_path, monkeypatch, capsys, out):
    """A file where --out's folder would be: one line naming the folder, before any model is timed."""
    import dflow.bench

    (tmp_path / "results").write_text("x")
    monkeypatch.setattr(dflow.bench, "bench", lambda args: pytest.fail("the bench ran before --out was checked"))
    with pytest.raises(SystemExit) as exit_:
        dflow.bench.main(["--models", "dflow_small", "--frames", "2", "--out", str(tmp_path / out)])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and (tmp_path / "results").read_text() == "x"
    assert line.startswith(f"dflow.bench: cannot write into {(tmp_path / out).parent} (") and "another --out" in line


def test_the_race_and_the_targets_name_the_same_fastest_run_as_the_table():
    """Two deployable runs of one model: openvino's rounds have medians 4, 4 and 9 ms but its frames a
    median of 9 ms (four of 4, five of 9), onnxruntime steady at 5 ms. The table's lowest median ms is
    onnxruntime's 5.0: the race names it with that figure, as the targets and latency_vs do."""
    from dflow.bench import best_streaming, summarise
    from dflow.evaluation.benchmark import Run, race

    def run(model: str, engine: str, times: list[list[float]]) -> Run:
        return Run(model, engine, "fp32", 1, "streaming", lambda: None, times=times)

    runs = [
        run("dflow_small", "onnxruntime", [[5.0] * 3] * 3),
        run("dflow_small", "openvino", [[4.0, 4.0, 9.0], [4.0, 4.0, 9.0], [9.0, 9.0, 9.0]]),
        run("fastscnn", "eager", [[10.0] * 3] * 3),
    ]
    result = {"models": {m: {"flops_per_frame": 1e9, "runs": []} for m in ("dflow_small", "fastscnn")}}
    summarise(runs, {**result, "peak_gflops": {}})
    table = {r["engine"]: r["median_ms"] for r in result["models"]["dflow_small"]["runs"]}
    assert table == {"onnxruntime": 5.0, "openvino": 9.0}
    raced = race(runs)["models"]["dflow_small"]
    assert (raced["engine"], raced["ms"]) == ("onnxruntime", 5.0)
    best = best_streaming(result["models"]["dflow_small"])
    assert (best["engine"], best["median_ms"]) == ("onnxruntime", 5.0)
    assert raced["ratio"] == 0.4  # the rounds' best over Fast-SCNN's: 4/10, 4/10, 5/10


def test_bench_and_eval_take_the_p90_by_the_rule_the_cpp_runtime_prints(monkeypatch):
    """Frames of 1..10 ms: linear between the two nearest ranks (dflow_stream.cpp's `quantile`), the
    p90 is 9 + 0.1 x (10 - 9) = 9.1, in `dflow bench`'s table and in eval's ms_per_frame_p90 alike."""
    from dflow.evaluation import profiling
    from dflow.evaluation.benchmark import Run
    from dflow.models.fastscnn import FastSCNN

    ms = [float(t) for t in range(10, 0, -1)]
    summary = Run("fastscnn", "eager", "fp32", 1, "streaming", lambda: None, times=[ms[:4], ms[4:]]).summary()
    assert summary["p90_ms"] == pytest.approx(9.1)
    monkeypatch.setattr(profiling, "frame_times", lambda *args, **kwargs: ms)
    assert profiling.profile_model(FastSCNN(), 32, 32, clip_len=2)["ms_per_frame_p90"] == pytest.approx(9.1)
