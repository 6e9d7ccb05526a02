"""What dflow's Hydra commands share: a one-line message for a bad command line or config.

Hydra reports a mistyped override in five lines after its own help text; `check_command_line`
composes the command's config once first (a fraction of a second, before torch or Lightning is
imported) and turns Hydra's complaint into one line naming the override, with the keys or
options that exist and the closest one.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
from collections.abc import Callable, Sequence
from typing import Any

from dflow.config.schema import did_you_mean
from dflow.errors import ConfigError, UnknownKeyError, UserError, user_errors
from dflow.registry import plugin_failures


def _keys_at(command: str, overrides: Sequence[str], dotted: str) -> list[str]:
    """The keys under `dotted` (a.b) in the config composed without the override that failed."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from dflow.config import config_dir

    try:
        with initialize_config_dir(str(config_dir()), version_base="1.3"):
            cfg = compose(command, overrides=list(overrides), return_hydra_config=dotted.startswith("hydra"))
        node = OmegaConf.select(cfg, dotted) if dotted else cfg
        return [str(k) for k in node] if node is not None and hasattr(node, "keys") else []
    except Exception:
        return []


def _unparsable(overrides: Sequence[str]) -> str | None:
    """The first override Hydra's grammar cannot parse on its own."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for override in overrides:
        try:
            parser.parse_override(override)
        except Exception:
            return override
    return None


def explain(command: str, overrides: Sequence[str], err: Exception) -> str:
    """Hydra's composition error for `overrides` as one line that says what would fix it."""
    message = str(err)
    first = message.strip().splitlines()[0] if message.strip() else type(err).__name__
    missing = re.search(r"Could not find '([^']+)/([^']+)'", message)
    if missing:
        group, option = missing.groups()
        listed = message.split(f"Available options in '{group}':", 1)
        options = re.findall(r"^\t(\S+)$", listed[1].split("Config search path", 1)[0], re.M) if len(listed) > 1 else []
        # a plugin that failed its checks adds no configs: its reason names the file and the fix
        failed = "; ".join(plugin_failures())
        return str(
            ConfigError(
                f"{group}={option}",
                f"no such {group} config; {did_you_mean(option, options)}options: {', '.join(options) or 'none'}"
                + (f"; plugins that failed to load: {failed}" if failed else ""),
            )
        )
    unlisted = re.search(r"Could not (override|delete) '([^']+)'\. No match in the defaults list", message)
    if unlisted:  # a config group the composed defaults choose no option of (recipe@_global_ for most models)
        verb, group = unlisted.groups()
        if verb == "delete":
            return str(
                ConfigError(group, f"no {group} option is chosen to delete (the run has none already); drop ~{group}")
            )
        return str(
            ConfigError(group, f"no {group} option is chosen to replace; +{group}={_value(overrides, group)} adds one")
        )
    twice = re.search(r"Multiple values for (\S+?)\. ", message)
    if twice:  # + on a group the defaults choose already (context_flow's recipe@_global_)
        group = twice.group(1)
        return str(ConfigError(group, f"an option is chosen already; {group}={_value(overrides, group)} replaces it"))
    override = re.search(r"Could not override '([^']+)'", message)
    if override:
        dotted = override.group(1)
        parent, _, key = dotted.rpartition(".")
        rest = [o for o in overrides if not o.lstrip("+~").startswith(f"{dotted}=")]
        keys = _keys_at(command, rest, parent)
        where = f"in {parent}" if parent else "at the top level"
        shown = f"; its keys: {', '.join(sorted(keys))}" if keys else ""
        adds = f"(+{dotted}={_value(overrides, dotted)} adds a new key)"
        return str(ConfigError(dotted, f"no such key {where}; {did_you_mean(key, keys)}{adds}{shown}"))
    if "Ambiguous value for argument" in message:
        argument = re.search(r"argument '([^']+)'", message)
        shown = argument.group(1) if argument else first
        return (
            f"{shown}: a comma-separated value is a sweep: add --multirun (-m) to run one job per value, "
            "or write a list as key=[a,b] or a string as key='a,b'"
        )
    if type(err).__name__ == "OverrideParseException":
        bad = _unparsable(overrides)
        return f"{bad or first}: not a valid override ({first}); write key=value, quoting values with spaces or symbols"
    return " ".join(line.strip() for line in message.strip().splitlines()[:3])


def _value(overrides: Sequence[str], key: str) -> str:
    """The value the command line gives `key` (with or without + or ~), "..." where it gives none."""
    return next((o.split("=", 1)[1] for o in overrides if o.lstrip("+~").startswith(f"{key}=")), "...")


def compose_or_explain(command: str, overrides: Sequence[str], prefix: str = "", command_line: bool = False) -> Any:
    """`command`'s config composed with `overrides`; where Hydra cannot, a ConfigError: `prefix` and
    `explain`'s one line. A whole command line is composed with Hydra's own config too and any error
    explained (Hydra's composition errors come in several classes); else only a HydraException."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException

    from dflow.config import config_dir

    caught = Exception if command_line else HydraException
    try:
        with initialize_config_dir(str(config_dir()), version_base="1.3"):
            return compose(command, overrides=list(overrides), return_hydra_config=command_line)
    except caught as err:
        raise ConfigError("", prefix + explain(command, overrides, err)) from None


MULTIRUN_FLAGS = ("-m", "--multirun")
# Hydra's flags that print the composed config instead of running it, with how many arguments each
# takes: the overrides it composes are the run's, and get the run's one-line check
PRINT_FLAGS = {"--cfg": 1, "-c": 1, "--package": 1, "-p": 1, "--resolve": 0}


def sweep_jobs(overrides: Sequence[str]) -> list[list[str]]:
    """The command lines that cover a sweep's jobs: the first value of every sweep, then each other
    value of a choice once, spelled as Hydra's basic sweeper spells a job's overrides. A sweep it
    cannot list (an Optuna interval) is left to the sweeper; an override that does not parse is
    kept for `explain`."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception:
        return [list(overrides)]
    choices = []
    for override, text in zip(parsed, overrides, strict=True):
        if not override.is_sweep_override():
            choices.append([text])
            continue
        try:
            values = [f"{override.get_key_element()}={v}" for v in override.sweep_string_iterator()]
        except Exception:
            continue
        # a range's numbers change no key or option, so its first value stands for the rest
        choices += [values if override.is_choice_sweep() else values[:1]] if values else []
    first = [values[0] for values in choices]
    jobs = [first]
    for i, values in enumerate(choices):
        jobs += [[*first[:i], value, *first[i + 1 :]] for value in values[1:]]
    return jobs


def check_command_line(
    command: str, argv: Sequence[str] | None = None, check: Callable[[Any], None] | None = None
) -> None:
    """Compose `command`'s config with the command line's overrides (a sweep's with each of its
    values, `sweep_jobs`) and, for a single run, run `check` (the command's config check) on the
    job's config as Hydra will hand it over; exit the way every command reports a user error
    (`dflow.errors.user_errors`: one line, exit code 2) if Hydra cannot or the check refuses, before
    Hydra makes a run folder. Command lines with Hydra's other flags (--help, --info, ...) are left to it."""
    argv = list(sys.argv[1:] if argv is None else argv)
    overrides, args = [], iter(argv)
    for arg in args:
        flag = arg.split("=", 1)[0]
        if flag in PRINT_FLAGS and "=" not in arg:  # `--cfg job`: the flag's argument goes with it
            for _ in range(PRINT_FLAGS[flag]):
                next(args, None)
        elif arg not in MULTIRUN_FLAGS and flag not in PRINT_FLAGS:
            overrides.append(arg)
    sweep = next((arg for arg in argv if arg in MULTIRUN_FLAGS), None)
    shown = next((arg.split("=", 1)[0] for arg in argv if arg.split("=", 1)[0] in ("--cfg", "-c")), None)
    with user_errors(command):
        if sweep and shown:  # Hydra takes one mode, and stops on two with a ValueError traceback
            raise ConfigError(
                "",
                f"{sweep} and {shown}: Hydra takes one of them; drop {shown} to run the sweep, or drop {sweep} and "
                "give each swept key one value to print that job's config",
            )
        if any(arg.startswith("-") for arg in overrides):
            return
        from hydra.types import RunMode

        for job in sweep_jobs(overrides) if sweep else [overrides]:
            try:
                cfg = _composed(command, job)
            except ConfigError as err:
                raise _checked_instead(command, job, err, check) from None
            if sweep or cfg.hydra.mode == RunMode.MULTIRUN:
                check_launcher(cfg)
            # a single run's job runs in this process, where the check says what the job's would; a
            # sweep's jobs may run on other machines (launcher=slurm), so they check themselves there
            elif check is not None:
                logging.disable(logging.WARNING)  # what the check warns of, the job logs (once, in its log file)
                try:
                    check(_job_config(cfg))
                finally:
                    logging.disable(logging.NOTSET)


def check_launcher(cfg: Any) -> None:
    """The launcher's settings resolve, as Hydra resolves them before it starts a job (launcher=slurm
    reads trainer.devices as an integer): a value of another type is refused in one line naming it."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    except OmegaConfBaseException as err:
        reason = str(err.msg).splitlines()[0]
        raise ConfigError(str(err.full_key), f"{reason}; give the value it reads on the command line") from None


def _composed(command: str, overrides: Sequence[str]) -> Any:
    from dflow.config import configs_only

    with configs_only():  # the plugins' config folders, none of their code imported
        return compose_or_explain(command, overrides, command_line=True)


def _checked_instead(command: str, overrides: Sequence[str], err: ConfigError, check: Callable | None) -> UserError:
    """`err`, or where it says an override's key is not in Hydra's config and `check` refuses that
    key once `+` adds it for a reason other than nothing reading it, the check's refusal (a cell's
    kernel_size, which the model sets)."""
    for i, override in enumerate(overrides if check is not None else ()):
        key = override.split("=", 1)[0]
        if "=" not in override or key[:1] in "+~" or not str(err).startswith(f"{key}: no such key"):
            continue
        try:
            check(_job_config(_composed(command, [*overrides[:i], f"+{override}", *overrides[i + 1 :]])))
        except ConfigError as refused:
            if refused.key == key and not isinstance(refused, UnknownKeyError):
                return refused
        except UserError:
            pass
    return err


def _job_config(cfg: Any) -> Any:
    """A config composed with Hydra's node as Hydra hands it to a single run's job: without that node,
    its `${hydra:...}` interpolations resolvable, paths.output_dir the run's folder (a checkpoint check
    finds ckpt_path=last there)."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict, read_write
    from omegaconf.errors import OmegaConfBaseException

    with contextlib.suppress(OmegaConfBaseException), read_write(cfg.hydra.runtime):  # Hydra reports its own
        cfg.hydra.runtime.output_dir = os.path.abspath(str(cfg.hydra.run.dir))  # as Hydra sets it for the job
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg
