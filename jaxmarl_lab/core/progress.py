"""A rich progress bar driven from the host loop: units done, rate and ETA."""

from __future__ import annotations

import sys

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as RichProgress
from rich.progress import TimeRemainingColumn


class Progress:
    """``with Progress(total, "episodes", "name") as bar: bar.update(done)``; no-op if disabled."""

    def __init__(self, total: int, unit: str, description: str, enabled: bool = True):
        self.unit = unit
        self._bar = None
        if enabled:
            console = _console()
            # The bar gets what the fields leave of the line, 10 to 40 wide, and the elapsed
            # time goes first when that is under 10: with a fixed 40 an 80-column terminal
            # had no room for the fields, and rich cut the counts and times to "1855…" and
            # "0:00:…". The fields: name, done/total, unit, rate (up to "1,234,567/s"),
            # "ETA", the time left and the gaps between the columns.
            fields = len(description) + 2 * len(str(total)) + 1 + len(unit) + 11 + 3 + 7 + 8
            elapsed = console.width - fields - ELAPSED_WIDTH >= 10
            bar = max(10, min(40, console.width - fields - elapsed * ELAPSED_WIDTH))
            self._bar = RichProgress(
                TextColumn("[bold]{task.description}"),
                BarColumn(bar_width=bar),
                MofNCompleteColumn(),
                TextColumn(unit),
                TextColumn("[cyan]{task.fields[rate]}"),
                *([TimeElapsedColumn()] if elapsed else []),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=console,
            )
            self._task = self._bar.add_task(description, total=total, rate="")

    def __enter__(self):
        if self._bar is not None:
            self._bar.__enter__()
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def update(self, done: int) -> None:
        if self._bar is None:
            return
        self._bar.update(self._task, completed=done)
        speed = self._bar.tasks[0].speed
        # the unit stands after the count already
        self._bar.update(self._task, rate=_rate(speed) if speed else "")

    def note(self, text: str) -> None:
        """A line above the bar (on stderr when the bar is off)."""
        if self._bar is None:
            print(text, file=sys.stderr)
        else:
            self._bar.console.print(text)


#: the elapsed time's column and its gap ("0:00:05 ")
ELAPSED_WIDTH = 8


def _rate(per_s: float) -> str:
    """``58,468/s``, or with a decimal below 100/s (``2.5/s``)."""
    return f"{per_s:,.0f}/s" if per_s >= 100 else f"{per_s:.1f}/s"


#: columns of the bar's line when output goes to a file or a pipe
LOG_WIDTH = 160


def _console() -> Console:
    """The terminal's console; to a file or a pipe (a log), one :data:`LOG_WIDTH` wide:
    rich's default of 80 squeezed the fields of a long run's line to "160…" and "0:0…"."""
    console = Console()
    return console if console.is_terminal else Console(width=LOG_WIDTH)
