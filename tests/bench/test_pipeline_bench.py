"""The strength-target table: bounds, missing values, and the verdict across seeds."""

import json

import pytest

from agile_cli.bench.pipeline_bench import across_seeds
from agile_cli.evaluation.experiments.result import Target
from agile_cli.evaluation.targets import TARGETS, read_targets, targets_of


def _metrics(tmp_path, name, summaries, variant=""):
    """An evaluate folder `tmp_path/name` with these summaries (in its `variant` subfolder)."""
    folder = tmp_path / name
    (folder / variant).mkdir(parents=True, exist_ok=True)
    (folder / variant / "metrics.json").write_text(json.dumps({"experiments": {e: {"summary": s} for e, s in summaries.items()}}))
    return folder


def test_bounds_and_missing_values():
    assert Target("x", "k", low=0.9).met(0.9) and not Target("x", "k", low=0.9).met(0.89)
    assert Target("x", "k", low=0.9, high=1.1).met(1.0) and not Target("x", "k", low=0.9, high=1.1).met(1.2)
    assert not Target("x", "k", high=0.1).met(None)  # not measured: not met
    assert not Target("x", "k", low=0.5).met(True)  # a flag is not a number
    assert Target("x", "k").met(True) and not Target("x", "k").met(False) and not Target("x", "k").met(1.0)


def test_a_target_is_met_across_seeds_only_when_every_seed_meets_it(tmp_path):
    targets = (Target("terrains", "steps_survived", low=0.95), Target("omnidirectional", "xy_error_mps", high=0.25))
    seeds = [{"targets": read_targets(_metrics(tmp_path, f"s{i}.json", {
        "terrains": {"steps_survived": steps}, "omnidirectional": {"xy_error_mps": 0.1}}), targets)}
        for i, steps in enumerate((1.0, 0.97, 0.875))]
    rows = across_seeds(seeds)
    assert rows[0]["values"] == [1.0, 0.97, 0.875] and not rows[0]["met"]  # one lucky seed cannot carry it
    assert abs(rows[0]["mean"] - (1.0 + 0.97 + 0.875) / 3) < 1e-12 and rows[0]["min"] == 0.875
    assert rows[1]["met"] and rows[1]["values"] == [0.1, 0.1, 0.1]


def test_every_target_names_an_experiment_of_the_suite():
    from agile_cli.choices import EXPERIMENTS

    assert {t.experiment for t in TARGETS} <= set(EXPERIMENTS) | {"flat_check"}  # the description's flat check
    assert [t.set for t in TARGETS] == sorted((t.set for t in TARGETS), key=("paper", "skills", "transfer").index)
    assert (len(targets_of("paper")), len(targets_of("skills")), len(targets_of("transfer"))) == (11, 18, 9)
    assert len({t.name for t in TARGETS}) == len(TARGETS)  # each declared once


def test_an_unknown_set_is_refused():
    with pytest.raises(ValueError, match="unknown set 'v3'"):
        Target("x", "k", set="v3")


def test_a_variants_target_reads_that_evaluations_metrics(tmp_path):
    t = Target("omnidirectional", "xy_error_mps", high=0.3, set="transfer", variant="a1-20ms")
    folder = _metrics(tmp_path, "evaluate", {"omnidirectional": {"xy_error_mps": 0.9}})  # the nominal suite's
    [row] = read_targets(folder, (t,))
    assert row["value"] is None and not row["met"]  # no variant evaluation: not measured, not met
    _metrics(tmp_path, "evaluate", {"omnidirectional": {"xy_error_mps": 0.2}}, variant="a1-20ms")
    [row] = read_targets(folder, (t,))
    assert row == {"target": "a1-20ms/omnidirectional.xy_error_mps", "set": "transfer", "bound": "<= 0.3",
                   "value": 0.2, "met": True}


def test_results_written_with_the_old_set_names_read_as_paper_and_skills():
    old = [{"targets": [{"target": "a.b", "version": "v1", "bound": ">= 1", "value": 2, "met": True},
                        {"target": "c.d", "version": "v2", "bound": "true", "value": True, "met": True}]}]
    assert [(r["target"], r["set"]) for r in across_seeds(old)] == [("a.b", "paper"), ("c.d", "skills")]


def test_targets_are_matched_by_name_and_a_missing_one_is_not_met(tmp_path):
    a = Target("terrains", "steps_survived", low=0.95)
    b = Target("omnidirectional", "xy_error_mps", high=0.25)
    summaries = {"terrains": {"steps_survived": 1.0}, "omnidirectional": {"xy_error_mps": 0.1}}
    new = {"targets": read_targets(_metrics(tmp_path, "new.json", summaries), (a, b))}
    old = {"targets": read_targets(_metrics(tmp_path, "old.json", summaries), (b,))}  # an older target list
    rows = {r["target"]: r for r in across_seeds([new, old])}
    assert rows[b.name]["met"] and rows[b.name]["values"] == [0.1, 0.1]
    assert rows[a.name]["values"] == [1.0, None] and not rows[a.name]["met"]


def test_keep_finished_reads_a_finished_seed_back_and_runs_the_others(tmp_path, monkeypatch):
    from agile_cli.bench import pipeline_bench

    file = tmp_path / "pipeline-x.toml"
    file.write_text(f'seed = 3\n[pipeline]\nrun_dir = "{tmp_path / "runs" / "pipe-s3"}"\nstages = ["train"]\n')
    dirs = pipeline_bench.seed_run_dirs(file, [3, 4])
    assert [d.name for d in dirs] == ["bench-pipe-s3", "bench-pipe-s4"]  # the file's own -s3 is not repeated
    finished = {"file": str(file), "seed": 3, "run_dir": "elsewhere", "stage_seconds": {"train": 5.0},
                "total_seconds": 5.0, "targets": [], "targets_met": 0}
    dirs[0].mkdir(parents=True)
    (dirs[0] / pipeline_bench.BENCH_FILE).write_text(json.dumps(finished))
    (dirs[0] / "manifest.json").write_text(json.dumps({"code_version": "src-abc", "git": {"commit": "c0ffee", "dirty": False}}))
    ran = []
    monkeypatch.setattr(pipeline_bench, "bench_pipeline", lambda f, d, log, seed: ran.append((d, seed)) or
                        {**finished, "seed": seed, "run_dir": str(d), "total_seconds": 7.0})
    result = pipeline_bench.bench_pipeline_seeds(file, [3, 4], keep_finished=True, log=lambda m: None)
    assert ran == [(dirs[1], 4)]  # seed 3 finished: read back, not rerun
    kept = result["runs"][0]
    assert kept["kept"] and kept["run_dir"] == str(dirs[0]) and kept["code"]["git_commit"] == "c0ffee"
    assert result["total_seconds"] == 12.0
    ran.clear()
    pipeline_bench.bench_pipeline_seeds(file, [3, 4], log=lambda m: None)  # without it every seed runs
    assert [seed for _, seed in ran] == [3, 4]
    edited = {**finished, "file_sha256": "0" * 64}  # a bench of the file before an edit is rerun
    (dirs[0] / pipeline_bench.BENCH_FILE).write_text(json.dumps(edited))
    ran.clear()
    pipeline_bench.bench_pipeline_seeds(file, [3], keep_finished=True, log=lambda m: None)
    assert ran == [(dirs[0], 3)]
    same = {**finished, "file_sha256": pipeline_bench.file_digest(file)}
    (dirs[0] / pipeline_bench.BENCH_FILE).write_text(json.dumps(same))
    ran.clear()
    pipeline_bench.bench_pipeline_seeds(file, [3], keep_finished=True, log=lambda m: None)
    assert ran == []
    (dirs[0] / pipeline_bench.BENCH_FILE).write_text("{not json")  # a damaged result is rerun, not trusted
    ran.clear()
    pipeline_bench.bench_pipeline_seeds(file, [3], keep_finished=True, log=lambda m: None)
    assert ran == [(dirs[0], 3)]


def test_a_bench_cut_short_leaves_no_result_and_a_held_folder_is_not_cleared(tmp_path, monkeypatch):
    import pytest

    from agile_cli.bench import pipeline_bench
    from agile_cli.pipeline.registry import StageOutcome
    from agile_cli.run.lock import RunLockedError

    file = tmp_path / "pipe.toml"
    file.write_text(f'seed = 0\n[pipeline]\nrun_dir = "{tmp_path / "run"}"\nstages = ["train"]\n')
    run_dir = tmp_path / "bench-run"
    monkeypatch.setattr(pipeline_bench, "run_pipeline",
                        lambda f, log, timings: {"train": StageOutcome("train", "interrupted", {})})
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C during a stage: nothing measured
        pipeline_bench.bench_pipeline(file, run_dir, log=lambda m: None)
    assert not (run_dir / pipeline_bench.BENCH_FILE).exists()  # so --keep-finished cannot keep it

    (run_dir / "from-the-first-bench").write_text("x")
    import subprocess
    import sys
    holder = subprocess.Popen([sys.executable, "-c", (  # another process writing into the folder
        "import sys, time; from agile_cli.run.lock import run_lock\n"
        f"with run_lock({str(run_dir)!r}, 'another bench'):\n    print('held', flush=True); time.sleep(60)")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLockedError):
            pipeline_bench.bench_pipeline(file, run_dir, log=lambda m: None)
        assert (run_dir / "from-the-first-bench").exists()  # nothing of the holder's was deleted
    finally:
        holder.kill()
        holder.wait()


def test_bench_targets_reads_every_set_of_a_run_and_names_where_each_was_evaluated(tmp_path):
    from typer.testing import CliRunner

    from agile_cli.cli.main import app

    run = tmp_path / "run"
    (run / "evaluate").mkdir(parents=True)
    (run / "config.toml").write_text('preset = "smoke"\n')  # what makes a folder a run directory
    missing = CliRunner().invoke(app, ["bench", "targets", str(run)])
    assert missing.exit_code != 0 and "no evaluation yet" in missing.output
    _metrics(run, "evaluate", {"omnidirectional": {"xy_error_mps": 0.1, "fall_rate": 0.0}})
    _metrics(run, "evaluate", {"omnidirectional": {"xy_error_mps": 0.4, "fall_rate": 0.0}},
             variant="robot-a1_independent-ideal-20ms")
    out = CliRunner().invoke(app, ["bench", "targets", str(run), "--json"])
    assert out.exit_code == 0, out.output
    rows = {r["target"]: r for r in json.loads(out.stdout)["targets"]}
    assert len(rows) == len(TARGETS)
    assert rows["omnidirectional.xy_error_mps"]["met"]
    assert not rows["robot-a1_independent-ideal-20ms/omnidirectional.xy_error_mps"]["met"]  # 0.4 > 0.3
    assert rows["robot-a1_independent-ideal-20ms/omnidirectional.fall_rate"]["met"]
    assert rows["a1-20ms/omnidirectional.fall_rate"]["value"] is None  # not evaluated there: not met
    from agile_cli.cli.bench_cmds import evaluation_and_metric  # the table's "evaluated on" column

    assert evaluation_and_metric("a1-20ms/omnidirectional.fall_rate") == ("a1-20ms", "omnidirectional.fall_rate")
    assert evaluation_and_metric("omnidirectional.fall_rate") == ("training model", "omnidirectional.fall_rate")
