"""Every option of every config group composes, and what it describes builds."""

from __future__ import annotations

import pytest
import torch

from dflow.config import config_dir, plain
from dflow.data.datamodule import SegmentationDataModule
from dflow.training.precision import resolve_precision
from dflow.training.task import SegmentationTask

GROUPS = ["data", "model", "cell", "colour", "loss", "optim", "trainer", "callbacks", "logger", "experiment", "debug"]


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (config_dir() / group).glob("*.yaml"))


def test_the_required_groups_exist():
    for group in GROUPS + ["paths", "hydra"]:
        assert options(group), group
    assert {"dflow", "dflow_small"} <= set(options("model"))
    assert {"convmgu", "convlstm", "conv3d", "convmgu_block"} <= set(options("cell"))
    assert {"rgb", "yuv", "hsv", "y", "rgb_yuv", "rgb_hsv", "hsv_yuv", "rgb_y"} <= set(options("colour"))
    assert {"bce", "focal", "dice"} <= set(options("loss"))


ALL_OPTIONS = [(group, option) for group in GROUPS for option in options(group)]


@pytest.mark.parametrize("group, option", ALL_OPTIONS, ids=[f"{g}={o}" for g, o in ALL_OPTIONS])
def test_option_composes_and_builds(compose_config, group, option):
    cfg = compose_config([f"{group}={option}", "data.width=32", "data.height=24"])
    task = SegmentationTask(model=plain(cfg.model), loss=plain(cfg.loss), optim=plain(cfg.optim))
    logits = task(torch.rand(2, 2, 3, 24, 32))
    assert logits.shape == (2, 1, 24, 32)
    SegmentationDataModule(**plain(cfg.data))
    trainer = plain(cfg.trainer)
    assert resolve_precision(trainer.get("precision", "32-true"), trainer.get("accelerator", "auto"))
    for section in ("callbacks", "logger"):
        for spec in (cfg.get(section) or {}).values():
            assert "_target_" in spec


def test_cell_swap(compose_config):
    cfg = compose_config(["model=dflow", "cell=convlstm"])
    task = SegmentationTask(model=plain(cfg.model), loss=plain(cfg.loss), optim=plain(cfg.optim))
    cells = [type(c).__name__ for flow in task.net.flows for c in flow.cells]
    assert cells == ["ConvLSTM"] * 4


def test_colour_group_overrides_the_models_flows(compose_config):
    assert compose_config(["model=dflow"]).model.colours == ["rgb", "yuv"]
    assert compose_config(["model=dflow_small"]).model.colours == ["rgb", "y"]
    single = compose_config(["model=dflow", "colour=hsv"])
    task = SegmentationTask(model=plain(single.model), loss=plain(single.loss), optim=plain(single.optim))
    assert [f.colour_name for f in task.net.flows] == ["hsv"]


def test_experiment_sets_the_recipe(compose_config):
    cfg = compose_config(["experiment=spl_dflow_focal"])
    assert cfg.loss.name == "focal" and cfg.model.hidden_channels == [40, 40]
    assert compose_config(["experiment=spl_dflow_small_bce"]).model.hidden_channels == [20, 20]


def test_auto_precision():
    assert resolve_precision("32-true") == "32-true"
    assert resolve_precision("auto", "cpu") in ("bf16-mixed", "32-true")


@pytest.mark.parametrize("native", [True, False])
def test_an_explicit_bf16_on_a_cpu_without_native_bf16_is_kept_with_a_warning(monkeypatch, caplog, native):
    """trainer.precision=bf16-mixed on an AVX2 CPU runs emulated bf16, many times slower than
    fp32: kept as asked, with one warning naming the setting and what to use instead."""
    from dflow.training import precision

    monkeypatch.setattr(precision, "bf16_native_here", lambda: native)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with caplog.at_level("WARNING", logger="dflow.training.precision"):
        assert resolve_precision("bf16-mixed", "cpu") == "bf16-mixed"
        assert resolve_precision("32-true", "cpu") == "32-true"
    said = [r.getMessage() for r in caplog.records]
    if native:
        assert said == []
        return
    (line,) = said
    assert line.startswith("trainer.precision=bf16-mixed: this CPU has no native bf16") and "32-true" in line


def test_trainer_gpu_picks_the_gpus_precision_as_auto_does(compose_config, monkeypatch):
    """One GPU: bf16 autocast where the GPU computes bf16 (Ampere on), 16-bit autocast before."""
    import torch

    trainer = compose_config(["trainer=gpu"], return_hydra_config=False).trainer
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    for bf16, precision in ((True, "bf16-mixed"), (False, "16-mixed")):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda bf16=bf16: bf16)
        assert resolve_precision(trainer.precision, trainer.accelerator) == precision


@pytest.mark.parametrize("debug", ["smoke", "overfit"])
def test_the_test_runs_are_fp32_on_every_cpu(compose_config, debug):
    """auto would be bf16 on CPUs with AMX and fp32 elsewhere: one numeric path for the tests."""
    assert compose_config([f"debug={debug}"], return_hydra_config=False).trainer.precision == "32-true"


def test_auto_compile_follows_its_rule(monkeypatch):
    from dflow.deploy import cpu
    from dflow.models import build_model
    from dflow.training import precision

    net, handcrafted = build_model("dflow", hidden_channels=[4]), build_model("adaptive_mean")
    many, few = precision.COMPILE_MIN_STEPS, precision.COMPILE_MIN_STEPS - 1
    monkeypatch.setattr(cpu.shutil, "which", lambda name: "/usr/bin/" + name)
    assert precision.resolve_compile("auto", "cpu", net, many)
    assert not precision.resolve_compile("auto", "cpu", net, few)  # too short to pay the compile back
    assert not precision.resolve_compile("auto", "cpu", handcrafted, many)  # nothing to train
    assert precision.resolve_compile(True, "cpu", net, 1) and not precision.resolve_compile(False, "cpu", net, many)
    monkeypatch.setattr(cpu.shutil, "which", lambda name: None)  # no C++ compiler for the CPU backend
    assert not precision.resolve_compile("auto", "cpu", net, many) and not precision.resolve_compile(
        True, "cpu", net, 1
    )


@pytest.mark.parametrize("cxx", ["no-such-c++-compiler", "g++"])
def test_compile_finds_the_compiler_inductor_builds_with(cxx):
    """Inductor builds with $CXX (else g++), whatever else is on PATH: its own search is the oracle."""
    from torch._inductor import config, cpp_builder, exc

    from dflow.deploy.cpu import can_compile

    with config.patch({"cpp.cxx": (None, cxx)}):
        try:
            found = bool(cpp_builder.get_cpp_compiler())
        except exc.InvalidCxxCompiler:
            found = False
        assert can_compile("cpu", quiet=True) == found


def test_smoke_keeps_the_shifted_look(compose_config):
    # debug=smoke swaps in each data set's tiny synthetic parameters; the shifted set's keep its look
    cfg = compose_config(["data=spl_shifted", "debug=smoke"], return_hydra_config=False)
    assert cfg.data.synthetic.look == "shifted" and cfg.data.synthetic.seed == 1
    assert cfg.data.synthetic.width == 64 and cfg.data.synthetic.scale == 0.01
    assert "look" not in compose_config(["data=spl", "debug=smoke"], return_hydra_config=False).data.synthetic
