"""CLI commands that train: `agile train` (start, continue, resume), `agile curriculum`
(a run's curriculum over its epochs) and `agile pipeline` (the stages of a pipeline file).
`register(app)` adds them to the `agile` app.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from agile_cli.cli.arguments import RUNS_ROOT, Preset, Symmetry, resolve_run, value
from agile_cli.cli.console import console, err_console, fail
from agile_cli.interrupts import interrupted_exit_code, interrupts_held


def register(app: typer.Typer) -> None:
    """Add `train`, `curriculum`, `pipeline` to `app`."""
    app.command()(train)
    app.command()(curriculum)
    app.command()(pipeline)



# ------------------------------------------------------------------------------- train
def train(
    seed: Annotated[int, typer.Option(min=0, help="Seed of every random number generator of the run.")] = 0,
    preset: Annotated[Preset, typer.Option(help="Scale: smoke (seconds), small (laptop default), paper (4096 envs x 24 steps).")] = "small",
    config: Annotated[Optional[Path], typer.Option("--config", help="TOML file applied on top of the preset.")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="Override one field, e.g. --set ppo.learning_rate=1e-4 (repeatable).")] = [],
    run_dir: Annotated[Optional[Path], typer.Option(help="Where to write the run (default runs/<preset>-s<seed>-<time>). "
                                                          "A run already there continues if its config is the same.")] = None,
    resume: Annotated[Optional[str], typer.Option(help="Continue RUN from its last checkpoint, with its own config (exact).")] = None,
    symmetry: Annotated[Optional[Symmetry], typer.Option(help="Train-time symmetry: none, augment (mirror data) or loss (mirror loss).")] = None,
    force: Annotated[bool, typer.Option(help="Start the run over: everything its directory holds goes first.")] = False,
    accept_changes: Annotated[bool, typer.Option(help="With --resume: continue although the run's config file or the "
                                                      "code changed since it started (no longer exact).")] = False,
    quiet: Annotated[bool, typer.Option(help="Plain log lines instead of the live table (always so off a terminal).")] = False,
) -> None:
    """Train a PPO locomotion policy on flat ground (the train stage of a run).

    Ctrl-C stops after the current epoch's checkpoint (exit code 130), and so does SIGTERM
    (`kill`, a scheduler's pre-emption: 143); `agile train --resume RUN` continues bit-identically."""
    if resume and force:
        fail("--force starts a run over and --resume continues one: give one of them "
             "(--accept-changes resumes despite a changed config or code)")
    if resume and (config or set_ or run_dir or symmetry):
        fail("--resume continues RUN with its own config; --config, --set, --symmetry and --run-dir do not apply")
    if accept_changes and not resume:
        fail("--accept-changes applies to --resume only")
    with interrupts_held():  # the config first (a fraction of a second): its errors come at once
        from agile_cli.rl.config import resolve_config
        from agile_cli.run.run import read_run_config
    if resume:
        path = resolve_run(resume)
        cfg = read_run_config(path)
    else:
        overrides = list(set_) + ([f'symmetry="{value(symmetry)}"'] if symmetry else [])
        cfg = resolve_config(value(preset), config, overrides, seed=seed)
    with interrupts_held():
        from agile_cli.cli.display import TrainDisplay
        from agile_cli.pipeline import runs
        from agile_cli.pipeline.registry import StageOptions, run_stage

    if resume:
        options = StageOptions(train=None, accept_changes=accept_changes)
        start = _last_epoch(path) + 1
    else:
        path = run_dir or RUNS_ROOT / runs.default_run_name(cfg)
        if path.exists() and not path.is_dir():
            fail(f"--run-dir {path}: exists and is not a directory")
        console.print(f"run [bold]{path}[/]: preset {cfg.preset}, seed {cfg.seed}, {cfg.env.num_envs} envs x "
                      f"{cfg.steps_per_env} steps = {cfg.samples_per_epoch:,} samples/epoch, {cfg.epochs} epochs")
        options = StageOptions(train=cfg)
        start = 0 if force else _last_epoch(path) + 1
    try:
        with TrainDisplay(cfg.epochs, start, quiet) as display:
            options.reporter = display
            outcome = run_stage("train", path, options, force=force)
    except KeyboardInterrupt:  # a second Ctrl-C: stopped at once, the last checkpoint stands
        _interrupted(path, "train --resume")
    if outcome.skipped:
        console.print(f"{path}: the train stage is already complete with the same config and code; nothing to do "
                      "(--force starts the run over)")
    elif outcome.status == "interrupted":
        _interrupted(path, "train --resume")
    else:
        console.print(f"{path}: {outcome.detail['status']}")


def _interrupted(path: Path, continue_with: str) -> None:
    """The line of a training stopped by Ctrl-C or SIGTERM, and exit code 130 or 143."""
    done = _last_epoch(path / "curriculum" if continue_with == "curriculum" else path) + 1
    err_console.print(f"interrupted after {done} epochs (checkpointed); continue with: agile {continue_with} {path}",
                      highlight=False)
    raise typer.Exit(interrupted_exit_code())


def _last_epoch(run_dir: Path) -> int:
    with interrupts_held():
        from agile_cli.tracking.manifest import MetricsLog

    p = run_dir / "metrics.jsonl"
    recs = MetricsLog.read(p) if p.exists() else []
    return recs[-1]["epoch"] if recs else -1


def curriculum(
    run: Annotated[str, typer.Argument(help="A run whose train stage is complete.")],
    epochs: Annotated[Optional[int], typer.Option(min=1, help="Total epochs of the stage (default: curriculum.epochs_per_terrain x the entries of curriculum.terrains, a mix one entry).")] = None,
    force: Annotated[bool, typer.Option(help="Redo the stage from the trained flat policy.")] = False,
    quiet: Annotated[bool, typer.Option(help="Plain log lines (always so off a terminal).")] = False,
) -> None:
    """Continue a trained flat-ground policy through slopes and then steps (Fig. 5C), or, with
    curriculum.mode = "levels" in the run's config, on both at once with a difficulty level per
    robot (legged_gym's terrain levels)."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.cli.display import TrainDisplay
        from agile_cli.pipeline import runs  # noqa: F401  (the training side, torch with it, imported under the hold)
        from agile_cli.pipeline.registry import StageOptions, run_stage
        from agile_cli.rl.curriculum import curriculum_epochs
        from agile_cli.run.run import read_run_config

    cfg = read_run_config(path)
    total = curriculum_epochs(cfg, epochs)
    try:
        with TrainDisplay(total, 0, quiet) as display:
            outcome = run_stage("curriculum", path, StageOptions(reporter=display, curriculum_epochs=epochs), force=force)
    except KeyboardInterrupt:
        _interrupted(path, "curriculum")
    result = outcome.detail
    if outcome.skipped:
        console.print("curriculum stage skipped (already complete)")
    elif result["status"] == "interrupted":
        _interrupted(path, "curriculum")
    elif result["status"] == "incomplete":
        err_console.print(f"[bold yellow]warning:[/] curriculum stage incomplete: the budget of {result['epochs']} epochs ran out "
                          f"on {result['terrain_reached']} (reward threshold {result['reward_threshold']:.4g}); "
                          f"its policy is {path}/curriculum/policy-incomplete.pt, later stages use the train policy", highlight=False)
    elif "levels_reached" in result:
        levels = ", ".join(f"{name} {share:.2f}" for name, share in result["levels_reached"].items())
        console.print(f"curriculum stage {result['status']} (mean terrain level, 1 = the paper's terrain: {levels})",
                      highlight=False)
    else:
        moves = ", ".join(f"{t['from']} -> {t['to']} at epoch {t['epoch']}" for t in result["transitions"]) or "none"
        console.print(f"curriculum stage {result['status']} (transitions: {moves})", highlight=False)


def pipeline(
    file: Annotated[Path, typer.Argument(help="Pipeline TOML: a training config plus a \\[pipeline] table.")],
    force: Annotated[bool, typer.Option(help="Redo every stage even if complete (the train stage starts the run over).")] = False,
    quiet: Annotated[bool, typer.Option(help="Plain log lines.")] = False,
) -> None:
    """Run every stage of a run in order: train, curriculum, impact-test, mirror, evaluate, export."""
    with interrupts_held():
        from agile_cli.cli.display import TrainDisplay
        from agile_cli.pipeline.pipeline import load_pipeline, run_pipeline

    pipe, cfg = load_pipeline(file)
    try:
        with TrainDisplay(cfg.epochs, 0, quiet=True) as display:
            outcomes = run_pipeline(file, force=force, reporter=display if quiet else None, log=console.print)
    except KeyboardInterrupt:
        _interrupted(pipe.run_dir, f"pipeline {file}  # the run")
    for stage, outcome in outcomes.items():
        if outcome.status == "incomplete":
            console.print(f"{stage}: [bold yellow]incomplete[/] (reached {outcome.detail['terrain_reached']} in "
                          f"{outcome.detail['epochs']} epochs; later stages used the train policy)", highlight=False)
        else:
            console.print(f"{stage}: {'skipped (complete)' if outcome.skipped else outcome.status}")
    if any(o.status == "interrupted" for o in outcomes.values()):
        err_console.print(f"interrupted; continue with: agile pipeline {file}", highlight=False)
        raise typer.Exit(interrupted_exit_code())
