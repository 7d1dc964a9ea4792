"""The impact test (paper S4): the V_max rule, the push, and the stages end to end on a smoke run."""

import inspect
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import typer

from pydantic import ValidationError
from typer.testing import CliRunner

from agile_cli.cli import symmetry_stage_cmds
from agile_cli.cli.app import AgileGroup
from agile_cli.cli.symmetry_stage_cmds import register
from agile_cli.control.composite import DEFAULT_BAND
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.core import body_frame_quantities
from agile_cli.evaluation.experiments.result import wilson_interval
from agile_cli.pipeline import runs
from agile_cli.rl.config import resolve_config
from agile_cli.run.stages import mark_complete, stage_dir
from agile_cli.symmetry.impact_test import (
    ImpactTestConfig,
    ImpactTestResult,
    RoundRecord,
    next_round,
    round_push_signs,
    set_lateral_velocity,
)
from agile_cli.tracking.mcap_log import read_messages

# A few seconds of simulation per command: 1 push of 0.5 s per test, few tests.
TINY = ["--tests-per-round", "4", "--replicas", "2", "--pushes-per-test", "1", "--interval-s", "0.5",
        "--settle-s", "0.2", "--max-rounds", "3", "--v-max0", "2.0"]


# ----------------------------------------------------------------------------- decision rule
def test_more_falls_to_the_right_means_left_advantage():
    assert next_round(falls_right=5, falls_left=2, v_max=1.0) == ("left", 1.0)


def test_more_falls_to_the_left_means_right_advantage():
    assert next_round(falls_right=0, falls_left=1, v_max=1.5) == ("right", 1.5)


def test_a_tie_with_falls_halves_v_max():
    assert next_round(falls_right=3, falls_left=3, v_max=2.0) == (None, 1.0)


def test_a_tie_without_falls_raises_v_max_by_half():
    assert next_round(falls_right=0, falls_left=0, v_max=2.0) == (None, 3.0)


def test_a_scripted_sequence_of_rounds():
    falls = [(0, 0), (0, 0), (4, 4), (0, 0), (7, 2)]  # (right, left) per round
    v_max, decisions, pushed_with = 1.0, [], []
    for right, left in falls:
        pushed_with.append(v_max)
        result, v_max = next_round(right, left, v_max)
        decisions.append(result)
    assert pushed_with == [1.0, 1.5, 2.25, 1.125, 1.6875]
    assert decisions == [None, None, None, None, "left"]


def test_side_p_value_by_hand():
    """3 vs 4 falls in 60 + 60 tests decides a side under the paper's rule, but Fisher's
    exact test says it is noise; 19 vs 0 is not."""
    from agile_cli.symmetry.impact_test import side_p_value

    assert next_round(4, 3, 1.0)[0] == "left"
    assert side_p_value(3, 4, 120) == pytest.approx(1.0)
    # 19/60 vs 0/60: hypergeometric by hand, two-sided = 2 x P(all 19 on one side)
    from math import comb
    one_side = comb(60, 19) * comb(60, 0) / comb(120, 19)
    assert side_p_value(19, 0, 120) == pytest.approx(2 * one_side, rel=1e-9)
    assert side_p_value(19, 0, 120) < 1e-5


def test_config_needs_an_even_number_of_tests_and_replicates_them():
    with pytest.raises(ValidationError, match="even"):
        ImpactTestConfig(tests_per_round=29)
    cfg = ImpactTestConfig(tests_per_round=4, replicas=3)
    assert cfg.num_envs == 12
    assert round_push_signs(cfg).tolist() == [-1, 1, -1, 1] * 3  # test 0 right, test 1 left, ...


def test_a_push_sets_the_lateral_velocity_across_the_heading():
    sim = A1Batch(EnvConfig(threads=1).nominal(3, duration_s=1.0), seed=3)  # random headings
    try:
        forward_before = body_frame_quantities(sim.state[:, 1:20], sim.state[:, 20:38])["lin_vel"][:, 0]
        set_lateral_velocity(sim, np.array([0.7, -0.4, 9.0]), np.array([True, True, False]))
        body = body_frame_quantities(sim.state[:, 1:20], sim.state[:, 20:38])["lin_vel"]
        np.testing.assert_allclose(body[:2, 1], [0.7, -0.4], atol=0.05)  # up to the small initial tilt
        np.testing.assert_allclose(body[:, 0], forward_before, atol=0.05)
        assert abs(body[2, 1]) < 0.05  # not in the mask: untouched
        np.testing.assert_allclose(sim.obs[:, 0:3], body)  # the observation shows the push
    finally:
        sim.close()


def test_wilson_interval():
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert wilson_interval(0, 2) == (0.0, pytest.approx(0.6576, abs=1e-4))
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_cli_defaults_are_the_config_defaults():
    params = inspect.signature(symmetry_stage_cmds.impact_test).parameters
    for name, value in ImpactTestConfig().model_dump().items():
        assert params[name].default == value, name
    assert inspect.signature(symmetry_stage_cmds.mirror).parameters["band"].default == DEFAULT_BAND


# ----------------------------------------------------------------------------- stages
@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("symmetry") / "run"
    cfg = resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "epochs=1"], seed=1)
    runs.start_training(cfg, run)
    return run


@pytest.fixture(scope="module")
def cli():
    app = typer.Typer(cls=AgileGroup)  # the agile group: AgileError -> one error line

    @app.callback()
    def root() -> None:  # a group, so that commands are called by name
        pass

    register(app)
    runner = CliRunner()
    return lambda *args: runner.invoke(app, [str(a) for a in args])


def test_impact_test_end_to_end_on_a_smoke_run(trained_run, cli):
    out = cli("impact-test", trained_run, *TINY, "--json")
    assert out.exit_code == 0, out.output
    printed = json.loads(out.output.strip().splitlines()[-1])
    folder = trained_run / "impact-test"
    saved = ImpactTestResult.model_validate(json.loads((folder / "result.json").read_text()))
    assert printed["result"] == saved.result in ("left", "right", "undecided")
    v_max = 2.0
    for r in saved.rounds:  # every round follows from the one before by the S4 rule
        assert r.v_max == pytest.approx(v_max) and r.tests == 8
        result, v_max = next_round(r.falls_right, r.falls_left, r.v_max)
        assert r.result == result
    assert (saved.result == "undecided") == (saved.rounds[-1].result is None)
    messages = list(read_messages(folder / "impact_test.mcap"))
    rounds = [RoundRecord.model_validate(m.data) for m in messages if m.topic == "/impact_test"]
    assert rounds == saved.rounds
    assert [m.data["event"] for m in messages if m.topic == "/event"] == ["impact_test_start", "impact_test_result"]
    assert (folder / "COMPLETE.json").exists()

    again = cli("impact-test", trained_run, *TINY)
    assert again.exit_code == 0 and "already complete" in again.output


def test_impact_test_refuses_a_run_without_a_finished_train_stage(trained_run, cli, tmp_path):
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    shutil.copy(trained_run / "config.toml", unfinished / "config.toml")
    out = cli("impact-test", unfinished, *TINY)
    assert out.exit_code == 2
    assert "has not finished its train stage" in out.output
    assert not (unfinished / "impact-test" / "result.json").exists()


def _fake_impact_result(run: Path, result: str) -> None:
    """A finished impact-test stage with a chosen outcome (the real one is not predictable)."""
    cfg = ImpactTestConfig(tests_per_round=2, replicas=1, pushes_per_test=1, interval_s=0.4, settle_s=0.2)
    decided = result != "undecided"
    rounds = [RoundRecord(round=0, v_max=1.5, falls_left=0 if decided else 1, falls_right=1, tests=2,
                          result=result if decided else None)]
    folder = stage_dir(run, "impact-test")
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    saved = ImpactTestResult(result=result, v_max=1.5, rounds=rounds, config=cfg)
    (folder / "result.json").write_text(saved.model_dump_json())
    mark_complete(run, "impact-test", "test", "test", [folder / "result.json"])


def test_mirror_and_evaluate_symmetry_stages(trained_run, cli, tmp_path):
    run = tmp_path / "copy"
    shutil.copytree(trained_run, run, ignore=shutil.ignore_patterns("impact-test", "mirror", "evaluate"))
    refused = cli("mirror", run)
    assert refused.exit_code == 2 and "impact-test" in refused.output

    _fake_impact_result(run, "undecided")
    refused = cli("mirror", run)
    assert refused.exit_code == 2 and "undecided" in refused.output

    _fake_impact_result(run, "left")
    out = cli("mirror", run, "--band", "0.1")
    assert out.exit_code == 0, out.output
    assert "not significant" in out.output  # 0 vs 1 falls of 2 tests decides, but proves nothing
    payload = torch.load(run / "mirror" / "composite.pt", weights_only=True)
    assert payload["advantage"] == "left" and payload["band"] == 0.1
    assert set(payload["actor"]) >= {"normalizer.mean", "net.0.weight"}
    assert (run / "mirror" / "COMPLETE.json").exists()

    out = cli("evaluate-symmetry", run, "--tests-per-side", "2", "--json")
    assert out.exit_code == 0, out.output
    report = json.loads(out.output.strip().splitlines()[-1])
    assert report == json.loads((run / "evaluate" / "symmetry.json").read_text())
    for name in ("plain", "composite"):
        for side in ("left", "right"):
            stats = report[name][side]
            assert stats["tests"] == 2 and 0 <= stats["falls"] <= 2
            lo, hi = stats["ci95"]
            assert 0.0 <= lo <= stats["rate"] <= hi <= 1.0
    assert report["residual"]["states"] > 0 and report["residual"]["max"] >= report["residual"]["mean"] >= 0
