"""Checking a composed config before any work is done.

`validate(cfg, command)` raises a one-line `ConfigError` naming the key, the value and what is
allowed, for:

- keys nothing reads: a top-level key the command does not know, or a key of `data`, `model`,
  `model.cell`, `loss`, `optim`, `trainer`, `callbacks.*` or `logger.*` that the class it is
  given to does not take (the class is the registered model, cell, loss or data set, the
  optimiser, `lightning.Trainer`, or a callback's `_target_`), with "did you mean";
- values of the wrong type, against those classes' annotations;
- impossible values: `clip_len: 0`, a negative learning rate, a batch that the processes cannot
  share, a GPU accelerator without a GPU, a resolution the model cannot take (the model is run
  once at the data's size on PyTorch's meta device, which computes shapes only).

Registry names (model, cell, colours, loss, data set) are checked by `dflow.plugins.check_names`,
which knows where each config came from.
"""

from __future__ import annotations

import ast
import difflib
import importlib
import importlib.util
import inspect
import sys
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from dflow.errors import ConfigError

# the config groups that are top-level sections of a composed train or eval config
SECTIONS = ("data", "model", "loss", "optim", "trainer", "callbacks", "logger", "paths")
PRECISIONS = ("auto", "64-true", "64", "32-true", "32", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "16", "bf16")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu")


# -- rules ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rule:
    """A check on one value and, for the message, what values it allows."""

    check: Callable[[Any], bool]
    allowed: str

    def __call__(self, value: Any) -> bool:
        try:
            return bool(self.check(value))
        except (TypeError, ValueError):
            return False


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and value == value  # not NaN


def _bounds(minimum: float | None, maximum: float | None, above: float | None) -> str:
    parts = []
    if above is not None:
        parts.append(f"> {above}")
    if minimum is not None:
        parts.append(f">= {minimum}")
    if maximum is not None:
        parts.append(f"<= {maximum}")
    return " and ".join(parts)


def integer(minimum: int | None = None, maximum: int | None = None, optional: bool = False, what: str = "") -> Rule:
    def check(v: Any) -> bool:
        if v is None:
            return optional
        return _is_int(v) and (minimum is None or v >= minimum) and (maximum is None or v <= maximum)

    bounds = _bounds(minimum, maximum, None)
    allowed = f"an integer{' ' + bounds if bounds else ''}{' or null' if optional else ''}"
    return Rule(check, allowed + (f" ({what})" if what else ""))


def number(
    minimum: float | None = None,
    maximum: float | None = None,
    above: float | None = None,
    below: float | None = None,
    optional: bool = False,
    what: str = "",
) -> Rule:
    def check(v: Any) -> bool:
        if v is None:
            return optional
        return (
            _is_number(v)
            and abs(v) != float("inf")
            and (minimum is None or v >= minimum)
            and (maximum is None or v <= maximum)
            and (above is None or v > above)
            and (below is None or v < below)
        )

    bounds = _bounds(minimum, maximum, above) + (f" and < {below}" if below is not None else "")
    allowed = f"a number{' ' + bounds.strip(' and') if bounds else ''}{' or null' if optional else ''}"
    return Rule(check, allowed + (f" ({what})" if what else ""))


def choice(*values: Any, optional: bool = False) -> Rule:
    shown = ", ".join(str(v) for v in values) + (", null" if optional else "")
    return Rule(lambda v: (v is None and optional) or (v is not None and v in values), f"one of {shown}")


def boolean(optional: bool = False) -> Rule:
    return Rule(lambda v: isinstance(v, bool) or (v is None and optional), "true or false")


def text(optional: bool = False) -> Rule:
    return Rule(lambda v: (isinstance(v, str) and v != "") or (v is None and optional), "a string")


def int_list(minimum: int = 1, what: str = "") -> Rule:
    return Rule(
        lambda v: (
            isinstance(v, Sequence)
            and not isinstance(v, str)
            and len(v) > 0
            and all(_is_int(x) and x >= minimum for x in v)
        ),
        f"a non-empty list of integers >= {minimum}" + (f" ({what})" if what else ""),
    )


def odd(minimum: int = 1, what: str = "") -> Rule:
    return Rule(
        lambda v: _is_int(v) and v >= minimum and v % 2 == 1,
        f"an odd integer >= {minimum}" + (f" ({what})" if what else ""),
    )


def devices_rule() -> Rule:
    def check(v: Any) -> bool:
        if v == "auto" or v == -1:
            return True
        if _is_int(v):
            return v >= 1
        if isinstance(v, str):
            return all(part.strip().lstrip("-").isdigit() for part in v.split(",") if part.strip())
        return isinstance(v, Sequence) and len(v) > 0 and all(_is_int(x) and x >= 0 for x in v)

    return Rule(check, "auto, a number of devices >= 1 (-1: all), or a list of device indices")


TOP_RULES: dict[str, Rule] = {
    "seed": integer(0, 2**32 - 1, what="the random seed"),
    "compile": boolean(),
    "test": boolean(),
    "label": text(optional=True),
    "ckpt_path": text(optional=True),
    # a folder name: Hydra reads run_name=2024 as a number, which names a folder as well
    "run_name": Rule(lambda v: (isinstance(v, str) and v != "") or _is_int(v) or isinstance(v, float), "a name"),
    "task_name": text(),
    "on_nonfinite": choice("stop", "skip"),
    "split": choice("val", "test"),
    "figure_frames": integer(1),
}

# The tables whose allowed values live in modules that import torch are built on first use, so
# that importing this module (dflow.train does, before the command line is checked) stays light.


@cache
def data_rules() -> dict[str, Rule]:
    from dflow.data.clips import BAD_SAMPLE_POLICIES, CACHE_MODES

    return {
        "name": text(),
        "clip_len": integer(1, what="frames per clip"),
        "width": integer(1, what="pixels"),
        "height": integer(1, what="pixels"),
        "batch_size": integer(1, what="clips per optimiser step"),
        "eval_batch_size": integer(1, optional=True),
        "num_workers": integer(0),
        "clip_stride": integer(1, what="frames between clip ends"),
        "eval_clip_stride": integer(1, optional=True),
        "val_fraction": number(0, below=1),
        "test_fraction": number(0, below=1),
        "split_seed": integer(0),
        "on_bad_sample": choice(*BAD_SAMPLE_POLICIES),
        "cache": choice(*CACHE_MODES),
        "root": text(optional=True),
        "cache_dir": text(),
        "max_frames": integer(1, optional=True),
    }


@cache
def optim_rules() -> dict[str, Rule]:
    from dflow.training.optimizers import SCHEDULERS

    return {
        "lr": number(above=0, what="the learning rate"),
        "weight_decay": number(0),
        "momentum": number(0, 1),
        "scheduler": choice(*SCHEDULERS, optional=True),
    }


@cache
def loss_rules() -> dict[str, Rule]:
    from dflow.losses._reduce import REDUCTIONS

    return {
        "from_logits": boolean(),
        "reduction": choice(*REDUCTIONS),
        "alpha": number(0, 1),
        "gamma": number(0),
        "smooth": number(0),
        "pos_weight": number(above=0, optional=True),
    }


MODEL_RULES: dict[str, Rule] = {
    "hidden_channels": int_list(1, what="channels per cell"),
    "kernel_size": odd(1, what="keeps the frame size"),
    "decoder_kernel_size": odd(1, what="keeps the frame size"),
    "stem_stride": integer(1),
    "stem_channels": integer(1),
    "colours": Rule(
        lambda v: isinstance(v, Sequence) and not isinstance(v, str) and len(v) > 0, "a non-empty list of colour names"
    ),
}

TRAINER_RULES: dict[str, Rule] = {
    "max_epochs": Rule(lambda v: v is None or (_is_int(v) and (v >= 1 or v == -1)), "an integer >= 1 (-1: no limit)"),
    "max_steps": Rule(lambda v: _is_int(v) and (v >= 1 or v == -1), "an integer >= 1 (-1: no limit)"),
    "precision": Rule(lambda v: str(v) in PRECISIONS, f"one of {', '.join(PRECISIONS)}"),
    "accelerator": choice(*ACCELERATORS),
    "devices": devices_rule(),
    "num_nodes": integer(1),
    "gradient_clip_val": number(0, optional=True),
    "log_every_n_steps": integer(1),
    "accumulate_grad_batches": integer(1),
    "check_val_every_n_epoch": integer(1, optional=True),
    "deterministic": Rule(lambda v: v is None or isinstance(v, bool) or v == "warn", "true, false or warn"),
}

CALLBACK_RULES: dict[str, dict[str, Rule]] = {
    "dflow.callbacks.SegmentationQuality": {"sample_size": integer(2), "seed": integer(0)},
    "dflow.callbacks.InferenceProfiler": {"frames": integer(1), "warmup": integer(0)},
    "dflow.callbacks.PredictionImages": {"clips": integer(0)},
}


# -- types from annotations --------------------------------------------------------------------


def fits(value: Any, hint: Any) -> bool:
    """Whether a config value can be given to a parameter annotated `hint` (unknown hints fit)."""
    if hint is Any or hint is inspect.Parameter.empty:
        return True
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(fits(value, arg) for arg in typing.get_args(hint))
    if hint is None or hint is type(None):
        return value is None
    if origin is typing.Literal:
        return value in typing.get_args(hint)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return _is_int(value)
    if hint is float:
        return _is_number(value)
    if hint is str:
        return isinstance(value, str)
    if hint in (Path, Path | str):
        return isinstance(value, str | Path)
    if origin in (list, tuple, Sequence, typing.Sequence) or hint in (list, tuple):
        if isinstance(value, str) or not isinstance(value, Sequence):
            return False
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return all(fits(v, args[0]) for v in value) if len(args) == 1 or (origin is tuple and args) else True
    if origin in (dict, Mapping, typing.Mapping) or hint is dict:
        return isinstance(value, Mapping)
    return True


def _type_name(hint: Any) -> str:
    text_ = str(hint).replace("typing.", "").replace("collections.abc.", "")
    return getattr(hint, "__name__", text_) if typing.get_origin(hint) is None else text_


@dataclass
class Signature:
    """What a class or function takes: parameter names with their annotations, and whether it
    takes any keyword (**kwargs)."""

    params: dict[str, Any]
    any_keyword: bool

    @classmethod
    def of(cls, target: Any, skip: Sequence[str] = ()) -> Signature:
        init = target.__init__ if inspect.isclass(target) else target
        try:
            hints = typing.get_type_hints(init)
        except Exception:  # an annotation that does not resolve: check names, not types
            hints = {}
        params: dict[str, Any] = {}
        any_keyword = False
        for name, parameter in inspect.signature(target).parameters.items():
            if parameter.kind is inspect.Parameter.VAR_KEYWORD:
                any_keyword = True
            elif parameter.kind is not inspect.Parameter.VAR_POSITIONAL and name not in skip:
                params[name] = hints.get(name, inspect.Parameter.empty)
        return cls(params, any_keyword)

    def merged(self, other: Signature) -> Signature:
        return Signature({**other.params, **self.params}, other.any_keyword)


# names an annotation read from source may use; anything else counts as "any type"
_ANNOTATION_NAMES: dict[str, Any] = {
    "int": int,
    "float": float,
    "str": str,
    "bool": bool,
    "dict": dict,
    "list": list,
    "tuple": tuple,
    "None": None,
    "Any": Any,
    "Path": Path,
    "Sequence": Sequence,
    "Mapping": Mapping,
    "Optional": typing.Optional,
    "Union": typing.Union,
    "Literal": typing.Literal,
}


def _annotation(node: ast.expr | None) -> Any:
    if node is None:
        return inspect.Parameter.empty
    try:
        code = compile(ast.Expression(body=node), "<annotation>", "eval")
        return eval(code, {"__builtins__": {}}, dict(_ANNOTATION_NAMES))  # names above only
    except Exception:
        return Any


def _module_file(module_name: str) -> Path | None:
    """The source file of a module, found without importing it or its packages (importing
    Lightning alone takes seconds; a typo in a config should fail faster than that)."""
    if module_name in sys.modules:
        return Path(getattr(sys.modules[module_name], "__file__", "") or "") or None
    top, *rest = module_name.split(".")
    spec = importlib.util.find_spec(top)
    if spec is None:
        return None
    if not rest:
        return Path(spec.origin) if spec.origin else None
    folder = Path(next(iter(spec.submodule_search_locations or []), ""))
    *packages, last = rest
    for part in packages:
        folder = folder / part
    for candidate in (folder / f"{last}.py", folder / last / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def source_signature(target: str, depth: int = 0) -> Signature | None:
    """The parameters of the class or function `target` ("package.module.Name"), read from its
    source: the class's own __init__, a re-export followed to where it is defined. None when the
    source does not tell (no file, no __init__ of its own): then it is imported instead."""
    module_name, _, name = target.rpartition(".")
    path = _module_file(module_name) if module_name else None
    if path is None or path.suffix != ".py" or depth > 4:
        return None
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        function = None
        if isinstance(node, ast.ClassDef) and node.name == name:
            function = next(
                (n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == "__init__"),
                None,
            )
            if function is None:
                return None
        elif isinstance(node, ast.FunctionDef) and node.name == name:
            function = node
        if function is not None:
            args = function.args
            positional = args.posonlyargs + args.args + args.kwonlyargs
            params = {a.arg: _annotation(a.annotation) for a in positional if a.arg not in ("self", "cls")}
            return Signature(params, args.kwarg is not None)
        if isinstance(node, ast.ImportFrom) and any((a.asname or a.name) == name for a in node.names):
            original = next(a.name for a in node.names if (a.asname or a.name) == name)
            package = module_name if path.name == "__init__.py" else module_name.rpartition(".")[0]
            source = node.module or ""
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            return source_signature(f"{source}.{original}", depth + 1)
    return None


def signature_of(target: str) -> Signature:
    """`target`'s parameters, from its source where it tells, else by importing it."""
    found = source_signature(target)
    if found is not None:
        return found
    return Signature.of(_import(target))


def unknown_key(prefix: str, key: str, known: Sequence[str], owner: str) -> ConfigError:
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f"did you mean {prefix}.{close[0]}? " if close else ""
    return ConfigError(f"{prefix}.{key}", f"{owner} takes no such key; {hint}its keys: {', '.join(sorted(known))}")


def bad_value(key: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(key, f"{_shown(value)} is not allowed; it must be {allowed}")


def _shown(value: Any) -> str:
    shown = repr(value)
    return shown if len(shown) <= 60 else shown[:57] + "..."


def check_section(
    prefix: str,
    values: Mapping[str, Any],
    signature: Signature | None,
    rules: Mapping[str, Rule],
    owner: str,
    ignore: Sequence[str] = (),
) -> None:
    """Each key of `values` must be a parameter of `signature` (unless it takes any keyword) and
    fit its annotation, and pass its rule."""
    for key, value in values.items():
        if key in ignore:
            continue
        where = f"{prefix}.{key}"
        known = signature is None or key in signature.params or signature.any_keyword
        if not known:
            raise unknown_key(prefix, key, [k for k in signature.params if k not in ignore], owner)
        if key in rules:
            if not rules[key](value):
                raise bad_value(where, value, rules[key].allowed)
        elif signature is not None and key in signature.params and not fits(value, signature.params[key]):
            raise bad_value(where, value, f"of type {_type_name(signature.params[key])}")


# -- the sections -------------------------------------------------------------------------------


def _import(target: str) -> Any:
    module_name, _, attribute = target.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError) as err:
        raise ConfigError("_target_", f"{target} cannot be imported ({err}); check the name") from None


@cache
def _trainer_signature() -> Signature:
    return signature_of("lightning.pytorch.trainer.trainer.Trainer")


def check_data(data: Mapping[str, Any]) -> None:
    import dflow.data.folder  # noqa: F401  registers the built-in data sets
    import dflow.data.smd  # noqa: F401
    from dflow.registry import DATASETS

    name = data.get("name", "spl")
    module = source_signature("dflow.data.datamodule.SegmentationDataModule")
    assert module is not None, "the data module's source is part of dflow"
    module.params.pop("seed", None)  # seed: the top-level one
    signature = module
    if name in DATASETS:
        dataset = Signature.of(DATASETS.get(name), skip=("split",))
        signature = Signature({**dataset.params, **signature.params}, dataset.any_keyword)
    else:
        signature = Signature(signature.params, True)  # check_names reports the unknown data set
    check_section("data", data, signature, data_rules(), f"data={name}", ignore=("augment", "synthetic"))
    if data.get("val_fraction", 0) + data.get("test_fraction", 0) >= 1:
        raise ConfigError(
            "data.val_fraction",
            f"data.val_fraction + data.test_fraction = {data['val_fraction'] + data['test_fraction']} "
            "leaves nothing to train on; their sum must be < 1",
        )
    augment = data.get("augment")
    if isinstance(augment, Mapping):
        from dflow.data.augment import ClipAugment

        check_section("data.augment", augment, Signature.of(ClipAugment), {}, "the augmentation")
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
    from dflow.models.build import takes_argument
    from dflow.registry import CELLS, MODELS

    name = model.get("name")
    if name not in MODELS:
        return  # check_names says what is known
    builder = MODELS.get(name)
    if to_train and not getattr(builder, "trainable", True):
        raise ConfigError(
            "model",
            f"model={name} is eval-only (it has nothing to train); evaluate it with: python -m dflow.eval model={name}",
        )
    check_section("model", model, Signature.of(builder), MODEL_RULES, f"model={name}", ignore=("name", "cell"))
    cell = model.get("cell")
    if isinstance(cell, Mapping) and takes_argument(builder, "cell") and cell.get("name") in CELLS:
        # the model gives each cell its channels and kernel size; the cell config gives the rest
        signature = Signature.of(CELLS.get(cell["name"]), skip=("in_channels", "hidden_channels", "kernel_size"))
        check_section("model.cell", cell, signature, {}, f"cell={cell['name']}", ignore=("name",))


def check_loss(loss: Mapping[str, Any]) -> None:
    from dflow.registry import LOSSES

    name = loss.get("name")
    if name in LOSSES:
        check_section("loss", loss, Signature.of(LOSSES.get(name)), loss_rules(), f"loss={name}", ignore=("name",))


def check_optim(optim: Mapping[str, Any]) -> None:
    from dflow.training.optimizers import OPTIMIZERS

    name = optim.get("name")
    if name not in OPTIMIZERS:
        raise bad_value("optim.name", name, f"one of {', '.join(OPTIMIZERS)}")
    signature = Signature.of(OPTIMIZERS[name], skip=("params",))
    rules = optim_rules()
    check_section("optim", optim, signature, rules, f"optim={name}", ignore=("name", "scheduler"))
    if "scheduler" in optim and not rules["scheduler"](optim["scheduler"]):  # dflow's key, not the optimiser's
        raise bad_value("optim.scheduler", optim["scheduler"], rules["scheduler"].allowed)


def check_trainer(trainer: Mapping[str, Any]) -> None:
    # dflow.train passes these itself
    own = ("callbacks", "logger", "plugins", "use_distributed_sampler")
    for key in own:
        if key in trainer:
            raise ConfigError(f"trainer.{key}", f"is set by dflow.train; use the {key} config group instead")
    check_section("trainer", trainer, _trainer_signature(), TRAINER_RULES, "lightning.Trainer")
    import torch

    accelerator = str(trainer.get("accelerator", "auto"))
    if accelerator in ("gpu", "cuda") and not torch.cuda.is_available():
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
        rules = CALLBACK_RULES.get(target, {})
        check_section(where, entry, signature, rules, target, ignore=("_target_",))


def check_processes(data: Mapping[str, Any], model: Mapping[str, Any], trainer: Mapping[str, Any]) -> None:
    """The training batch must be shared evenly among the DDP processes, and each share must be
    one the model can train on."""
    from dflow.registry import MODELS

    devices, nodes = trainer.get("devices", 1), trainer.get("num_nodes", 1) or 1
    # auto or a device list is counted by Lightning at run time (the data module checks it then)
    processes = devices * nodes if _is_int(devices) and devices >= 1 else 1
    batch_size = data.get("batch_size", 1)
    if batch_size % processes:
        raise ConfigError(
            "data.batch_size",
            f"{batch_size} clips per step cannot be shared among {processes} processes "
            f"(trainer.devices={devices} x trainer.num_nodes={nodes}); make it a multiple of {processes}",
        )
    minimum = getattr(MODELS.get(model["name"]), "min_train_batch", 1) if model.get("name") in MODELS else 1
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

    if model.get("name") not in MODELS or not getattr(MODELS.get(model["name"]), "trainable", True):
        return
    width, height, clip_len = data.get("width"), data.get("height"), data.get("clip_len")
    kwargs = {k: v for k, v in model.items() if k != "name"}
    try:
        with torch.device("meta"):
            # .to: buffers copied from CPU constants (colour matrices) go to meta too
            net = build_model(model["name"], **kwargs).to("meta").eval()
    except (ValueError, TypeError) as err:
        raise ConfigError("model", f"model={model['name']} cannot be built: {err}") from None
    except Exception:  # an op without a meta kernel: the check cannot tell, training will
        return
    try:
        with torch.no_grad():
            logits = net(torch.empty(1, clip_len, 3, height, width, device="meta"))
    except NotImplementedError:
        return
    except Exception as err:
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
    colours = (values.get("model") or {}).get("colours") if isinstance(values.get("model"), Mapping) else None
    if isinstance(colours, Sequence) and not isinstance(colours, str):
        for colour in colours:
            if not (isinstance(colour, str) and colour):
                raise bad_value("model.colours", colours, "a non-empty list of colour names (strings)")


def validate(cfg: DictConfig | Mapping[str, Any], command: str = "train") -> None:
    """Raise ConfigError for the first key of the composed config that cannot work."""
    if isinstance(cfg, DictConfig):
        try:
            values = OmegaConf.to_container(cfg, resolve=True)
        except Exception as err:  # an interpolation that points nowhere
            raise ConfigError("", f"the config does not resolve: {str(err).splitlines()[0]}") from None
    else:
        values = dict(cfg)
    known = top_level_keys(command)
    for key, value in values.items():
        if key not in known:
            close = difflib.get_close_matches(key, sorted(known), n=1)
            nested = [f"{s}.{key}" for s in SECTIONS if isinstance(values.get(s), Mapping) and key in values[s]]
            hint = f"did you mean {close[0]}? " if close else (f"did you mean {nested[0]}? " if nested else "")
            raise ConfigError(key, f"dflow.{command} has no such key; {hint}its keys: {', '.join(sorted(known))}")
        if key in TOP_RULES and not TOP_RULES[key](value):
            raise bad_value(key, value, TOP_RULES[key].allowed)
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
    if trainer:
        check_trainer(trainer)
    check_targets("callbacks", values.get("callbacks"))
    check_targets("logger", values.get("logger"))
    if data and model and trainer:
        check_processes(data, model, trainer)
    if data and model and all(_is_int(data.get(k)) for k in ("width", "height", "clip_len")):
        check_input_size(model, data)
