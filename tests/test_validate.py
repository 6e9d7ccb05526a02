"""Config mistakes fail before any work, in one line that names the key and what is allowed."""

from __future__ import annotations

import string
import time

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf, open_dict

from dflow.config import config_dir, plain
from dflow.config.overrides import check_command_line, explain
from dflow.errors import ConfigError, UserError
from dflow.train import check
from dflow.training.optimizers import OPTIMIZERS
from dflow.training.task import SegmentationTask
from dflow.training.validate import validate
from tests.test_train import train_in


def composed(overrides: list[str], command: str = "train"):
    """The job config the command would get (hydra node removed, interpolations resolvable)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
        cfg = compose(command, overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def error_of(overrides: list[str], command: str = "train") -> ConfigError:
    with pytest.raises(ConfigError) as caught:
        validate(composed(overrides, command), command)
    message = str(caught.value)
    assert "\n" not in message
    return caught.value


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["debug=smoke"],
        ["model=dflow_small", "data=spl", "loss=focal"],
        ["model=fastscnn"],
        ["model=fcn_vgg"],
        ["model=dflow_fast"],
        ["data=smd"],
        ["cell=convlstm"],
        ["cell=conv3d"],
        ["colour=rgb_hsv"],
        ["trainer=ddp", "trainer.devices=2", "trainer.accelerator=cpu"],
        ["optim=sgd"],
        ["optim=adamw"],
        ["logger=many"],
        ["callbacks=none"],
        ["label=2024", "run_name=2024"],  # Hydra reads both as numbers
        ["task.supervise=last", "task.warmup=7"],  # an 8-frame window clip's last frame is frame 7
        ["task.supervise=last", "task.warmup=8", "data.train_batches=streams"],
    ],
)
def test_the_shipped_configs_pass(overrides):
    validate(composed(overrides), "train")


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (config_dir() / "experiment").glob("*.yaml")))
def test_every_experiment_passes(experiment):
    validate(composed([f"experiment={experiment}"]), "train")


def test_the_eval_config_passes():
    validate(composed([], "eval"), "eval")
    validate(composed(["model=adaptive_mean"], "eval"), "eval")


def test_the_summary_config_composes_an_experiment():
    # summary.yaml has the experiment group and the loss group experiments override: no option could be chosen
    cfg = composed(["experiment=spl_fastscnn"], "summary")
    assert cfg.model.name == "fastscnn"
    validate(cfg, "summary")


def test_summary_profile_is_true_or_false():
    validate(composed(["profile=true"], "summary"), "summary")
    # a string is truthy: profile=no timed the model instead of being refused
    assert error_of(["profile=no"], "summary").key == "profile"


@pytest.mark.parametrize(
    ("overrides", "key", "says"),
    [
        (["data.clip_len=0"], "data.clip_len", "integer >= 1"),
        (["data.clip_len=abc"], "data.clip_len", "integer >= 1"),
        (["data.clip_len=true"], "data.clip_len", "integer >= 1"),
        (["optim.lr=-0.001"], "optim.lr", "> 0"),
        (["optim.lr=nan"], "optim.lr", "> 0"),
        (["data.batch_size=0"], "data.batch_size", "integer >= 1"),
        (["data.width=-320"], "data.width", "integer >= 1"),
        (["+data.clip_lenn=3"], "data.clip_lenn", "did you mean data.clip_len?"),
        (["+model.hidden_channel=[3]"], "model.hidden_channel", "did you mean model.hidden_channels?"),
        (["model.hidden_channels=[]"], "model.hidden_channels", "non-empty list"),
        (["model.kernel_size=4"], "model.kernel_size", "odd integer"),
        (["+trainer.max_epoch=3"], "trainer.max_epoch", "did you mean trainer.max_epochs?"),
        (["trainer.max_epochs=0"], "trainer.max_epochs", ">= 1"),
        (["trainer.precision=17"], "trainer.precision", "bf16-mixed"),
        (["trainer.devices=0"], "trainer.devices", "auto"),
        (["+max_epochs=3"], "max_epochs", "did you mean trainer.max_epochs?"),
        (["loss=focal", "loss.alpha=2"], "loss.alpha", "<= 1"),
        (["loss.reduction=avg"], "loss.reduction", "mean, sum, none"),
        (["loss=focal", "loss.reduction=none"], "loss.reduction", "one of mean, sum ("),  # as a combined loss
        (["+loss.gama=2"], "loss.gama", "its keys: from_logits, pos_weight, reduction"),
        (["loss=dice_focal", "loss.terms.1.alpha=2"], "loss.terms.1.alpha", "<= 1"),
        (["loss=dice_focal", "+loss.terms.0.smoth=1"], "loss.terms.0.smoth", "did you mean loss.terms.0.smooth?"),
        (["loss=dice_focal", "loss.terms.1.weight=-1"], "loss.terms.1.weight", "a number >= 0"),
        (["loss=dice_focal", "~loss.terms.0.name"], "loss.terms.0", "names no loss"),
        (["data.on_bad_sample=ignore"], "data.on_bad_sample", "error, skip"),
        (["data.augment.hflip=2"], "data.augment.hflip", "[0, 1.0]"),
        (["+data.augment.hflipp=0.5"], "data.augment.hflipp", "did you mean data.augment.hflip?"),
        (["data.val_fraction=0.6", "data.test_fraction=0.5"], "data.val_fraction", "sum must be < 1"),
        (["seed=-1"], "seed", "integer >= 0"),
        (["on_nonfinite=ignore"], "on_nonfinite", "stop, skip"),
        (["optim.scheduler=step"], "optim.scheduler", "cosine, none"),
        (["+optim.momentum=0.9"], "optim.momentum", "optim=adam takes no such key"),
        (["cell=conv3d", "+model.cell.time_kernel=3"], "model.cell.time_kernel", "did you mean"),
        (["+callbacks.quality.sample_sizee=5"], "callbacks.quality.sample_sizee", "did you mean"),
        (["callbacks.quality.sample_size=1"], "callbacks.quality.sample_size", "integer >= 2"),
        (["callbacks.quality._target_=dflow.callbacks.Quality"], "callbacks.quality._target_", "cannot be imported"),
        (["trainer=ddp", "trainer.devices=3", "trainer.accelerator=cpu"], "data.batch_size", "multiple of 3"),
        (
            ["model=fastscnn", "data.batch_size=4", "trainer=ddp", "trainer.devices=4", "trainer.accelerator=cpu"],
            "data.batch_size",
            "at least 2 per process",
        ),
        (["+trainer.callbacks=[]"], "trainer.callbacks", "callbacks config group"),
        (["task.supervise=first"], "task.supervise", "last, every"),
        (["task.warmup=-1"], "task.warmup", "integer >= 0"),
        (["task.warmup=8"], "task.warmup", "fewer than data.train_clip_len=8"),
        (["data.train_clip_len=null", "task.warmup=4"], "task.warmup", "fewer than data.clip_len=4"),
        (["task.supervise=last", "task.warmup=8"], "task.warmup", "fewer than data.train_clip_len=8"),
        (
            ["task.supervise=last", "data.train_clip_len=null", "task.warmup=4"],
            "task.warmup",
            "fewer than data.clip_len=4",
        ),
        (["data.train_clip_len=0"], "data.train_clip_len", "integer >= 1"),
        (["+task.warmpu=2"], "task.warmpu", "did you mean task.warmup?"),
        (["data.train_batches=stream"], "data.train_batches", "windows, streams"),
        (["compile=sometimes"], "compile", "auto"),
        (["model=context_flow", "model.context_layers=-1"], "model.context_layers", "integer >= 0"),
        (["model=context_flow", "model.stem_kernel_size=6"], "model.stem_kernel_size", "odd integer >= 3"),
        (["model=context_flow", "model.fine_channels=0"], "model.fine_channels", "integer >= 1"),
    ],
)
def test_mistakes_name_the_key_and_what_is_allowed(overrides, key, says):
    err = error_of(overrides)
    assert err.key == key
    assert str(err).startswith(f"{key}: ") and says in str(err), str(err)


@pytest.mark.parametrize(
    ("overrides", "key", "says"),
    [
        (["model=adaptive_mean", "model.block_size=50"], "model.block_size", "odd integer >= 3"),
        (["model=adaptive_gaussian", "model.relative_offset=1.0"], "model.relative_offset", ">= 0 and < 1"),
        (["model=distance_transform", "model.fraction=1"], "model.fraction", ">= 0 and < 1"),
        (["model=distance_transform", "model.opening_iterations=-1"], "model.opening_iterations", "integer >= 0"),
        (["profile=true"], "profile", "a mapping of dflow.callbacks.profiler.InferenceProfiler's settings"),
        (["profile.frames=0"], "profile.frames", "integer >= 1"),
        (["streaming.drift_frames=0"], "streaming.drift_frames", "integer >= 1"),
        (["quality.sample_size=1"], "quality.sample_size", "integer >= 2"),
        (["+streaming.drift_frame=3"], "streaming.drift_frame", "did you mean streaming.drift_frames?"),
    ],
)
def test_eval_mistakes_name_the_key_and_what_is_allowed(overrides, key, says):
    err = error_of(overrides, "eval")
    assert err.key == key
    assert str(err).startswith(f"{key}: ") and says in str(err), str(err)


def test_an_unknown_colour_for_the_eval_silhouette_is_refused_before_any_work():
    from dflow.eval import check as check_eval

    with pytest.raises(UserError, match="unknown colour 'lab'; known: .*yuv"):
        check_eval(composed(["model=adaptive_mean", "quality.features=lab"], "eval"))


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is there to use")
def test_a_gpu_accelerator_without_a_gpu_is_refused():
    err = error_of(["trainer=gpu"])
    assert err.key == "trainer.accelerator" and "trainer=cpu" in str(err)


def test_a_size_the_model_cannot_take_is_found_before_training(monkeypatch):
    """The check runs the model on the meta device: a model that needs frames divisible by 8
    fails at a size that is not, and only there."""
    from dflow.models.dflow import DFlow

    forward = DFlow.forward

    def needs_multiples_of_8(self, clip):
        if clip.shape[-1] % 8 or clip.shape[-2] % 8:
            raise RuntimeError("Sizes of tensors must match except in dimension 1")
        return forward(self, clip)

    monkeypatch.setattr(DFlow, "forward", needs_multiples_of_8)
    validate(composed(["data.width=64", "data.height=48"]), "train")
    err = error_of(["data.width=63", "data.height=48"])
    assert err.key == "data.width" and "cannot take 63x48 frames" in str(err)


def test_a_model_the_meta_device_cannot_run_is_passed_over_not_refused_for_its_size(monkeypatch):
    """A forward that reads a value (.item()) cannot run on the meta device; it takes 64x48 frames
    on the CPU, so the check must not say it cannot take that size."""
    from dflow.models import build_model
    from dflow.models.dflow import DFlow

    forward = DFlow.forward

    def reads_a_value(self, clip):
        return forward(self, clip) * (1.0 + 0.0 * clip.amax().item())

    monkeypatch.setattr(DFlow, "forward", reads_a_value)
    cfg = composed(["data.width=64", "data.height=48", "data.clip_len=2"])
    with torch.no_grad():
        assert build_model(**plain(cfg.model)).eval()(torch.rand(1, 2, 3, 48, 64)).shape[-2:] == (48, 64)
    validate(cfg, "train")


def test_the_check_builds_nothing_real():
    """On the meta device: D-Flow at 4K checks in well under a second of work and no memory."""
    started = time.process_time()
    validate(composed(["data.width=3840", "data.height=2160"]), "train")
    assert time.process_time() - started < 30  # a real forward at 4K on CPU would take minutes


# -- the command line ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("override", "says"),
    [
        ("data.clip_lenn=3", "data.clip_lenn: no such key in data; did you mean clip_len? (+data.clip_lenn=3 adds"),
        ("model=dflow_smal", "model=dflow_smal: no such model config; did you mean dflow_small? options: "),
        ("trainer.max_epochs=1,2", "trainer.max_epochs=1,2: a comma-separated value is a sweep"),
        ("data.clip_len=[", "data.clip_len=[: not a valid override"),
        ("optim.lr=-1", "optim.lr: -1 is not allowed; it must be a number > 0"),
        ("+data.clip_lenn=3", "data.clip_lenn: data=spl takes no such key; did you mean data.clip_len?"),
    ],
)
def test_the_command_line_fails_in_one_line(tmp_path, override, says):
    result = train_in(tmp_path, "debug=smoke", override)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "HYDRA_FULL_ERROR" not in result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert lines[-1].startswith("dflow.train: " + says), result.stderr[-2000:]
    assert not (tmp_path / "logs").exists()  # a refused command leaves no run folder


def test_a_combined_loss_term_with_an_unknown_name_fails_in_one_line(tmp_path):
    """A term's loss name is checked as a plain loss's is: one line, the closest name, exit code 2."""
    result = train_in(tmp_path, "debug=smoke", "loss=dice_focal", "loss.terms.1.name=focall")
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "HYDRA_FULL_ERROR" not in result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert lines[-1].startswith("dflow.train: unknown loss 'focall'; known: bce, combined, dice, focal"), lines[-1]
    assert lines[-1].endswith("Did you mean 'focal'?"), lines[-1]


# -- random overrides ------------------------------------------------------------------------------


def leaf_keys() -> list[str]:
    cfg = OmegaConf.to_container(composed(["debug=smoke"]), resolve=False)
    keys: list[str] = []

    def walk(prefix: str, node) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif not prefix.startswith("paths"):
            keys.append(prefix)

    walk("", cfg)
    return keys


KEYS = leaf_keys()
GROUPS = {
    "model": ["dflow", "dflow_small", "dflow_fast", "fastscnn", "dflow_smal", "fcn"],
    "loss": ["bce", "focal", "dice", "focall"],
    "optim": ["adam", "sgd", "adamw", "rmsprop"],
    "cell": ["convmgu", "convlstm", "conv3d", "convgru", "gru"],
}
plain_text = st.text(alphabet=string.ascii_letters + string.digits + "_-", min_size=0, max_size=6)
values = st.one_of(
    st.integers(-3, 1000).map(str),
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(lambda f: repr(float(f))),
    st.booleans().map(lambda b: str(b).lower()),
    st.just("null"),
    plain_text.map(lambda t: f"'{t}'"),
    st.lists(st.integers(-2, 64), max_size=3).map(lambda xs: "[" + ",".join(map(str, xs)) + "]"),
)


def typo(key: str, draw) -> str:
    cut = draw(st.integers(0, len(key) - 1))
    return key[:cut] + draw(st.sampled_from("aeiouxz_")) + key[cut + 1 :]


@st.composite
def overrides(draw):
    chosen = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["value", "value", "group", "typo", "new"]))
        if kind == "group":
            group = draw(st.sampled_from(sorted(GROUPS)))
            chosen.append(f"{group}={draw(st.sampled_from(GROUPS[group]))}")
            continue
        key = draw(st.sampled_from(KEYS))
        if kind == "typo":
            key = typo(key, draw)
        prefix = "+" if kind in ("typo", "new") else ""
        if kind == "new":
            key = f"{key.rpartition('.')[0] or 'data'}.{draw(plain_text.filter(bool))}"
        chosen.append(f"{prefix}{key}={draw(values)}")
    return chosen


def key_of(override: str) -> str:
    return override.lstrip("+~").split("=", 1)[0]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(overrides())
@example(["model.cell.name=[]"])  # a list where a registry name goes: once a TypeError
@example(["+data.augment.hflipp=0.5", "trainer.devices=2"])
def test_random_overrides_either_pass_or_fail_in_one_line_naming_a_key(chosen):
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(config_dir())):
            compose("train", overrides=["debug=smoke", *chosen], return_hydra_config=True)
    except Exception as err:  # Hydra refused it: our one line for it names the override
        message = explain("train", ["debug=smoke", *chosen], err)
        assert "\n" not in message
        assert any(key_of(o) in message or o in message for o in chosen), (chosen, message)
        return
    try:
        validate(composed(["debug=smoke", *chosen]), "train")
    except ConfigError as err:
        message = str(err)
        assert "\n" not in message and err.key, message
        touched = {key_of(o).split(".")[0] for o in chosen} | {"data"}  # cross-checks land on data
        assert err.key.split(".")[0].split("=")[0] in touched, (chosen, message)


@st.composite
def buildable(draw):
    """Overrides of what decides whether the model builds and trains: sizes, widths, the loss."""
    return [
        f"model={draw(st.sampled_from(['dflow', 'dflow_small', 'dflow_fast', 'fastscnn']))}",
        f"cell={draw(st.sampled_from(['convmgu', 'convlstm', 'conv3d']))}",
        f"loss={draw(st.sampled_from(['bce', 'focal', 'dice']))}",
        f"optim={draw(st.sampled_from(sorted(OPTIMIZERS)))}",
        f"data.clip_len={draw(st.integers(-1, 4))}",
        f"data.width={draw(st.integers(-2, 40))}",
        f"data.height={draw(st.integers(-2, 40))}",
        f"data.batch_size={draw(st.integers(0, 3))}",
        f"++model.kernel_size={draw(st.integers(0, 5))}",
    ]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(buildable())
def test_whatever_passes_validation_builds_and_trains_a_step(chosen):
    cfg = composed(["debug=smoke", *chosen])
    try:
        validate(cfg, "train")
    except ConfigError:
        return
    data = plain(cfg.data)
    task = SegmentationTask(model=plain(cfg.model), loss=plain(cfg.loss), optim=plain(cfg.optim))
    clip = torch.rand(data["batch_size"], data["clip_len"], 3, data["height"], data["width"])
    mask = (clip[:, -1, :1] > 0.5).float()
    task.train()
    loss = task.loss_fn(task(clip), mask)
    loss.backward()
    optim = dict(plain(cfg.optim))
    name = optim.pop("name")
    optim.pop("scheduler", None)
    OPTIMIZERS[name](task.parameters(), **optim).step()
    assert torch.isfinite(loss)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["model=dflow", "cell=convlstm", "+model.cell.kernel_size=5"],
            "model=dflow gives each cell its kernel_size; set model.kernel_size",
        ),
        (
            ["model=context_flow", "+model.cell.hidden_channels=8"],
            "model=context_flow gives each cell its hidden_channels; the model's widths set it",
        ),
    ],
)
def test_a_cell_key_the_model_gives_names_the_model_key(overrides, message):
    # DFlow and ContextFlow build each cell with their own kernel_size and widths
    err = error_of(["debug=smoke", *overrides])
    assert err.key == overrides[-1].lstrip("+").split("=")[0] and message in str(err)
    # without +, Hydra's config has no such key to override: the command line says the same
    with pytest.raises(SystemExit) as stopped:
        check_command_line("train", ["debug=smoke", *(o.lstrip("+") for o in overrides)], check=check)
    assert str(stopped.value) == f"dflow.train: {err}"


def test_a_mistyped_override_is_reported_before_torch_is_imported(tmp_path):
    """What makes a typo fail in well under a second: the command line is checked with the
    plugins' config folders only, none of their code, torch or Lightning imported."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from dflow.config.overrides import check_command_line\n"
        "try:\n"
        "    check_command_line('train', ['cell=convgruu'])\n"
        "except SystemExit as err:\n"
        "    print(err)\n"
        "print(sorted(m for m in ('torch', 'lightning') if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    message, imported = result.stdout.strip().splitlines()
    # the example plugin's option is listed: its configs were found without importing its code
    assert message.startswith("dflow.train: cell=convgruu: no such cell config; did you mean convgru? options:")
    assert imported == "[]"


@pytest.mark.parametrize(
    ("argv", "start"),
    [
        (
            ["-m", "seed=42,1", "data.clip_lenn=3"],
            "dflow.train: data.clip_lenn: no such key in data; did you mean clip_len?",
        ),
        # the second job's option: each swept value is composed, not only the first
        (["--multirun", "loss=bce,focall"], "dflow.train: loss=focall: no such loss config; did you mean focal?"),
        # the launcher's settings, which Hydra resolves before the first job: trainer=ddp's devices is auto
        (
            ["-m", "launcher=slurm", "trainer=ddp", "seed=1,2"],
            "dflow.train: hydra.launcher.gpus_per_node: While dereferencing interpolation '${trainer.devices}'",
        ),
    ],
)
def test_a_sweep_with_a_mistake_stops_in_one_line_before_its_first_job(argv, start):
    with pytest.raises(SystemExit) as stopped:
        check_command_line("train", argv)
    assert stopped.value.code == 2
    assert str(stopped.value).startswith(start) and "\n" not in str(stopped.value)


@pytest.mark.parametrize("shown", [["--cfg", "job"], ["--cfg=job", "--resolve"], ["-c", "hydra", "-p", "hydra.run"]])
def test_a_mistake_under_cfg_stops_in_the_same_line_as_a_run(shown):
    """`dflow train ... --cfg job` (docs/configuration.md) composes the run's overrides: a typo gets
    the run's one line with the closest key, not Hydra's multi-line report and exit code 1."""
    with pytest.raises(SystemExit) as stopped:
        check_command_line("train", ["data.clip_lenn=3", *shown])
    assert stopped.value.code == 2
    assert str(stopped.value).startswith("dflow.train: data.clip_lenn: no such key in data; did you mean clip_len?")
    check_command_line("train", ["model=dflow_small", *shown])


@pytest.mark.parametrize(
    ("argv", "says"), [(["-m", "--cfg", "job"], "-m and --cfg"), (["--multirun", "-c=job"], "--multirun and -c")]
)
def test_a_sweep_asked_to_print_its_config_says_which_flag_to_drop(argv, says):
    # Hydra takes one of -m and --cfg, and stopped on both with a ValueError traceback
    with pytest.raises(SystemExit) as stopped:
        check_command_line("train", ["seed=1,2", "debug=smoke", *argv])
    assert stopped.value.code == 2
    assert str(stopped.value).startswith(f"dflow.train: {says}: Hydra takes one of them; drop ")


@pytest.mark.parametrize(
    ("wrong", "said", "right"),
    [
        # dflow_small names no recipe: Hydra appends one with + and cannot override an absent default
        (
            ["model=dflow_small", "recipe@_global_=whole_frames"],
            "no recipe@_global_ option is chosen to replace; +recipe@_global_=whole_frames adds one",
            ["model=dflow_small", "+recipe@_global_=whole_frames"],
        ),
        # Hydra's line named no fix: dflow_small chooses no recipe, so ~ has nothing to delete
        (
            ["model=dflow_small", "~recipe@_global_"],
            "no recipe@_global_ option is chosen to delete (the run has none already); drop ~recipe@_global_",
            ["model=context_flow", "~recipe@_global_"],
        ),
        # context_flow names a recipe: + cannot add a second; Hydra's line advised a defaults-list `override`
        (
            ["model=context_flow", "+recipe@_global_=whole_frames_half"],
            "an option is chosen already; recipe@_global_=whole_frames_half replaces it",
            ["model=context_flow", "recipe@_global_=whole_frames_half"],
        ),
    ],
)
def test_a_group_the_config_does_or_does_not_choose_says_how_to_change_it(wrong, said, right):
    with pytest.raises(SystemExit) as stopped:
        check_command_line("train", wrong)
    assert str(stopped.value) == f"dflow.train: recipe@_global_: {said}"
    check_command_line("train", right)


def test_a_sweep_without_a_mistake_passes_the_check():
    check_command_line("train", ["-m", "loss=bce,focal", "seed=range(3)", "model.hidden_channels=[10,10],[20,20]"])


def test_eval_on_several_processes_is_refused():
    """Under DDP each process of dflow.eval scored its own share (window-mode figures of half the
    split) and both wrote the results folder's files."""
    err = error_of(["debug=smoke", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2"], "eval")
    assert err.key == "trainer.devices" and "dflow.eval scores the split in one process" in str(err), str(err)
