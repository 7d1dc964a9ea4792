"""`agile runs ...`: list, show, compare and plot runs.

  agile runs list [ROOT] [--status finished] [--preset small] [--glob 'fig6*'] [--json]
  agile runs show RUN
  agile runs compare RUN RUN... [--json]
  agile runs plot RUN... [--metric reward,err_vx] [--out curves.png]
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table
from rich.markup import escape
from rich.text import Text

from agile_cli.cli.arguments import Preset, RunStatus, resolve_run, value
from agile_cli.cli.console import console, fail, json_text, number
from agile_cli.run.compare import compare_runs, discover_runs, filter_runs
from agile_cli.run.summary import FINAL_METRICS, STAGE_NAMES, load_run
from agile_cli.interrupts import interrupts_held

runs_app = typer.Typer(help="List, inspect, compare and plot runs.", no_args_is_help=True)
STAGE_MARK = {"complete": "[green]✓[/]", "incomplete": "[yellow]~[/]", "missing": "[dim]·[/]"}


def _duration(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


def _millions(samples: int) -> str:
    return f"{samples / 1e6:.1f}M" if samples >= 1e5 else f"{samples:,}"


def _runs(paths: list[str]) -> list:

    return [load_run(resolve_run(p), listing=True) for p in paths]


# ------------------------------------------------------------------------------- list
LIST_COLUMNS = ("run", "status", "preset", "seed", "epochs", "samples", "wall", "reward", "|vx err|", "falls", "stages")
# In a terminal too narrow for every column these go first, in this order; run, status,
# epochs and reward always stay (a table of cut-off cells "fini…" says nothing).
DROP_ORDER = ("samples", "|vx err|", "wall", "preset", "seed", "falls", "stages")


def _fitting_columns(columns: tuple[str, ...], rows: list[dict[str, str]], width: int) -> tuple[list[str], bool]:
    """The columns whose full content fits in `width` terminal cells, dropping `DROP_ORDER`'s
    first, and whether they fit (if not, even the columns that always stay must wrap)."""
    def cells(col: str) -> int:
        return max([len(col), *(Text.from_markup(row.get(col, "")).cell_len for row in rows)])

    def fits(shown: list[str]) -> bool:
        return sum(cells(c) for c in shown) + 3 * len(shown) + 1 <= width  # "│ cell " per column, one closing "│"

    shown = list(columns)
    for col in DROP_ORDER:
        if fits(shown):
            break
        shown.remove(col)
    return shown, fits(shown)


@runs_app.command("list")
def runs_list(
    root: Annotated[Optional[Path], typer.Argument(help="Folder holding runs (searched at any depth) [default: runs].",
                                                   show_default=False)] = None,
    status: Annotated[Optional[RunStatus], typer.Option(help="Only runs with this status.", show_default=False)] = None,
    preset: Annotated[Optional[Preset], typer.Option(help="Only runs of this preset.", show_default=False)] = None,
    glob: Annotated[Optional[str], typer.Option(help="Only runs whose name or path matches this pattern, e.g. 'fig6*'.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="One JSON list on stdout instead of the table.")] = False,
) -> None:
    """One line per run: status, preset, seed, epochs, samples, wall time, last metrics, stages."""

    if root is not None and not root.exists():  # the default folder may not exist yet: no runs
        fail(f"{root}: folder not found")
    root = root or Path("runs")
    if root.exists() and not root.is_dir():
        fail(f"{root}: not a folder of runs")
    status, preset = value(status), value(preset)
    runs = filter_runs([load_run(p, listing=True) for p in discover_runs(root)], status=status, preset=preset, glob=glob)
    if as_json:
        print(json_text([r.as_dict() for r in runs], indent=1))
        return
    rows = []
    for run in runs:
        if run.error:  # why, below the table: a long message would squash every column
            rows.append({"run": escape(run.name), "status": "[red]unreadable[/]"})
            continue
        last = run.last
        rows.append({"run": escape(run.name), "status": run.status, "preset": str(run.preset), "seed": str(run.manifest.seed),
                     "epochs": f"{len(run.records)}/{run.epochs_planned}", "samples": _millions(run.samples),
                     "wall": _duration(run.wall_time_s), "reward": number(last.get("mean_reward")),
                     "|vx err|": number(last.get("err_vx")), "falls": number(last.get("fall_rate"), "{:.0%}"),
                     "stages": "".join(STAGE_MARK[s] for s in run.stage_statuses().values())})
    shown, fit = _fitting_columns(LIST_COLUMNS, rows, console.width)
    hidden = [c for c in LIST_COLUMNS if c not in shown]
    caption = ("stages: " + ", ".join(STAGE_NAMES) + " (✓ complete, ~ incomplete, · not run); wall: time spent in epochs"
               + (f"; not shown at this width: {', '.join(hidden)} (--json has every field)" if hidden else ""))
    table = Table(header_style="bold cyan", title=f"runs under {root}", caption=caption)
    for col in shown:
        table.add_column(col, justify="left" if col in ("run", "status", "preset", "stages") else "right",
                         no_wrap=fit, overflow="fold")  # too narrow even so: wrap, never cut
    for row in rows:
        table.add_row(*(row.get(col, "") for col in shown))
    console.print(table)
    for run in runs:
        if run.error:
            console.print(f"[red]unreadable[/] {run.name}: {run.error.splitlines()[0]}", highlight=False, soft_wrap=True)
    if not runs:
        console.print(f"no runs under {root}" + (" match the filters" if status or preset or glob else ""))


# ------------------------------------------------------------------------------- show
@runs_app.command("show")
def runs_show(
    run: Annotated[str, typer.Argument(help="Run directory or name.")],
    as_json: Annotated[bool, typer.Option("--json", help="One JSON object: the manifest, stage statuses and last epochs.")] = False,
) -> None:
    """Manifest summary and the last epochs of a run."""
    with interrupts_held():
        from agile_cli.cli.display import COLUMNS, cell
        from agile_cli.tracking.manifest import MetricsLog, RunManifest

    path = resolve_run(run)
    m = RunManifest.load(path / "manifest.json")
    recs = MetricsLog.read(path / "metrics.jsonl") if (path / "metrics.jsonl").exists() else []
    if as_json:
        print(json_text({"run": str(path), "manifest": m.model_dump(mode="json"),
                          "stages": load_run(path, listing=True).stage_statuses(), "last_epochs": recs[-10:]}, indent=1))
        return
    info = Table(show_header=False)
    for key, field in [("run", m.run_id), ("status", m.status), ("seed", m.seed), ("config hash", m.config_hash),
                       ("code", m.code_version), ("git", f"{m.git.get('commit')} dirty={m.git.get('dirty')}"),
                       ("host", _host(m.host)), ("threads", m.threads),
                       ("started", m.start_time), ("ended", m.end_time), ("torch", m.versions.get("torch")),
                       ("mujoco", m.versions.get("mujoco"))]:
        info.add_row(key, str(field))
    console.print(info)
    table = Table(header_style="bold cyan", title="last epochs")
    for _, title, _ in COLUMNS:
        table.add_column(title, justify="right")
    for rec in recs[-10:]:
        table.add_row(*(cell(rec, key, spec) for key, _, spec in COLUMNS))
    console.print(table)


# ------------------------------------------------------------------------------- compare
@runs_app.command("compare")
def runs_compare(
    runs: Annotated[list[str], typer.Argument(help="Two or more run directories or names.", show_default=False)],
    as_json: Annotated[bool, typer.Option("--json", help="JSON on stdout instead of the tables.")] = False,
) -> None:
    """The config keys that differ between runs (only those), their final metrics and stages."""
    if len(runs) < 2:
        fail("runs compare: name two or more runs")
    summaries = _runs(runs)
    for run in summaries:
        if run.error:  # a config that cannot be read cannot be compared
            fail(f"{run.error.splitlines()[0]}")
    result = compare_runs(summaries)
    if as_json:
        print(json_text(result, indent=1, default=str))
        return
    names = [r.name for r in summaries]
    diff = Table(title="config keys that differ", header_style="bold cyan")
    diff.add_column("key")
    for name in result["config_runs"]:
        diff.add_column(name)
    for key, values in result["config_differences"].items():
        diff.add_row(key, *(json.dumps(v) for v in values))
    if result["config_differences"]:
        console.print(diff)
    else:
        console.print("the runs' configs are identical")
    final = Table(title="final epoch", header_style="bold cyan")
    final.add_column("")
    for name in names:
        final.add_column(name, justify="right")
    rows = [("status", [r.status for r in summaries]), ("epochs", [f"{len(r.records)}/{r.epochs_planned}" for r in summaries]),
            ("samples", [f"{r.samples:,}" for r in summaries]), ("wall", [_duration(r.wall_time_s) for r in summaries])]
    rows += [(key, [number(r.last.get(key)) for r in summaries]) for key in FINAL_METRICS]
    rows += [(f"stage {stage}", [r.stage_statuses()[stage] for r in summaries]) for stage in STAGE_NAMES]
    for label, cells in rows:
        final.add_row(label, *cells)
    console.print(final)


# ------------------------------------------------------------------------------- plot
IMAGE_SUFFIXES = (".png", ".svg", ".pdf")


@runs_app.command("plot")
def runs_plot(
    runs: Annotated[list[str], typer.Argument(help="Run directories or names (a run in progress plots what it has).", show_default=False)],
    metric: Annotated[str, typer.Option(help="Comma-separated epoch metrics, one panel each (any key of metrics.jsonl; "
                                             "aliases: reward, falls).")] = "reward,err_vx,err_vy,err_wz,fall_rate,left_right_ratio,lr",
    out: Annotated[Path, typer.Option(help="Image file (PNG, SVG or PDF by suffix).")] = Path("figures/curves.png"),
) -> None:
    """Training curves of one or many runs in one figure: one panel per metric, one line per run."""
    with interrupts_held():
        from agile_cli.tracking.curves import load_curves, plot_runs, resolve_metric

    if out.suffix.lower() not in IMAGE_SUFFIXES:
        fail(f"--out {out}: the suffix chooses the image format, one of {', '.join(IMAGE_SUFFIXES)}")
    curves = [load_curves(resolve_run(r)) for r in runs]
    empty = [c.name for c in curves if not c.records]
    if len(empty) == len(curves):
        fail(f"{', '.join(runs)}: no epoch logged yet (no metrics.jsonl records)")
    metrics = [m.strip() for m in metric.split(",") if m.strip()]
    if not metrics:
        fail("--metric: name at least one metric")
    known = set().union(*(r.keys() for c in curves for r in c.records)) if any(c.records for c in curves) else set()
    unknown = [m for m in metrics if known and resolve_metric(m) not in known]
    if unknown:
        fail(f"--metric: no run has {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    plot_runs(curves, metrics, out)
    console.print(f"wrote {out} ({len(metrics)} panels, {len(curves)} runs)")


def register(app: typer.Typer) -> None:
    """Add `runs list|show|compare|plot` to the `agile` app."""
    app.add_typer(runs_app, name="runs")


def _host(host: dict) -> str:
    """"name (2 cpus, AMD EPYC 7B13)"; runs from before the CPU model was recorded show without it."""
    parts = [f"{host.get('cpu_count')} cpus", *([host["cpu_model"]] if host.get("cpu_model") else [])]
    return f"{host.get('hostname')} ({', '.join(parts)})"
