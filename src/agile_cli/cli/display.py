"""Terminal output for training: a rich progress bar with ETA and a live epoch table, or
plain log lines with --quiet (one line per epoch, friendly to files and CI)."""

from __future__ import annotations

from collections import deque
from typing import Any

from rich.console import Group
from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from agile_cli.cli.console import console, number

COLUMNS = (
    ("epoch", "epoch", "{}"),
    ("terrain", "terrain", "{}"),
    ("mean_reward", "reward/step", "{:.3f}"),
    ("err_vx", "|vx err|", "{:.3f}"),
    ("err_vy", "|vy err|", "{:.3f}"),
    ("err_wz", "|wz err|", "{:.3f}"),
    ("fall_rate", "falls", "{:.0%}"),
    ("left_right_ratio", "L/R", "{:.3f}"),
    ("lr", "lr", "{:.1e}"),
    ("steps_per_s", "steps/s", "{:,.0f}"),
)


def cell(record: dict[str, Any], key: str, spec: str) -> str:
    """One epoch record's field as a table cell."""
    return number(record.get(key), spec)


class TrainDisplay:
    """Context manager giving a `reporter(record)` callback for `Trainer`."""

    def __init__(self, total_epochs: int, start_epoch: int = 0, quiet: bool = False, rows: int = 12):
        # Off a terminal (a log file, nohup, CI) a live display would show nothing until the
        # end: one plain line per epoch instead, as it happens
        self.quiet = quiet or not console.is_terminal
        self.console = console
        self.rows: deque[dict[str, Any]] = deque(maxlen=rows)
        self.progress = Progress(
            TextColumn("[bold]training"), BarColumn(), MofNCompleteColumn(), TextColumn("epochs"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=self.console,
        )
        self.task = self.progress.add_task("train", total=total_epochs, completed=start_epoch)
        self.live: Live | None = None

    def __enter__(self) -> "TrainDisplay":
        if not self.quiet:
            self.live = Live(self._render(), console=self.console, refresh_per_second=4)
            self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.live is not None:
            self.live.__exit__(*exc)
            if not self.console.is_terminal:  # Rich ends the last render with a newline only on a terminal
                self.console.line()

    def _render(self) -> Group:
        table = Table(expand=False, header_style="bold cyan")
        for _, title, _ in COLUMNS:
            table.add_column(title, justify="right")
        for rec in self.rows:
            table.add_row(*(cell(rec, key, fmt) for key, _, fmt in COLUMNS))
        return Group(table, self.progress)

    def __call__(self, record: dict[str, Any]) -> None:
        self.progress.update(self.task, completed=record["epoch"] + 1)
        if self.quiet:
            print(" ".join(f"{title}={cell(record, key, fmt)}" for key, title, fmt in COLUMNS), flush=True)
            return
        self.rows.append(record)
        if self.live is not None:
            self.live.update(self._render())
