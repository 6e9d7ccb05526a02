"""Progress of a long step outside training; training's own bar is `dflow.callbacks.progress`."""

from __future__ import annotations

import sys


class StepProgress:
    """Progress over `total` steps of a long command (bench runs, synthetic sequences, a first
    decode, a dump): a rich bar on a terminal's stderr; in a log, a plain line at every tenth of
    the way (and the last step), so a cluster log shows how far it got."""

    def __init__(self, description: str, total: int, unit: str = "steps", stream=None):
        self.description, self.total, self.unit = description, max(int(total), 0), unit
        self.stream = stream or sys.stderr
        self.done = 0
        self.live = None
        self.said = -1

    def __enter__(self) -> StepProgress:
        if self.stream.isatty() and self.total:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            columns = [TextColumn(self.description), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()]
            self.live = Progress(*columns, console=Console(file=self.stream), transient=False)
            self.live.start()
            self.task = self.live.add_task(self.description, total=self.total)
        return self

    def advance(self, what: str = "") -> None:
        self.done += 1
        if self.live is not None:
            self.live.update(self.task, advance=1, description=f"{self.description} {what}".strip())
            return
        tenth = self.done * 10 // self.total if self.total else 10
        if tenth > self.said or self.done == self.total:
            self.said = tenth
            detail = f" ({what})" if what else ""
            print(f"{self.description}: {self.done}/{self.total} {self.unit}{detail}", file=self.stream, flush=True)

    def after(self, value, what: str = ""):
        """`value`, once the step that made it is counted (for a step inside an expression); the
        bar starts at the first step, so a run of steps that all come from a cache shows none."""
        if self.done == 0 and self.live is None:
            self.__enter__()
        self.advance(what)
        return value

    def close(self) -> None:
        self.__exit__()

    def __exit__(self, *exc) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None
