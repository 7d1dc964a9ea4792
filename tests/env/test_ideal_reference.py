"""The ideal motor (the default) and the fixed latency of whole physics steps drive exactly as
before issue 31's motor and latency changes: same seed, same numbers, bit for bit.

`data/ideal_reference.npz` was written by `ideal_rollout` on the code of 4547e7c (mujoco 4.0.1)
on a 2-core AMD EPYC (Zen 3), where the comparison is exact. On another CPU numpy's SIMD
kernels (exp, sin: AVX-512 against AVX2) may differ in the last bit, so the check allows
1e-9 relative; the A1 motor's change of braking, or a latency rounded to another step,
differs by orders of magnitude more. A MuJoCo upgrade that changes its arithmetic means
recording the file again on 4547e7c."""

from pathlib import Path

import numpy as np

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.robot import a1

REFERENCE = Path(__file__).with_name("data") / "ideal_reference.npz"


def ideal_rollout() -> dict[str, np.ndarray]:
    """Six control steps of 4 randomized robots (default domain randomization: strength,
    damping, friction, noise) and of 2 nominal ones with 10 ms of latency, random actions."""
    out = {}
    for label, cfg in (("randomized", EnvConfig(num_envs=4, threads=1)),
                       ("latency", EnvConfig(num_envs=2, threads=1, control={"latency_s": 0.01}).nominal(2))):
        sim = A1Batch(cfg, seed=11)
        actions = np.random.default_rng(5).normal(0.0, 0.8, size=(6, cfg.num_envs, 12))
        obs, sensors, rewards = [], [], []
        for a in actions:
            r = sim.step(a)
            obs.append(r.obs.copy())
            rewards.append(r.reward.copy())
            sensors.append(sim.sensors()[:, :, a1.SENSOR_SLICES["torque"]].copy())
        out.update({f"{label}_obs": np.array(obs), f"{label}_reward": np.array(rewards),
                    f"{label}_torque": np.array(sensors), f"{label}_state": sim.state.copy()})
        sim.close()
    return out


def test_the_ideal_motor_drives_bit_for_bit_as_before():
    reference = np.load(REFERENCE)
    now = ideal_rollout()
    assert set(now) == set(reference.files)
    assert np.abs(reference["randomized_torque"]).max() > 5.0  # the random actions load the motors
    for key, value in now.items():
        np.testing.assert_allclose(value, reference[key], rtol=1e-9, atol=1e-12, err_msg=key)
