"""The filtered tracking error (`EnvConfig.observation.tracking_error_lowpass_s`): the block
the env appends to Table S1's 48 values, its filter, its reset and its mirror."""

import numpy as np
import pytest
from torchrl.envs.utils import check_env_specs

from agile_cli.env import core
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.mirror import COMMAND_SIGN, OBS_MIRROR, a1_symmetry, observation_mirror
from agile_cli.env.observation import OBS_LAYOUT, OBS_SIZE, observation_layout
from agile_cli.env.torchrl_env import AgileEnv

TIME_CONSTANT = 0.5  # s
LAYOUT = observation_layout(tracking_error_lowpass=True)
BLOCK = LAYOUT.slice("tracking_error_lowpass")


def lowpass_cfg(num_envs: int = 4, **kw) -> EnvConfig:
    kw.setdefault("observation", {"tracking_error_lowpass_s": TIME_CONSTANT})
    return EnvConfig(num_envs=num_envs, threads=2, **kw)


def test_the_block_follows_table_s1_and_is_off_by_default():
    assert EnvConfig().obs_layout is OBS_LAYOUT and OBS_LAYOUT.size == OBS_SIZE == 48
    assert lowpass_cfg().obs_layout is LAYOUT and LAYOUT.size == 51 and BLOCK == slice(48, 51)
    assert LAYOUT.blocks[:-1] == OBS_LAYOUT.blocks  # Table S1's blocks first and in place


def test_the_filter_is_a_first_order_lowpass_of_the_observed_error():
    """Standing still under a command of (1, 0.5, -1): the block is the recursion
    m_k = m_k-1 + g (e_k - m_k-1) over the observed errors, with g = 1 - exp(-dt / tau); for a
    robot that stays about put (it settles into its stance, ~0.1 m/s) that is near
    (1 - (1 - g)^k) times the command: 63% of it after one time constant."""
    cfg = lowpass_cfg().nominal(4, duration_s=2.0)  # no noise: the observed error is the true one
    sim = A1Batch(cfg, seed=0)
    command = np.tile([1.0, 0.5, -1.0], (4, 1))
    obs = sim.set_command(command)
    np.testing.assert_array_equal(obs[:, BLOCK], 0.0)  # nothing yet
    gain = 1.0 - np.exp(-cfg.control_dt / TIME_CONSTANT)
    expected = np.zeros((4, 3))
    steps = int(round(TIME_CONSTANT / cfg.control_dt))
    for _ in range(steps):
        obs = sim.step(np.zeros((4, 12))).obs
        expected += gain * (core.observed_tracking_error(obs[:, :OBS_SIZE], command) - expected)
        np.testing.assert_allclose(obs[:, BLOCK], expected, atol=1e-12)
    np.testing.assert_allclose(obs[:, BLOCK], (1.0 - np.exp(-1.0)) * command, atol=0.1)
    sim.close()


def test_a_refresh_keeps_the_filter_and_a_reset_clears_only_its_envs():
    sim = A1Batch(lowpass_cfg().nominal(4), seed=0)
    sim.set_command(np.tile([1.0, 0.0, 0.0], (4, 1)))
    for _ in range(10):
        sim.step(np.zeros((4, 12)))
    before = sim.obs[:, BLOCK].copy()
    assert (before[:, 0] > 0.1).all()
    np.testing.assert_array_equal(sim.refresh_observation()[:, BLOCK], before)  # no time passed
    obs = sim.reset(np.array([True, False, True, False]))
    np.testing.assert_array_equal(obs[[0, 2], BLOCK], 0.0)
    np.testing.assert_array_equal(obs[[1, 3], BLOCK], before[[1, 3]])
    sim.close()


def test_the_block_mirrors_as_the_command_it_is_an_error_of():
    mirror = observation_mirror(LAYOUT)
    mat = mirror.matrix()
    np.testing.assert_array_equal(mat @ mat, np.eye(51))  # an involution
    np.testing.assert_array_equal(mirror.matrix()[:48, :48], OBS_MIRROR.matrix())  # Table S1's part unchanged
    rng = np.random.default_rng(0)
    obs, command = rng.normal(size=(5, 48)), rng.normal(size=(5, 3))
    error = core.observed_tracking_error(obs, command)  # mirrored world: mirrored obs, mirrored command
    np.testing.assert_allclose(core.observed_tracking_error(OBS_MIRROR(obs), command * COMMAND_SIGN), error * COMMAND_SIGN)
    x = np.concatenate([obs, error], axis=1)
    np.testing.assert_allclose(mirror(x)[:, BLOCK], error * COMMAND_SIGN)
    assert a1_symmetry(LAYOUT).observation(x).shape == (5, 51)


def test_the_torchrl_env_declares_the_longer_observation():
    env = AgileEnv(lowpass_cfg())
    assert env.observation_spec["observation"].shape[-1] == 51
    check_env_specs(env)
    env.close()


@pytest.mark.parametrize("value", [-0.1, "slow"])
def test_a_bad_time_constant_is_refused_naming_the_field(value):
    with pytest.raises(ValueError, match="observation.tracking_error_lowpass_s"):
        EnvConfig(observation={"tracking_error_lowpass_s": value})


def test_a_clip_bounds_each_component_after_every_update():
    """Standing under a command of (1, 0.5, -1) with the block clipped to 0.2: the same
    recursion, each component clipped after its update, so the forward and turn errors
    (about 1) saturate at +-0.2 within a time constant while nothing exceeds it."""
    clip = 0.2
    cfg = lowpass_cfg(observation={"tracking_error_lowpass_s": TIME_CONSTANT,
                                   "tracking_error_lowpass_clip": clip}).nominal(4, duration_s=2.0)
    sim = A1Batch(cfg, seed=0)
    command = np.tile([1.0, 0.5, -1.0], (4, 1))
    sim.set_command(command)
    gain = cfg.tracking_error_lowpass_gain
    expected = np.zeros((4, 3))
    for _ in range(int(round(TIME_CONSTANT / cfg.control_dt))):
        obs = sim.step(np.zeros((4, 12))).obs
        error = core.observed_tracking_error(obs[:, :OBS_SIZE], command)
        expected = np.clip(expected + gain * (error - expected), -clip, clip)
        np.testing.assert_allclose(obs[:, BLOCK], expected, atol=1e-12)
    assert np.abs(obs[:, BLOCK]).max() <= clip
    np.testing.assert_allclose(obs[:, BLOCK][:, [0, 2]], [[clip, -clip]] * 4)  # saturated
    sim.close()


@pytest.mark.parametrize("observation, field", [
    ({"tracking_error_lowpass_s": 0.5, "tracking_error_lowpass_clip": 0.0}, "tracking_error_lowpass_clip"),
    ({"tracking_error_lowpass_s": 0.5, "tracking_error_lowpass_clip": -1}, "tracking_error_lowpass_clip"),
    ({"tracking_error_lowpass_clip": 0.3}, "tracking_error_lowpass_clip"),  # a clip with the filter off
])
def test_a_bad_clip_is_refused_naming_the_field(observation, field):
    with pytest.raises(ValueError, match=field):
        EnvConfig(observation=observation)
