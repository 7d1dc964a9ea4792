"""The batched environment: specs, determinism, partial reset, divergence, configs."""

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from agile_cli.choices import TERRAINS
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import OBS_LAYOUT, OBS_SIZE
from agile_cli.env.terrain import make_ground, wrap_xy, PERIOD
from agile_cli.env.torchrl_env import AgileEnv
from agile_cli.robot import a1


def small_cfg(**kw) -> EnvConfig:
    return EnvConfig(num_envs=kw.pop("num_envs", 16), threads=2, **kw)


def run(sim: A1Batch, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        r = sim.step(rng.normal(0, 0.5, (sim.num_envs, 12)))
        out.append(np.concatenate([r.obs, r.reward[:, None]], 1))
        sim.reset(r.terminated | r.truncated)
    return out


def test_torchrl_specs():
    env = AgileEnv(small_cfg(num_envs=4))
    check_env_specs(env)
    env.close()


def test_same_seed_same_trajectories_different_seed_differs():
    a = run(A1Batch(small_cfg(), seed=7), 30)
    b = run(A1Batch(small_cfg(), seed=7), 30)
    c = run(A1Batch(small_cfg(), seed=8), 30)
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
    assert not np.array_equal(np.stack(a), np.stack(c))


def test_thread_count_does_not_change_results():
    a = run(A1Batch(small_cfg(threads=1) if False else EnvConfig(num_envs=16, threads=1), seed=3), 20)
    b = run(A1Batch(EnvConfig(num_envs=16, threads=2), seed=3), 20)
    np.testing.assert_array_equal(np.stack(a), np.stack(b))


def test_observation_layout_and_values_at_rest():
    sim = A1Batch(small_cfg(randomization={"enabled": False}), seed=0)
    obs = sim.obs
    assert obs.shape == (16, OBS_SIZE) == (16, 48)
    assert [b for b, _ in OBS_LAYOUT.blocks] == ["base_lin_vel", "base_ang_vel", "command", "gravity",
                                                 "joint_pos", "joint_vel", "last_action"]
    np.testing.assert_allclose(obs[:, OBS_LAYOUT.slice("gravity")], [[0, 0, -1]] * 16, atol=1e-12)  # upright spawn
    np.testing.assert_allclose(obs[:, OBS_LAYOUT.slice("command")], sim.command)
    np.testing.assert_allclose(obs[:, OBS_LAYOUT.slice("joint_pos")], sim.state[:, 8:20] - a1.standing_joint_positions())
    r = sim.step(np.full((16, 12), 0.1))
    np.testing.assert_allclose(r.obs[:, OBS_LAYOUT.slice("last_action")], 0.1)


def test_partial_reset_touches_only_masked_envs():
    sim = A1Batch(small_cfg(), seed=0)
    run(sim, 5)
    before = sim.state.copy()
    cmd_before = sim.command.copy()
    mask = np.zeros(16, bool)
    mask[[2, 5]] = True
    sim.reset(mask)
    np.testing.assert_array_equal(sim.state[~mask], before[~mask])
    np.testing.assert_array_equal(sim.command[~mask], cmd_before[~mask])
    assert not np.array_equal(sim.state[mask], before[mask])
    assert (sim.episode_step[mask] == 0).all() and (sim.episode_step[~mask] == 5).all()


def test_torchrl_partial_reset_through_reset_mask():
    env = AgileEnv(small_cfg(num_envs=4))
    td = env.reset()
    td = env.rand_step(td)
    steps_before = env.sim.episode_step.copy()
    mask = torch.tensor([[True], [False], [False], [True]])
    env.reset(td.set("_reset", mask))
    assert env.sim.episode_step.tolist() == [0, steps_before[1], steps_before[2], 0]
    env.close()


def test_diverged_simulation_resets_only_itself_and_is_counted():
    sim = A1Batch(small_cfg(randomization={"enabled": False}), seed=0)
    sim.state[3, 20:26] = np.nan  # poison env 3's trunk velocity
    r = sim.step(np.zeros((16, 12)))
    assert sim.diverged_total == 1
    assert r.terminated[3] and r.info["diverged"][3] and r.reward[3] == 0.0
    assert np.isfinite(r.obs).all() and np.isfinite(sim.state).all()
    assert not r.terminated[np.arange(16) != 3].any()


def test_truncation_is_not_termination():
    sim = A1Batch(small_cfg(episode_length_s=0.1, randomization={"enabled": False}, random_initial_episode_step=False), seed=0)
    results = [sim.step(np.zeros((16, 12))) for _ in range(5)]
    assert results[-1].truncated.all() and not results[-1].terminated.any()
    assert not any(r.truncated.any() for r in results[:-1])


def test_first_episodes_time_out_at_spread_out_steps():
    sim = A1Batch(small_cfg(num_envs=64, episode_length_s=0.2, randomization={"enabled": False}), seed=0)
    first_timeout = np.full(64, -1)
    for t in range(10):
        r = sim.step(np.zeros((64, 12)))
        first_timeout[(first_timeout < 0) & r.truncated] = t
        sim.reset(r.truncated | r.terminated)
    assert (first_timeout >= 0).all() and len(set(first_timeout.tolist())) == 10  # every step 0..9 used
    assert (sim.episode_limit <= 10).all()
    env = AgileEnv(small_cfg(num_envs=64))  # the collector's first full reset keeps the spread
    env.reset()
    assert len(set(env.sim.episode_limit.tolist())) > 32
    env.close()


def test_commands_and_sides():
    sim = A1Batch(small_cfg(num_envs=256), seed=0)
    c = sim.command
    assert (np.abs(c[:, :2]) <= 2.0).all() and (np.abs(c[:, 2]) <= 3.14).all()
    np.testing.assert_array_equal(sim.episode_side, np.sign(c[:, 1]).astype(np.int8))


def test_every_terrain_builds_and_steps():
    for name in TERRAINS:
        sim = A1Batch(small_cfg(num_envs=2, terrain=name), seed=0)
        r = sim.step(np.zeros((2, 12)))
        assert np.isfinite(r.obs).all(), name


def test_terrain_is_periodic_so_wrapping_is_invisible():
    g = make_ground("steps", seed=0)
    n_period = int(round(PERIOD / 0.05))
    np.testing.assert_array_equal(g.heights[:, :20], g.heights[:, n_period:n_period + 20])
    np.testing.assert_allclose(wrap_xy(np.array([[4.5, -4.5]])), [[-3.5, 3.5]])


def test_randomization_gives_each_env_its_own_model():
    sim = A1Batch(small_cfg(num_envs=4), seed=0)
    frictions = {float(m.geom_friction[0, 0]) for m in sim.models}
    masses = {float(m.body_mass[1]) for m in sim.models}
    assert len(frictions) == 4 and len(masses) == 4
    lo, hi = sim.cfg.randomization.friction.range
    assert all(lo <= f <= hi for f in frictions)
    off = A1Batch(small_cfg(num_envs=4, randomization={"enabled": False}), seed=0)
    assert len({float(m.body_mass[1]) for m in off.models}) == 1


def test_log_uniform_damping_draws_as_many_below_the_geometric_mean_as_above():
    from agile_cli.env.config import RandomItem

    rng = np.random.default_rng(0)
    uniform, log = RandomItem(range=(0.05, 2.5)), RandomItem(range=(0.05, 2.5), distribution="log_uniform")
    u, g = uniform.sample(rng, 20_000), log.sample(rng, 20_000)
    assert g.min() >= 0.05 and g.max() <= 2.5
    assert np.median(g) == pytest.approx(np.sqrt(0.05 * 2.5), rel=0.05)  # 0.354
    assert np.median(u) == pytest.approx(1.275, rel=0.05)  # the plain range: half the draws above 1.3
    # the uniform path is the rng call it always was: default trainings draw the same models
    assert np.array_equal(uniform.sample(np.random.default_rng(1), 5), np.random.default_rng(1).uniform(0.05, 2.5, 5))
    sim = A1Batch(small_cfg(num_envs=8, randomization={"joint_damping": {"range": (0.05, 2.5),
                                                                       "distribution": "log_uniform"}}), seed=0)
    damping = np.array([m.dof_damping[6:] for m in sim.models])
    assert damping.min() >= 0.05 and damping.max() <= 2.5
    with pytest.raises(ValueError, match="log_uniform range must start above 0"):
        RandomItem(range=(0.0, 0.3), distribution="log_uniform")


@pytest.mark.parametrize(
    "bad, field",
    [({"num_envs": -1}, "num_envs"), ({"terrain": "moon"}, "terrain"), ({"unknown_key": 1}, "unknown_key"),
     ({"commands": {"vx": (2.0, -2.0)}}, "commands.vx"),
     ({"randomization": {"friction": {"range": (1.5, 0.5)}}}, "randomization.friction.range")],
)
def test_invalid_config_names_the_field(bad, field):
    with pytest.raises(Exception) as err:
        EnvConfig(**bad)
    assert field in str(err.value)


def test_a_fall_counts_on_the_side_of_the_command_in_force():
    """With commands resampled during the episode, the finished episode's side (and so the
    epoch's falls_left/right) is that of the command it ended under, not the first one."""
    from agile_cli.env import core

    sim = A1Batch(small_cfg(num_envs=32, commands={"resample_interval_s": 0.06}, random_initial_episode_step=False), seed=4)
    rng = np.random.default_rng(0)
    falls = 0
    for _ in range(150):
        r = sim.step(rng.normal(0, 1.5, (32, 12)))  # wild actions: many falls
        np.testing.assert_array_equal(sim.episode_side, core.command_side(sim.command, 0.0))
        ended = r.terminated | r.truncated
        episode = r.info["episode"]  # how each episode stood when this step ended
        np.testing.assert_array_equal(episode["side"][ended], core.command_side(episode["command"][ended], 0.0))
        falls += int(r.info["fell"].sum())
        sim.reset(ended)
    assert falls >= 10


def test_model_copies_that_cannot_fit_are_refused_before_allocation():
    """Each randomized env owns a model copy; the rough terrain's stones make it ~6 MB."""
    from agile_cli.env.build import EnvError, check_model_copies_fit
    from agile_cli.robot.a1 import build_model

    model = build_model(make_ground("rough", 0))
    cfg = small_cfg(num_envs=100, terrain="rough")
    need = 100 * model.nbuffer
    check_model_copies_fit(model, cfg, available=need)  # exactly fits
    check_model_copies_fit(model, cfg, available=None)  # unknown memory: no check
    assert 5e6 < model.nbuffer < 8e6  # the 10,000 stones (a flat model is 0.04 MB)
    short = need - 100_000_000
    with pytest.raises(EnvError, match=rf"env.num_envs: 100 randomized copies of the 'rough' model need "
                                       rf"{need / 1e9:.1f} GB, {short / 1e9:.1f} GB is available"):
        check_model_copies_fit(model, cfg, available=short)


def test_an_absurd_robot_count_is_refused_before_allocation():
    """Without randomization too: the batch's buffers alone would not fit."""
    from agile_cli.env.build import EnvError, check_batch_fits
    from agile_cli.robot.a1 import build_model

    model, cfg = build_model(), small_cfg(num_envs=1_000_000_000)
    with pytest.raises(EnvError, match="env.num_envs: 1000000000 simulated robots need"):
        check_batch_fits(model, cfg, available=24_000_000_000)
    check_batch_fits(model, small_cfg(num_envs=4096), available=24_000_000_000)
