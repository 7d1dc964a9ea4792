"""One experiment's batch of robots: step them with a controller and record everything.

`Rollout` wraps an `A1Batch` built for evaluation (no domain randomization, pushes or
observation noise; see `env.config.EnvConfig.nominal`). The experiment keeps
its own loop over control steps, because each one changes commands or the physics state
between steps in its own way (speed schedules, pushes, a lift, a rope), and calls
`Rollout.step()` once per control step; everything inside a step is vectorized over the
robots. Robots that fall are not reset: they are marked dead (`alive` False from then on)
and the analyses ignore their later samples.

`Rollout.trace()` stacks the records into a `Trace` (time first, robots second) and
`Trace.episode(i)` cuts one robot's record out for the MCAP log and the video clips.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agile_cli.env import core
from agile_cli.env.batched import A1Batch, StepResult
from agile_cli.env.config import EnvConfig
from agile_cli.env.core import yaw_of
from agile_cli.control.batched import Controller
from agile_cli.evaluation.signals import tilt_deg
from agile_cli.robot import a1
from agile_cli.robot.layout import LEGS

S = a1.SENSOR_SLICES
NUM_FEET = len(LEGS)


@dataclass
class EpisodeLog:
    """One robot's record, for the MCAP log and the video clips. Arrays are (T, ...)."""

    label: str  # unique in the suite, e.g. "linear_speed/robot0"
    terrain: str
    terrain_seed: int
    dt: float
    position: np.ndarray  # (T, 3) world, horizontal position unwrapped
    quat: np.ndarray  # (T, 4) w, x, y, z
    joint_pos: np.ndarray  # (T, 12) rad
    joint_vel: np.ndarray  # (T, 12) rad/s
    joint_torque: np.ndarray  # (T, 12) N*m, mean over the control step
    command: np.ndarray  # (T, 3) vx, vy, wz
    lin_vel: np.ndarray  # (T, 3) body frame
    ang_vel: np.ndarray  # (T, 3) body frame
    foot_pos: np.ndarray  # (T, 4, 3) trunk frame
    foot_contact: np.ndarray  # (T, 4) bool, at the end of the control step
    qpos: np.ndarray  # (T, 19) as simulated (horizontal position wrapped into the terrain tile)
    xy_offset: np.ndarray  # (T, 2) unwrapped minus wrapped horizontal position
    markers: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (T, 3) world points (unwrapped)
    action: np.ndarray | None = None  # (T, 12) the controller's output
    torque_at_limit: np.ndarray | None = None  # (T,) bool: a motor at its torque limit in the control step

    @property
    def steps(self) -> int:
        return self.position.shape[0]


@dataclass
class Trace:
    """Everything a rollout recorded. Control-step arrays are (T, N, ...), sample k taken
    (k + 1) * dt after the rollout began; physics-step arrays are (T * substeps, N, ...)."""

    dt: float
    substeps: int
    terrain: str
    terrain_seed: int
    command: np.ndarray  # (T, N, 3)
    velocity: np.ndarray  # (T, N, 3) world frame
    lin_vel: np.ndarray  # (T, N, 3) body frame
    ang_vel: np.ndarray  # (T, N, 3) body frame
    gravity: np.ndarray  # (T, N, 3) body frame unit vector
    position: np.ndarray  # (T, N, 3) world, horizontal unwrapped
    quat: np.ndarray  # (T, N, 4)
    qpos: np.ndarray  # (T, N, 19) as simulated
    joint_pos: np.ndarray  # (T, N, 12)
    joint_vel: np.ndarray  # (T, N, 12)
    joint_torque: np.ndarray  # (T, N, 12) mean over the control step
    torque_sum: np.ndarray  # (T, N) sum over joints of the mean |tau| of the control step
    action: np.ndarray  # (T, N, 12) the controller's output
    torque_at_limit: np.ndarray  # (T, N) bool: some motor at its torque limit in some physics step
    knee_contact: np.ndarray  # (T, N) bool: a thigh or calf touched the ground
    leg_gap: np.ndarray  # (T, N) m: smallest front-rear leg capsule distance of either side in the step
    alive: np.ndarray  # (T, N) bool: has not fallen up to and including this step
    xy_offset: np.ndarray  # (T, N, 2)
    foot_contact: np.ndarray  # (T * substeps, N, 4) bool
    foot_pos: np.ndarray  # (T * substeps, N, 4, 3) trunk frame
    foot_vel: np.ndarray  # (T * substeps, N, 4, 3) world frame

    @property
    def steps(self) -> int:
        return self.command.shape[0]

    @property
    def physics_dt(self) -> float:
        return self.dt / self.substeps

    @property
    def time(self) -> np.ndarray:
        return (np.arange(self.steps) + 1) * self.dt

    @property
    def yaw(self) -> np.ndarray:
        return yaw_of(self.quat)

    @property
    def tilt_deg(self) -> np.ndarray:
        return tilt_deg(self.gravity)

    @property
    def survived(self) -> np.ndarray:
        """(N,) bool: never fell during the rollout."""
        return self.alive[-1]

    def physics_window(self, start: int, stop: int) -> slice:
        """The physics-step samples of control steps [start, stop)."""
        return slice(start * self.substeps, stop * self.substeps)

    def episode(self, env: int, label: str, markers: dict[str, np.ndarray] | None = None) -> EpisodeLog:
        """Robot `env`'s record; markers: name -> (T, N, 3) world points of the rollout."""
        last = slice(self.substeps - 1, None, self.substeps)  # last physics step of each control step
        return EpisodeLog(
            label=label, terrain=self.terrain, terrain_seed=self.terrain_seed, dt=self.dt,
            position=self.position[:, env], quat=self.quat[:, env], joint_pos=self.joint_pos[:, env],
            joint_vel=self.joint_vel[:, env], joint_torque=self.joint_torque[:, env], command=self.command[:, env],
            lin_vel=self.lin_vel[:, env], ang_vel=self.ang_vel[:, env], foot_pos=self.foot_pos[last, env],
            foot_contact=self.foot_contact[last, env], qpos=self.qpos[:, env], xy_offset=self.xy_offset[:, env],
            markers={name: points[:, env] for name, points in (markers or {}).items()},
            action=self.action[:, env], torque_at_limit=self.torque_at_limit[:, env],
        )


TORQUE_AT_LIMIT = 0.999  # of the clamp: a motor this close to it is at its limit


def _at_torque_limit(torque: np.ndarray, joint_vel: np.ndarray, motor: str) -> np.ndarray:
    """Where a motor's net torque is at its envelope (`robot.a1.torque_bounds` at that speed),
    within (1 - TORQUE_AT_LIMIT) of the peak torque."""
    low, high = a1.torque_bounds(joint_vel, motor)
    margin = (1.0 - TORQUE_AT_LIMIT) * a1.TORQUE_LIMIT
    return (torque >= high - margin) | (torque <= low + margin)


class Rollout:
    """A batch of `num_envs` robots on one terrain, driven by `controller`. See the module docstring."""

    def __init__(self, controller: Controller, env_cfg: EnvConfig, num_envs: int, seed: int, *,
                 duration_s: float, terrain: str = "flat", external_forces: bool = False):
        self.cfg = env_cfg.nominal(num_envs, terrain=terrain, duration_s=duration_s)
        self.sim = A1Batch(self.cfg, seed, external_forces=external_forces, leg_distances=True)
        self.controller = controller
        self.num_envs = num_envs
        self.dt = self.cfg.control_dt
        self.alive = np.ones(num_envs, dtype=bool)
        self.sim.set_command(np.zeros((num_envs, 3)))  # evaluations command explicitly; start at rest
        controller.reset(np.ones(num_envs, dtype=bool))
        self._records: dict[str, list[np.ndarray]] = {}

    def steps_for(self, seconds: float) -> int:
        return int(round(seconds / self.dt))

    def set_command(self, command: np.ndarray, mask: np.ndarray | None = None) -> None:
        self.sim.set_command(command, mask)

    def step(self) -> StepResult:
        action = self.controller.act(self.sim.obs)
        result = self.sim.step(action)
        self.alive &= ~result.terminated
        self._record(result, action)
        return result

    def _record(self, result: StepResult, action: np.ndarray) -> None:
        sim = self.sim
        qpos, qvel = sim.qpos, sim.qvel
        body = core.body_frame_quantities(qpos, qvel)
        sensors = sim.sensors()  # (N, substeps, nsensordata) of this control step
        n, substeps = self.num_envs, sim.substeps
        position = np.concatenate([sim.unwrapped_xy(), qpos[:, 2:3]], axis=1)

        def per_physics_step(name: str, width: int) -> np.ndarray:
            return sensors[:, :, S[name]].transpose(1, 0, 2).reshape(substeps, n, NUM_FEET, width)

        values = {
            "command": sim.command, "velocity": qvel[:, 0:3], "lin_vel": body["lin_vel"], "ang_vel": body["ang_vel"],
            "gravity": body["gravity"], "position": position, "quat": qpos[:, 3:7], "qpos": qpos,
            "joint_pos": qpos[:, 7:19], "joint_vel": qvel[:, 6:18],
            "joint_torque": sensors[:, :, S["torque"]].mean(axis=1), "torque_sum": -result.terms["torque"],
            "action": action,
            # the drive's clamp acts (ideal motor: the torque limit; A1 motor: its envelope)
            "torque_at_limit": _at_torque_limit(sensors[:, :, S["torque"]], sim.physics_joint_vel(),
                                                sim.cfg.control.motor).any(axis=(1, 2)),
            "knee_contact": result.info["knee_contact"], "alive": self.alive, "xy_offset": sim.xy_offset,
            "foot_contact": per_physics_step("foot_contact", 1)[..., 0] > 0,
            "foot_pos": per_physics_step("foot_pos", 3),
            "foot_vel": per_physics_step("foot_vel", 3),
            "leg_gap": sim.leg_distances().min(axis=(1, 2)),
        }
        for name, value in values.items():
            self._records.setdefault(name, []).append(np.array(value, copy=True))

    def trace(self) -> Trace:
        stacked = {name: np.stack(values) for name, values in self._records.items()}
        for name in ("foot_contact", "foot_pos", "foot_vel"):  # (T, substeps, N, ...) -> (T * substeps, N, ...)
            shape = stacked[name].shape
            stacked[name] = stacked[name].reshape(shape[0] * shape[1], *shape[2:])
        return Trace(dt=self.dt, substeps=self.sim.substeps, terrain=self.cfg.terrain,
                     terrain_seed=self.cfg.terrain_seed, **stacked)

    def close(self) -> None:
        self.sim.close()
