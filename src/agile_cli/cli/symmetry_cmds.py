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

from agile_cli.cli.console import console, err_console, fail, number
from agile_cli.interrupts import interrupted_exit_code, interrupts_held



def _group_text(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _p_value(p: float) -> str:
    return f"{p:.2g}" if p >= 1e-4 else "<1e-4"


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
        print(json.dumps({**report.to_dict(), "figure": str(figure), "csv": str(csv_path) if csv_path else None}))
        return
    table = Table(title=f"left/right data samples by {group_by}", header_style="bold cyan")
    for col in ("group", "runs (sig.)", "epochs", "final L/R", "95% CI", "|ln L/R| [95% CI]", "drift L/R (p)",
                "vs other groups p", "1st sig.", "falls L/R", "p", "final reward"):
        if col == "group":  # the group's name is never cut: it says what the row is
            table.add_column(col, justify="right", no_wrap=True,
                             min_width=max((len(_group_text(g.value)) for g in report.groups), default=5))
        else:
            table.add_column(col, justify="right", overflow="fold")  # narrow terminal: wrap numbers, never cut them
    for g in report.groups:
        counts = sorted({r.epochs for r in g.runs})
        epochs = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        final, interval = "-", "-"
        if g.final_ratio is not None:
            final = f"{g.final_ratio.mean:.3f}"
            interval = f"[{number(g.final_ratio.low, '{:.2f}')}, {number(g.final_ratio.high, '{:.2f}')}]"
        value = _group_text(g.value)
        size = g.abs_log_ratio
        drift = "-" if size is None else f"{size['mean']:.3f} [{number(size['low'])}, {number(size['high'])}]"
        versus = ", ".join(f"{label}: {'-' if p is None else _p_value(p)}" for label, p in g.comparisons.items()) or "-"
        table.add_row(value, f"{len(g.runs)} ({g.significant_runs})", epochs, final, interval, drift,
                      f"{g.drift_left}/{g.drift_right} ({_p_value(g.sign_consistency_p)})", versus,
                      number(g.first_significant_epoch, "{}"), f"{g.falls_left} / {g.falls_right}", _p_value(g.falls_p_value),
                      "-" if g.final_reward is None else f"{g.final_reward['mean']:.3f}")
    console.print(table)
    console.print(f"final L/R: mean over seeds at the last epoch all runs reached. 1st sig.: first epoch from which "
                  f"the 95% CI excludes 1.0 on one side for {PERSIST_EPOCHS} epochs in a row (t over seeds); (sig.): "
                  f"runs with such an epoch of their own. |ln L/R|: per seed the mean over its second half, mean over seeds "
                  f"(the drift's size, whatever its side). drift L/R: seeds leaning left/right over that half, with the "
                  f"binomial test that they agree more than chance. vs other groups: permutation test of the seeds' |ln L/R|. "
                  f"p: two-sided sign test of left vs right falls (a fall counts on the side of the command in force). "
                  f"final reward: reward per step over each run's last {FINAL_REWARD_EPOCHS} epochs, mean over seeds. "
                  f"Definitions and per-run values: --json.", highlight=False)
    console.print(f"figure: [bold]{figure}[/]" + (f", series: {csv_path}" if csv_path else ""))


# ------------------------------------------------------------------------------- sweep
def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep TOML file, e.g. experiments/fig6.toml.", show_default=False)],
    ray_address: Annotated[Optional[str], typer.Option(help="Run the trainings as Ray tasks on this cluster ('auto', 'local' or host:port).")] = None,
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
    done = 0

    def report(outcome) -> None:
        nonlocal done
        done += 1
        colour = "green" if outcome.ok else "red"
        took = f" in {outcome.seconds:,.0f} s" if outcome.returncode is not None else ""
        console.print(f"[{done}/{len(planned)}] {outcome.run.run_dir}: {outcome.action} -> "
                      f"[{colour}]{outcome.status}[/]{took}" + ("" if outcome.ok else f" ({outcome.detail}; see {outcome.run.log_path})"),
                      highlight=False)

    try:
        # one sweep at a time per sweep folder: a second would resume the first one's runs
        # while it trains them (each refused by its run's lock, and reported failed)
        with run_lock(Path(runs_root) / spec.name, f"agile sweep {sweep_file}"):
            outcomes = run_sweep(planned, parallel=workers, ray_address=ray_address, on_done=report)
    except KeyboardInterrupt:
        err_console.print(f"interrupted: finished runs stay; the others continue from their last checkpoints with: "
                          f"agile sweep {sweep_file}", highlight=False)
        raise typer.Exit(interrupted_exit_code()) from None
    failed = [o for o in outcomes if not o.ok]
    if failed:
        fail(f"{len(failed)} of {len(planned)} runs did not finish: " + ", ".join(o.run.run_dir.name for o in failed), code=1)
    console.print(f"sweep {spec.name}: all {len(planned)} runs finished")


def register(app: typer.Typer) -> None:
    """Add `symmetry-report` and `sweep` to the `agile` app."""
    app.command("symmetry-report")(symmetry_report)
    app.command("sweep")(sweep)
