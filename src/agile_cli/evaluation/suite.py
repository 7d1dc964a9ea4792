"""`agile evaluate RUN`: the full evaluation suite of a trained controller.

`run_suite` loads the run's controller (`--controller policy|composite`), runs the
experiments of `EXPERIMENTS` (the registry of `evaluation.experiments`: all, or those
named by `--only`) one after another, renders clips if asked (`--video`), and writes
`report.md`, `metrics.json`, the figures and `episodes.mcap` into `RUN/evaluate/` (or
`out_dir`). A complete suite written to `RUN/evaluate/` also gets the stage marker
`RUN/evaluate/COMPLETE.json`, so `agile runs list` shows the stage; partial runs
(`--only`) and other folders do not.

Sizes: every experiment's run function has keyword knobs (robots per group, durations)
whose defaults are the suite's default size; `overrides` replaces them per experiment, e.g.
`{"terrains": {"envs_per_terrain": 2}}` (the tests run the suite tiny that way).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import ValidationError

from agile_cli.choices import CONTROLLERS
from agile_cli.control.batched import Controller
from agile_cli.env.config import EnvConfig
from agile_cli.errors import AgileError
from agile_cli.evaluation.experiments import EXPERIMENTS, ExperimentResult
from agile_cli.evaluation.transfer import CONDITIONS, FLAT_SPEEDS
from agile_cli.evaluation.report import CLIPS_DIR, write_report
from agile_cli.evaluation.video import render_clips
from agile_cli.run.controller import load_controller

STAGE = "evaluate"
DEFAULT_SEED = 0


class SuiteError(AgileError):
    """The suite cannot run as asked; the message says why."""


ControllerKind = Literal[CONTROLLERS]


def make_controller(run_dir: Path, kind: ControllerKind = "policy") -> tuple[Controller, EnvConfig, str]:
    """The run's controller of `kind` (`run.controller.load_controller`, the one way every command
    gets it), the run's environment config and the file it came from."""
    controller = load_controller(run_dir, kind)
    return controller, controller.cfg.env, controller.source


ROBOT_EXPERIMENTS = ("linear_speed", "omnidirectional", "disturbance")
"""What `--robot FILE.xml` runs unless `--only` says otherwise (with the flat check): top speed,
omnidirectional tracking and pushes, the figures a transfer to another model is judged by."""


def select_experiments(only: Sequence[str] | None, default: Sequence[str] | None = None) -> list[str]:
    """The experiments to run, in suite order (all, or `default`, unless `only` names some);
    SuiteError for unknown names."""
    if not only:
        return list(default or EXPERIMENTS)
    unknown = [name for name in only if name not in EXPERIMENTS]
    if unknown:
        raise SuiteError(f"unknown experiment(s) {', '.join(unknown)}; choose from {', '.join(EXPERIMENTS)}")
    return [name for name in EXPERIMENTS if name in only]


SMOOTHNESS_CUTOFF_HZ = 5.0  # the paper's transfer argument: a smooth drive signal (issue 21)


def transfer_signals(episodes) -> dict[str, float | None]:
    """What the paper's sim-to-real argument rests on, from the experiment's recorded robots:
    the share of the action signals' power above SMOOTHNESS_CUTOFF_HZ (each joint's signal
    minus its mean; 50 Hz control, so up to 25 Hz) and the share of control steps with a
    motor at its torque limit."""
    import numpy as np

    above = total = 0.0
    limit_steps = steps = 0
    for e in episodes:
        if e.action is None or len(e.action) < 4:
            continue
        signal = e.action - e.action.mean(axis=0)
        power = np.abs(np.fft.rfft(signal, axis=0)) ** 2
        freq = np.fft.rfftfreq(len(signal), d=e.dt)
        above += float(power[freq > SMOOTHNESS_CUTOFF_HZ].sum())
        total += float(power[freq > 0].sum())
        limit_steps += int(np.asarray(e.torque_at_limit).sum())
        steps += len(e.torque_at_limit)
    return {"action_power_above_5hz": above / total if total > 0 else None,
            "torque_limit_step_share": limit_steps / steps if steps else None}


def run_experiments(controller: Controller, env_cfg: EnvConfig, names: Sequence[str], *, seed: int = DEFAULT_SEED,
                    overrides: Mapping[str, Mapping[str, Any]] | None = None,
                    log: Callable[[str], None] = print) -> tuple[list[ExperimentResult], dict[str, float]]:
    """Run the named experiments; returns their results and wall-clock seconds per experiment."""
    results, seconds = [], {}
    for name in names:
        start = time.perf_counter()
        result = EXPERIMENTS[name].run(controller, env_cfg, seed, **dict((overrides or {}).get(name, {})))
        result.summary.update(transfer_signals(result.episodes))
        results.append(result)
        seconds[name] = round(time.perf_counter() - start, 2)
        log(f"evaluate: {name} done in {seconds[name]:.1f} s")
    return results, seconds


def run_suite(run_dir: Path, controller_kind: ControllerKind = "policy", only: Sequence[str] | None = None,
              video: bool = False, out_dir: Path | None = None, *, seed: int = DEFAULT_SEED,
              overrides: Mapping[str, Mapping[str, Any]] | None = None, force: bool = True,
              replace_other_controller: bool = False, actuator: Mapping[str, Any] | None = None,
              robot: Path | None = None, transfer: bool = False, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Evaluate RUN's controller and write the report; returns the paths written and the metrics.

    force=False (the pipeline) skips a complete suite whose marker carries the same inputs
    (controller source, settings, code) and returns {"skipped": True}. Results of another
    controller in the run's evaluate folder are never replaced silently: SuiteError,
    unless `replace_other_controller`. A part of the suite (`only`) written there leaves
    the stage incomplete (its marker goes: the folder no longer holds the whole suite).

    `actuator` ({"motor": "a1", "latency_s": 0.02}) evaluates on other motors than the run
    trained with; its results go to `RUN/evaluate/<motor>-<latency>ms/` (never the stage's).
    `robot` (an MJCF file, `robot.description`) evaluates on that description of the A1 instead
    of the training model: by default ROBOT_EXPERIMENTS and the flat check, and the report lists
    what differs from the training model; results in `RUN/evaluate/robot-<file>-<motor>-<latency>ms/`.
    `transfer` (the whole suite only) adds the transfer conditions (evaluation/transfer.py) to the
    stage, each into its folder under `RUN/evaluate/`.

    Raises SuiteError (unknown experiment) or run.controller.ControllerError (no policy, no
    composite controller) before any simulation starts.
    """
    from agile_cli.run.stages import clear_stage, inputs_hash, run_checkpointed, stage_dir, stage_status
    from agile_cli.tracking.manifest import code_version, config_hash

    run_dir = Path(run_dir)
    names = select_experiments(only, ROBOT_EXPERIMENTS if robot else None)
    controller, env_cfg, source = make_controller(run_dir, controller_kind)
    training_env = env_cfg
    default_out = stage_dir(run_dir, STAGE)
    if actuator or robot:
        env_cfg = with_variant(env_cfg, actuator, robot)
        out_dir = out_dir if out_dir is not None else default_out / variant_label(env_cfg)
    out = Path(out_dir) if out_dir is not None else default_out
    into_stage_folder = out.resolve() == default_out.resolve()
    complete_suite = names == list(EXPERIMENTS) and into_stage_folder
    settings = {"controller": controller_kind, "seed": seed, "overrides": dict(overrides or {}),
                **({"transfer": True} if transfer else {})}  # absent when off: earlier stages' hashes hold
    stage_hash = inputs_hash(Path(source), settings, code_version())
    will_skip = complete_suite and not force and stage_status(run_dir, STAGE, stage_hash) == "complete"
    if into_stage_folder and not will_skip:
        previous = _evaluated_controller(default_out)
        if previous not in (None, controller_kind) and not replace_other_controller:
            raise SuiteError(f"{default_out} holds the {previous} controller's results; evaluate it with "
                             f"--controller {previous}, or pass --force to replace them with the {controller_kind}'s")
    written: dict[str, Any] = {}

    def evaluate_into(folder: Path) -> list[Path]:
        log(f"evaluate: {controller_kind} controller from {source}, experiments {', '.join(names)}"
            + (f", on {robot}" if robot else ""))
        preamble, robot_context = (robot_section(controller, training_env, env_cfg, log,
                                                 **dict((overrides or {}).get("flat_check", {})))
                                   if robot else ([], None))
        # the terrains experiment judges "unseen" by what this run trained on, not by a fixed list
        knobs = {**(overrides or {}), "terrains": {"trained_on": controller.trained_on,
                                                   **dict((overrides or {}).get("terrains", {}))}}
        results, seconds = run_experiments(controller, env_cfg, names, seed=seed, overrides=knobs, log=log)
        videos = None
        if video:
            log("evaluate: rendering clips (software OpenGL: about a minute)")
            videos = render_clips([r.episodes[0] for r in results if r.episodes], folder / CLIPS_DIR)
            log(f"evaluate: {len(videos.files)} clips with MUJOCO_GL={videos.backend}" if videos.backend
                else f"evaluate: no video, {videos.error}")
        context = {"run": run_dir.name, "controller": controller_kind, "source": source, "seed": seed,
                   "actuator": actuator_label(env_cfg), **({"robot": robot_context} if robot else {}),
                   "experiments": ", ".join(names), "simulation_s": round(sum(seconds.values()), 1),
                   "seconds_per_experiment": seconds}
        extra = {"flat_check": robot_context["flat_check_experiment"]} if robot_context else {}
        paths = write_report(results, folder, context=context, videos=videos, preamble=preamble, extra_experiments=extra)
        log(f"evaluate: report {paths['report']}")
        written.update({"skipped": False, "out_dir": folder, **paths, "videos": videos,
                        "metrics": {r.name: r.metrics() for r in results}, "seconds": seconds})
        outputs = [paths["report"], paths["metrics"], paths["mcap"]]
        if transfer and complete_suite:
            outputs += [Path(p) / "metrics.json" for p in run_transfer(run_dir, controller_kind, seed=seed, overrides=overrides,
                                                                               log=log).values()]
        return outputs

    if complete_suite:  # the stage: skipped when complete with the same inputs, marked when done
        outcome = run_checkpointed(run_dir, STAGE, stage_hash, config_hash(settings), evaluate_into, force=force,
                                   log=log)
        return {"skipped": True, "out_dir": out} if outcome.skipped else written
    if into_stage_folder:
        clear_stage(run_dir, STAGE)  # a part of the suite there: the folder no longer holds the whole suite
    evaluate_into(out)
    return written


def with_actuator(env_cfg: EnvConfig, actuator: Mapping[str, Any]) -> EnvConfig:
    """The env config with other motors: `motor` and/or `latency_s` of its control settings."""
    cfg = env_cfg.model_copy(deep=True)
    control = cfg.control.model_copy(update=dict(actuator))
    try:
        return EnvConfig.model_validate({**cfg.model_dump(), "control": control.model_dump()})
    except ValidationError as err:  # e.g. a latency that is not whole physics steps: one line
        first = err.errors()[0]
        where, message = ".".join(str(p) for p in first["loc"]), first["msg"].removeprefix("Value error, ")
        raise SuiteError(f"{where}: {message}" if where else message) from None


def with_robot(env_cfg: EnvConfig, robot: Path) -> EnvConfig:
    """The env config on another description of the A1 (an MJCF file): its time step, and as
    many physics steps per control step as keep the run's control rate."""
    from agile_cli.robot.description import file_timestep

    robot = Path(robot)
    dt = file_timestep(robot)  # RobotFileError for a missing or unreadable file
    steps = env_cfg.control_dt / dt
    if round(steps) < 1 or abs(steps - round(steps)) > 1e-6:
        raise SuiteError(f"{robot}: its timestep {dt:g} s does not divide the controller's control step "
                         f"{env_cfg.control_dt:g} s")
    control = env_cfg.control.model_copy(update={"physics_dt": dt, "substeps": int(round(steps))})
    return EnvConfig.model_validate({**env_cfg.model_dump(), "robot": str(robot.resolve()), "control": control.model_dump()})


def with_variant(env_cfg: EnvConfig, actuator: Mapping[str, Any] | None = None, robot: Path | None = None) -> EnvConfig:
    """The env config with other motors (`with_actuator`) and/or on another robot description (`with_robot`)."""
    # the robot first: its time step decides which latencies are whole physics steps
    cfg = with_robot(env_cfg, robot) if robot else env_cfg
    return with_actuator(cfg, actuator) if actuator else cfg


def variant_label(env_cfg: EnvConfig) -> str:
    """e.g. 'a1-20ms' or 'robot-a1_independent-ideal-0ms': the folder of an evaluation on other motors or robots."""
    label = actuator_label(env_cfg)
    return f"robot-{Path(env_cfg.robot).stem}-{label}" if env_cfg.robot else label


def robot_section(controller: Controller, training_env: EnvConfig, env_cfg: EnvConfig,
                  log: Callable[[str], None] = print, **flat_check: Any) -> tuple[list[str], dict[str, Any]]:
    """The report's lines on another robot description: what differs from the training model,
    and the flat check (`evaluation.quick`, its knobs `flat_check`) on it; and the same as data
    for metrics.json."""
    from agile_cli.env.batched import build_robot_model
    from agile_cli.env.terrain import EVALUATION_TERRAIN_SEEDS, make_ground
    from agile_cli.evaluation.quick import quick_evaluate
    from agile_cli.evaluation.report import markdown_table
    from agile_cli.evaluation.experiments.terrain import TERRAIN_SET
    from agile_cli.robot.description import describe_differences, describe_ground_friction

    ground = make_ground("flat", 0)
    differences = describe_differences(build_robot_model(env_cfg, ground), build_robot_model(training_env, ground))
    # the friction a foot meets on each terrain: the ground's own, on this description as in training
    grounds = {terrain: make_ground(terrain, EVALUATION_TERRAIN_SEEDS[0]) for terrain in TERRAIN_SET}
    differences += describe_ground_friction({terrain: (build_robot_model(env_cfg, g), build_robot_model(training_env, g))
                                             for terrain, g in grounds.items()})
    log("evaluate: flat check on the robot description")
    flat = quick_evaluate(controller, env_cfg, **flat_check)
    robots = flat_check.get("envs_per_command", 32)
    flat_rows = [{"command vx (m/s)": speed, "mean abs vx error (m/s)": r["abs_vx_err"],
                  "mean vx - command (m/s)": r["vx_bias"], "fall rate": r["fall_rate"]} for speed, r in flat.items()]
    lines = [f"## The robot description: {env_cfg.robot}", "",
             "The controller runs on this description instead of the model it trained on: its joints matched by name, "
             "its drive set to the controller's kp / kd / torque limit, its time step "
             f"({env_cfg.control.physics_dt:g} s, {env_cfg.control.substeps} physics steps per control step), contact "
             "settings, damping, friction loss, masses and collision shapes kept; the ground is the project's "
             "(robot/description.py). What differs from the training model:", "",
             *markdown_table(differences), "",
             f"Flat check ({robots} robots per command, 2 s settling then 6 s measured, deterministic actions):", "",
             *markdown_table(flat_rows), ""]
    experiment = {"title": "Flat check: forward speed on flat ground", "summary": flat_check_summary(flat), "groups": flat_rows}
    return lines, {"file": env_cfg.robot, "differences": differences, "flat_check": flat,
                   "flat_check_experiment": experiment}


def flat_check_summary(flat: Mapping[str, Mapping[str, float | None]]) -> dict[str, float | None]:
    """The flat check's numbers as an experiment summary (the transfer targets read it): per
    command and the worst over them; a command whose robots all fell has no error, so no worst."""
    errors = [r["abs_vx_err"] for r in flat.values()]
    return {"worst_abs_vx_err_mps": None if None in errors else max(errors),
            "worst_fall_rate": max(r["fall_rate"] for r in flat.values()),
            **{f"abs_vx_err_mps_at_{speed}": r["abs_vx_err"] for speed, r in flat.items()},
            **{f"vx_bias_mps_at_{speed}": r["vx_bias"] for speed, r in flat.items()},
            **{f"fall_rate_at_{speed}": r["fall_rate"] for speed, r in flat.items()}}


def actuator_label(env_cfg: EnvConfig) -> str:
    """e.g. 'ideal-0ms' or 'a1-20ms': the motors an evaluation ran on."""
    return f"{env_cfg.control.motor}-{round(env_cfg.control.latency_s * 1000):d}ms"


def _evaluated_controller(out: Path) -> str | None:
    """The controller whose results `out` holds (from its metrics.json), None if none."""
    import json

    from agile_cli.evaluation.report import METRICS_FILE

    try:
        return json.loads((out / METRICS_FILE).read_text())["context"]["controller"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def read_metrics(run_dir: Path) -> dict[str, Any]:
    """The experiments' numbers of a run's finished evaluate stage (`RUN/evaluate/metrics.json`)."""
    import json

    from agile_cli.evaluation.report import METRICS_FILE

    path = Path(run_dir) / STAGE / METRICS_FILE
    try:
        return json.loads(path.read_text())["experiments"]
    except (FileNotFoundError, ValueError, KeyError):
        raise SuiteError(f"{path}: no readable evaluation metrics; rerun `agile evaluate --force`") from None


def run_transfer(run_dir: Path, controller_kind: str, *, seed: int, overrides: dict[str, Any] | None = None,
                 log: Callable[[str], None] = print) -> dict[str, Path]:
    """Every transfer condition's evaluation (evaluation/transfer.py) into its folder; returns
    {folder: its path}. `overrides`: the experiments' size knobs, as the suite's (the flat
    check's commands stay the conditions' FLAT_SPEEDS)."""
    overrides = dict(overrides or {})
    overrides["flat_check"] = {**dict(overrides.get("flat_check", {})), "speeds": FLAT_SPEEDS}
    written = {}
    for condition in CONDITIONS:
        log(f"evaluate: transfer, {condition.folder}")
        result = run_suite(run_dir, controller_kind, only=condition.experiments,  # type: ignore[arg-type]
                           actuator=condition.actuator, robot=condition.robot, seed=seed,
                           overrides=overrides, log=log)
        written[condition.folder] = result["out_dir"]
    return written
