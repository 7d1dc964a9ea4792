"""Domain randomization drawn once per environment: the model parameters of each env's model
copy (`Randomization`, Table S2) and each env's control latency. The noise and pushes drawn at
every step are `A1Batch.step`'s.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.robot import a1
from agile_cli.robot.layout import NUM_JOINTS


class Randomization:
    """Each environment's domain-randomized parameters, drawn once, applied to a copy of any
    ground's model (`model_for`): with terrain levels an env changes grounds, not parameters."""

    def __init__(self, cfg: EnvConfig, rng: np.random.Generator):
        dr, n = cfg.randomization, cfg.num_envs

        def draw(item: str, shape=()) -> np.ndarray | None:
            if not dr.active(item):
                return None
            return getattr(dr, item).sample(rng, (n, *shape))

        self.friction = draw("friction")
        self.mass = draw("added_mass")
        self.com = draw("com_shift", (2,))
        self.strength = draw("motor_strength")
        self.joint_friction = draw("joint_friction", (NUM_JOINTS,))
        self.joint_damping = draw("joint_damping", (NUM_JOINTS,))
        self.back_emf = a1.DriveGains(motor=cfg.control.motor).back_emf
        self.drives = slice(0, NUM_JOINTS)  # the drive actuators (the A1 motor's back-EMF ones follow)

    def model_for(self, base: mujoco.MjModel, i: int) -> mujoco.MjModel:
        """A copy of `base` with environment i's parameters."""
        m = copy.copy(base)
        trunk = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        if self.friction is not None:
            m.geom_friction[base.geom_bodyid == 0, 0] = self.friction[i]  # the ground's geoms belong to the world body
        if self.mass is not None:
            m.body_mass[trunk] = base.body_mass[trunk] + self.mass[i]
        if self.com is not None:
            m.body_ipos[trunk, :2] = base.body_ipos[trunk, :2] + self.com[i]
        if self.strength is not None:  # kp and kd scale; the motor's back-EMF (if any) does not
            d = self.drives
            m.actuator_gainprm[d, 0] = base.actuator_gainprm[d, 0] * self.strength[i]
            m.actuator_biasprm[d, 1] = base.actuator_biasprm[d, 1] * self.strength[i]
            m.actuator_biasprm[d, 2] = (base.actuator_biasprm[d, 2] - self.back_emf) * self.strength[i] + self.back_emf
        if self.joint_friction is not None:
            m.dof_frictionloss[6:] = self.joint_friction[i]
        if self.joint_damping is not None:
            # the joint's losses beyond the motor's back-EMF (an actuator of its own, robot/a1.py)
            m.dof_damping[6:] = self.joint_damping[i]
        return m


def latency_substeps(cfg: EnvConfig, seed: int) -> np.ndarray:
    """Each env's control latency in physics steps: randomized (own stream) or the fixed one."""
    steps = lambda seconds: int(round(seconds / cfg.control.physics_dt))  # noqa: E731  (whole: EnvConfig checks)
    if cfg.randomization.active("latency"):
        lo, hi = cfg.randomization.latency.range
        return seeded_rng(seed, "latency").integers(steps(lo), steps(hi) + 1, size=cfg.num_envs)
    return np.full(cfg.num_envs, steps(cfg.control.latency_s), dtype=np.int64)
