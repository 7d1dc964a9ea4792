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
    evaluate_transfer = true           # also the transfer conditions (evaluation/transfer.py)
    export_format = "onnx"             # onnx | pt2
    [pipeline.impact_test]             # any ImpactTestConfig field
    replicas = 4
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator

from agile_cli.choices import CONTROLLERS, EXPORT_FORMATS
from agile_cli.env.config import Strict
from agile_cli.pipeline.registry import StageOptions, StageOutcome, run_stage
from agile_cli.rl.config import ConfigError, format_validation_error, read_toml, resolve_config
from agile_cli.run.lock import run_lock
from agile_cli.run.stages import STAGES


class PipelineConfig(Strict):
    run_dir: Path
    stages: tuple[str, ...] = STAGES
    curriculum_epochs: int | None = Field(None, gt=0)
    impact_test: dict[str, Any] = Field(default_factory=dict)
    mirror_band: float = Field(0.05, ge=0)
    evaluate_controller: Literal[CONTROLLERS] = "composite"
    # the evaluate stage also runs the transfer conditions (evaluation/transfer.py: another A1
    # description, the A1 motor, 20 ms latency), which the `transfer` targets read
    evaluate_transfer: bool = False
    export_format: Literal[EXPORT_FORMATS] = "onnx"

    @field_validator("stages")
    @classmethod
    def _known_stages(cls, stages: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [s for s in stages if s not in STAGES]
        if unknown:
            raise ValueError(f"unknown stage(s) {', '.join(unknown)}; stages are {', '.join(STAGES)}")
        return stages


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
                 reporter: Callable[[dict], None] | None = None,
                 timings: dict[str, float] | None = None) -> dict[str, StageOutcome]:
    """Run the stages listed in the file through the stage registry; returns each stage's
    outcome (and fills `timings` with each stage's wall-clock seconds, if given)."""
    pipe, cfg = load_pipeline(path)
    options = StageOptions(train=cfg, reporter=reporter, curriculum_epochs=pipe.curriculum_epochs,
                           impact_test=pipe.impact_test, mirror_band=pipe.mirror_band,
                           evaluate_controller=pipe.evaluate_controller,
                           evaluate_transfer=pipe.evaluate_transfer, export_format=pipe.export_format)
    outcomes: dict[str, StageOutcome] = {}
    with run_lock(pipe.run_dir, f"agile pipeline {path}"):  # held across the stages: no writer slips in between
        _run_stages(pipe, options, outcomes, force=force, log=log, timings=timings)
    return outcomes


def _run_stages(pipe: PipelineConfig, options: StageOptions, outcomes: dict[str, StageOutcome], *, force: bool,
                log: Callable[[str], None], timings: dict[str, float] | None) -> None:
    for stage in pipe.stages:
        log(f"== stage {stage}")
        started = time.perf_counter()
        outcomes[stage] = run_stage(stage, pipe.run_dir, options, force=force, log=log)
        if timings is not None:
            timings[stage] = round(time.perf_counter() - started, 2)
        if outcomes[stage].status == "interrupted":  # Ctrl-C (or a time budget): the later stages wait for a rerun
            log(f"{stage}: interrupted after its last checkpoint; rerun the pipeline to continue")
            break
