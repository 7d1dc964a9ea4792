"""Random pushes fire at their interval, and the "last action" convention is the configured one."""

import numpy as np
import torch
from tensordict import TensorDict

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import OBS_LAYOUT
from agile_cli.env.torchrl_env import AgileEnv

NO_DR_BUT_PUSHES = {"friction": {"enabled": False}, "added_mass": {"enabled": False}, "com_shift": {"enabled": False},
                    "motor_strength": {"enabled": False}, "joint_friction": {"enabled": False},
                    "joint_damping": {"enabled": False}, "action_noise": 0.0, "obs_noise": {"enabled": False}}


def push_cfg(interval_s: float, episode_s: float = 15.0, n: int = 8) -> EnvConfig:
    return EnvConfig(num_envs=n, threads=2, episode_length_s=episode_s, random_initial_episode_step=False,
                     randomization={**NO_DR_BUT_PUSHES, "push": {"interval_s": interval_s, "max_velocity": 1.0}})


def test_pushes_fire_every_interval_within_an_episode():
    sim = A1Batch(push_cfg(interval_s=0.5), seed=0)  # 25 control steps
    assert sim.push_every == 25
    steps = 100
    pushed = np.stack([sim.step(np.zeros((8, 12))).info["pushed"] for _ in range(steps)])
    # each env is pushed once per 25 steps, from its own random phase: 4 pushes in 100 steps
    assert (pushed.sum(axis=0) == steps // 25).all()
    gaps = [np.diff(np.flatnonzero(pushed[:, e])) for e in range(8)]
    assert all((g == 25).all() for g in gaps)


def test_interval_as_long_as_the_episode_still_pushes_every_episode():
    """The bug this replaces: the push clock was the episode step, so a 15 s interval in a
    15 s episode never fired before the time-out."""
    sim = A1Batch(push_cfg(interval_s=1.0, episode_s=1.0, n=16), seed=1)
    pushes = 0
    for _ in range(sim.max_steps):
        r = sim.step(np.zeros((16, 12)))
        pushes += int(r.info["pushed"].sum())
        sim.reset(r.terminated | r.truncated)
    assert r.truncated.all()  # one whole episode each...
    assert pushes == 16  # ...and one push in each


def test_no_pushes_when_disabled():
    cfg = push_cfg(interval_s=0.1)
    cfg.randomization.push.enabled = False
    sim = A1Batch(cfg, seed=0)
    assert not any(sim.step(np.zeros((8, 12))).info["pushed"].any() for _ in range(20))


def _one_step(last_action: str) -> np.ndarray:
    env = AgileEnv(EnvConfig(num_envs=2, threads=1, randomization={"enabled": False},
                             control={"last_action": last_action}))
    env.reset()
    td = TensorDict({"action": torch.full((2, 12), 0.3), "loc": torch.full((2, 12), -0.2)}, batch_size=[2])
    out = env.step(td)
    env.close()
    return out.get(("next", "observation"))[:, OBS_LAYOUT.slice("last_action")].numpy()


def test_last_action_is_the_sampled_action_by_default_and_the_mean_on_request():
    np.testing.assert_allclose(_one_step("sampled"), 0.3, atol=1e-6)
    np.testing.assert_allclose(_one_step("mean"), -0.2, atol=1e-6)
