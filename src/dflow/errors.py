"""The errors a user can cause (a config value, a file, a checkpoint) and fix, and how every
command reports them: one line on stderr and exit code 2 (`user_errors`); any other error is a bug
and keeps its traceback. `listed` and `at_least`: the argparse types of flags several commands share.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager

# the exit code of a command that stopped on a UserError (argparse uses 2 for a bad command line too)
USER_ERROR_EXIT = 2


class UserError(Exception):
    """A mistake in what the user gave dflow; the message names it and says what would fix it."""


class ConfigError(UserError, ValueError):
    """A config key, type or value dflow cannot run with."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}" if key else message)
        self.key = key


class UnknownKeyError(ConfigError):
    """A config key nothing reads."""


class DataError(UserError, ValueError):
    """A data set's folder or file that cannot be read as it is."""


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be read, or does not fit the run it is given to."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path


class UserExit(SystemExit):
    """The end of a command stopped by a UserError: `str()` is the line it printed, `code` is 2."""

    def __init__(self, line: str):
        super().__init__(line)
        self.code = USER_ERROR_EXIT


@contextmanager
def user_errors(command: str) -> Iterator[None]:
    """A UserError inside ends the command with `dflow.<command>: <message>` on stderr and exit
    code 2; any other exception keeps its traceback. Hydra commands use it inside their task
    function too, where Hydra would otherwise print its own report."""
    try:
        yield
    except UserError as err:
        line = f"dflow.{command}: {' '.join(str(err).split())}"
        print(line, file=sys.stderr, flush=True)
        raise UserExit(line) from None


def listed(choices: tuple[str, ...]):
    """An argparse type: a comma-separated list whose every item is one of `choices`."""

    def parse(text: str) -> list[str]:
        items = [item.strip() for item in text.split(",") if item.strip()]
        wrong = [item for item in items if item not in choices]
        if wrong:
            raise argparse.ArgumentTypeError(f"{', '.join(wrong)}: choose from {', '.join(choices)}")
        return items

    return parse


def at_least(least: int):
    """An argparse type: a whole number >= `least` (a count of frames, rounds, columns)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = least - 1
        if value < least:
            raise argparse.ArgumentTypeError(f"{text}: give a whole number, {least} or more")
        return value

    return parse
