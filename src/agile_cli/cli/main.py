"""`agile`: train, continue, evaluate and inspect quadruped locomotion runs.

Every command that takes RUN accepts a run directory (e.g. runs/small-s3-20261212-101500)
or a run name under runs/.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table
from typer._click import exceptions as click_exceptions
from typer.exceptions import Abort
from typer.core import TyperGroup

from agile_cli.cli.arguments import RUNS_ROOT, Controller, Motor, Preset, Symmetry, Terrain, resolve_run, value
from agile_cli.choices import EXPERIMENTS as EXPERIMENT_NAMES
from agile_cli.cli.console import EXIT_RUNS_FAILED, console, err_console, fail, json_text, number, print_error
from agile_cli.errors import AgileError
from agile_cli.interrupts import interrupted_exit_code, interrupts_held, sigterm_as_interrupt

EXIT_DONE, EXIT_BUG, EXIT_USER_ERROR = 0, 1, 2  # interrupted: `interrupted_exit_code()`, 130 or 143
EXIT_CODES = ("Exit codes: 0 done, 2 user error (one `error:` line), 3 some runs of a sweep or multi-seed bench did "
              "not finish (the others did; a line per failed run says why; rerun to resume them), 130 interrupted "
              "by Ctrl-C and 143 by SIGTERM (a training checkpoints first and says how to continue), 141 its output "
              "pipe closed (`| head`), 1 a bug (a traceback: please report it).")
# The file-system errors a user causes and fixes (a folder that cannot be made there, e.g. under
# /proc; a read-only or full disk, no permission, a
# file named where a folder belongs or the other way round): one line, with what it means
USER_ERRNOS = {errno.ENOENT: None, errno.EROFS: None, errno.EACCES: None, errno.EPERM: None, errno.ENOSPC: None, errno.EDQUOT: None,
               errno.EEXIST: "a file is in the way of a folder", errno.ENOTDIR: "a part of this path is a file, not a folder",
               errno.EISDIR: "a folder, where a file is expected"}


class AgileGroup(TyperGroup):
    """The `agile` command group: the one place where errors become exit codes.

    A user-facing error (`AgileError`, a bad option value, a read-only or full disk) is one
    `error: ...` line and exit code 2; Ctrl-C is one `interrupted` line and 130, SIGTERM the
    same with 143 (`interrupts.sigterm_as_interrupt`); a closed output pipe (`agile train | head`)
    stops the command with 141, as SIGPIPE would; anything else is a bug and keeps its
    traceback (exit 1)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except AgileError as e:
            print_error(str(e))
            raise typer.Exit(EXIT_USER_ERROR) from None
        except KeyboardInterrupt:
            err_console.print("interrupted", highlight=False)
            raise typer.Exit(interrupted_exit_code()) from None
        except BrokenPipeError:
            # the reader went away; further writes (and the flush at exit) go nowhere instead of
            # failing again. A training stopped here after its epoch's checkpoint (`pipeline.runs`).
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            err_console.print("stopped: the output pipe was closed", highlight=False)
            raise typer.Exit(128 + signal.SIGPIPE) from None
        except OSError as e:
            if e.errno not in USER_ERRNOS or e.filename is None:
                raise
            hint = USER_ERRNOS[e.errno]
            print_error(f"{e.filename}: {e.strerror}" + (f" ({hint})" if hint else ""))
            raise typer.Exit(EXIT_USER_ERROR) from None

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        # Typer would draw a usage error as a boxed panel: here it is one `error:` line like every other
        try:
            with sigterm_as_interrupt():
                code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click_exceptions.NoArgsIsHelpError as e:  # the help is already printed, by the error itself
            code = e.exit_code
        except click_exceptions.UsageError as e:
            hint = f" (see `{e.ctx.command_path} --help`)" if e.ctx is not None else ""
            print_error(e.format_message().replace("Value error, ", "") + hint)
            code = EXIT_USER_ERROR
        except click_exceptions.ClickException as e:
            print_error(e.format_message())
            code = e.exit_code
        except Abort:  # Ctrl-C or end of input at a prompt
            err_console.print("interrupted", highlight=False)
            code = interrupted_exit_code()
        code = code if isinstance(code, int) else EXIT_DONE
        if standalone_mode:
            sys.exit(code)
        return code


app = typer.Typer(
    name="agile",
    cls=AgileGroup,
    help="Learn fast, agile quadruped locomotion (Unitree A1) in MuJoCo with PPO, reproducibly.",
    epilog=EXIT_CODES,
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)
bench_app = typer.Typer(help="Benchmarks: environment throughput, physics settings, training speed.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


def _print_version(requested: bool) -> None:
    if requested:
        from importlib import metadata

        console.print(f"agile-cli {metadata.version('agile-cli')}", highlight=False)
        raise typer.Exit(EXIT_DONE)


@app.callback()
def _options(
    version: Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Learn fast, agile quadruped locomotion (Unitree A1) in MuJoCo with PPO, reproducibly."""


# ------------------------------------------------------------------------------- train
@app.command()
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


@app.command()
def curriculum(
    run: Annotated[str, typer.Argument(help="A run whose train stage is complete.")],
    epochs: Annotated[Optional[int], typer.Option(min=1, help="Total epochs of the stage (default: per-terrain budget x terrains).")] = None,
    force: Annotated[bool, typer.Option(help="Redo the stage from the trained flat policy.")] = False,
    quiet: Annotated[bool, typer.Option(help="Plain log lines (always so off a terminal).")] = False,
) -> None:
    """Continue a trained flat-ground policy through slopes and then steps (Fig. 5C), or, with
    curriculum.mode = "levels" in the run's config, on both at once with a difficulty level per
    robot (legged_gym's terrain levels)."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.cli.display import TrainDisplay
        from agile_cli.pipeline import runs
        from agile_cli.pipeline.registry import StageOptions, run_stage
        from agile_cli.rl.curriculum import curriculum_epochs

    cfg = runs.read_run_config(path)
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


@app.command()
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


# ------------------------------------------------------------------------------- evaluate
@app.command()
def evaluate(
    run: Annotated[str, typer.Argument(help="Run directory or name.")],
    controller: Annotated[Optional[Controller], typer.Option(
        help="policy (the trained network) or composite (with the mirror-world network); "
             "default: composite if the run's mirror stage is complete, else policy.", show_default=False)] = None,
    only: Annotated[list[str], typer.Option("--only", help=f"Run only these experiments (repeatable): {', '.join(EXPERIMENT_NAMES)}.")] = [],
    video: Annotated[bool, typer.Option(help="Render GIF clips offscreen (EGL, else OSMesa).")] = False,
    quick: Annotated[bool, typer.Option(help="Only forward-speed tracking and falls on flat ground (0.5/1.0/1.5 m/s).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    envs_per_command: Annotated[int, typer.Option(min=1, help="--quick: robots per command.")] = 32,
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
    force: Annotated[bool, typer.Option(help="Redo the evaluate stage even if it is complete with the same inputs, "
                                             "or replace another controller's results.")] = False,
) -> None:
    """Replay the paper's experiments in simulation; writes RUN/evaluate/report.md, plots, metrics.json, episodes.mcap."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.pipeline.registry import StageOptions, run_stage
        from agile_cli.run.stages import marker_path

    kind = value(controller) or ("composite" if marker_path(path, "mirror").exists() else "policy")
    log = (lambda m: None) if as_json or quick else console.print
    actuator = {**({"motor": value(motor)} if motor else {}), **({"latency_s": latency_ms / 1000} if latency_ms is not None else {})}
    options = StageOptions(evaluate_controller=kind, evaluate_video=video, evaluate_quick=quick,
                           evaluate_only=tuple(only), quick_envs_per_command=envs_per_command, evaluate_actuator=actuator,
                           evaluate_robot=robot)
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
        for col in ("command vx (m/s)", "mean |vx err| (m/s)", "fall rate"):
            table.add_column(col, justify="right")
        for speed, r in result.items():
            table.add_row(speed, "-" if r["abs_vx_err"] is None else f"{r['abs_vx_err']:.3f}", f"{r['fall_rate']:.0%}")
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


# ------------------------------------------------------------------------------- bench
@bench_app.command("env")
def bench_env_cmd(
    envs: Annotated[int, typer.Option("--envs", help="Number of parallel environments.")] = 2048,
    steps: Annotated[int, typer.Option(help="Control steps timed.")] = 50,
    threads: Annotated[Optional[int], typer.Option(help="MuJoCo threads (default: all CPUs).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Env steps/s vs the raw MuJoCo limit of the same model, same run, same threads."""
    with interrupts_held():
        from agile_cli.bench.env_bench import bench_env

    if envs <= 0 or steps <= 0:
        fail("--envs and --steps must be positive")
    r = bench_env(envs, steps, threads)
    if as_json:
        print(json_text(r))
        return
    table = Table(title=f"A1 env throughput, {r['envs']} envs, {r['threads']} threads", header_style="bold cyan")
    table.add_column("what")
    table.add_column("env steps/s", justify="right")
    table.add_row("agile env (A1Batch.step)", f"{r['env_steps_per_s']:,.0f}")
    table.add_row("raw MuJoCo rollout (same models)", f"{r['raw_env_steps_per_s']:,.0f}")
    table.add_row("naive Python loop (1 thread)", f"{r['naive_env_steps_per_s']:,.0f}")
    console.print(table)
    console.print(f"ratio env/raw = [bold]{r['ratio']:.1%}[/]  (physics steps/s raw: {r['physics_steps_per_s_raw']:,.0f})")


@bench_app.command("physics")
def bench_physics_cmd(
    envs: Annotated[int, typer.Option("--envs")] = 512,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Compare contact/solver settings: speed and stability (how the defaults were chosen)."""
    with interrupts_held():
        from agile_cli.bench.physics_bench import bench_physics

    rows = bench_physics(envs)
    if as_json:
        print(json_text(rows))
        return
    table = Table(title="contact and solver settings", header_style="bold cyan")
    for col in rows[0]:
        table.add_column(col, justify="right")
    for row in rows:
        table.add_row(*(f"{v:,.4g}" if isinstance(v, float) else str(v) for v in row.values()))
    console.print(table)


@bench_app.command("train")
def bench_train_cmd(
    budget_s: Annotated[float, typer.Option(min=1.0, help="Wall-clock training budget in seconds (60 gives a usable "
                                                         "accounting; ~900 a walking policy).")] = 900.0,
    preset: Annotated[Preset, typer.Option(help="Preset to train.")] = "small",
    seed: Annotated[int, typer.Option(min=0)] = 0,
    run_dir: Annotated[Optional[Path], typer.Option(help="Fresh run directory (replaced).")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="Override one field, e.g. --set ppo.epochs=3 (repeatable): "
                                                          "a change measured against the preset at equal wall-clock.")] = [],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout (epoch lines go to stderr).")] = False,
) -> None:
    """Train for a fixed wall-clock budget; where each epoch's time goes, against the raw MuJoCo limit of the same models."""
    with interrupts_held():
        from agile_cli.bench.train_bench import bench_train

    folder = run_dir or RUNS_ROOT / f"bench-train-{value(preset)}-s{seed}"
    try:
        r = bench_train(value(preset), seed, budget_s, folder, overrides=list(set_))
    except KeyboardInterrupt:
        err_console.print(f"interrupted: nothing measured (the training so far is checkpointed in {folder})", highlight=False)
        raise typer.Exit(interrupted_exit_code())
    if as_json:
        print(json_text(r))
        return
    table = Table(title=f"{r['epochs']} epochs of {r['preset']} in {r['wall_s']:,.0f} s, {r['samples_per_epoch']:,} "
                        f"samples per epoch ({r['machine']['cpus']} CPUs, {r['machine']['processor']}, "
                        f"bf16 {'on' if r['machine']['bf16'] else 'off'})", header_style="bold cyan")
    for col in ("per epoch", "seconds", "share"):
        table.add_column(col, justify="right" if col != "per epoch" else "left")
    wall = r["per_epoch_s"]["wall"]
    for part, seconds in r["per_epoch_s"].items():
        table.add_row(part, f"{seconds:.3f}", "" if part == "wall" else f"{seconds / wall:.0%}")
    table.add_row("raw MuJoCo rollout of an epoch", f"{r['raw_rollout_s']:.3f}", "")
    console.print(table)
    console.print(f"samples/s: raw {r['raw_samples_per_s']:,.0f}, collection {r['collect_samples_per_s']:,.0f} "
                  f"([bold]{r['collect_to_raw_ratio']:.0%}[/] of raw), end to end {r['end_to_end_samples_per_s']:,.0f} "
                  f"([bold]{r['end_to_end_to_raw_ratio']:.0%}[/] of raw)")
    q = r["quick"]["1.0"]
    console.print(f"quick check at 1 m/s: |vx err| {number(q['abs_vx_err'], '{:.3f}')} m/s, falls {q['fall_rate']:.0%}")


@bench_app.command("pipeline")
def bench_pipeline_cmd(
    file: Annotated[Path, typer.Argument(help="Pipeline TOML.")] = Path("experiments/pipeline.toml"),
    run_dir: Annotated[Optional[Path], typer.Option(help="Fresh run directory (default: bench-<the file's run_dir>; "
                                                          "with --seed, one per seed: <run dir>-s<seed>).")] = None,
    seed: Annotated[list[int], typer.Option(min=0, help="Seed (repeatable: --seed 3 --seed 4 --seed 5 runs the pipeline "
                                                        "once per seed; a target is met when it holds on every seed). "
                                                        "Default: the file's seed.")] = [],
    keep_finished: Annotated[bool, typer.Option(help="With --seed: keep a seed whose bench already finished in its "
                                                     "run dir (read its result back) instead of running it again, "
                                                     "so a three-seed bench can be spread over sessions.")] = False,
    ray_address: Annotated[Optional[str], typer.Option(help="With --seed: one Ray task per seed on the running cluster at "
                                                             "this address (host:port of its head, or 'auto'); run dirs on a "
                                                             "file system every node mounts (docs/cluster.md).")] = None,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Run the whole pipeline in a fresh run dir: wall time per stage and the strength targets (v1 and v2)."""
    with interrupts_held():
        from agile_cli.bench.pipeline_bench import bench_pipeline
        from agile_cli.cli.progress import bench_seeds

    if keep_finished and not seed:
        fail("--keep-finished: give the seeds (--seed 3 --seed 4 --seed 5); one bench without --seed always runs fresh")
    if ray_address and not seed:
        fail("--ray-address: give the seeds (--seed 3 --seed 4 --seed 5), one Ray task each")
    log = (lambda m: None) if as_json else console.print
    try:
        r = (bench_seeds(file, list(seed), run_dir, log, keep_finished, ray_address, as_json) if seed
             else bench_pipeline(file, run_dir, log=log))
    except KeyboardInterrupt:
        err_console.print("interrupted: nothing measured (each stage so far is checkpointed in its run dir; "
                          "a rerun of the bench starts that seed over)", highlight=False)
        raise typer.Exit(interrupted_exit_code())
    if as_json:
        print(json_text(r))
        if r.get("failed"):
            raise typer.Exit(EXIT_RUNS_FAILED)
        return
    if r.get("failed"):
        fail(f"{len(r['failed'])} of {len(seed)} seeds did not finish: "
             + ", ".join(str(f["seed"]) for f in r["failed"]) + "; rerun with --keep-finished to run only those",
             code=EXIT_RUNS_FAILED)
    for run in r.get("runs", [r]):
        commit = (run.get("code") or {}).get("git_commit") or "?"
        stages = Table(title=f"pipeline {run['run_dir']} (seed {run['seed']}, code {commit[:7]}"
                             f"{', kept from an earlier bench' if run.get('kept') else ''}): "
                             f"{run['total_seconds']:,.0f} s of {run['budget_seconds']:,.0f} s", header_style="bold cyan")
        stages.add_column("stage")
        stages.add_column("seconds", justify="right")
        for stage, seconds in run["stage_seconds"].items():
            stages.add_row(stage, f"{seconds:,.1f}")
        console.print(stages)
    several = "runs" in r
    targets = Table(title=f"targets met{' on every seed' if several else ''}: {r['targets_met']} of {len(r['targets'])}",
                    header_style="bold cyan")
    for col in ("", "metric", "target", *(["per seed", "mean", "range"] if several else ["measured"]), ""):
        targets.add_column(col)
    for row in r["targets"]:
        if several and row["mean"] is None:  # a flag (a terrain skill): how many seeds have it
            flags = row["values"]
            cells = [" / ".join({True: "yes", False: "no"}.get(v, "-") for v in flags),
                     f"{sum(v is True for v in flags)} of {len(flags)} seeds", ""]
        elif several:
            cells = [" / ".join(number(v, "{:.3g}") for v in row["values"]), number(row["mean"], "{:.3g}"),
                     f"{number(row['min'], '{:.3g}')}-{number(row['max'], '{:.3g}')}"]
        else:
            cells = [number(row["value"], "{:.3g}")]
        targets.add_row(row["version"], row["target"], row["bound"], *cells,
                        "[green]met[/]" if row["met"] else "[red]not met[/]")
    console.print(targets)


@bench_app.command("targets")
def bench_targets_cmd(
    run: Annotated[str, typer.Argument(help="A run whose evaluate stage is complete (RUN/evaluate/metrics.json).")],
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """The strength targets (v1 and v2) of a run's evaluation, without running anything."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.bench.pipeline_bench import read_targets

    metrics = path / "evaluate" / "metrics.json"
    if not metrics.is_file():
        fail(f"{metrics}: no evaluation yet; run `agile evaluate {run}` first")
    rows = read_targets(metrics)
    if as_json:
        print(json_text({"run": str(path), "targets": rows, "targets_met": sum(r["met"] for r in rows)}))
        return
    table = Table(title=f"{path}: targets met {sum(r['met'] for r in rows)} of {len(rows)}", header_style="bold cyan")
    for col in ("", "metric", "target", "measured", ""):
        table.add_column(col)
    for row in rows:
        table.add_row(row["version"], row["target"], row["bound"], number(row["value"], "{:.3g}"),
                      "[green]met[/]" if row["met"] else "[red]not met[/]")
    console.print(table)


@bench_app.command("peer")
def bench_peer_cmd(
    budget_s: Annotated[float, typer.Option(help="Wall-clock training budget of each learner, in seconds.")] = 600.0,
    seed: Annotated[list[int], typer.Option(help="Seed; repeat for several (--seed 0 --seed 1 --seed 2): the "
                                                  "ratio is then taken of the seed means.")] = [0],
    preset: Annotated[Preset, typer.Option(help="Preset whose env and batch both learners use.")] = "small",
    set_: Annotated[list[str], typer.Option("--set", help="Override one field of the shared config (env, batch, "
                                                           "network) or of agile's PPO, e.g. --set ppo.desired_kl=0.01 "
                                                           "(repeatable).")] = [],
    learner: Annotated[list[str], typer.Option(help="Train only these (rsl_rl, agile; repeatable): "
                                                     "--learner agile --set ... is one ablation.")] = ["rsl_rl", "agile"],
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """rsl_rl's PPO (its defaults) and `agile train` on the same env for the same budget, then the same evaluations."""
    with interrupts_held():
        from agile_cli.bench.peer_bench import LEARNERS, bench_peer_seeds

    unknown = [name for name in learner if name not in LEARNERS]
    if unknown:
        fail(f"--learner: unknown learner {unknown[0]!r} (choose from {', '.join(LEARNERS)})")
    learners = [name for name in LEARNERS if name in learner]
    preset = value(preset)
    r = bench_peer_seeds(budget_s, seed, preset, overrides=set_, learners=learners, log=None if as_json else console.print)
    if as_json:
        print(json_text(r))
        return
    overrides = f", --set {' '.join(set_)}" if set_ else ""
    table = Table(title=f"{budget_s:g} s of training each, preset {preset}{overrides}", header_style="bold cyan")
    for col in ("seed", "learner", "iterations", "|vx err| 0.5 / 1.0 / 1.5", "falls 1.5", "omni |v_xy - c_xy|", "omni falls",
                "grid worst falls"):
        table.add_column(col, justify="right")
    for run in r["runs"]:
        for name in learners:
            row = run[name]
            quick = row["quick"]
            errs = " / ".join("-" if quick[k]["abs_vx_err"] is None else f"{quick[k]['abs_vx_err']:.3f}" for k in ("0.5", "1.0", "1.5"))
            omni = row["omnidirectional"]
            table.add_row(str(run["seed"]), name, str(row["iterations"]), errs, f"{quick['1.5']['fall_rate']:.0%}",
                          f"{omni['xy_error_mps']:.3f}", f"{omni['fall_rate']:.1%}",
                          f"{row['command_grid']['grid_worst_fall_rate']:.0%}")
    console.print(table)
    differences = Table(title="where the two PPOs differ (same env, network, batch)", header_style="bold cyan")
    for col in ("setting", "rsl_rl", "agile"):
        differences.add_column(col)
    for row in r["differences"]:
        differences.add_row(row["setting"], row["rsl_rl"], row["agile"])
    console.print(differences)
    for name, mean in r["omnidirectional_error_mean_mps"].items():
        console.print(f"{name}: omnidirectional error, mean over seeds {', '.join(map(str, seed))}: {mean:.3f} m/s")
    ratio = r["omnidirectional_error_ratio_of_means"]
    if len(learners) == len(LEARNERS):
        per_seed = ", ".join("-" if x is None else f"{x:.2f}" for x in r["omnidirectional_error_ratio_per_seed"])
        console.print(f"omnidirectional error ratio agile / rsl_rl: {'-' if ratio is None else f'{ratio:.2f}'} "
                      f"(target <= 1.0; per seed {per_seed})")


@app.command()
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


@bench_app.command("update")
def bench_update_cmd(
    envs: Annotated[int, typer.Option("--envs")] = 4096,
    steps: Annotated[int, typer.Option()] = 24,
) -> None:
    """Time one PPO update on a paper-size batch (4096 x 24 = 98,304 samples, 5 epochs)."""
    with interrupts_held():
        from agile_cli.bench.train_bench import bench_update

    print(json_text(bench_update(envs, steps)))


def _register_plugins() -> None:
    """Commands defined beside their subsystems (symmetry, export, ...)."""
    with interrupts_held():
        from agile_cli.cli import export_cmds, runs_cmds, symmetry_cmds, symmetry_stage_cmds

    runs_cmds.register(app)
    symmetry_cmds.register(app)
    symmetry_stage_cmds.register(app)
    export_cmds.register(app)


_register_plugins()


def main() -> None:  # pragma: no cover - console script entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
