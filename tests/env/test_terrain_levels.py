"""Terrain levels (legged_gym's mixed terrains in one batch): grounds per env, the level rule
at resets, each ground's physics, exact resume, the curriculum stage in "levels" mode."""

import numpy as np
import pytest

from agile_cli.env.batched import LIN_VEL_TERM, A1Batch
from agile_cli.env.config import EnvConfig, TerrainLevels
from agile_cli.env.terrain import level_terrain
from agile_cli.env.terrain_levels import ground_names
from agile_cli.pipeline import runs
from agile_cli.robot import a1
from agile_cli.rl.config import ConfigError, resolve_config
from agile_cli.tracking.manifest import MetricsLog


def levels_cfg(num_envs: int = 8, **kw) -> EnvConfig:
    return EnvConfig(num_envs=num_envs, threads=2, terrain="steps", terrain_levels=TerrainLevels(levels=4), **kw)


def test_level_k_of_n_is_the_papers_terrain_scaled_by_k_plus_1_over_n():
    assert [level_terrain("slopes", k, 4) for k in range(4)] == ["slopes:3.75", "slopes:7.5", "slopes:11.25", "slopes:15"]
    assert level_terrain("steps", 0, 4) == "steps:0.0125" and level_terrain("steps", 3, 4) == "steps:0.05"


def test_envs_alternate_terrains_and_each_has_its_grounds_model():
    sim = A1Batch(levels_cfg(randomization={"enabled": True}), seed=1)
    assert len(sim.grounds) == 8  # 2 terrains x 4 levels
    assert sim.env_terrain.tolist() == [0, 1] * 4 and sim.env_level.tolist() == [0] * 8
    sim.env_level[:] = [0, 0, 1, 1, 2, 2, 3, 3]
    sim._set_grounds(np.arange(8))
    for i in range(8):
        assert sim.models[i].ngeom == sim.ground_models[sim.env_ground[i]].ngeom
    # the randomized parameters stay the env's own when it changes ground
    frictions = [float(m.geom_friction[0, 0]) for m in sim.models]
    sim.env_level[:] = 0
    sim._set_grounds(np.arange(8))
    assert [float(m.geom_friction[0, 0]) for m in sim.models] == frictions
    sim.close()


def test_the_mean_level_is_a_share_of_the_top_level():
    sim = A1Batch(levels_cfg(), seed=1)
    sim.env_level[:] = [0, 3, 3, 3, 0, 0, 3, 0]  # slopes on even envs: 0, 3, 0, 3; steps: 3, 3, 0, 0
    assert sim.terrain_levels() == {"slopes": 0.5, "steps": 0.5}
    sim.env_level[::2] = 3
    assert sim.terrain_levels()["slopes"] == 1.0
    sim.close()
    one = A1Batch(EnvConfig(num_envs=2, threads=1, terrain="steps", terrain_levels=TerrainLevels(levels=1)), seed=1)
    assert one.terrain_levels() == {"slopes": 1.0, "steps": 1.0} and one.grounds[1].heights is not None
    one.close()


def test_a_fall_demotes_a_tracked_time_out_promotes_and_the_top_level_starts_over():
    sim = A1Batch(levels_cfg(), seed=2)
    start = np.array([2, 0, 1, 1, 3, 3, 2, 2])
    sim.env_level[:] = start
    sim._set_grounds(np.arange(8))
    sim.episode_step[:] = 100
    sim._terminated[:] = [True, True, False, False, False, True, False, False]
    sim.episode_terms[:, LIN_VEL_TERM] = 100 * np.array([0.9, 0.9, 0.6, 0.4, 0.8, 0.9, 0.5, 0.49])
    sim.episode_step[7] = 0  # an env whose episode has not started is left where it is
    sim.env_level[7] = 2
    sim.reset(np.ones(8, dtype=bool))
    level = sim.env_level
    assert level[0] == 1 and level[1] == 0  # fell: one down, not below 0
    assert level[2] == 2 and level[3] == 1  # timed out: up at tracking 0.6, kept at 0.4
    assert 0 <= level[4] < 4  # promoted beyond the top: a random level
    assert level[5] == 2  # fell at the top: one down
    assert level[6] == 3 and level[7] == 2  # tracking 0.5 is enough; no episode, no change
    for i in range(8):
        assert sim.models[i].ngeom == sim.ground_models[sim.env_ground[i]].ngeom
    sim.close()


def _episode(command: tuple[float, float, float]) -> int:
    """The level a robot standing still (zero action) reaches after one 0.5 s episode at level 0."""
    sim = A1Batch(levels_cfg(num_envs=2, episode_length_s=0.5, random_initial_episode_step=False), seed=3)
    sim.set_command(np.array(command))
    done = np.zeros(2, dtype=bool)
    while not done.any():
        r = sim.step(np.zeros((2, 12)))
        done = r.terminated | r.truncated
    assert r.truncated.all()
    sim.reset(done)
    level = int(sim.env_level.max())
    sim.close()
    return level


def test_a_standing_robot_is_promoted_only_when_standing_was_its_command():
    assert _episode((1.5, 0.0, 0.0)) == 0  # r_lv = exp(-3 * 1.5) = 0.011 < 0.5: not promoted
    assert _episode((0.0, 0.0, 0.0)) == 1


def test_each_env_steps_on_its_own_ground_as_a_batch_of_that_ground_alone_would():
    nominal = {"random_initial_episode_step": False, "randomization": {"enabled": False}}
    mixed = A1Batch(levels_cfg(num_envs=4, **nominal), seed=4)
    mixed.env_level[:] = [0, 1, 3, 2]
    mixed._set_grounds(np.arange(4))
    mixed.reset(np.ones(4, dtype=bool))  # episode_step is 0: the levels stay, the spawns follow them
    action = np.random.default_rng(0).normal(0, 0.3, (4, 12))
    for _ in range(10):  # down onto the ground: feet in contact
        mixed.step(action)
    start, targets = mixed.state.copy(), mixed.joint_targets.copy()
    after = mixed.step(action).obs
    for i in range(4):
        name = level_terrain(("slopes", "steps")[i % 2], int(mixed.env_level[i]), 4)
        alone = A1Batch(EnvConfig(num_envs=1, threads=1, terrain=name, **nominal), seed=4)
        alone.state[:], alone.joint_targets[:], alone.last_action[:] = start[i], targets[i], action[i]
        alone.command[:] = mixed.command[i]
        np.testing.assert_array_equal(alone.step(action[i:i + 1]).obs[0], after[i])
        assert mixed.sensors()[i, :, a1.SENSOR_SLICES["foot_contact"]].any()
        alone.close()
    mixed.close()


def test_levels_and_their_grounds_resume_exactly():
    a = A1Batch(levels_cfg(), seed=5)
    a.env_level[:] = [3, 2, 1, 0, 3, 2, 1, 0]
    a._set_grounds(np.arange(8))
    saved = a.state_dict()
    b = A1Batch(levels_cfg(), seed=5)
    b.load_state_dict(saved)
    assert b.env_level.tolist() == a.env_level.tolist()
    assert [m.ngeom for m in b.models] == [m.ngeom for m in a.models]
    action = np.random.default_rng(1).normal(0, 0.3, (8, 12))
    for _ in range(3):
        ra, rb = a.step(action), b.step(action)
        np.testing.assert_array_equal(ra.obs, rb.obs)
        a.reset(ra.terminated | ra.truncated)
        b.reset(rb.terminated | rb.truncated)
    a.close()
    b.close()


def test_levels_grade_slopes_and_steps_only():
    with pytest.raises(ConfigError, match="curriculum"):
        resolve_config("smoke", overrides=["curriculum.mode=levels", "curriculum.terrains=[\"flat\", \"slopes:5\"]"])
    with pytest.raises(ConfigError, match="not flat"):
        resolve_config("smoke", overrides=["curriculum.mode=levels", "curriculum.terrains=[\"flat\"]"])
    with pytest.raises(ValueError, match="has no levels"):
        TerrainLevels(terrains=("rough",))


def test_the_curriculum_stage_in_levels_mode_mixes_its_terrains(tmp_path):
    run = tmp_path / "r"
    cfg = resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "epochs=1", "curriculum.mode=levels",
                                             "curriculum.epochs_per_terrain=2", "env.episode_length_s=0.2"], seed=3)
    runs.start_training(cfg, run)
    result = runs.run_curriculum(run)
    assert result["status"] == "complete" and result["transitions"] == [] and result["terrains"] == ["slopes+steps"]
    recs = MetricsLog.read(run / "curriculum" / "metrics.jsonl")
    assert len(recs) == 4 and {r["terrain"] for r in recs} == {"slopes+steps"}
    assert all(0.0 <= r["level_slopes"] <= 1.0 and 0.0 <= r["level_steps"] <= 1.0 for r in recs)
    assert (run / "curriculum" / "policy.pt").exists()
    assert result["levels_reached"] == {"slopes": recs[-1]["level_slopes"], "steps": recs[-1]["level_steps"]}


def test_an_evaluation_of_a_levels_config_runs_one_ground():
    cfg = levels_cfg().nominal(4, terrain="rough")
    assert cfg.terrain_levels is None and cfg.terrain == "rough"


def test_the_levels_are_tensorboard_scalars_of_their_own_and_plotted_with_titles():
    from agile_cli.tracking.curves import TITLES
    from agile_cli.tracking.tensorboard import scalars

    assert scalars({"level_slopes": 0.5, "terrain": "slopes+steps"}) == {"curriculum/level_slopes": 0.5}
    assert "level_steps" in TITLES


def test_one_level_mixes_any_terrains_at_their_full_difficulty():
    with pytest.raises(ValueError, match="has no levels"):
        TerrainLevels(terrains=("slopes", "cobbles"), levels=2)
    cfg = resolve_config("smoke", overrides=["curriculum.mode=levels", "curriculum.levels=1",
                                             "curriculum.terrains=[\"flat\", \"slopes\", \"steps\", \"cobbles\"]"])
    assert cfg.curriculum.stage_terrains == ("slopes", "steps", "cobbles")
    nominal = {"random_initial_episode_step": False, "randomization": {"enabled": False}}
    mixed = A1Batch(EnvConfig(num_envs=3, threads=1, terrain="cobbles", **nominal,
                              terrain_levels=TerrainLevels(terrains=("slopes", "steps", "cobbles"), levels=1)), seed=4)
    assert ground_names(mixed.cfg) == ["slopes", "steps", "cobbles"] and mixed.env_ground.tolist() == [0, 1, 2]
    action = np.random.default_rng(0).normal(0, 0.3, (3, 12))
    for _ in range(5):
        mixed.step(action)
    start, targets = mixed.state.copy(), mixed.joint_targets.copy()
    after = mixed.step(action).obs
    for i, name in enumerate(("slopes", "steps", "cobbles")):  # each the paper's (or the training) ground itself
        alone = A1Batch(EnvConfig(num_envs=1, threads=1, terrain=name, **nominal), seed=4)
        alone.state[:], alone.joint_targets[:], alone.last_action[:] = start[i], targets[i], action[i]
        alone.command[:] = mixed.command[i]
        np.testing.assert_array_equal(alone.step(action[i:i + 1]).obs[0], after[i])
        alone.close()
    mixed.episode_step[:] = 100
    mixed._terminated[:] = [True, False, False]
    mixed.episode_terms[:, LIN_VEL_TERM] = 100.0  # promoted, were there a level above
    mixed._update_levels(np.arange(3))
    assert mixed.env_level.tolist() == [0, 0, 0] and mixed.terrain_levels() == {n: 1.0 for n in ("slopes", "steps", "cobbles")}
    mixed.close()


def test_a_sequential_entry_may_be_a_mix_of_terrains_walked_after_the_others(tmp_path):
    """curriculum.terrains = flat, slopes, "steps+cobbles": slopes alone, then one batch with
    robot i on steps (i even) or cobbles (i odd), each at full difficulty; what the policy
    trained on then names both parts."""
    from agile_cli.rl.curriculum import entry_env
    from agile_cli.run.controller import RunController

    run = tmp_path / "r"
    cfg = resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "epochs=1", "env.episode_length_s=0.2",
                                             "curriculum.terrains=[\"flat\", \"slopes\", \"steps+cobbles\"]",
                                             "curriculum.epochs_per_terrain=2", "curriculum.reward_threshold=-100",
                                             "curriculum.patience_epochs=1"], seed=3)
    assert cfg.curriculum.stage_terrains == ("slopes", "steps+cobbles") and cfg.curriculum.walked_terrains == ("slopes", "steps", "cobbles")
    mix = entry_env(cfg.env, "steps+cobbles")
    assert mix.terrain_levels == TerrainLevels(terrains=("steps", "cobbles"), levels=1) and entry_env(cfg.env, "slopes").terrain_levels is None
    runs.start_training(cfg, run)
    result = runs.run_curriculum(run)
    assert result["status"] == "complete" and result["transitions"] == [{"epoch": 0, "from": "slopes", "to": "steps+cobbles"}]
    recs = MetricsLog.read(run / "curriculum" / "metrics.jsonl")
    assert [r["terrain"] for r in recs] == ["slopes", "steps+cobbles", "steps+cobbles", "steps+cobbles"]
    # the levels the trainer's own env reports: none on slopes alone, the mix's two after the switch
    assert not any(k.startswith("level_") for k in recs[0])
    assert all(r["level_steps"] == r["level_cobbles"] == 1.0 for r in recs[1:])
    batch = A1Batch(mix, seed=4)  # the grounds the mixed entry's robots walk
    assert ground_names(batch.cfg) == ["steps", "cobbles"] and batch.env_ground.tolist() == [i % 2 for i in range(cfg.env.num_envs)]
    batch.close()
    stub = RunController.__new__(RunController)
    stub.cfg, stub.policy_source = cfg, run / "curriculum" / "policy.pt"
    assert stub.trained_on == ("flat", "slopes", "steps", "cobbles")  # none of them judged as unseen


def test_a_mix_names_known_terrains_once_and_only_in_sequential_mode():
    with pytest.raises(ConfigError, match="unknown terrain 'stepz'"):
        resolve_config("smoke", overrides=["curriculum.terrains=[\"flat\", \"slopes+stepz\"]"])
    with pytest.raises(ConfigError, match=r"'slopes\+' has an empty part"):
        resolve_config("smoke", overrides=["curriculum.terrains=[\"flat\", \"slopes+\"]"])
    with pytest.raises(ConfigError, match="names a terrain twice"):
        resolve_config("smoke", overrides=["curriculum.terrains=[\"flat\", \"steps+steps\"]"])
    with pytest.raises(ConfigError, match="name them one by one"):
        resolve_config("smoke", overrides=["curriculum.mode=levels", "curriculum.levels=1",
                                           "curriculum.terrains=[\"flat\", \"slopes+steps\"]"])
    with pytest.raises(ValueError, match="unknown terrain"):  # the env itself takes single terrains
        EnvConfig(terrain="slopes+steps")
