"""CLI commands `agile bench ...`: environment throughput, physics settings, training and
update speed, the pipeline bench and its targets, the comparison with a peer library.
`register(app)` adds the `bench` group to the `agile` app.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from agile_cli.cli.arguments import RUNS_ROOT, Preset, resolve_run, value
from agile_cli.cli.console import EXIT_RUNS_FAILED, console, err_console, fail, json_text, number
from agile_cli.interrupts import interrupted_exit_code, interrupts_held


bench_app = typer.Typer(help="Benchmarks: environment throughput, physics settings, training speed.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    """Add the `bench` group to `app`."""
    app.add_typer(bench_app, name="bench")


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
    set_: Annotated[list[str], typer.Option("--set", help="Override one field, e.g. --set ppo.learning_epochs=3 (repeatable): "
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
    """Run the whole pipeline in a fresh run dir: wall time per stage and the targets (paper, skills, transfer)."""
    with interrupts_held():
        from agile_cli.bench.pipeline_bench import bench_pipeline
        from agile_cli.cli.progress import bench_seeds
        from agile_cli.evaluation.targets import row_set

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
    for col in ("set", "evaluated on", "metric", "target", *(["per seed", "mean", "range"] if several else ["measured"]), ""):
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
        targets.add_row(row_set(row), *evaluation_and_metric(row["target"]), row["bound"], *cells,
                        "[green]met[/]" if row["met"] else "[red]not met[/]")
    console.print(targets)


def evaluation_and_metric(target: str) -> tuple[str, str]:
    """'a1-20ms/omnidirectional.xy_error_mps' -> ('a1-20ms', 'omnidirectional.xy_error_mps'); a target
    of the nominal suite is evaluated on the training model."""
    variant, _, metric = target.rpartition("/")
    return variant or "training model", metric


@bench_app.command("targets")
def bench_targets_cmd(
    run: Annotated[str, typer.Argument(help="A run whose evaluate stage is complete (RUN/evaluate/metrics.json).")],
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """The targets (paper, skills, transfer) of a run's evaluation, without running anything."""
    path = resolve_run(run)
    with interrupts_held():
        from agile_cli.evaluation.targets import read_targets

    metrics = path / "evaluate" / "metrics.json"
    if not metrics.is_file():
        fail(f"{metrics}: no evaluation yet; run `agile evaluate {run}` first")
    rows = read_targets(metrics.parent)
    if as_json:
        print(json_text({"run": str(path), "targets": rows, "targets_met": sum(r["met"] for r in rows)}))
        return
    table = Table(title=f"{path}: targets met {sum(r['met'] for r in rows)} of {len(rows)}", header_style="bold cyan")
    for col in ("set", "evaluated on", "metric", "target", "measured", ""):
        table.add_column(col)
    for row in rows:
        table.add_row(row["set"], *evaluation_and_metric(row["target"]), row["bound"], number(row["value"], "{:.3g}"),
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


@bench_app.command("update")
def bench_update_cmd(
    envs: Annotated[int, typer.Option("--envs")] = 4096,
    steps: Annotated[int, typer.Option()] = 24,
) -> None:
    """Time one PPO update on a paper-size batch (4096 x 24 = 98,304 samples, 5 epochs)."""
    with interrupts_held():
        from agile_cli.bench.train_bench import bench_update

    print(json_text(bench_update(envs, steps)))
