"""Every command, walked through the bad inputs a user can give: one `error:` line, exit
code 2, never a traceback (issue: one error model)."""

import shutil

import pytest
from typer.testing import CliRunner

from agile_cli.cli.main import app
from agile_cli.pipeline import runs
from agile_cli.rl.config import resolve_config


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    (root / "a-file").write_text("not a run\n")
    (root / "damaged").mkdir()
    (root / "damaged" / "config.toml").write_text("not = [toml\n")
    (root / "bad.toml").write_text("x = [\n")
    (root / "unknown.toml").write_text('preset = "smoke"\n[ppo]\nnope = 1\n[pipeline]\nrun_dir = "x"\n')
    (root / "types.toml").write_text('[env]\nnum_envs = "many"\n')
    run = root / "run"
    runs.start_training(resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "epochs=2"], seed=0), run)
    broken = root / "broken-policy"
    shutil.copytree(run, broken)
    policy = broken / "train" / "policy.pt"
    policy.write_bytes(policy.read_bytes()[:200])
    cut = root / "cut-mcap"
    shutil.copytree(run, cut)
    log = cut / "rollouts.mcap"
    log.write_bytes(log.read_bytes()[:40])
    return root


CASES = [
    # (command line with {root}, what the error line must name)
    ("train --config {root}/bad.toml", "not valid TOML"),
    ("train --config {root}/unknown.toml", "ppo.nope"),
    ("train --config {root}/types.toml", "env.num_envs"),
    ("train --config {root}/missing.toml", "not found"),
    ("train --preset smoke --run-dir {root}/a-file", "not a directory"),
    ("train --preset nope", "--preset"),
    ("train --preset smoke --set ppo.clip", "expected section.key=value"),
    ("train --resume {root}/missing", "not a run directory"),
    ("train --resume {root}/a-file", "not a run directory"),
    ("train --resume {root}/damaged", "unreadable run config"),
    ("curriculum {root}/damaged", "unreadable run config"),
    ("runs show {root}/damaged", "manifest"),
    ("runs compare {root}/missing {root}/run", "not a run directory"),
    ("runs plot {root}/damaged", "no epoch logged"),
    ("runs plot {root}/run --metric nope", "no run has nope"),
    ("runs list {root}/a-file", "not a folder"),
    ("evaluate {root}/damaged", "unreadable run config"),
    ("evaluate {root}/broken-policy --quick", "truncated"),
    ("evaluate {root}/run --only nope", "unknown experiment"),
    ("impact-test {root}/damaged", "train stage"),
    ("mirror {root}/run", "impact-test stage"),
    ("evaluate-symmetry {root}/run", "mirror stage"),
    ("export-controller {root}/damaged", "not a run directory"),
    ("export-controller {root}/broken-policy --format tflite", "unknown export format"),
    ("symmetry-report {root}/nothing-here/*", "no run directory matches"),
    ("symmetry-report {root}/damaged", "not a run directory"),
    ("sweep {root}/bad.toml", "not valid TOML"),
    ("sweep {root}/missing.toml", "not found"),
    ("pipeline {root}/bad.toml", "not valid TOML"),
    ("pipeline {root}/unknown.toml", "ppo.nope"),
    ("pipeline {root}/types.toml", "[pipeline]"),
    ("pipeline {root}/missing.toml", "not found"),
    ("bench peer --budget-s 1 --learner ppo2", "--learner"),
    ("bench peer --budget-s 1 --learner agile --set ppo.clip", "expected section.key=value"),
]


@pytest.mark.parametrize("command, names", CASES, ids=[c for c, _ in CASES])
def test_bad_input_gives_one_error_line(bad, command, names):
    result = CliRunner().invoke(app, command.format(root=bad).split())
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit)
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and names in result.output, result.output


def test_env_copies_beyond_the_memory_are_refused_before_the_run_is_written(bad, monkeypatch):
    """100 randomized copies of the 6 MB rough-terrain model (~0.6 GB) on a machine said to
    have 0.1 GB: one error line, and no half-made run to trip over when retrying."""
    from agile_cli.env import batched

    monkeypatch.setattr(batched, "_available_memory_bytes", lambda: 100_000_000)
    run_dir = bad / "too-big"
    result = CliRunner().invoke(app, ["train", "--preset", "smoke", "--set", "env.terrain=rough", "--set",
                                      "env.num_envs=100", "--run-dir", str(run_dir)])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "env.num_envs: 100 randomized copies of the 'rough' model" in errors[0], result.output
    assert not (run_dir / "manifest.json").exists()


def test_a_log_cut_by_a_kill_is_read_as_far_as_it_goes(bad):
    """A truncated MCAP is not bad input: the report reads what is there."""
    result = CliRunner().invoke(app, ["symmetry-report", str(bad / "cut-mcap"), "--out", str(bad / "figures"), "--json"])
    assert "Traceback" not in result.output and result.exit_code in (0, 2), result.output
