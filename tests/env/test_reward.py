"""Each reward term of paper S2 against values computed by hand."""

import math

import numpy as np
import pytest

from agile_cli.env import core
from agile_cli.env.config import RewardConfig


def body(v, w, g):
    return {"lin_vel": np.array([v], float), "ang_vel": np.array([w], float), "gravity": np.array([g], float)}


def terms_for(v=(0, 0, 0), w=(0, 0, 0), g=(0, 0, -1), cmd=(0, 0, 0), tau=None, knee=False, a=None, a_prev=None):
    tau = np.zeros((1, 12)) if tau is None else np.array([tau], float)
    a = np.zeros((1, 12)) if a is None else np.array([a], float)
    a_prev = np.zeros((1, 12)) if a_prev is None else np.array([a_prev], float)
    return core.reward_terms(body(v, w, g), np.array([cmd], float), tau, np.array([knee]), a, a_prev)


def test_linear_velocity_tracking():
    # ||(1.0, 0.2) - (1.5, -0.2)|| = sqrt(0.25 + 0.16) = 0.6403
    t = terms_for(v=(1.0, 0.2, 0.7), cmd=(1.5, -0.2, 0.0))
    assert t["lin_vel"][0] == pytest.approx(math.exp(-3 * math.sqrt(0.41)), rel=1e-12)


def test_yaw_rate_tracking():
    t = terms_for(w=(0.3, -0.1, 1.0), cmd=(0, 0, 1.5))
    assert t["ang_vel_z"][0] == pytest.approx(math.exp(-3 * 0.25), rel=1e-12)


def test_vertical_velocity_and_roll_pitch_rate_penalties():
    t = terms_for(v=(1.0, 0.2, 0.7), w=(0.3, -0.4, 1.0))
    assert t["lin_vel_z"][0] == pytest.approx(-0.49)
    assert t["ang_vel_xy"][0] == pytest.approx(-(0.09 + 0.16))


def test_orientation_penalty_is_norm_of_horizontal_gravity():
    g = (math.sin(0.1), 0.0, -math.cos(0.1))  # pitched 0.1 rad
    assert terms_for(g=g)["orientation"][0] == pytest.approx(-math.sin(0.1))
    assert terms_for(g=(0.3, 0.4, -math.sqrt(0.75)))["orientation"][0] == pytest.approx(-0.5)
    assert terms_for()["orientation"][0] == 0.0


def test_torque_collision_and_action_rate():
    tau = [1, -2, 3, -4, 0, 0, 0, 0, 0, 0, 0, 0.5]
    t = terms_for(tau=tau, knee=True, a=[0.3] + [0] * 11, a_prev=[0, 0.4] + [0] * 10)
    assert t["torque"][0] == pytest.approx(-10.5)
    assert t["collision"][0] == -1.0
    assert t["action_rate"][0] == pytest.approx(-0.5)
    assert terms_for()["collision"][0] == 0.0


def test_total_reward_uses_paper_weights():
    w = RewardConfig(only_positive=False)
    assert (w.lin_vel, w.ang_vel_z, w.lin_vel_z, w.ang_vel_xy, w.orientation, w.torque, w.collision, w.action_rate) == (
        1.0, 0.5, 3.0, 0.05, 1.0, 5e-4, 0.25, 0.1)
    t = terms_for(v=(1.0, 0.2, 0.7), w=(0.3, -0.4, 1.0), cmd=(1.5, -0.2, 1.5), tau=[2.0] * 12, knee=True,
                  a=[0.3] + [0] * 11, a_prev=[0, 0.4] + [0] * 10)
    expected = (math.exp(-3 * math.sqrt(0.41)) + 0.5 * math.exp(-3 * 0.25) + 3 * -0.49 + 0.05 * -0.25
                + 0.0 + 5e-4 * -24.0 + 0.25 * -1.0 + 0.1 * -0.5)
    assert core.total_reward(t, w)[0] == pytest.approx(expected, rel=1e-12)
    assert set(t) == set(core.REWARD_TERMS)


def test_only_positive_clips_the_total_not_the_terms():
    t = terms_for(v=(0, 0, 1.0), cmd=(2.0, 0, 0))  # big vertical-velocity penalty, poor tracking
    assert core.total_reward(t, RewardConfig(only_positive=False))[0] < 0
    assert core.total_reward(t, RewardConfig())[0] == 0.0
    assert t["lin_vel_z"][0] == -1.0
