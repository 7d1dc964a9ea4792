"""CLI commands of the symmetry stages: `agile impact-test`, `agile mirror`, `agile evaluate-symmetry`.

    agile impact-test RUN [--replicas K] [--json] [--force]   advantage side (paper S4)
    agile mirror RUN [--band RAD] [--force]                   composite controller (Fig. 5E)
    agile evaluate-symmetry RUN [--json]                      plain vs composite, by side

`register(app)` adds them to the `agile` Typer app. The work is done by
`symmetry.impact_test`, `symmetry.mirror_world` and `evaluation.symmetry_eval`; these
commands parse options, report errors as one line and draw the tables.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import typer
from pydantic import ValidationError
from rich.table import Table

from agile_cli.cli.arguments import resolve_run
from agile_cli.cli.console import console, fail, json_text
from agile_cli.interrupts import interrupts_held


_SIDE_STYLE = {"left": "bold red", "right": "bold green", "undecided": "bold yellow"}  # Fig. 7's colours


def register(app: typer.Typer) -> None:
    """Add the three symmetry commands to `app`."""
    app.command("impact-test")(impact_test)
    app.command("mirror")(mirror)
    app.command("evaluate-symmetry")(evaluate_symmetry)


def impact_test(
    run: Annotated[str, typer.Argument(help="A run whose train stage is complete.")],
    replicas: Annotated[int, typer.Option(help="Copies of each round's tests run at once (1 = the paper).")] = 4,
    tests_per_round: Annotated[int, typer.Option(help="Tests per round (even: half push right, half left).")] = 30,
    interval_s: Annotated[float, typer.Option(help="Seconds between pushes.")] = 2.0,
    pushes_per_test: Annotated[int, typer.Option(help="Pushes in one test.")] = 3,
    settle_s: Annotated[float, typer.Option(help="Standing time before a test's first push (s).")] = 1.0,
    v_max0: Annotated[float, typer.Option(help="V_max of the first round (m/s).")] = 1.0,
    max_rounds: Annotated[int, typer.Option(help="Rounds before giving up as undecided.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of resets and push draws.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    force: Annotated[bool, typer.Option(help="Redo the stage even if it is complete.")] = False,
) -> None:
    """Push the trained policy left and right (paper S4) to find its advantage side."""
    with interrupts_held():
        from agile_cli.pipeline.registry import StageOptions, run_stage
        from agile_cli.symmetry.impact_test import ImpactTestConfig, ImpactTestResult, RoundRecord

    path = resolve_run(run)
    try:
        cfg = ImpactTestConfig(interval_s=interval_s, pushes_per_test=pushes_per_test, settle_s=settle_s,
                               tests_per_round=tests_per_round, replicas=replicas, v_max0=v_max0,
                               max_rounds=max_rounds, seed=seed)
    except ValidationError as e:
        fail(f"invalid impact-test option: {_first_error(e)}")

    def progress(r: RoundRecord) -> None:
        if not as_json:
            console.print(f"round {r.round}: V_max {r.v_max:.3f} m/s, falls left {r.falls_left}, "
                          f"right {r.falls_right} of {r.tests} tests (p = {r.p_value:.3g})", highlight=False)

    log = (lambda _msg: None) if as_json else console.print
    outcome = run_stage("impact-test", path, StageOptions(impact_test=cfg.model_dump(), on_round=progress),
                        force=force, log=log)
    skipped, result = outcome.skipped, ImpactTestResult.model_validate(outcome.detail)
    if as_json:
        print(json_text({"skipped": skipped, **result.model_dump(mode="json")}))
        return
    table = Table(title=f"impact test of {result.policy_source}", header_style="bold cyan")
    for col in ("round", "V_max (m/s)", "falls left", "falls right", "tests", "decision", "p (Fisher)"):
        table.add_column(col, justify="right")
    for r in result.rounds:
        table.add_row(str(r.round), f"{r.v_max:.3f}", str(r.falls_left), str(r.falls_right), str(r.tests),
                      r.result or ("V_max x 0.5" if r.falls_left else "V_max x 1.5"),
                      f"{r.p_value:.3g}" + (" *" if r.significant else ""))
    console.print(table)
    style = _SIDE_STYLE[result.result]
    verdict = "undecided" if result.result == "undecided" else f"{result.result} advantage"
    evidence = "" if result.p_value is None else (
        f", p = {result.p_value:.3g}: " + ("significant" if result.significant else "[yellow]not significant[/] (p >= 0.05)"))
    console.print(f"result: [{style}]{verdict}[/]{evidence} (written to {path}/impact-test/)")


def mirror(
    run: Annotated[str, typer.Argument(help="A run whose impact-test stage is complete.")],
    band: Annotated[float, typer.Option(help="Hysteresis half-width of the roll selector (rad).")] = 0.05,
    force: Annotated[bool, typer.Option(help="Redo the stage even if it is complete.")] = False,
) -> None:
    """Build the composite controller: trained policy + mirror-world network + roll selector."""
    with interrupts_held():
        from agile_cli.pipeline.registry import StageOptions, run_stage

    path = resolve_run(run)
    if not (math.isfinite(band) and band >= 0):
        fail(f"--band must be a finite number >= 0 rad, got {band}")
    out = run_stage("mirror", path, StageOptions(mirror_band=band), force=force, log=console.print).detail
    style = _SIDE_STYLE[out["advantage"]]
    console.print(f"composite controller: original network on the [{style}]{out['advantage']}[/] side, "
                  f"mirror-world network on the other, band {out['band']} rad -> {out['path']}")


def evaluate_symmetry(
    run: Annotated[str, typer.Argument(help="A run whose mirror stage is complete.")],
    tests_per_side: Annotated[int, typer.Option(help="Pushed tests per side and controller.")] = 60,
    v_max: Annotated[float | None, typer.Option(help="Push V_max (m/s); default: the impact test's last V_max.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of resets and push draws (shared by both controllers).")] = 2024,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fall rates by push side (95% CIs) of the plain policy and the composite controller."""
    with interrupts_held():
        from agile_cli.evaluation.symmetry_eval import evaluate_symmetry as run_evaluation

    path = resolve_run(run)
    if tests_per_side <= 0:
        fail(f"--tests-per-side must be positive, got {tests_per_side}")
    if v_max is not None and not (math.isfinite(v_max) and v_max > 0):
        fail(f"--v-max must be a finite positive speed, got {v_max}")
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    with interrupts_held():
        from agile_cli.run.lock import run_lock

    with run_lock(path, "agile evaluate-symmetry"):  # writes RUN/evaluate/symmetry.json
        report = run_evaluation(path, tests_per_side=tests_per_side, v_max=v_max, seed=seed)
    if as_json:
        print(json_text(report))
        return
    table = Table(title=f"push tests at V_max {report['v_max']:.3f} m/s, {tests_per_side} per side "
                        f"({report['advantage']} advantage, band {report['band']} rad)", header_style="bold cyan")
    for col in ("controller", "falls pushed left", "falls pushed right"):
        table.add_column(col, justify="right")
    for name in ("plain", "composite"):
        table.add_row(name, _rate(report[name]["left"]), _rate(report[name]["right"]))
    console.print(table)
    res = report["residual"]
    console.print(f"symmetry residual ||pi(Ms) - M_a pi(s)||: mean {res['mean']:.4f}, max {res['max']:.4f} "
                  f"(mean ||pi(s)|| {res['mean_action_norm']:.4f}, {res['states']} states)", highlight=False)
    console.print(f"written to {path}/evaluate/symmetry.json", highlight=False)


def _rate(stats: dict[str, Any]) -> str:
    lo, hi = stats["ci95"]
    return f"{stats['falls']}/{stats['tests']} = {stats['rate']:.0%} [{lo:.0%}, {hi:.0%}]"


def _first_error(error: ValidationError) -> str:
    """`field: message` of a pydantic ValidationError's first problem."""
    first = error.errors()[0]
    return f"{'.'.join(str(p) for p in first['loc'])}: {first['msg']}"
