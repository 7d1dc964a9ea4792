"""Training: determinism, exact resume after SIGKILL, stage skipping, config errors, learning."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from agile_cli.pipeline import runs
from agile_cli.rl.checkpoint import load_checkpoint, save_checkpoint
from agile_cli.rl.config import ConfigError, resolve_config
from agile_cli.run.layout import RunError
from agile_cli.run.run import load_policy, read_run_config
from agile_cli.run.stages import StageError, require_complete
from agile_cli.tracking.manifest import MetricsLog, RunManifest
from agile_cli.tracking.mcap_log import read_run_log

SMOKE = ["env.threads=2", "torch_threads=1"]


def smoke(epochs=4, extra=()):
    return resolve_config("smoke", overrides=[*SMOKE, f"epochs={epochs}", *extra], seed=3)


def weights(run_dir: Path) -> dict:
    return load_checkpoint(run_dir / "train" / "policy.pt")


def assert_same_weights(a: dict, b: dict) -> None:
    for part in ("actor", "critic"):
        assert a[part].keys() == b[part].keys()
        for k in a[part]:
            assert torch.equal(a[part][k], b[part][k]), f"{part}.{k} differs"


def test_same_seed_gives_identical_metrics_and_weights(tmp_path):
    runs.start_training(smoke(), tmp_path / "a")
    runs.start_training(smoke(), tmp_path / "b")
    ma = MetricsLog.read(tmp_path / "a" / "metrics.jsonl")
    mb = MetricsLog.read(tmp_path / "b" / "metrics.jsonl")
    strip = lambda recs: [{k: v for k, v in r.items() if not k.startswith("time") and "per_s" not in k} for r in recs]
    assert strip(ma) == strip(mb) and len(ma) == 4
    assert_same_weights(weights(tmp_path / "a"), weights(tmp_path / "b"))


def test_run_directory_contents(tmp_path):
    run = tmp_path / "r"
    runs.start_training(smoke(epochs=2, extra=["env.episode_length_s=0.1", "env.random_initial_episode_step=false",
                                               "env.randomization.push.interval_s=0.1"]), run)
    m = RunManifest.load(run / "manifest.json")
    assert m.status == "finished" and m.seed == 3 and m.config["env"]["num_envs"] == 32
    assert m.threads["torch_config"] == 1 and m.versions["torch"].startswith("2.13.0")
    assert (run / "config.toml").exists() and (run / "checkpoints" / "latest").exists()
    topics = [msg.topic for msg in read_run_log(run)]
    assert topics.count("/epoch") == 2
    assert topics.count("/episode") == 32 * 3  # 5-step episodes, 16 steps: 3 ends per env
    # a push every 5 control steps per env, from random phases: 3 or 4 in 16 steps
    pushes = [r["pushes"] for r in MetricsLog.read(run / "metrics.jsonl")]
    assert len(pushes) == 2 and min(pushes) > 0 and 32 * 3 <= sum(pushes) <= 32 * 4
    epoch_msgs = [msg.data for msg in read_run_log(run, topics=["/epoch"])]
    assert all(e["samples_left"] + e["samples_right"] + e["samples_none"] == 32 * 8 for e in epoch_msgs)
    assert require_complete(run, "train")["stage"] == "train"


def test_finished_stage_is_skipped_and_force_redoes_it(tmp_path):
    cfg = smoke(epochs=1)
    assert runs.start_training(cfg, tmp_path / "r")["skipped"] is False
    assert runs.start_training(cfg, tmp_path / "r")["skipped"] is True
    assert runs.start_training(cfg, tmp_path / "r", force=True)["skipped"] is False
    with pytest.raises(RunError, match="already exists"):
        runs.start_training(smoke(epochs=2), tmp_path / "r")  # different config, same dir


def test_later_stage_refuses_an_unfinished_run(tmp_path):
    with pytest.raises(StageError, match="train"):
        runs.run_curriculum(tmp_path)


@pytest.mark.parametrize("args, message", [
    (dict(preset="huge"), "--preset: unknown preset 'huge'"),
    (dict(overrides=["ppo.lr=1"]), "ppo.lr"),
    (dict(overrides=["env.num_envs=-4"]), "env.num_envs"),
    (dict(overrides=["env.terrain=lava"]), "env.terrain"),
    (dict(overrides=["novalue"]), "section.key=value"),
])
def test_config_errors_name_the_field(args, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("[", r"\[")):
        resolve_config(**args)


def test_config_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[ppo]\nclip = -1\n")
    with pytest.raises(ConfigError, match="bad.toml") as err:
        resolve_config("smoke", bad)
    assert "ppo.clip" in str(err.value)
    with pytest.raises(ConfigError, match="not found"):
        resolve_config("smoke", tmp_path / "missing.toml")


def _agile(*args, **kw):
    # SIGINT at its default, as a terminal starts a command (a background test run would hand it ignored)
    kw.setdefault("preexec_fn", lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    kw.setdefault("stderr", subprocess.STDOUT)
    return subprocess.Popen([sys.executable, "-m", "agile_cli.cli.entry", *args], stdout=subprocess.PIPE,
                            text=True, **kw)


def test_resume_after_sigkill_is_bit_identical(tmp_path):
    common = ["train", "--preset", "smoke", "--seed", "5", "--quiet", "--set", "epochs=7", "--set", "env.threads=2",
              "--set", "torch_threads=1"]
    ref = _agile(*common, "--run-dir", str(tmp_path / "ref"))
    killed = _agile(*common, "--run-dir", str(tmp_path / "killed"))
    latest = tmp_path / "killed" / "checkpoints" / "latest"
    deadline = time.time() + 120
    while time.time() < deadline:  # kill once at least two epochs are checkpointed, mid-epoch
        if latest.exists() and int(latest.read_text().strip()[5:11]) >= 2:
            break
        time.sleep(0.02)
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait()
    assert ref.wait() == 0, ref.stdout.read()
    assert not (tmp_path / "killed" / "train" / "COMPLETE.json").exists()
    resumed = _agile("train", "--resume", str(tmp_path / "killed"), "--quiet")
    out = resumed.communicate()[0]
    assert resumed.returncode == 0, out
    assert_same_weights(weights(tmp_path / "ref"), weights(tmp_path / "killed"))
    ref_m = MetricsLog.read(tmp_path / "ref" / "metrics.jsonl")
    res_m = MetricsLog.read(tmp_path / "killed" / "metrics.jsonl")
    assert [r["epoch"] for r in res_m] == list(range(7))
    assert [r["mean_reward"] for r in res_m] == [r["mean_reward"] for r in ref_m]


def test_resume_refuses_a_changed_config(tmp_path):
    run = tmp_path / "r"
    runs.start_training(smoke(epochs=1), run)
    text = (run / "config.toml").read_text().replace("epochs = 1", "epochs = 3", 1)
    (run / "config.toml").write_text(text)
    with pytest.raises(RunError, match="differs"):
        runs.resume_training(run)


def test_truncated_checkpoint_is_a_clear_error(tmp_path):
    from agile_cli.rl.checkpoint import CheckpointError

    run = tmp_path / "r"
    runs.start_training(smoke(epochs=1), run)
    policy = run / "train" / "policy.pt"
    policy.write_bytes(policy.read_bytes()[: policy.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="policy.pt"):
        load_policy(run)


def test_smoke_training_improves_reward_on_a_tiny_task(tmp_path):
    """Balance under exploration noise (zero command, no randomization): the same run with a
    vanishing learning rate is the no-learning control, so the gain is learning, not the
    spawn transient settling."""
    def last_rewards(name, lr):
        cfg = resolve_config("smoke", overrides=[
            *SMOKE, "epochs=15", "env.num_envs=64", "steps_per_env=16", "env.episode_length_s=15",
            "env.commands.vx=[0,0]", "env.commands.vy=[0,0]", "env.commands.wz=[0,0]",
            "env.randomization.enabled=false", "ppo.init_noise_std=0.6", f"ppo.learning_rate={lr}",
            "ppo.min_learning_rate=1e-10"], seed=0)
        runs.start_training(cfg, tmp_path / name)
        rewards = [r["mean_reward"] for r in MetricsLog.read(tmp_path / name / "metrics.jsonl")]
        return sum(rewards[-3:]) / 3

    learned, control = last_rewards("learn", 1e-3), last_rewards("control", 1e-9)
    assert learned > control + 0.05, (learned, control)


def test_curriculum_stage_moves_through_terrains_and_records_transitions(tmp_path):
    run = tmp_path / "r"
    cfg = smoke(epochs=1, extra=["curriculum.reward_threshold=-1.0", "curriculum.patience_epochs=2",
                                 "curriculum.epochs_per_terrain=3"])
    runs.start_training(cfg, run)
    result = runs.run_curriculum(run)
    assert result["skipped"] is False and result["status"] == "complete"
    assert result["transitions"] == [{"epoch": 1, "from": "slopes", "to": "steps"}]
    assert RunManifest.load(run / "manifest.json").stages["curriculum"]["status"] == "complete"
    recs = MetricsLog.read(run / "curriculum" / "metrics.jsonl")
    assert [r["terrain"] for r in recs] == ["slopes", "slopes", "steps", "steps", "steps", "steps"]
    assert recs[1]["curriculum_transition"] == "steps"
    moves = [m.data for m in read_run_log(run / "curriculum", topics=["/curriculum"])]
    assert [(m["from_terrain"], m["to_terrain"], m["epoch"]) for m in moves] == [("slopes", "steps", 1)]
    assert require_complete(run, "curriculum")["stage"] == "curriculum"
    assert runs.run_curriculum(run)["skipped"] is True
    _, _, source = load_policy(run)
    assert source.endswith("curriculum/policy.pt")
    redone = runs.run_curriculum(run, force=True)  # from the flat policy again: nothing of the old stage is kept
    assert redone["transitions"] == [{"epoch": 1, "from": "slopes", "to": "steps"}]
    assert len(MetricsLog.read(run / "curriculum" / "metrics.jsonl")) == 6
    assert sorted(p.name for p in (run / "curriculum").glob("rollouts*.mcap")) == ["rollouts.mcap"]


def test_curriculum_that_runs_out_of_budget_is_incomplete_and_not_served_as_finished(tmp_path, caplog):
    run = tmp_path / "r"
    cfg = smoke(epochs=1, extra=["curriculum.reward_threshold=1e9", "curriculum.epochs_per_terrain=2"])
    runs.start_training(cfg, run)
    result = runs.run_curriculum(run)
    assert result["status"] == "incomplete" and result["terrain_reached"] == "slopes" and result["transitions"] == []
    assert not (run / "curriculum" / "COMPLETE.json").exists() and not (run / "curriculum" / "policy.pt").exists()
    assert (run / "curriculum" / "policy-incomplete.pt").exists()
    assert json.loads((run / "curriculum" / "INCOMPLETE.json").read_text())["terrain_reached"] == "slopes"
    assert RunManifest.load(run / "manifest.json").stages["curriculum"]["status"] == "incomplete"
    _, _, source = load_policy(run)
    assert source.endswith("train/policy.pt")
    assert "curriculum stage is incomplete (it reached slopes of slopes, steps)" in caplog.text
    with pytest.raises(StageError):
        require_complete(run, "curriculum")
    assert runs.run_curriculum(run)["status"] == "incomplete"  # a rerun does not turn it complete
    out = subprocess.run([sys.executable, "-m", "agile_cli.cli.entry", "curriculum", str(run)], capture_output=True, text=True)
    assert out.returncode == 0 and "curriculum stage incomplete" in out.stderr, out.stderr


def test_ctrl_c_finishes_the_checkpoint_and_exits_130(tmp_path):
    run = tmp_path / "r"
    proc = _agile("train", "--preset", "smoke", "--seed", "1", "--quiet", "--run-dir", str(run),
                  "--set", "epochs=400", "--set", "env.threads=2", "--set", "torch_threads=1")
    latest = run / "checkpoints" / "latest"
    deadline = time.time() + 120
    while not latest.exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, out  # the shell's convention: `agile train && agile evaluate` stops here
    assert "interrupted" in out and f"continue with: agile train --resume {run}" in out
    manifest = RunManifest.load(run / "manifest.json")
    assert manifest.status == "interrupted" and manifest.end_time is not None
    last = MetricsLog.read(run / "metrics.jsonl")[-1]["epoch"]
    assert latest.read_text().strip() == f"iter_{last:06d}.pt"  # the last epoch logged is checkpointed
    assert last < 399


def test_a_closed_output_pipe_stops_the_training_resumably_with_141(tmp_path):
    """`agile train | head -1`: the reader goes away after the first line; the training stops
    after its checkpoint, recorded as interrupted (not failed), and resumes to the end."""
    run = tmp_path / "r"
    args = ["train", "--preset", "smoke", "--seed", "1", "--quiet", "--run-dir", str(run),
            "--set", "epochs=3", "--set", "env.threads=2", "--set", "torch_threads=1"]
    proc = _agile(*args, stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith(f"run {run}: preset smoke")
    proc.stdout.close()  # as `head -1` exits
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141, err
    assert err.strip().splitlines()[-1] == "stopped: the output pipe was closed" and "Traceback" not in err
    assert RunManifest.load(run / "manifest.json").status == "interrupted"
    resumed = subprocess.run([sys.executable, "-m", "agile_cli.cli.entry", "train", "--resume", str(run), "--quiet"],
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0 and RunManifest.load(run / "manifest.json").status == "finished", resumed.stderr


def test_sigterm_stops_a_background_training_after_its_checkpoint_with_143(tmp_path):
    """SIGTERM (`kill`, `timeout`, a scheduler) is a Ctrl-C that a background job cannot ignore:
    started with SIGINT ignored, as `agile train ... &` is, the training still stops cleanly."""
    run = tmp_path / "r"
    proc = _agile("train", "--preset", "smoke", "--seed", "1", "--quiet", "--run-dir", str(run),
                  "--set", "epochs=400", "--set", "env.threads=2", "--set", "torch_threads=1",
                  preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    latest = run / "checkpoints" / "latest"
    deadline = time.time() + 120
    while not latest.exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # ignored, as in a shell's background job
    time.sleep(0.5)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 143, out  # 128 + SIGTERM, the shell's convention
    assert f"continue with: agile train --resume {run}" in out and "Traceback" not in out
    manifest = RunManifest.load(run / "manifest.json")
    assert manifest.status == "interrupted" and manifest.end_time is not None
    last = MetricsLog.read(run / "metrics.jsonl")[-1]["epoch"]
    assert latest.read_text().strip() == f"iter_{last:06d}.pt" and last < 399


def test_the_curriculum_continues_the_train_stages_optimizer(tmp_path):
    """A fresh Adam on a trained policy takes full-size sign steps and the KL rule cuts the rate to
    its floor; the curriculum instead continues the train stage's Adam. Smoke preset: 2 passes x
    2 minibatches = 4 optimizer steps per epoch, so after 3 train epochs and 1 curriculum epoch
    Adam has taken 16 steps, not 4."""
    run = tmp_path / "r"
    runs.start_training(smoke(epochs=3, extra=["curriculum.epochs_per_terrain=1"]), run)
    saved = load_checkpoint(run / "train" / "policy.pt")["ppo"]
    assert {int(s["step"]) for s in saved["optimizer"]["state"].values()} == {12}
    runs.run_curriculum(run, epochs=1)
    ckpt = load_checkpoint(run / "curriculum" / "checkpoints" / "iter_000000.pt")
    assert {int(s["step"]) for s in ckpt["ppo"]["optimizer"]["state"].values()} == {16}
    old = load_checkpoint(run / "train" / "policy.pt")
    del old["ppo"]  # a policy.pt of an older version: the curriculum still runs, from a fresh Adam
    save_checkpoint(run / "train" / "policy.pt", old, update_latest=False)
    runs.run_curriculum(run, force=True, epochs=1)
    ckpt = load_checkpoint(run / "curriculum" / "checkpoints" / "iter_000000.pt")
    assert {int(s["step"]) for s in ckpt["ppo"]["optimizer"]["state"].values()} == {4}


def test_terrain_reward_threshold_defaults_to_a_share_of_the_trained_reward(tmp_path):
    run = tmp_path / "r"
    runs.start_training(smoke(epochs=3), run)
    cfg = read_run_config(run)
    rewards = [r["mean_reward"] for r in MetricsLog.read(run / "metrics.jsonl")]
    assert cfg.curriculum.reward_threshold is None
    assert runs.terrain_reward_threshold(run, cfg) == pytest.approx(0.8 * sum(rewards) / 3)
    fixed = cfg.model_copy(update={"curriculum": cfg.curriculum.model_copy(update={"reward_threshold": 0.25})})
    assert runs.terrain_reward_threshold(run, fixed) == 0.25


def _interrupted_run_with_checkpoints(root: Path, count: int) -> Path:
    """A smoke run stopped (by a tiny time budget) after each of `count` epochs."""
    from agile_cli.rl.runner import Trainer

    run = root / "r"
    cfg = smoke(epochs=10)
    runs.start_training(cfg, run, time_budget_s=1e-9)
    for _ in range(count - 1):
        trainer = Trainer(cfg, run, resume=True)
        trainer.train(time_budget_s=1e-9)
        trainer.close()
    return run


def test_resume_past_a_damaged_checkpoint_says_which_and_records_it(tmp_path, caplog):
    run = _interrupted_run_with_checkpoints(tmp_path, 2)
    ckpts = run / "checkpoints"
    assert sorted(p.name for p in ckpts.glob("iter_*.pt")) == ["iter_000000.pt", "iter_000001.pt"]
    damaged = ckpts / "iter_000001.pt"
    damaged.write_bytes(damaged.read_bytes()[:100])
    runs.resume_training(run)
    assert "damaged checkpoint iter_000001.pt" in caplog.text and "resuming from iter_000000.pt" in caplog.text
    events = RunManifest.load(run / "manifest.json").events
    assert [e["kind"] for e in events] == ["checkpoint_fallback"]
    assert events[0]["damaged"] == [str(damaged)] and events[0]["used"].endswith("iter_000000.pt")
    logged = [m.data for m in read_run_log(run, topics=["/event"]) if m.data["kind"] == "checkpoint_fallback"]
    assert len(logged) == 1 and logged[0]["epoch"] == 1
    assert [r["epoch"] for r in MetricsLog.read(run / "metrics.jsonl")] == list(range(10))  # redone from epoch 1


def test_resume_with_no_intact_checkpoint_is_one_error_line(tmp_path):
    run = _interrupted_run_with_checkpoints(tmp_path, 1)
    only = run / "checkpoints" / "iter_000000.pt"
    only.write_bytes(only.read_bytes()[:100])
    out = subprocess.run([sys.executable, "-m", "agile_cli.cli.entry", "train", "--resume", str(run), "--quiet"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.startswith("error:") and "no intact checkpoint" in out.stderr and str(only) in out.stderr


def test_bf16_on_a_cpu_without_it_is_warned_once_at_start(tmp_path, monkeypatch, caplog):
    from agile_cli.rl import runner

    monkeypatch.setattr(runner, "cpu_supports_bf16", lambda: False)
    runner.Trainer(smoke(epochs=1, extra=["network.bf16=true"]), tmp_path / "a").close()
    assert caplog.text.count("network.bf16 = true on a CPU without bf16 matmuls") == 1
    caplog.clear()
    runner.Trainer(smoke(epochs=1, extra=["network.bf16=false"]), tmp_path / "b").close()
    monkeypatch.setattr(runner, "cpu_supports_bf16", lambda: True)
    runner.Trainer(smoke(epochs=1, extra=["network.bf16=true"]), tmp_path / "c").close()
    assert "bf16" not in caplog.text


def test_the_curriculum_stage_draws_its_own_ground_friction():
    from agile_cli.rl.curriculum import curriculum_schedule

    cfg = resolve_config("smoke", overrides=["curriculum.friction=[0.25, 1.25]"])
    stage_cfg, _ = curriculum_schedule(cfg)
    assert stage_cfg.env.randomization.friction.range == (0.25, 1.25)
    assert cfg.env.randomization.friction.range == (0.5, 1.25)  # the train stage's, untouched
    levels_cfg, _ = curriculum_schedule(resolve_config("smoke", overrides=["curriculum.friction=[0.3, 1.0]",
                                                                           'curriculum.mode="levels"']))
    assert levels_cfg.env.randomization.friction.range == (0.3, 1.0)
    with pytest.raises(ConfigError, match="curriculum.friction"):
        resolve_config("smoke", overrides=["curriculum.friction=[0.0, 1.0]"])


def test_the_curriculum_stage_draws_its_own_share_of_corner_commands():
    from agile_cli.rl.curriculum import curriculum_schedule

    cfg = resolve_config("smoke", overrides=["env.commands.corner_share=0.2", "curriculum.corner_share=0.0"])
    stage_cfg, _ = curriculum_schedule(cfg)
    assert stage_cfg.env.commands.corner_share == 0.0 and cfg.env.commands.corner_share == 0.2
    assert stage_cfg.env.commands.corner_band == cfg.env.commands.corner_band  # only the share is the stage's
    unset, _ = curriculum_schedule(resolve_config("smoke", overrides=["env.commands.corner_share=0.2"]))
    assert unset.env.commands.corner_share == 0.2  # None: the train stage's
    levels_cfg, _ = curriculum_schedule(resolve_config("smoke", overrides=["curriculum.corner_share=0.5",
                                                                           'curriculum.mode="levels"']))
    assert levels_cfg.env.commands.corner_share == 0.5
    with pytest.raises(ConfigError, match="curriculum.corner_share"):
        resolve_config("smoke", overrides=["curriculum.corner_share=1.5"])


def test_a_partial_table_keeps_the_rest_of_its_fields_default():
    """--set on one key of a randomization item keeps the item's own range (it got (0, 0))."""
    cfg = resolve_config("smoke", overrides=["env.randomization.latency.enabled=true"])
    assert cfg.env.randomization.latency.range == (0.0, 0.02)
    cfg = resolve_config("smoke", overrides=["env.randomization.friction.range=[0.3, 1.0]"])
    assert cfg.env.randomization.friction.enabled and cfg.env.randomization.friction.range == (0.3, 1.0)


def test_a_run_written_with_the_old_key_names_loads_and_resumes_with_a_notice(tmp_path, caplog):
    """ppo.epochs and env.commands.curriculum* were renamed (one word, one meaning); a run
    directory written before reads them under the new names, one notice line each, and resumes
    as the same config."""
    import tomllib

    import tomli_w

    from agile_cli.rl import config as config_module
    from agile_cli.run.run import read_run_config

    run = tmp_path / "run"
    cfg = smoke(epochs=2, extra=["env.commands.grow_ranges=true", "env.commands.scale_step=0.3"])
    runs.start_training(cfg, run)
    stored = tomllib.loads((run / "config.toml").read_text())
    stored["ppo"]["epochs"] = stored["ppo"].pop("learning_epochs")
    commands = stored["env"]["commands"]
    commands["curriculum"], commands["curriculum_step"] = commands.pop("grow_ranges"), commands.pop("scale_step")
    (run / "config.toml").write_text(tomli_w.dumps(stored))
    config_module._noticed.clear()
    with caplog.at_level("WARNING"):
        old = read_run_config(run)
    assert old == cfg
    notices = [r.getMessage() for r in caplog.records if r.getMessage().startswith("notice:")]
    assert "notice: config key ppo.epochs is now ppo.learning_epochs; read as ppo.learning_epochs" in notices
    assert len(notices) == 3
    assert runs.continue_or_refuse(run, cfg).get("skipped")  # the same config: its finished run is not redone


def test_an_old_key_beside_its_new_name_is_refused_naming_both():
    with pytest.raises(ConfigError, match="ppo.epochs and ppo.learning_epochs both given"):
        resolve_config("smoke", overrides=["ppo={epochs=3, learning_epochs=4}"])
    assert resolve_config("smoke", overrides=["ppo.epochs=3"]).ppo.learning_epochs == 3  # over the preset's new name


def test_the_small_preset_randomizes_the_hardware_and_the_paper_preset_keeps_table_s2():
    from agile_cli.env.config import RandomizationConfig

    small, paper = resolve_config("small").env.randomization, resolve_config("paper").env.randomization
    for item in ("armature", "link_mass", "motor_back_emf", "latency"):
        assert small.active(item) and not paper.active(item), item
    assert small.joint_damping.range == (0.05, 2.5) and small.joint_damping.distribution == "log_uniform"
    assert small.motor_back_emf.range == (0.0, 1.595)  # ideal to the A1 motor's slope
    assert paper == RandomizationConfig()  # the class defaults: Table S2's items at legged_gym's ranges
    assert resolve_config("small").curriculum.stage_terrains == ("slopes", "steps", "cobbles")
    assert resolve_config("paper").curriculum.stage_terrains == ("slopes", "steps")


def test_fig6_trains_what_it_trained_before_the_small_preset_widened_its_randomization():
    """experiments/fig6.toml moved to the paper preset so that its "dr" group keeps Table S2's
    randomization; with its settings the training is the small preset's of before (before its
    hardware randomization and its corner commands)."""
    import tomllib

    from agile_cli.pipeline.sweep import load_sweep

    sweep = load_sweep(Path(__file__).resolve().parents[2] / "experiments" / "fig6.toml")
    sets = sweep.set + next(g.set for g in sweep.groups if g.name == "dr")
    fig6 = resolve_config(sweep.preset, overrides=sets, seed=0)
    before = resolve_config("small", overrides=[*sets, "env.randomization.joint_damping.range=[0.05, 0.2]",
                                                "env.randomization.joint_damping.distribution=\"uniform\"",
                                                "env.randomization.joint_friction.range=[0.0, 0.05]",
                                                "env.commands.corner_share=0.0",  # the small preset's since
                                                *(f"env.randomization.{i}.enabled=false"
                                                  for i in ("armature", "link_mass", "motor_back_emf", "latency"))],
                            seed=0)
    a, b = fig6.model_dump(), before.model_dump()
    for cfg in (a, b):
        cfg.pop("preset"), cfg.pop("curriculum")  # acts in the curriculum stage only, which a sweep does not run
    assert a == b


def test_terrain_levels_are_set_by_the_curriculum_only():
    """One knob for one concept: env.terrain_levels is what curriculum.mode = "levels" builds for
    the curriculum stage; given as a setting it is refused, naming the knob to use."""
    from agile_cli.rl.curriculum import curriculum_schedule

    with pytest.raises(ConfigError, match='env.terrain_levels is not a setting.*curriculum.mode = "levels"'):
        resolve_config("smoke", overrides=["env.terrain_levels={levels=2}"])
    cfg = resolve_config("smoke", overrides=['curriculum.mode="levels"', "curriculum.levels=2"])
    assert cfg.env.terrain_levels is None  # the train stage walks one ground
    stage_cfg, schedule = curriculum_schedule(cfg)
    assert stage_cfg.env.terrain_levels.levels == 2 and schedule == ("slopes+steps",)
