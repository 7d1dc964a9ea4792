"""The strength-target table: bounds, missing values, and the verdict across seeds."""

import json

from agile_cli.bench.pipeline_bench import ALL_TARGETS, Target, across_seeds, read_targets


def _metrics(tmp_path, name, summaries):
    path = tmp_path / name
    path.write_text(json.dumps({"experiments": {e: {"summary": s} for e, s in summaries.items()}}))
    return path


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

    assert {t.experiment for t in ALL_TARGETS} <= set(EXPERIMENTS)
    assert {t.version for t in ALL_TARGETS} <= {"v1", "v2"}
