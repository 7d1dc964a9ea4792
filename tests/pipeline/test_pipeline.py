"""`agile pipeline`: stages run in order, and a rerun skips every finished stage."""

import pytest

from agile_cli.pipeline.pipeline import load_pipeline, run_pipeline
from agile_cli.rl.config import ConfigError
from agile_cli.run.stages import require_complete

PIPELINE = """
preset = "smoke"
seed = 2
epochs = 1
torch_threads = 1
[env]
threads = 2
[curriculum]
epochs_per_terrain = 1
[pipeline]
run_dir = "{run_dir}"
stages = ["train", "curriculum", "impact-test", "mirror", "export"]
export_format = "pt2"
[pipeline.impact_test]
replicas = 1
pushes_per_test = 1
settle_s = 0.2
interval_s = 0.6
max_rounds = 12
"""


def test_pipeline_runs_stages_in_order_then_skips_them(tmp_path):
    run_dir = tmp_path / "run"
    file = tmp_path / "pipe.toml"
    file.write_text(PIPELINE.format(run_dir=run_dir))
    first = run_pipeline(file, log=lambda m: None)
    assert list(first) == ["train", "curriculum", "impact-test", "mirror", "export"]
    # one epoch per terrain cannot hold the reward threshold: the curriculum ends incomplete,
    # and the later stages go on with the train policy
    assert first["curriculum"].status == "incomplete"
    for stage in ("train", "impact-test", "mirror", "export"):
        assert require_complete(run_dir, stage)["stage"] == stage
    assert (run_dir / "export" / "controller.pt2").exists()
    second = run_pipeline(file, log=lambda m: None)
    assert second.pop("curriculum").status == "incomplete"  # a rerun does not make it complete
    assert all(outcome.skipped for outcome in second.values()), second


def test_the_pipeline_runs_every_stage_with_the_filtered_tracking_error(tmp_path):
    """experiments/pipeline-filtered.toml's observation (51 values: Table S1's and the clipped
    filtered error) through every stage: the curriculum, the impact test and the mirror world
    run on the longer layout and the exported controller takes 51 inputs."""
    import json

    run_dir = tmp_path / "run"
    file = tmp_path / "pipe.toml"
    file.write_text(PIPELINE.format(run_dir=run_dir)
                    + "[env.observation]\ntracking_error_lowpass_s = 0.5\ntracking_error_lowpass_clip = 0.3\n")
    outcomes = run_pipeline(file, log=lambda m: None)
    for stage in ("train", "impact-test", "mirror", "export"):
        assert outcomes[stage].status == "complete", (stage, outcomes[stage])
    meta = json.loads((run_dir / "export" / "controller.json").read_text())
    assert meta["observation"]["size"] == 51 and meta["observation"]["tracking_error_lowpass"]["clip"] == 0.3


def test_pipeline_file_errors_name_the_problem(tmp_path):
    file = tmp_path / "p.toml"
    file.write_text('preset = "smoke"\n')
    with pytest.raises(ConfigError, match="no \\[pipeline\\] table"):
        load_pipeline(file)
    file.write_text('[pipeline]\nrun_dir = "x"\nstages = ["mirror", "train"]\n')
    with pytest.raises(ConfigError, match="order"):
        load_pipeline(file)
    file.write_text('[pipeline]\nrun_dir = "x"\nstages = ["fly"]\n')
    with pytest.raises(ConfigError, match="pipeline.stages"):
        load_pipeline(file)
    with pytest.raises(ConfigError, match="not found"):
        load_pipeline(tmp_path / "missing.toml")


def test_bench_pipeline_times_every_stage_and_reads_the_targets(tmp_path, monkeypatch):
    import json

    from agile_cli.bench.pipeline_bench import bench_pipeline
    from agile_cli.evaluation.targets import TARGETS, read_targets

    file = tmp_path / "pipe.toml"
    file.write_text(PIPELINE.format(run_dir=tmp_path / "run"))
    result = bench_pipeline(file, tmp_path / "bench-run", log=lambda m: None)
    assert list(result["stage_seconds"]) == ["train", "curriculum", "impact-test", "mirror", "export"]
    assert all(seconds > 0 for seconds in result["stage_seconds"].values())
    assert result["curriculum"]["status"] == "incomplete" and result["targets"] == []  # no evaluate stage here
    assert (tmp_path / "bench-run" / "bench-pipeline.json").exists() and not (tmp_path / "run").exists()

    # a robot that stands still (the suite's negative control) meets none of the targets
    standing = {"linear_speed": {"fastest_measured_speed_median_mps": 0.02, "highest_tracked_command_median_mps": 0.0,
                                 "knee_contact_step_share_up_to_2_mps": 0.0},
                "disturbance": {"push_survival": 0.5}, "omnidirectional": {"xy_error_mps": 1.5, "fall_rate": 0.0},
                "terrains": {"slopes_survived": 1.0, "steps_survived": 1.0, "survival_unseen_terrains": 1.0,
                             "flat_tracking_error_mps": 1.0},
                "angular_speed": {"ratio_to_command_median": None}}
    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"experiments": {k: {"summary": v} for k, v in standing.items()}}))
    rows = {r["target"]: r for r in read_targets(metrics.parent)}
    assert len(rows) == len(TARGETS)
    failed = {name for name, r in rows.items() if not r["met"]}
    assert {"linear_speed.fastest_measured_speed_median_mps", "omnidirectional.xy_error_mps", "disturbance.push_survival",
            "angular_speed.ratio_to_command_median", "terrains.flat_tracking_error_mps"} <= failed
    assert rows["linear_speed.knee_contact_step_share_up_to_2_mps"]["met"]  # standing never touches a knee


def test_every_stage_runs_through_the_registry_with_the_same_rules(tmp_path):
    import pytest as _pytest

    from agile_cli.pipeline.registry import STAGES, StageOptions, run_stage
    from agile_cli.run.stages import STAGES as MARKER_ORDER
    from agile_cli.run.stages import StageError

    assert tuple(STAGES) == MARKER_ORDER
    empty = tmp_path / "empty"
    empty.mkdir()
    for name, stage in STAGES.items():
        for required in stage.requires:  # a stage whose prerequisite is missing says what to run first
            with _pytest.raises(StageError, match=f"run `agile {required}` first"):
                run_stage(name, empty)

    run_dir = tmp_path / "run"
    file = tmp_path / "pipe.toml"
    file.write_text(PIPELINE.format(run_dir=run_dir))
    run_pipeline(file, log=lambda m: None)
    again = run_stage("export", run_dir, StageOptions(export_format="pt2"), log=lambda m: None)
    assert again.skipped and again.status == "skipped"
    forced = run_stage("export", run_dir, StageOptions(export_format="pt2"), force=True, log=lambda m: None)
    assert forced.status == "complete" and not forced.skipped


def test_every_pipeline_file_of_experiments_loads():
    from pathlib import Path

    from agile_cli.pipeline.pipeline import load_pipeline

    files = sorted(p for p in (Path(__file__).parents[2] / "experiments").glob("*.toml") if "[pipeline]" in p.read_text())
    assert {p.name for p in files} >= {"pipeline.toml", "pipeline-fast.toml"}
    loaded = {p.name: load_pipeline(p) for p in files}
    default, fast = loaded["pipeline.toml"], loaded["pipeline-fast.toml"]
    # the filtered pipeline is the default with the clipped filtered tracking error, nothing else
    filtered = loaded["pipeline-filtered.toml"][1]
    assert filtered.env.obs_layout.size == 51 and filtered.env.observation.tracking_error_lowpass_clip == 0.3
    assert filtered.model_copy(update={"env": default[1].env}) == default[1]
    assert filtered.env.model_copy(update={"observation": default[1].env.observation}) == default[1].env
    assert (default[1].epochs, fast[1].epochs, fast[0].curriculum_epochs) == (350, 250, 300)
    assert default[0].curriculum_epochs is None  # the default: per-terrain budget x terrains
