"""The stages of a run, declared once: train, curriculum, impact-test, mirror, evaluate, export.

Each `Stage` names what it requires (stages that must be complete first), what its inputs
hash covers (the stage skips itself when a marker with the same hash exists), and the
function that does the work. `run_stage` is the one way to run a stage: the CLI commands
and `agile pipeline` both call it, so prerequisites, skipping and `--force` behave the
same for every stage, and every stage answers with a `StageOutcome`.

    outcome = run_stage("mirror", run_dir, StageOptions(mirror_band=0.1))
    outcome.status   # "complete", "skipped", "incomplete" or "interrupted"
    outcome.detail   # what the stage reports (its result), JSON-able
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agile_cli.rl.config import TrainConfig
from agile_cli.run.layout import MANIFEST_FILE, RunError
from agile_cli.run.lock import run_lock
from agile_cli.run.stages import STAGES as STAGE_ORDER
from agile_cli.run.stages import StageOutcome, require_complete
from agile_cli.tracking.manifest import RunManifest

Log = Callable[[str], None]


@dataclass
class StageOptions:
    """Every stage's settings; each stage reads its own (defaults are the CLI's)."""

    train: TrainConfig | None = None  # train: the config of a new run (None: resume the run)
    accept_changes: bool = False  # train, resuming: despite a config file or code changed since the start
    reporter: Callable[[dict], None] | None = None  # train, curriculum: called with every epoch's record
    curriculum_epochs: int | None = None  # curriculum: total epochs (default: per-terrain budget x terrains)
    impact_test: dict[str, Any] = field(default_factory=dict)  # impact-test: ImpactTestConfig fields
    on_round: Callable[[Any], None] | None = None  # impact-test: called with every round's record
    mirror_band: float = 0.05  # mirror: selector hysteresis (rad)
    evaluate_controller: str = "composite"  # evaluate: policy | composite
    evaluate_transfer: bool = False  # evaluate: the transfer conditions too (evaluation/transfer.py)
    evaluate_video: bool = False  # evaluate: render clips too
    evaluate_only: tuple[str, ...] = ()  # evaluate: a part of the suite (the stage stays incomplete)
    evaluate_quick: bool = False  # evaluate: only the flat-ground check; writes nothing into the run
    quick_envs_per_command: int = 32  # evaluate --quick: robots per command
    quick_speeds: tuple[float, ...] | None = None  # evaluate --quick: its forward speed commands; None: QUICK_SPEEDS
    evaluate_actuator: dict[str, Any] = field(default_factory=dict)  # evaluate: other motors ({"motor", "latency_s"})
    evaluate_robot: Path | None = None  # evaluate: another description of the A1 (an MJCF file)
    export_format: str = "onnx"  # export: onnx | pt2
    export_allow_incomplete: bool = False  # export: a run whose train stage has not finished (recorded)


@dataclass(frozen=True)
class Stage:
    name: str
    requires: tuple[str, ...]
    inputs: str  # what the stage's inputs hash covers
    work: Callable[[Path, StageOptions, bool, Log], StageOutcome]
    writes: Callable[[StageOptions], bool] = lambda options: True  # False: a read-only use, no lock


# ----------------------------------------------------------------------------- the stages
def _train(run_dir: Path, o: StageOptions, force: bool, log: Log) -> StageOutcome:
    from agile_cli.pipeline import runs

    if o.train is None:  # agile train --resume RUN
        if force:
            raise RunError("--force starts a run over and --resume continues one: give one of them "
                           "(--accept-changes resumes despite a changed config or code)")
        result = runs.resume_training(run_dir, accept_changes=o.accept_changes, reporter=o.reporter)
    elif (run_dir / MANIFEST_FILE).exists() and not force:  # the same config continues the run there
        result = runs.continue_or_refuse(run_dir, o.train, reporter=o.reporter)
    else:
        result = runs.start_training(o.train, run_dir, force=force, reporter=o.reporter)
    status = "skipped" if result.get("skipped") else ("complete" if result["status"] == "finished" else "interrupted")
    return StageOutcome("train", status, result)


def _curriculum(run_dir: Path, o: StageOptions, force: bool, log: Log) -> StageOutcome:
    from agile_cli.pipeline import runs

    result = runs.run_curriculum(run_dir, force=force, reporter=o.reporter, epochs=o.curriculum_epochs)
    status = "skipped" if result.get("skipped") else result["status"]
    return StageOutcome("curriculum", status, result)


def _impact_test(run_dir: Path, o: StageOptions, force: bool, log: Log) -> StageOutcome:
    from agile_cli.symmetry.impact_test import ImpactTestConfig, impact_test_stage

    skipped, result = impact_test_stage(run_dir, ImpactTestConfig(**o.impact_test), force=force,
                                        on_round=o.on_round, log=log)
    return StageOutcome("impact-test", "skipped" if skipped else "complete", result.model_dump(mode="json"))


def _mirror(run_dir: Path, o: StageOptions, force: bool, log: Log) -> StageOutcome:
    from agile_cli.symmetry.mirror_world import mirror_stage

    result = mirror_stage(run_dir, o.mirror_band, force=force, log=log)
    return StageOutcome("mirror", "skipped" if result["skipped"] else "complete", result)


def _evaluate(run_dir: Path, o: StageOptions, force: bool, log: Log) -> StageOutcome:
    """Every route of `agile evaluate`: --quick (writes nothing), --only (a part of the suite:
    the stage stays incomplete) and the whole suite (the stage)."""
    if o.evaluate_quick:
        from agile_cli.evaluation.quick import QUICK_SPEEDS, quick_evaluate
        from agile_cli.run.controller import load_controller

        from agile_cli.evaluation.suite import actuator_label, with_variant

        controller = load_controller(run_dir, o.evaluate_controller)
        env_cfg = with_variant(controller.cfg.env, o.evaluate_actuator, o.evaluate_robot)
        result = quick_evaluate(controller, env_cfg, speeds=o.quick_speeds or QUICK_SPEEDS,
                                envs_per_command=o.quick_envs_per_command)
        return StageOutcome("evaluate", "incomplete", {"quick": result, "controller": controller.kind,
                                                       "source": controller.source, "actuator": actuator_label(env_cfg),
                                                       "robot": env_cfg.robot})
    from agile_cli.evaluation.suite import run_suite

    partial = bool(o.evaluate_only or o.evaluate_actuator or o.evaluate_robot)  # not the stage: a part, other motors or robot
    result = run_suite(run_dir, o.evaluate_controller, only=o.evaluate_only or None, video=o.evaluate_video,  # type: ignore[arg-type]
                       force=force or partial, replace_other_controller=force,
                       actuator=o.evaluate_actuator or None, robot=o.evaluate_robot,
                       transfer=o.evaluate_transfer and not partial, log=log)
    status = "skipped" if result.get("skipped") else ("incomplete" if partial else "complete")
    return StageOutcome("evaluate", status, {k: str(v) if isinstance(v, Path) else v for k, v in result.items()})


def _export(run_dir: Path, o: StageOptions, force: bool, log: Log) -> StageOutcome:
    from agile_cli.export.controller import export_controller

    result = export_controller(run_dir, o.export_format, force=force, log=log, allow_incomplete=o.export_allow_incomplete)
    return StageOutcome("export", "skipped" if result["skipped"] else "complete", result)


STAGES: dict[str, Stage] = {stage.name: stage for stage in (
    Stage("train", (), "the resolved config and the code version", _train),
    Stage("curriculum", ("train",), "the config, the epoch budget, the train policy, the terrains, the code", _curriculum),
    Stage("impact-test", ("train",), "the test settings, the served policy, the code", _impact_test),
    Stage("mirror", ("impact-test",), "the band, the served policy, the impact-test result, the code", _mirror),
    # evaluate and export read the served policy, which may be a run's latest checkpoint:
    # a run in progress can be evaluated and exported
    Stage("evaluate", (), "the controller's file, the suite settings, the code", _evaluate,
          writes=lambda options: not options.evaluate_quick),
    Stage("export", (), "the format, the policy, the composite (if any), the manifest, the code", _export),
)}
assert tuple(STAGES) == STAGE_ORDER  # every stage named in choices.STAGES has its definition here, in that order


def run_stage(name: str, run_dir: Path, options: StageOptions | None = None, *, force: bool = False,
              log: Log = print) -> StageOutcome:
    """Run stage `name` of the run in `run_dir` (after checking what it requires)."""
    stage = STAGES[name]
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise RunError(f"{run_dir}: exists and is not a directory; choose another --run-dir")
    options = options or StageOptions()
    with run_lock(run_dir, f"agile {name}") if stage.writes(options) else nullcontext():  # one writer per run
        for required in stage.requires:
            require_complete(run_dir, required)  # StageError naming the command to run first
        if name != "train" and (run_dir / MANIFEST_FILE).exists():
            # later stages read or record into the manifest: a damaged one is refused before
            # minutes of work, not after (RunFileError names the file)
            RunManifest.load(run_dir / MANIFEST_FILE)
        return stage.work(run_dir, options, force, log)
