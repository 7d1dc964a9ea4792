"""The PPO peer: rsl_rl's OnPolicyRunner drives our A1Batch through the VecEnv adapter."""

import numpy as np
import pytest
import torch

from agile_cli.bench.peer_bench import (RslRlActor, RslRlEnv, bench_peer, bench_peer_seeds, default_agile_run_dir,
                                        learner_differences, rsl_rl_config)
from agile_cli.rl.config import resolve_config


@pytest.fixture(autouse=True)
def small_grid(monkeypatch):
    """The peer bench's command grid at test size (its own tests: tests/evaluation/test_speed_evaluation.py)."""
    from agile_cli.bench import peer_bench

    monkeypatch.setattr(peer_bench, "PEER_GRID", dict(points=2, envs_per_cell=1, walk_s=0.5, hold_s=1.0,
                                                      accelerate_s=0.5, settle_s=0.5))


def smoke_cfg():
    return resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "env.commands.grow_ranges=true",
                                              "env.commands.scale_threshold=0.01"], seed=0)


def test_adapter_steps_resets_and_runs_the_command_curriculum():
    cfg = smoke_cfg()
    env = RslRlEnv(cfg, seed=0)
    obs = env.get_observations()
    assert obs["policy"].shape == (32, 48) and obs["policy"].dtype == torch.float32
    scale = env.sim.command_scale
    for _ in range(cfg.steps_per_env * 20):  # long enough for time-outs (2 s episodes) and curriculum steps
        obs, reward, done, extras = env.step(torch.zeros(32, 12))
        assert reward.shape == (32,) and done.shape == (32,) and extras["time_outs"].shape == (32,)
        assert not (extras["time_outs"] & ~done).any()  # a time-out is a done
        assert (env.episode_length_buf[done] == 0).all()  # finished envs were reset inside step
    assert env.sim.command_scale > scale  # the curriculum moved, once per iteration of steps
    env.close()


def test_rsl_rl_learns_on_our_env_and_both_learners_are_evaluated_alike(tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    cfg = smoke_cfg()
    env = RslRlEnv(cfg, seed=0)
    runner = OnPolicyRunner(env, rsl_rl_config(cfg), log_dir=None, device="cpu")
    runner.learn(2)
    actor = RslRlActor(runner.get_inference_policy())
    action = actor.act(torch.zeros(5, 48))
    assert action.shape == (5, 12) and torch.isfinite(action).all()
    env.close()

    out = bench_peer(0.5, seed=0, preset="smoke", run_dir=tmp_path / "agile")
    for name in ("rsl_rl", "agile"):
        assert out[name]["iterations"] >= 1
        assert set(out[name]["quick"]) == {"0.5", "1.0", "1.5"}
        assert np.isfinite(out[name]["omnidirectional"]["xy_error_mps"])
    errors = {name: out[name]["omnidirectional"]["xy_error_mps"] for name in ("agile", "rsl_rl")}
    assert out["omnidirectional_error_ratio_agile_over_rsl_rl"] == errors["agile"] / errors["rsl_rl"]
    assert {row["setting"] for row in out["differences"]} >= {"learning rate", "gradient clipping"}


def test_the_bench_names_exactly_the_settings_in_which_the_learners_differ():
    settings = lambda cfg: {row["setting"]: (row["rsl_rl"], row["agile"]) for row in learner_differences(cfg)}
    default = settings(resolve_config("small", overrides=["network.bf16=false"]))
    assert default["gradient clipping"] == ("per_network", "joint")
    assert "desired KL" not in default  # the laptop preset took rsl_rl's 0.01 (measured, see PRESETS)
    assert settings(resolve_config("paper", overrides=["network.bf16=false"]))["desired KL"] == ("0.01", "0.008")
    assert "KL the rule reads" not in default and "matmul precision" not in default  # both analytic, both fp32
    assert "entropy coefficient" not in default and "epochs x minibatches" not in default
    closer = settings(resolve_config("small", overrides=["network.bf16=true", "ppo.clip_gradients=per_network",
                                                          "ppo.kl_estimator=sample"]))
    assert closer["matmul precision"] == ("fp32", "bf16") and closer["KL the rule reads"] == ("analytic", "sample")
    assert "gradient clipping" not in closer and "desired KL" not in closer


def test_an_ablation_trains_agile_alone_on_each_seed_with_its_overrides(tmp_path):
    out = bench_peer_seeds(0.5, [0, 1], "smoke", overrides=["ppo.desired_kl=0.01", "ppo.clip_gradients=per_network"],
                           learners=["agile"], run_root=tmp_path)
    assert [run["seed"] for run in out["runs"]] == [0, 1]
    assert all("rsl_rl" not in run and run["agile"]["iterations"] >= 1 for run in out["runs"])
    errors = [run["agile"]["omnidirectional"]["xy_error_mps"] for run in out["runs"]]
    assert out["omnidirectional_error_mean_mps"] == {"agile": np.mean(errors)}
    assert out["omnidirectional_error_ratio_of_means"] is None  # no peer trained: no ratio
    settings = {row["setting"] for row in out["differences"]}
    assert "desired KL" not in settings and "gradient clipping" not in settings  # the overrides reached agile's PPO
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agile-s0", "agile-s1"]


def test_an_ablation_gets_its_own_default_run_directory():
    assert default_agile_run_dir(3).name == "bench-peer-agile-s3"
    one, other = default_agile_run_dir(3, ["ppo.desired_kl=0.01"]), default_agile_run_dir(3, ["ppo.desired_kl=0.02"])
    assert one.name.startswith("bench-peer-agile-s3-") and len({one, other, default_agile_run_dir(3)}) == 3
    assert default_agile_run_dir(3, ["ppo.desired_kl=0.01"]) == one  # the same ablation: the same place



def test_bench_peer_json_is_one_object_on_stdout(tmp_path, monkeypatch):
    """rsl_rl prints its models; that must not reach the `--json` output."""
    import json

    from typer.testing import CliRunner

    from agile_cli.cli.main import app

    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["bench", "peer", "--budget-s", "0.5", "--preset", "smoke", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert [run["seed"] for run in out["runs"]] == [0]
    run = out["runs"][0]
    ratio = run["agile"]["omnidirectional"]["xy_error_mps"] / run["rsl_rl"]["omnidirectional"]["xy_error_mps"]
    assert out["omnidirectional_error_ratio_per_seed"] == [ratio] == [out["omnidirectional_error_ratio_of_means"]]
