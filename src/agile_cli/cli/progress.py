"""What a sweep (local or on Ray) or a multi-seed bench shows while its runs go: on a
terminal a live panel of runs done / running / queued with each running run's epoch,
above which every finished run's line is printed; off a terminal (a log file, CI) one
plain line per started and per finished run, as they happen. `bench_seeds`: the same for
the seeds of `agile bench pipeline --seed ... --ray-address`."""

from __future__ import annotations

import threading
from pathlib import Path

from rich.live import Live
from rich.table import Table

from agile_cli.cli.console import console


class RunsProgress:
    """Context manager; `event(...)` from the runner's `on_event`, `finished(...)` from its
    `on_done` (thread-safe: a local sweep calls them from its worker threads)."""

    def __init__(self, total: int, live: bool | None = None):
        self.total = total
        self.done = 0
        self.running: dict[Path, dict] = {}  # run dir -> action, epochs, total_epochs, node
        self.live = console.is_terminal if live is None else live
        self._lock = threading.Lock()
        self._display: Live | None = None

    def __enter__(self) -> RunsProgress:
        if self.live:
            self._display = Live(self._panel(), console=console, refresh_per_second=4, transient=True)
            self._display.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._display is not None:
            self._display.stop()

    def event(self, run_dir: Path, action: str, epochs: int | None, total_epochs: int = 0, node: str = "") -> None:
        """A run started (`epochs` None) or logged `epochs` epochs."""
        with self._lock:
            first = run_dir not in self.running
            row = self.running.setdefault(run_dir, {"action": action, "epochs": 0, "node": node})
            row.update(total_epochs=total_epochs, node=node or row["node"])
            if epochs is not None:
                row["epochs"] = epochs
            if first and not self.live:
                console.print(f"started {run_dir}: {action}" + (f" on {node}" if node else ""), highlight=False)
            self._refresh()

    def finished(self, run_dir: Path, line: str) -> None:
        """A run ended: its line (markup allowed), printed above the live panel."""
        with self._lock:
            self.done += 1
            self.running.pop(run_dir, None)
            console.print(line, highlight=False)
            self._refresh()

    def _refresh(self) -> None:
        if self._display is not None:
            self._display.update(self._panel())

    def _panel(self) -> Table:
        queued = self.total - self.done - len(self.running)
        table = Table(title=f"runs: {self.done} done, {len(self.running)} running, {queued} queued",
                      header_style="bold cyan", title_justify="left")
        for column in ("running", "action", "node", "epoch"):
            table.add_column(column)
        for run_dir, row in sorted(self.running.items()):
            epoch = f"{row['epochs']} / {row['total_epochs']}" if row["total_epochs"] else str(row["epochs"])
            table.add_row(run_dir.name, row["action"], row["node"] or "here", epoch)
        return table


def bench_seeds(file: Path, seeds: list[int], run_dir, log, keep_finished: bool, ray_address, quiet: bool):
    """`bench_pipeline_seeds`, with a progress display of the seeds' Ray tasks."""
    from agile_cli.bench.pipeline_bench import bench_pipeline_seeds

    if ray_address is None or quiet:  # --json: nothing but the JSON on stdout
        return bench_pipeline_seeds(file, seeds, run_dir, log=log, keep_finished=keep_finished, ray_address=ray_address)
    progress = RunsProgress(len(seeds))

    def done(seed, seed_dir, failure) -> None:
        progress.finished(seed_dir, f"seed {seed}: {seed_dir}: " + (
            "[green]finished[/]" if failure is None else f"[red]failed[/] ({failure})"))

    with progress:
        return bench_pipeline_seeds(file, seeds, run_dir, log=log, keep_finished=keep_finished, ray_address=ray_address,
                                    on_event=lambda e: progress.event(e.run_dir, e.action, e.epochs, node=e.node),
                                    on_done=done)
