"""A composed config checked before any work: `validate(cfg, command)` raises one line naming the
key, the value and what is allowed.

It refuses keys nothing reads (against the signature of the class each section is given to, with
"did you mean"), values those classes' own `Annotated`/`Literal` hints do not allow, and
combinations that cannot run (a batch the processes cannot share, a resolution the model cannot
take: the model runs once on PyTorch's meta device, which computes shapes only). Registry names
are `dflow.plugins.check_names`' part, which knows where each config came from.
"""

from __future__ import annotations

import traceback
from collections.abc import Mapping, Sequence
from functools import cache
from typing import Annotated, Any, Literal

from omegaconf import DictConfig, OmegaConf

from dflow.config import plain
from dflow.config.schema import NonEmpty, Note, Range, bad_value, check_value, describe, did_you_mean, fits, is_int
from dflow.config.signatures import Signature, alias, signature_of, source_signature
from dflow.deploy.cpu import cuda_missing
from dflow.errors import ConfigError, UnknownKeyError

# the config groups that are top-level sections of a composed train or eval config
SECTIONS = ("data", "model", "loss", "optim", "trainer", "callbacks", "logger", "paths", "task")
# the keys of the `task` section: SegmentationTask's training choices (the others come from elsewhere)
TASK_KEYS = ("supervise", "warmup", "low_res_epochs", "low_res_factor", "low_res_val", "low_res_mode")

# a name a run is known by: Hydra reads label=2024 or run_name=2024 as a number, which names it as well
RUN_NAME = Annotated[str, NonEmpty()] | int | float

# The commands' own top-level keys. Where a class takes the value, its declaration is read instead
# (OWNED_TOP_LEVEL), so the allowed values have one home.
TOP_LEVEL: dict[str, Any] = {
    "seed": Annotated[int, Range(0, 2**32 - 1), Note("the random seed")],
    "compile": bool | Literal["auto"],
    "test": bool,
    "label": RUN_NAME | None,
    "ckpt_path": Annotated[str, NonEmpty()] | None,
    "init": Annotated[str, NonEmpty()] | None,
    "allow_other_data": bool,
    "run_name": RUN_NAME,  # a folder's name
    "task_name": Annotated[str, NonEmpty()],
    "figure_frames": Annotated[int, Range(1)],
    # dflow.eval's deployment engines (dflow.evaluation.engines.parse_engine checks each name)
    "engines": list[Annotated[str, NonEmpty()]] | None,
}
# keys one command's config gives another meaning (dflow.eval's `profile` is the profiler's settings)
COMMAND_TOP_LEVEL: dict[tuple[str, str], Any] = {("summary", "profile"): bool}
OWNED_TOP_LEVEL = {
    "on_nonfinite": "dflow.training.task.NonFinitePolicy",  # SegmentationTask(on_nonfinite=...)
    "allocator": "dflow.training.memory.Allocator",  # dflow.training.memory.use_allocator
    "split": "dflow.data.clips.EvalSplit",  # the held-out splits dflow.eval scores
}

# dflow.eval's own sections, each given whole to the callback that scores with it (dflow.eval.score)
EVAL_SECTIONS = {
    "quality": "dflow.callbacks.quality.SegmentationQuality",
    "streaming": "dflow.callbacks.streaming.StreamingQuality",
    "profile": "dflow.callbacks.profiler.InferenceProfiler",
}

# Lightning declares its Trainer's types; these are the bounds it enforces only once a run has
# started (or not at all), checked here before any work. The precision list is Lightning's own.
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu")
TRAINER_LIMITS: dict[str, Any] = {
    "max_epochs": Annotated[int, Range(1), Note("-1: no limit")] | Literal[-1] | None,
    "max_steps": Annotated[int, Range(1), Note("-1: no limit")] | Literal[-1],
    "accelerator": Literal[ACCELERATORS],
    "num_nodes": Annotated[int, Range(1)],
    "gradient_clip_val": Annotated[float, Range(0)] | None,
    "log_every_n_steps": Annotated[int, Range(1)],
    "accumulate_grad_batches": Annotated[int, Range(1)],
    "check_val_every_n_epoch": Annotated[int, Range(1)] | None,
}
# dflow's own value of trainer.precision, resolved by dflow.training.precision.resolve_precision
OWN_PRECISIONS = ("auto",)


def unknown_key(prefix: str, key: str, known: Sequence[str], owner: str) -> UnknownKeyError:
    hint = did_you_mean(key, known, f"{prefix}.")
    return UnknownKeyError(f"{prefix}.{key}", f"{owner} takes no such key; {hint}its keys: {', '.join(sorted(known))}")


def check_section(
    prefix: str,
    values: Mapping[str, Any],
    signature: Signature | None,
    owner: str,
    ignore: Sequence[str] = (),
    limits: Mapping[str, Any] | None = None,
) -> None:
    """Each key of `values` must be a parameter of `signature` (unless it takes any keyword) and
    fit what the parameter declares (and `limits`, where given)."""
    for key, value in values.items():
        if key in ignore:
            continue
        known = signature is None or key in signature.params or signature.any_keyword
        if not known:
            raise unknown_key(prefix, key, [k for k in signature.params if k not in ignore], owner)
        if limits and key in limits:
            check_value(f"{prefix}.{key}", value, limits[key])
        if signature is not None and key in signature.params:
            check_value(f"{prefix}.{key}", value, signature.params[key])


@cache
def _trainer_signature() -> Signature:
    return signature_of("lightning.pytorch.trainer.trainer.Trainer")


@cache
def _data_module_signature() -> Signature:
    module = source_signature("dflow.data.datamodule.SegmentationDataModule")
    assert module is not None, "the data module's source is part of dflow"
    return module.without("seed")  # seed: the top-level one


def check_task(task: Mapping[str, Any], data: Mapping[str, Any]) -> None:
    """task.supervise and task.warmup, as SegmentationTask declares them; a warm-up that leaves a
    window clip no supervised frame is refused."""
    signature = source_signature("dflow.training.task.SegmentationTask")
    assert signature is not None, "the task's source is part of dflow"
    allowed = Signature({k: signature.params[k] for k in TASK_KEYS}, any_keyword=False)
    check_section("task", task, allowed, "the training task (dflow.training.task.SegmentationTask)")
    # the warm-up is counted in training clips: data.train_clip_len frames where set
    key = "train_clip_len" if data.get("train_clip_len") is not None else "clip_len"
    warmup, clip_len = task.get("warmup", 0), data.get(key)
    # a window clip's frames are at positions 0..clip_len-1 (its last, all supervise=last scores, too)
    windows = data.get("train_batches", "windows") == "windows"
    if windows and is_int(warmup) and is_int(clip_len) and warmup >= clip_len:
        raise bad_value(
            "task.warmup",
            warmup,
            f"fewer than data.{key}={clip_len} frames, or no frame of a window clip is supervised "
            "(data.train_batches=streams counts the warm-up from each sequence's start instead)",
        )


def check_data(data: Mapping[str, Any]) -> None:
    from dflow.registry import DATASETS  # its first lookup registers the built-ins (dflow.plugins)

    name = data.get("name", "spl")
    signature = _data_module_signature()
    if name in DATASETS:
        dataset = Signature.of(DATASETS.get(name), skip=("split",))
        signature = Signature({**dataset.params, **signature.params}, dataset.any_keyword)
    else:
        signature = Signature(signature.params, True)  # check_names reports the unknown data set
    check_section("data", data, signature, f"data={name}", ignore=("augment", "synthetic"))
    if data.get("val_fraction", 0) + data.get("test_fraction", 0) >= 1:
        raise ConfigError(
            "data.val_fraction",
            f"data.val_fraction + data.test_fraction = {data['val_fraction'] + data['test_fraction']} "
            "leaves nothing to train on; their sum must be < 1",
        )
    augment = data.get("augment")
    if isinstance(augment, Mapping):
        from dflow.data.augment import ClipAugment

        check_section("data.augment", augment, Signature.of(ClipAugment), "the augmentation")
        try:
            ClipAugment(**augment)
        except ValueError as err:
            raise ConfigError("data." + str(err).split(" ", 1)[0], str(err).split(" ", 1)[1]) from None
    elif augment not in (None, True, False):
        raise bad_value("data.augment", augment, "true, false or a mapping of augmentation settings")
    synthetic = data.get("synthetic")
    if synthetic is not None and not isinstance(synthetic, Mapping):
        raise bad_value("data.synthetic", synthetic, "a mapping of the synthetic data set's settings")


def check_model(model: Mapping[str, Any], to_train: bool = False) -> None:
    from dflow.cells.base import MODEL_GIVEN, untaken_arguments
    from dflow.models.build import takes_argument
    from dflow.registry import CELLS, MODELS

    name = model.get("name")
    if name not in MODELS:
        return  # check_names says what is known
    builder = MODELS.get(name)
    if to_train and not builder.trainable:
        raise ConfigError(
            "model",
            f"model={name} is eval-only (it has nothing to train); evaluate it with: python -m dflow.eval model={name}",
        )
    check_section("model", model, Signature.of(builder), f"model={name}", ignore=("name", "cell"))
    cell = model.get("cell")
    if isinstance(cell, Mapping) and takes_argument(builder, "cell") and cell.get("name") in CELLS:
        key = next((k for k in cell if k in MODEL_GIVEN), None)
        if key is not None:
            fix = f"set model.{key}" if key in Signature.of(builder).params else "the model's widths set it"
            raise ConfigError(f"model.cell.{key}", f"model={name} gives each cell its {key}; {fix}")
        problem = untaken_arguments(CELLS.get(cell["name"]))
        if problem:
            raise ConfigError("model.cell", f"cell={cell['name']} cannot be built by model={name}: {problem}")
        signature = Signature.of(CELLS.get(cell["name"]), skip=MODEL_GIVEN)
        check_section("model.cell", cell, signature, f"cell={cell['name']}", ignore=("name",))


def check_loss(loss: Mapping[str, Any]) -> None:
    from dflow.losses._reduce import OneValue
    from dflow.losses.combined import SHARED, TERM_KEYS, CombinedLoss
    from dflow.registry import LOSSES

    name = loss.get("name")
    if name not in LOSSES:
        return  # check_names says what is known
    check_section("loss", loss, Signature.of(LOSSES.get(name)), f"loss={name}", ignore=("name",))
    if "reduction" in loss:  # the task steps on and logs one value per batch
        check_value(
            "loss.reduction", loss["reduction"], Annotated[OneValue, Note("training needs one value per batch")]
        )
    if LOSSES.get(name) is not CombinedLoss:
        return
    for i, term in enumerate(loss.get("terms") or []):  # each a loss config of its own, as a plain loss is
        where = f"loss.terms.{i}"
        if "name" not in term:
            raise ConfigError(where, "names no loss; give it name: dice, focal, bce, ...")
        if term["name"] == "combined":
            raise ConfigError(f"{where}.name", "a term cannot itself be combined; list its terms in loss.terms instead")
        if term["name"] in LOSSES:  # else check_names says what is known
            own = Signature.of(LOSSES.get(term["name"]), skip=SHARED)
            signature = Signature({**TERM_KEYS, **own.params}, own.any_keyword)
            check_section(where, term, signature, f"the {term['name']} term of loss={name}")


def check_optim(optim: Mapping[str, Any]) -> None:
    from dflow.training.optimizers import OPTIM_KEYS, OPTIMIZERS

    name = optim.get("name")
    if name not in OPTIMIZERS:
        raise bad_value("optim.name", name, f"one of {', '.join(OPTIMIZERS)}")
    signature = Signature.of(OPTIMIZERS[name], skip=("params",))
    check_section("optim", optim, signature, f"optim={name}", ignore=("name", "scheduler"), limits=OPTIM_KEYS)
    if "scheduler" in optim:  # dflow's key, not the optimiser's
        check_value("optim.scheduler", optim["scheduler"], OPTIM_KEYS["scheduler"])


def _check_devices(devices: Any) -> None:
    if devices == "auto" or devices == -1:
        return
    if is_int(devices):
        ok = devices >= 1
    elif isinstance(devices, str):
        ok = all(part.strip().lstrip("-").isdigit() for part in devices.split(",") if part.strip())
    else:
        ok = isinstance(devices, Sequence) and len(devices) > 0 and all(is_int(x) and x >= 0 for x in devices)
    if not ok:
        allowed = "auto, a number of devices >= 1 (-1: all), or a list of device indices"
        raise bad_value("trainer.devices", devices, allowed)


def check_trainer(trainer: Mapping[str, Any]) -> None:
    for key in ("callbacks", "logger", "plugins", "use_distributed_sampler"):  # dflow.train passes these itself
        if key in trainer:
            raise ConfigError(f"trainer.{key}", f"is set by dflow.train; use the {key} config group instead")
    signature = _trainer_signature()
    precision, lightning_hint = trainer.get("precision"), signature.params.get("precision", Any)
    if "precision" in trainer and precision not in OWN_PRECISIONS and not fits(precision, lightning_hint):
        lightning = describe(lightning_hint).removeprefix("one of ")
        raise bad_value("trainer.precision", precision, f"one of {', '.join(OWN_PRECISIONS)}, {lightning}")
    if "devices" in trainer:
        _check_devices(trainer["devices"])
    rest = {k: v for k, v in trainer.items() if k not in ("precision", "devices")}  # both checked above
    check_section("trainer", rest, signature, "lightning.Trainer", limits=TRAINER_LIMITS)
    accelerator = str(trainer.get("accelerator", "auto"))
    if cuda_missing(accelerator):
        raise ConfigError(
            "trainer.accelerator",
            f"{accelerator} asks for a CUDA GPU and none is visible; use trainer=cpu (or trainer.accelerator=auto)",
        )


def check_targets(section: str, entries: Mapping[str, Any] | None) -> None:
    """callbacks.* and logger.*: each a mapping with an importable `_target_` that takes its keys."""
    for name, entry in (entries or {}).items():
        if entry is None:
            continue
        where = f"{section}.{name}"
        if not isinstance(entry, Mapping) or "_target_" not in entry:
            raise bad_value(where, entry, "a mapping with a _target_ (the class to build), or null to drop it")
        target = str(entry["_target_"])
        try:
            signature = signature_of(target)
        except ConfigError as err:
            raise ConfigError(f"{where}._target_", str(err).split(": ", 1)[1]) from None
        check_section(where, entry, signature, target, ignore=("_target_",))


def check_monitors(entries: Mapping[str, Any] | None) -> None:
    """A checkpoint chosen by a streaming metric needs the callback that logs it."""
    from dflow.callbacks.streaming import StreamingQuality

    targets = {"dflow.callbacks.streaming.StreamingQuality", "dflow.callbacks.StreamingQuality"}
    entries = {k: v for k, v in (entries or {}).items() if isinstance(v, Mapping)}
    if any(str(entry.get("_target_")) in targets for entry in entries.values()):
        return
    for name, entry in entries.items():
        monitor = entry.get("monitor")
        if isinstance(monitor, str) and monitor.endswith(("_stream", "_stream_first", "_stream_last")):
            raise ConfigError(
                f"callbacks.{name}.monitor",
                f"{monitor} is logged by {StreamingQuality.__module__}.StreamingQuality (callbacks.streaming), "
                "which this config leaves out; keep callbacks.streaming or monitor val/dice",
            )


def trainer_processes(trainer: Mapping[str, Any]) -> tuple[int, Any, int]:
    """(processes, trainer.devices, trainer.num_nodes) of a trainer config; auto or a device list is
    counted by Lightning at run time (1 here; the data module checks it then)."""
    devices, nodes = trainer.get("devices", 1), trainer.get("num_nodes", 1) or 1
    return (devices * nodes if is_int(devices) and devices >= 1 else 1), devices, nodes


def check_processes(data: Mapping[str, Any], model: Mapping[str, Any], trainer: Mapping[str, Any]) -> None:
    """The training batch must be shared evenly among the DDP processes, and each share must be
    one the model can train on."""
    from dflow.registry import MODELS

    processes, devices, nodes = trainer_processes(trainer)
    batch_size = data.get("batch_size", 1)
    if batch_size % processes:
        raise ConfigError(
            "data.batch_size",
            f"{batch_size} clips per step cannot be shared among {processes} processes "
            f"(trainer.devices={devices} x trainer.num_nodes={nodes}); make it a multiple of {processes}",
        )
    minimum = MODELS.get(model["name"]).min_train_batch if model.get("name") in MODELS else 1
    if batch_size // processes < minimum:
        raise ConfigError(
            "data.batch_size",
            f"{batch_size} over {processes} process(es) gives each {batch_size // processes} clip(s); "
            f"model={model['name']} trains on at least {minimum} per process; raise data.batch_size",
        )


def check_input_size(model: Mapping[str, Any], data: Mapping[str, Any]) -> None:
    """Run the model once at the data's size on the meta device (shapes only, no memory, no
    compute): a size the model cannot take fails here rather than after the data are loaded."""
    import torch

    from dflow.models import build_model
    from dflow.registry import MODELS

    if model.get("name") not in MODELS or not MODELS.get(model["name"]).trainable:
        return
    width, height, clip_len = data.get("width"), data.get("height"), data.get("clip_len")
    try:
        with torch.device("meta"):
            # .to: buffers copied from CPU constants (colour matrices) go to meta too
            net = build_model(**model).to("meta").eval()
    except (ValueError, TypeError) as err:
        raise ConfigError("model", f"model={model['name']} cannot be built: {err}") from None
    except Exception:  # an op without a meta kernel: the check cannot tell, training will
        return
    try:
        with torch.no_grad():
            logits = net(torch.empty(1, clip_len, 3, height, width, device="meta"))
    except Exception as err:
        # what the meta device cannot do (an op without a meta kernel, .item()): the check cannot tell, training will
        if "meta" in str(err).lower():
            return
        if isinstance(err, NotImplementedError):
            missing = str(err) or f"{traceback.extract_tb(err.__traceback__)[-1].name}() is not implemented"
            raise ConfigError(
                "model",
                f"model={model['name']} cannot run a clip: {missing}; "
                "define it (a RecurrentModel needs init_state, step)",
            ) from None
        raise ConfigError(
            "data.width",
            f"model={model['name']} cannot take {width}x{height} frames (data.width x data.height): "
            f"{str(err).splitlines()[0][:160]}",
        ) from None
    if tuple(logits.shape[-2:]) != (height, width):
        raise ConfigError(
            "data.width",
            f"model={model['name']} turns {width}x{height} frames into {logits.shape[-1]}x{logits.shape[-2]} masks; "
            "choose a size it keeps (see its config)",
        )


def top_level_keys(command: str) -> set[str]:
    """The keys a command's primary config defines, the training config's (which the `_global_`
    experiment and debug configs set for every command), and the config groups' sections."""
    from dflow.config import config_dir

    keys = set(SECTIONS)
    for name in {command, "train"}:
        keys |= {str(k) for k in OmegaConf.load(config_dir() / f"{name}.yaml") if k != "defaults"}
    return keys


NAMED = (("model", "name"), ("model.cell", "name"), ("loss", "name"), ("data", "name"), ("optim", "name"))


def check_names_are_names(values: Mapping[str, Any]) -> None:
    """Registry names must be strings before anything looks them up."""
    for section, key in NAMED:
        node: Any = values
        for part in section.split("."):
            node = node.get(part) if isinstance(node, Mapping) else None
        if isinstance(node, Mapping) and key in node and not (isinstance(node[key], str) and node[key]):
            raise bad_value(f"{section}.{key}", node[key], "a name (a string)")
    colours = values["model"].get("colours") if isinstance(values.get("model"), Mapping) else None
    if isinstance(colours, Sequence) and not isinstance(colours, str):
        for colour in colours:
            if not (isinstance(colour, str) and colour):
                raise bad_value("model.colours", colours, "a non-empty list of colour names (strings)")


def validate(cfg: DictConfig | Mapping[str, Any], command: str = "train") -> None:
    """Raise ConfigError for the first key of the composed config that cannot work."""
    try:
        values = plain(cfg)
    except Exception as err:  # an interpolation that points nowhere
        raise ConfigError("", f"the config does not resolve: {str(err).splitlines()[0]}") from None
    known = top_level_keys(command)
    for key, value in values.items():
        if key not in known:
            nested = [f"{s}.{key}" for s in SECTIONS if isinstance(values.get(s), Mapping) and key in values[s]]
            hint = did_you_mean(key, known) or (f"did you mean {nested[0]}? " if nested else "")
            raise UnknownKeyError(key, f"dflow.{command} has no such key; {hint}its keys: {', '.join(sorted(known))}")
        if (command, key) in COMMAND_TOP_LEVEL:
            check_value(key, value, COMMAND_TOP_LEVEL[command, key])
        elif key in TOP_LEVEL:
            check_value(key, value, TOP_LEVEL[key])
        elif key in OWNED_TOP_LEVEL:
            check_value(key, value, alias(OWNED_TOP_LEVEL[key]))
    for section in SECTIONS:
        if section in values and values[section] is not None and not isinstance(values[section], Mapping):
            raise bad_value(section, values[section], f"a mapping (choose a {section}= config)")
    check_names_are_names(values)
    data, model = values.get("data") or {}, values.get("model") or {}
    trainer = values.get("trainer") or {}
    if data:
        check_data(data)
    if model:
        check_model(model, to_train=command == "train")
    if values.get("loss"):
        check_loss(values["loss"])
    if values.get("optim"):
        check_optim(values["optim"])
    if values.get("task"):
        check_task(values["task"], data)
    if trainer:
        check_trainer(trainer)
    processes, devices, nodes = trainer_processes(trainer or {})
    if command == "eval" and processes > 1:
        # each process would write its own share's figures and files into the one results folder
        raise ConfigError(
            "trainer.devices",
            f"{processes} processes (trainer.devices={devices} x trainer.num_nodes={nodes}): dflow.eval scores "
            "the split in one process; set trainer.devices=1 (or drop trainer=ddp)",
        )
    check_targets("callbacks", values.get("callbacks"))
    check_targets("logger", values.get("logger"))
    for section, target in EVAL_SECTIONS.items() if command == "eval" else ():
        settings = values.get(section) or {}
        if not isinstance(settings, Mapping):
            raise bad_value(section, settings, f"a mapping of {target}'s settings (say {section}.<key>=...)")
        check_section(section, settings, signature_of(target), target)
    check_monitors(values.get("callbacks"))
    if data and model and trainer:
        check_processes(data, model, trainer)
    if data and model and all(is_int(data.get(k)) for k in ("width", "height", "clip_len")):
        check_input_size(model, data)
