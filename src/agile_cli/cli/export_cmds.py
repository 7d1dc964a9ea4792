"""CLI command of the export stage: `agile export-controller`.

    agile export-controller RUN [--format onnx|pt2] [--force] [--allow-incomplete] [--json]

Exports the run's deployable controller (composite if the mirror stage is complete,
else the plain policy) into RUN/export/, checks the export against the PyTorch
controller on a pushed simulation and times it at batch 1, writes the check to
RUN/export/parity.json and exits with status 1 if the parity check fails.
`register(app)` adds the command to the `agile` Typer app; the work is done by
`export.controller`.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich.table import Table

from agile_cli.cli.arguments import ExportFormat, resolve_run
from agile_cli.cli.console import console, json_text
from agile_cli.interrupts import interrupts_held


def register(app: typer.Typer) -> None:
    """Add `export-controller` to `app`."""
    app.command("export-controller")(export_controller_cmd)


def export_controller_cmd(
    run: Annotated[str, typer.Argument(help="A run whose train stage is complete (mirror stage optional).")],
    fmt: Annotated[ExportFormat, typer.Option("--format", help="Model format: onnx, or pt2 (a torch.export program).")] = "onnx",
    force: Annotated[bool, typer.Option(help="Redo the export even if it is complete.")] = False,
    allow_incomplete: Annotated[bool, typer.Option(help="Export a run whose training has not finished (its latest "
                                                        "checkpoint); controller.json and `runs list` say so.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Export the deployable controller (normalizer + policy + mirror network + selector) and check it."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.export.controller import PARITY_FILE
        from agile_cli.export.parity import verify_export
        from agile_cli.pipeline.registry import StageOptions, run_stage
        from agile_cli.run.lock import run_lock
        from agile_cli.run.stages import stage_dir
        from agile_cli.tracking.manifest import write_json_atomic

    log = (lambda _msg: None) if as_json else console.print
    with run_lock(path, "agile export-controller"):  # the export and its parity report: one writer
        options = StageOptions(export_format=fmt.value if hasattr(fmt, "value") else fmt,
                               export_allow_incomplete=allow_incomplete)
        export = run_stage("export", path, options, force=force, log=log).detail
        if not as_json:
            console.print(f"{export['controller']} controller from {export['policy']} -> {export['model']} "
                          f"(+ {export['metadata']}); checking parity and latency ...", highlight=False)
            if not export["train_complete"]:
                console.print("[bold yellow]warning:[/] the train stage has not finished: this is its latest checkpoint",
                              highlight=False)
        report = verify_export(path)
        parity_path = stage_dir(path, "export") / PARITY_FILE
        write_json_atomic(parity_path, report)
    if as_json:
        print(json_text({"export": export, "parity": report}))
    else:
        console.print(_table(report))
        verdict = "[bold green]passed[/]" if report["passed"] else "[bold red]FAILED[/]"
        console.print(f"parity {verdict} -> {parity_path}")
    if not report["passed"]:
        raise typer.Exit(1)


def _table(report: dict[str, Any]) -> Table:
    exported, eager = report["latency"]["exported"], report["latency"]["pytorch_eager"]
    table = Table(title=f"{report['format']} export of the {report['controller']} controller", header_style="bold cyan",
                  show_header=False)
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("recorded sequence", f"{report['steps']} steps x {report['robots']} robots, lateral pushes")
    table.add_row("max |action diff| vs PyTorch", f"{report['max_abs_diff']:.2e} (tolerance {report['tolerance']:.0e})")
    table.add_row("selector state mismatches", str(report["state_mismatches"]))
    table.add_row("selector switches seen", str(report["switches"]))
    target = report["latency_target_ms"]
    table.add_row(f"latency {report['format']}, batch 1",
                  f"median {exported['median_ms']:.3f} ms, p99 {exported['p99_ms']:.3f} ms (target < {target} ms)")
    table.add_row("latency PyTorch eager, batch 1", f"median {eager['median_ms']:.3f} ms, p99 {eager['p99_ms']:.3f} ms")
    table.add_row("calls timed, threads", f"{exported['calls']}, {report['torch_threads']}")
    return table
