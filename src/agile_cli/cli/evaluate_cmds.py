"""CLI commands that use a trained run: `agile evaluate` (the suite, or `--quick`) and
`agile play` (the MuJoCo viewer). `register(app)` adds them to the `agile` app.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from agile_cli.cli.arguments import Controller, Motor, Terrain, resolve_run, value
from agile_cli.choices import EXPERIMENTS as EXPERIMENT_NAMES
from agile_cli.cli.console import console, err_console, fail, json_text
from agile_cli.interrupts import interrupts_held


def register(app: typer.Typer) -> None:
    """Add `evaluate`, `play` to `app`."""
    app.command()(evaluate)
    app.command()(play)



# ------------------------------------------------------------------------------- evaluate
def evaluate(
    run: Annotated[str, typer.Argument(help="Run directory or name.")],
    controller: Annotated[Optional[Controller], typer.Option(
        help="policy (the trained network) or composite (with the mirror-world network); "
             "default: composite if the run's mirror stage is complete, else policy.", show_default=False)] = None,
    only: Annotated[list[str], typer.Option("--only", help=f"Run only these experiments (repeatable): {', '.join(EXPERIMENT_NAMES)}.")] = [],
    video: Annotated[bool, typer.Option(help="Render GIF clips offscreen (EGL, else OSMesa).")] = False,
    quick: Annotated[bool, typer.Option(help="Only forward-speed tracking (|error| and mean error) and falls on flat ground (0.5/1.0/1.5 m/s, or --speed).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    envs_per_command: Annotated[int, typer.Option(min=1, help="--quick: robots per command.")] = 32,
    speeds: Annotated[list[float], typer.Option("--speed", min=-6.0, max=6.0, help="--quick: a forward speed command "
                                                "in m/s (repeatable; default 0.5, 1.0, 1.5).", show_default=False)] = [],
    motor: Annotated[Optional[Motor], typer.Option(help="Evaluate on other motors than the run trained with: ideal, "
                                                       "or a1 (the A1 motor's torque-speed envelope). Results go to "
                                                       "RUN/evaluate/<motor>-<latency>ms/.", show_default=False)] = None,
    latency_ms: Annotated[Optional[float], typer.Option(min=0.0, max=20.0, help="Evaluate with this control latency "
                                                        "(ms, 0-20).", show_default=False)] = None,
    robot: Annotated[Optional[Path], typer.Option(help="Evaluate on another description of the A1: an MJCF file whose "
                                                       "joints are matched by name (FR_hip or FR_hip_joint, ...); its time "
                                                       "step, contacts, damping, masses and shapes are kept, the drive is "
                                                       "the controller's. Default experiments: the flat check, "
                                                       "linear_speed, omnidirectional, disturbance. Results go to "
                                                       "RUN/evaluate/robot-<file>-<motor>-<latency>ms/.",
                                                  show_default=False)] = None,
    transfer: Annotated[bool, typer.Option(help="With the whole suite: also the transfer conditions, each into its "
                                                "folder under RUN/evaluate/ (another A1 description with 20 ms "
                                                "latency, the A1 motor with 20 ms; the `transfer` targets of "
                                                "`agile bench targets`).")] = False,
    force: Annotated[bool, typer.Option(help="Redo the evaluate stage even if it is complete with the same inputs, "
                                             "or replace another controller's results.")] = False,
) -> None:
    """Replay the paper's experiments in simulation; writes RUN/evaluate/report.md, plots, metrics.json, episodes.mcap."""
    if transfer and (quick or only or motor or latency_ms is not None or robot):
        fail("--transfer: the transfer conditions go with the whole suite on the run's own model and motors; "
             "leave out --quick, --only, --motor, --latency-ms and --robot")
    if speeds and not quick:
        fail("--speed: goes with --quick (the suite's experiments have their own commands)")
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.pipeline.registry import StageOptions, run_stage
        from agile_cli.run.stages import marker_path

    kind = value(controller) or ("composite" if marker_path(path, "mirror").exists() else "policy")
    log = (lambda m: None) if as_json or quick else console.print
    actuator = {**({"motor": value(motor)} if motor else {}), **({"latency_s": latency_ms / 1000} if latency_ms is not None else {})}
    options = StageOptions(evaluate_controller=kind, evaluate_video=video, evaluate_quick=quick,
                           evaluate_only=tuple(only), quick_envs_per_command=envs_per_command,
                           quick_speeds=tuple(dict.fromkeys(speeds)) or None, evaluate_actuator=actuator,
                           evaluate_robot=robot, evaluate_transfer=transfer)
    out = run_stage("evaluate", path, options, force=force, log=log).detail  # one route for every flag
    if quick:
        result, source = out["quick"], out["source"]
        if as_json:
            print(json_text({**result, "controller": kind, "source": source, "actuator": out["actuator"],
                              "robot": out["robot"]}))
            return
        on = f", robot {out['robot']}" if out["robot"] else ""
        table = Table(title=f"quick evaluation of the {kind} controller ({source}), motors {out['actuator']}{on}",
                      header_style="bold cyan")
        for col in ("command vx (m/s)", "mean |vx err| (m/s)", "mean vx - command (m/s)", "fall rate"):
            table.add_column(col, justify="right")
        for speed, r in result.items():
            table.add_row(speed, "-" if r["abs_vx_err"] is None else f"{r['abs_vx_err']:.3f}",
                          "-" if r["vx_bias"] is None else f"{r['vx_bias']:+.3f}", f"{r['fall_rate']:.0%}")
        console.print(table)
        return
    if out.get("skipped"):
        with interrupts_held():
            from agile_cli.evaluation.suite import read_metrics
        log(f"evaluate: already complete with the same inputs (use --force to redo): {path}/evaluate/report.md")
        out = {"report": str(path / "evaluate" / "report.md"), "metrics": read_metrics(path)}
    if as_json:
        err_console.print(f"evaluate: the {kind} controller; report {out['report']}", highlight=False)  # stdout: JSON only
        print(json_text(out["metrics"]))
    else:
        console.print(f"report of the {kind} controller: {out['report']}", highlight=False)


def play(
    run: Annotated[str, typer.Argument(help="Run directory or name.")],
    terrain: Annotated[Terrain, typer.Option(help="Ground to play on.")] = "flat",
) -> None:
    """Drive the controller in the MuJoCo viewer with the keyboard (needs a display)."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.cli.play import has_display, play as play_viewer

    if not has_display():
        fail(f"no display found (DISPLAY/WAYLAND_DISPLAY unset); render clips instead: agile evaluate {run} --video")
    play_viewer(path, value(terrain))
