"""Velocity command draws (env/commands.py): uniform in the box, and the corner share."""

import numpy as np
import pytest

from agile_cli.env.commands import draw_commands
from agile_cli.env.config import CommandConfig


def test_without_corners_the_draws_are_the_uniform_ones_of_the_same_stream():
    c = CommandConfig()
    got = draw_commands(c, np.random.default_rng(7), 100, 0.5)
    want = np.random.default_rng(7).uniform([-2.0, -2.0, -3.14], [2.0, 2.0, 3.14], size=(100, 3)) * 0.5
    np.testing.assert_array_equal(got, want)


def test_every_corner_command_lies_in_the_outer_band_of_every_axis():
    # an asymmetric range too: vx 0..2 has its band at 0..0.5 and 1.5..2
    c = CommandConfig(vx=(0.0, 2.0), vy=(-1.0, 1.0), wz=(-3.0, 3.0), corner_share=1.0, corner_band=0.25)
    cmd = draw_commands(c, np.random.default_rng(0), 4000, 1.0)
    lo, hi = np.array([0.0, -1.0, -3.0]), np.array([2.0, 1.0, 3.0])
    width = hi - lo
    near_low = cmd - lo <= 0.25 * width
    near_high = hi - cmd <= 0.25 * width
    assert (near_low | near_high).all()
    assert (cmd >= lo).all() and (cmd <= hi).all()
    # both ends of every axis, about equally often: all eight corners are drawn
    assert np.allclose(near_low.mean(axis=0), 0.5, atol=0.03)
    corners = {tuple(row) for row in near_high.astype(int)}
    assert len(corners) == 8


def test_the_corner_share_of_the_draws():
    c = CommandConfig(corner_share=0.2, corner_band=0.25)
    cmd = draw_commands(c, np.random.default_rng(1), 20000, 1.0)
    in_corner = (np.abs(cmd) >= 0.5 * np.array([2.0, 2.0, 3.14])).all(axis=1)  # a quarter of the width
    # 0.2 drawn there, plus the uniform draws that land there: 0.8 * (2 * 1/4)^3
    assert in_corner.mean() == pytest.approx(0.2 + 0.8 / 8, abs=0.01)
    uniform = draw_commands(CommandConfig(), np.random.default_rng(1), 20000, 1.0)
    assert (np.abs(uniform) >= 0.5 * np.array([2.0, 2.0, 3.14])).all(axis=1).mean() == pytest.approx(1 / 8, abs=0.01)


def test_corners_follow_the_command_scale():
    c = CommandConfig(corner_share=1.0)
    cmd = draw_commands(c, np.random.default_rng(2), 1000, 0.4)
    assert (np.abs(cmd) >= 0.4 * 0.5 * np.array([2.0, 2.0, 3.14]) - 1e-12).all()
    assert (np.abs(cmd) <= 0.4 * np.array([2.0, 2.0, 3.14]) + 1e-12).all()


@pytest.mark.parametrize("field, value", [("corner_share", 1.5), ("corner_share", -0.1), ("corner_band", 0.0)])
def test_out_of_range_corner_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        CommandConfig(**{field: value})


def test_the_env_draws_its_commands_with_the_corner_share():
    from agile_cli.env.batched import A1Batch
    from agile_cli.env.config import EnvConfig

    cfg = EnvConfig(num_envs=64, threads=1, commands={"corner_share": 1.0})
    sim = A1Batch(cfg, seed=0)
    sim.reset(np.ones(64, dtype=bool))
    bound = np.array([2.0, 2.0, 3.14])
    assert (np.abs(sim.command) >= 0.5 * bound - 1e-12).all()  # a quarter of each axis's width from its end
    uniform = A1Batch(EnvConfig(num_envs=64, threads=1), seed=0)
    uniform.reset(np.ones(64, dtype=bool))
    assert not (np.abs(uniform.command) >= 0.5 * bound).all()
