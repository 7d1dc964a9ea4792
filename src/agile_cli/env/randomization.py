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
        self.armature = draw("armature", (NUM_JOINTS,))
        self.link_mass = draw("link_mass", (NUM_JOINTS,))
        self.motor_back_emf = draw("motor_back_emf")
        self.back_emf = a1.DriveGains(motor=model_motor(cfg)).back_emf  # the base model's slope
        self.drives = slice(0, NUM_JOINTS)  # the drive actuators (the A1 motor's back-EMF ones follow)
        self.back_emf_actuators = slice(NUM_JOINTS, 2 * NUM_JOINTS)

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
        # The drive's damping term holds -kd + b (its clamp then acts on the torque before the
        # back-EMF, robot/a1.py): kp and kd scale with the motor strength, b is the env's slope.
        strength = 1.0 if self.strength is None else self.strength[i]
        back_emf = self.back_emf if self.motor_back_emf is None else self.motor_back_emf[i]
        if self.strength is not None or self.motor_back_emf is not None:
            d = self.drives
            m.actuator_gainprm[d, 0] = base.actuator_gainprm[d, 0] * strength
            m.actuator_biasprm[d, 1] = base.actuator_biasprm[d, 1] * strength
            m.actuator_biasprm[d, 2] = (base.actuator_biasprm[d, 2] - self.back_emf) * strength + back_emf
        if self.motor_back_emf is not None:
            m.actuator_biasprm[self.back_emf_actuators, 2] = -back_emf
        if self.armature is not None:
            m.dof_armature[6:] = self.armature[i]
        if self.link_mass is not None:
            links = base.jnt_bodyid[1:]  # the body each hinge moves: hip, thigh, calf of each leg
            m.body_mass[links] = base.body_mass[links] * self.link_mass[i]
            m.body_inertia[links] = base.body_inertia[links] * self.link_mass[i][:, None]
        if self.joint_friction is not None:
            m.dof_frictionloss[6:] = self.joint_friction[i]
        if self.joint_damping is not None:
            # the joint's losses beyond the motor's back-EMF (an actuator of its own, robot/a1.py)
            m.dof_damping[6:] = self.joint_damping[i]
        return m


def model_motor(cfg: EnvConfig) -> str:
    """The motor the batch's models are built with: the A1 motor's actuators wherever the
    back-EMF is randomized (an env with slope 0 is then the ideal motor), else control.motor."""
    return "a1" if cfg.randomization.active("motor_back_emf") else cfg.control.motor


def latency_substeps(cfg: EnvConfig, seed: int) -> np.ndarray:
    """Each env's control latency in physics steps: randomized (own stream) or the fixed one."""
    steps = lambda seconds: int(round(seconds / cfg.control.physics_dt))  # noqa: E731  (whole: EnvConfig checks)
    if cfg.randomization.active("latency"):
        lo, hi = cfg.randomization.latency.range
        return seeded_rng(seed, "latency").integers(steps(lo), steps(hi) + 1, size=cfg.num_envs)
    return np.full(cfg.num_envs, steps(cfg.control.latency_s), dtype=np.int64)
