"""The errors a user can cause (a config value, a file, a checkpoint) and fix.

dflow's commands print these as one line naming the key, the file or the value and what would
fix it, with no traceback; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user gave dflow; the message names it and says what would fix it."""


class ConfigError(UserError, ValueError):
    """A config key, type or value dflow cannot run with."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}" if key else message)
        self.key = key


class DataError(UserError, ValueError):
    """A data set's folder or file that cannot be read as it is."""


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be read, or does not fit the run it is given to."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path
