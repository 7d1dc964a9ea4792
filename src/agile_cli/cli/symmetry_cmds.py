"""`agile symmetry-report` (Fig. 6: left/right data samples during training) and
`agile sweep` (train every group x seed of an experiment file).

`register(app)` adds both commands to the main `agile` app. Heavy imports happen inside
the commands, so `agile --help` stays fast.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from agile_cli.cli.console import EXIT_RUNS_FAILED, console, err_console, fail, json_text, number
from agile_cli.interrupts import interrupted_exit_code, interrupts_held



def _group_text(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _p_value(p: float) -> str:
    return f"{p:.2g}" if p >= 1e-4 else "<1e-4"


def _mean_ci_text(ci: dict | None, spec: str = "{:.3f}") -> str:
    """"mean [low, high]" of a report's mean-over-seeds dict ("-" parts where undefined)."""
    if ci is None:
        return "-"
    return f"{spec.format(ci['mean'])} [{number(ci['low'], spec)}, {number(ci['high'], spec)}]"


def symmetry_table(report, group_by: str) -> Table:
    """The report as a table with a column per group and a row per statistic: Fig. 6
    compares two or three groups, and a dozen statistics do not fit side by side in a
    terminal."""
    table = Table(title=f"left/right data samples by {group_by}", header_style="bold cyan")
    table.add_column("", min_width=10)  # the statistic's name wraps in a narrow terminal ...
    for g in report.groups:  # ... the group's name is never cut, numbers wrap but are never cut
        name = _group_text(g.value)
        table.add_column(name, justify="right", overflow="fold", min_width=len(name))

    def row(name: str, cell) -> None:
        table.add_row(name, *(cell(g) for g in report.groups))

    def epochs(g) -> str:
        counts = sorted({r.epochs for r in g.runs})
        return str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"

    def final_ratio(g) -> str:
        ci = g.final_ratio
        return "-" if ci is None else _mean_ci_text({"mean": ci.mean, "low": ci.low, "high": ci.high}, "{:.2f}")

    row("runs (sig.)", lambda g: f"{len(g.runs)} ({g.significant_runs})")
    row("epochs", epochs)
    row("final L/R", final_ratio)
    row("|ln L/R|", lambda g: _mean_ci_text(g.abs_log_ratio))
    row("seeds drifting L/R (p)", lambda g: f"{g.drift_left}/{g.drift_right} ({_p_value(g.sign_consistency_p)})")
    for other in report.groups:
        row(f"|ln L/R| vs {_group_text(other.value)} (p)",
            lambda g, other=other: "-" if g is other or g.comparisons.get(other.label) is None
            else _p_value(g.comparisons[other.label]))
    row("seeds falling more on their weak side (p)",
        lambda g: f"{g.weak_side_falls} of {g.weak_side_seeds} ({_p_value(g.weak_side_p)})")
    row("1st sig. epoch", lambda g: number(g.first_significant_epoch, "{}"))
    row("falls L / R (p)", lambda g: f"{g.falls_left} / {g.falls_right} ({_p_value(g.falls_p_value)})")
    row("final reward", lambda g: _mean_ci_text(g.final_reward))
    return table


# ------------------------------------------------------------------------------- symmetry-report
def symmetry_report(
    runs: Annotated[list[str], typer.Argument(help="Run directories or glob patterns, e.g. runs/fig6/*.", show_default=False)] = [],
    group_by: Annotated[str, typer.Option(help="Dotted config field whose value defines the groups (panel columns), or "
                                               "'name': the sweep group in the run folder's name (<group>-s<seed>).")] = "env.randomization.enabled",
    out: Annotated[Path, typer.Option(help="Folder for fig6.png.")] = Path("figures"),
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the table.")] = False,
    csv_path: Annotated[Optional[Path], typer.Option("--csv", help="Also write the plotted series (group, epoch, ratio and reward with CIs) as CSV.")] = None,
    allow_mixed: Annotated[bool, typer.Option(help="Average runs of one group even if their configs differ beyond the seed.")] = False,
) -> None:
    """Left/right data-sample ratio per epoch across seeds, with 95% CIs, and falls by side (Fig. 6)."""
    with interrupts_held():
        from agile_cli.symmetry.fig6 import plot_fig6
        from agile_cli.symmetry.report import CSV_COLUMNS, FINAL_REWARD_EPOCHS, PERSIST_EPOCHS, build_report

    report = build_report(runs, group_by=group_by, allow_mixed=allow_mixed)
    figure = plot_fig6(report, out / "fig6.png")
    if csv_path is not None:
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        with open(csv_path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
            writer.writeheader()
            writer.writerows(report.csv_rows())
    if as_json:
        print(json_text({**report.to_dict(), "figure": str(figure), "csv": str(csv_path) if csv_path else None}))
        return
    console.print(symmetry_table(report, group_by))
    console.print(f"Rows: (sig.) = runs whose own 95% interval excludes 1.0 on one side for {PERSIST_EPOCHS} epochs in "
                  f"a row. final L/R: mean over seeds at the last epoch every run reached. |ln L/R|: per seed the mean "
                  f"over its second half, mean over seeds (the drift's size, whatever its side). seeds drifting L/R: "
                  f"the sign of each seed's mean ln L/R over that half, with the binomial test that they agree more "
                  f"than chance. vs <group>: permutation test of the seeds' |ln L/R|. weak side: the side a seed's samples drift away from; its falls leaning there is the paper's mechanism, binomial test against a coin. 1st sig. epoch: from it the "
                  f"group's 95% CI (t over seeds) excludes 1.0 on one side for {PERSIST_EPOCHS} epochs. falls: sign "
                  f"test of left vs right (a fall counts on the side of the command in force). final reward: per "
                  f"step over each run's last {FINAL_REWARD_EPOCHS} epochs, mean over seeds. Intervals are 95%; "
                  f"definitions and per-run values: --json.", highlight=False)
    console.print(f"figure: [bold]{figure}[/]" + (f", series: {csv_path}" if csv_path else ""))


# ------------------------------------------------------------------------------- sweep
def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep TOML file, e.g. experiments/fig6.toml.", show_default=False)],
    ray_address: Annotated[Optional[str], typer.Option(help="Run the trainings as Ray tasks on the running cluster at this "
                                                             "address (host:port of its head, or 'auto'); run folders must be "
                                                             "on a file system every node mounts (docs/cluster.md).")] = None,
    parallel: Annotated[Optional[int], typer.Option(help="Local trainings at a time (default: CPUs // threads per run).")] = None,
    dry_run: Annotated[bool, typer.Option(help="Show what each run would do, run nothing.")] = False,
    runs_root: Annotated[Path, typer.Option(help="Folder under which the sweep's folder <name>/ goes.")] = Path("runs"),
    groups: Annotated[Optional[str], typer.Option(help="Comma-separated groups to run (default: every group of the file).")] = None,
) -> None:
    """Train every group x seed of a sweep file; finished runs are skipped, interrupted ones resumed."""
    with interrupts_held():
        from agile_cli.pipeline.sweep import default_parallel, load_sweep, next_action, plan_sweep, run_sweep, train_command
        from agile_cli.run.lock import run_lock

    if parallel is not None and parallel < 1:
        fail("--parallel must be at least 1")
    spec = load_sweep(sweep_file)
    planned = plan_sweep(spec, runs_root, [g.strip() for g in groups.split(",") if g.strip()] if groups else None)
    workers = parallel or default_parallel(planned)
    where = f"as Ray tasks on {ray_address}" if ray_address else f"{workers} at a time"
    console.print(f"sweep [bold]{spec.name}[/]: {len({r.group for r in planned})} groups x {len(spec.seeds)} seeds = {len(planned)} runs, "
                  f"{where}, threads per run: {max(r.threads for r in planned)}; output of each run in <run dir>.log", highlight=False)
    if dry_run:
        for run in planned:
            action, detail = next_action(run)
            console.print(f"{action:>8}  {run.run_dir}  ({detail})", highlight=False, soft_wrap=True)
            if action not in ("skip", "conflict"):
                console.print("          $ " + " ".join(["agile", *train_command(run, action)[3:]]), highlight=False, soft_wrap=True)
        return
    from agile_cli.cli.progress import RunsProgress

    progress = RunsProgress(len(planned))

    def report(outcome) -> None:
        colour = "green" if outcome.ok else "red"
        took = f" in {outcome.seconds:,.0f} s" if outcome.returncode is not None else ""
        log = "" if outcome.returncode is None and outcome.action in ("skip", "conflict") else f"; see {outcome.run.log_path}"
        progress.finished(outcome.run.run_dir, f"[{progress.done + 1}/{len(planned)}] {outcome.run.run_dir}: {outcome.action} -> "
                          f"[{colour}]{outcome.status}[/]{took}" + ("" if outcome.ok else f" ({outcome.detail}{log})"))

    def news(event) -> None:
        progress.event(event.run_dir, event.action, event.epochs, event.total_epochs, event.node)

    try:
        # one sweep at a time per sweep folder: a second would resume the first one's runs
        # while it trains them (each refused by its run's lock, and reported failed)
        with run_lock(Path(runs_root) / spec.name, f"agile sweep {sweep_file}"), progress:
            if ray_address is None:
                outcomes = run_sweep(planned, parallel=workers, on_done=report, on_event=news)
            else:
                from agile_cli.pipeline.ray_backend import run_sweep_on_ray

                outcomes = run_sweep_on_ray(planned, ray_address, on_done=report, on_event=news)
    except KeyboardInterrupt:
        err_console.print(f"interrupted: finished runs stay; the others continue from their last checkpoints with: "
                          f"agile sweep {sweep_file}" + (f" --ray-address {ray_address}" if ray_address else ""),
                          highlight=False)
        raise typer.Exit(interrupted_exit_code()) from None
    failed = [o for o in outcomes if not o.ok]
    if failed:
        fail(f"{len(failed)} of {len(planned)} runs did not finish: " + ", ".join(o.run.run_dir.name for o in failed)
             + f"; the others did. Rerun the same command to resume them", code=EXIT_RUNS_FAILED)
    console.print(f"sweep {spec.name}: all {len(planned)} runs finished")


def register(app: typer.Typer) -> None:
    """Add `symmetry-report` and `sweep` to the `agile` app."""
    app.command("symmetry-report")(symmetry_report)
    app.command("sweep")(sweep)
