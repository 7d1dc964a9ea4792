"""`agile pipeline experiments/<name>.toml`: every stage of a run, in order, each skipped
when it is already complete with the same inputs.

  train -> curriculum -> impact-test -> mirror -> evaluate -> export

The file is a training config (preset, [env], [ppo], ...) plus a `[pipeline]` table:

    [pipeline]
    run_dir = "runs/pipeline-s3"
    stages = ["train", "curriculum", "impact-test", "mirror", "evaluate", "export"]
    curriculum_epochs = 600            # optional, default: per-terrain budget x terrains
    mirror_band = 0.05                 # rad, selector hysteresis
    evaluate_controller = "composite"  # policy | composite
    export_format = "onnx"             # onnx | pt2
    [pipeline.impact_test]             # any ImpactTestConfig field
    replicas = 4
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError

from agile_cli.env.config import Strict
from agile_cli.rl.config import ConfigError, format_validation_error, read_toml, resolve_config
from agile_cli.run.stages import STAGES


class PipelineConfig(Strict):
    run_dir: Path
    stages: tuple[Literal["train", "curriculum", "impact-test", "mirror", "evaluate", "export"], ...] = STAGES  # type: ignore[assignment]
    curriculum_epochs: int | None = Field(None, gt=0)
    impact_test: dict[str, Any] = Field(default_factory=dict)
    mirror_band: float = Field(0.05, ge=0)
    evaluate_controller: Literal["policy", "composite"] = "composite"
    export_format: Literal["onnx", "pt2"] = "onnx"


def load_pipeline(path: Path) -> tuple[PipelineConfig, Any]:
    path = Path(path)
    data = read_toml(path, "pipeline file")
    if "pipeline" not in data:
        raise ConfigError(f"{path}: no [pipeline] table (needs at least pipeline.run_dir)")
    try:
        pipe = PipelineConfig.model_validate(data["pipeline"])
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, f"{path} [pipeline]").replace("  ", "  pipeline.")) from None
    order = [s for s in STAGES if s in pipe.stages]
    if list(pipe.stages) != order:
        raise ConfigError(f"{path}: pipeline.stages must follow the order {', '.join(STAGES)}")
    from agile_cli.symmetry.impact_test import ImpactTestConfig

    try:
        ImpactTestConfig(**pipe.impact_test)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, f"{path} [pipeline.impact_test]")) from None
    train_cfg = resolve_config(data.get("preset", "small"), path)
    return pipe, train_cfg


def run_pipeline(path: Path, *, force: bool = False, log: Callable[[str], None] = print,
                 reporter: Callable[[dict], None] | None = None, timings: dict[str, float] | None = None) -> dict[str, Any]:
    """Run the stages listed in the file; returns a summary per stage (and fills `timings`
    with each stage's wall-clock seconds, if given)."""
    from agile_cli.pipeline import runs

    pipe, cfg = load_pipeline(path)
    run_dir = pipe.run_dir
    summary: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    for stage in pipe.stages:
        log(f"== stage {stage}")
        started = time.perf_counter()
        if stage == "train":
            if (run_dir / "manifest.json").exists() and not force:
                summary[stage] = runs.resume_training(run_dir, reporter=reporter)
            else:
                summary[stage] = runs.start_training(cfg, run_dir, force=force, reporter=reporter)
        elif stage == "curriculum":
            summary[stage] = runs.run_curriculum(run_dir, force=force, reporter=reporter, epochs=pipe.curriculum_epochs)
        elif stage == "impact-test":
            from agile_cli.symmetry.impact_test import ImpactTestConfig, impact_test_stage

            skipped, result = impact_test_stage(run_dir, ImpactTestConfig(**pipe.impact_test), force=force, log=log)
            summary[stage] = {"skipped": skipped, "result": result.result}
        elif stage == "mirror":
            from agile_cli.symmetry.mirror_world import mirror_stage

            summary[stage] = mirror_stage(run_dir, pipe.mirror_band, force=force, log=log)
        elif stage == "evaluate":
            from agile_cli.evaluation.suite import run_suite

            summary[stage] = run_suite(run_dir, pipe.evaluate_controller, force=force, log=log)
        elif stage == "export":
            from agile_cli.export.controller import export_controller

            summary[stage] = export_controller(run_dir, pipe.export_format, force=force, log=log)
        seconds[stage] = round(time.perf_counter() - started, 2)
    if timings is not None:
        timings.update(seconds)
    return summary
