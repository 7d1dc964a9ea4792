"""The smoothness figures of the paper's transfer argument: action power above 5 Hz and
the share of steps at the torque limit (issue 21)."""

from types import SimpleNamespace

import numpy as np
import pytest

from agile_cli.evaluation.suite import transfer_signals

DT = 0.02  # 50 Hz control


def episode(frequency_hz: float, at_limit_every: int = 0, steps: int = 500):
    t = np.arange(steps) * DT
    action = np.tile(np.sin(2 * np.pi * frequency_hz * t)[:, None], (1, 12)) + 0.3  # an offset: not power
    limit = np.zeros(steps, bool)
    if at_limit_every:
        limit[::at_limit_every] = True
    return SimpleNamespace(action=action, dt=DT, torque_at_limit=limit)


def test_a_slow_gait_is_smooth_and_a_jittery_one_is_not():
    assert transfer_signals([episode(1.5)])["action_power_above_5hz"] == pytest.approx(0.0, abs=1e-3)
    assert transfer_signals([episode(12.0)])["action_power_above_5hz"] == pytest.approx(1.0, abs=1e-3)
    mixed = transfer_signals([episode(1.5), episode(12.0)])["action_power_above_5hz"]
    assert mixed == pytest.approx(0.5, abs=0.01)


def test_torque_limit_share_and_nothing_recorded():
    assert transfer_signals([episode(2.0, at_limit_every=4)])["torque_limit_step_share"] == pytest.approx(0.25)
    assert transfer_signals([]) == {"action_power_above_5hz": None, "torque_limit_step_share": None}


def test_the_rollout_records_actions_and_the_torque_clamp():
    """A robot driven to targets far from its pose saturates its motors; one that holds
    its pose does not."""
    from agile_cli.env.config import EnvConfig
    from agile_cli.evaluation.rollout import Rollout

    class Constant:
        def __init__(self, value):
            self.value = value

        def act(self, obs):
            return np.full((len(obs), 12), self.value)

        def reset(self, mask):
            pass

    for value, saturated in ((0.0, False), (8.0, True)):
        rollout = Rollout(Constant(value), EnvConfig(threads=1), 2, 0, duration_s=0.2)
        for _ in range(5):
            rollout.step()
        trace = rollout.trace()
        rollout.close()
        assert trace.action.shape == (5, 2, 12) and np.all(trace.action == value)
        assert bool(trace.torque_at_limit[1:].all()) is saturated
