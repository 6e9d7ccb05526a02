"""The progress bar dflow's commands show: rich in a terminal, plain tqdm lines in a log file."""

from __future__ import annotations

import sys

from lightning.pytorch.callbacks import ProgressBar, RichProgressBar, TQDMProgressBar


def progress_bar(refresh_rate: int = 1, log_refresh_rate: int = 20) -> ProgressBar:
    """A rich progress bar in a terminal; a plain tqdm bar that refreshes every `log_refresh_rate`
    steps when output goes to a file or a cluster log, where a live display shows nothing."""
    if sys.stdout.isatty():
        return RichProgressBar(refresh_rate=refresh_rate)
    return TQDMProgressBar(refresh_rate=log_refresh_rate)
