"""Edits of a batch's simulator state between steps, for evaluations: pushes, a held trunk,
a roll-rate impulse, a trunk set to an attitude above the ground, and what MuJoCo's contacts
say of a set state. Each edit of a live batch refreshes its observations."""

from __future__ import annotations

import mujoco
import numpy as np

from agile_cli.env.batched import A1Batch
from agile_cli.env.core import STATE_QPOS, STATE_QVEL, attitude_quat, body_frame_quantities, quat_to_rotmat, yaw_of
from agile_cli.robot import a1
from agile_cli.robot.layout import LEGS


def add_trunk_velocity(sim: A1Batch, delta: np.ndarray, mask: np.ndarray) -> None:
    """Add `delta` (k, 2 horizontal or 3) to the world-frame trunk velocity of the envs in `mask` (a push)."""
    idx = np.flatnonzero(mask)
    delta = np.asarray(delta, dtype=float)
    sim.state[idx, STATE_QVEL.start:STATE_QVEL.start + delta.shape[1]] += delta
    sim.refresh_observation()


def set_trunk_velocity(sim: A1Batch, velocity: np.ndarray, mask: np.ndarray) -> None:
    """Set the world-frame linear trunk velocity (k, 3) of the envs in `mask`."""
    sim.state[np.flatnonzero(mask), STATE_QVEL.start:STATE_QVEL.start + 3] = velocity
    sim.refresh_observation()


def hold_trunk(sim: A1Batch, mask: np.ndarray, xy: np.ndarray, height: np.ndarray | float, yaw: np.ndarray) -> None:
    """Hold the trunks of the envs in `mask` still at (xy, height), upright with heading
    `yaw` (a lift: the legs move freely)."""
    idx = np.flatnonzero(mask)
    q0, v0 = STATE_QPOS.start, STATE_QVEL.start
    sim.state[idx, q0:q0 + 2] = xy
    sim.state[idx, q0 + 2] = height
    half = np.asarray(yaw) / 2
    sim.state[idx, q0 + 3:q0 + 7] = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], 1)
    sim.state[idx, v0:v0 + 6] = 0.0
    sim.refresh_observation()


def add_roll_rate(sim: A1Batch, rate: np.ndarray, mask: np.ndarray, pivot: str = "feet") -> None:
    """Add `rate` (k,) rad/s to the roll rate (about the trunk's forward axis; + rolls the left
    side up) of the envs in `mask` (an angular impulse), and refresh the observations.

    pivot "trunk": the robot turns about its trunk's centre (only the angular velocity
    changes; the planted feet, driven into the ground, stop nearly all of it). pivot "feet":
    it turns about the line through its low-side feet (the right feet for + rate), which keep
    their velocity: the trunk's velocity changes too, by rate x (trunk - pivot), as under a
    kick at the side of the trunk that tips the robot over its feet. MuJoCo's free joint keeps
    the angular velocity in the body frame: qvel[3] is the roll rate."""
    idx = np.flatnonzero(mask)
    rate = np.asarray(rate, dtype=float)
    if pivot == "feet":
        feet = sim.sensors()[idx, -1, a1.SENSOR_SLICES["foot_pos"]].reshape(len(idx), len(LEGS), 3)  # trunk frame
        right, left = [LEGS.index("FR"), LEGS.index("RR")], [LEGS.index("FL"), LEGS.index("RL")]
        low = np.where((rate > 0)[:, None], right, left)
        pivot_point = np.take_along_axis(feet, low[:, :, None], axis=1).mean(axis=1)
        omega = np.zeros((len(idx), 3))
        omega[:, 0] = rate
        delta = np.einsum("nij,nj->ni", quat_to_rotmat(sim.qpos[idx, 3:7]), np.cross(omega, -pivot_point))
        add_trunk_velocity(sim, delta, mask)  # the env's push, world frame
    elif pivot != "trunk":
        raise ValueError(f"roll pivot must be 'feet' or 'trunk', got {pivot!r}")
    sim.qvel[idx, 3] += rate
    sim.refresh_observation()


def _foot_geoms(model: mujoco.MjModel) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS])


def set_attitude(model: mujoco.MjModel, qpos: np.ndarray, yaw: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
                 foot_bottom: float) -> tuple[np.ndarray, np.ndarray]:
    """Robots `qpos` (k, 19) turned about the trunk's centre to (yaw, pitch, roll) (see
    `attitude_quat`), joints and horizontal position kept, and moved vertically so that the
    bottom of the lowest foot is `foot_bottom` above flat ground at z = 0 (negative: in it).
    Returns the new qpos and (k,) the height of the second lowest foot above the lowest."""
    out = np.array(qpos, dtype=float, copy=True)
    out[:, 3:7] = attitude_quat(yaw, pitch, roll)
    data = mujoco.MjData(model)
    feet = _foot_geoms(model)
    gap = np.zeros(len(out))
    for i in range(len(out)):  # forward kinematics of each robot (a few microseconds each)
        data.qpos[:] = out[i]
        mujoco.mj_kinematics(model, data)
        z = np.sort(data.geom_xpos[feet, 2])
        out[i, 2] += foot_bottom + a1.FOOT_RADIUS - z[0]
        gap[i] = z[1] - z[0]
    return out, gap


def ground_contacts(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's contacts of robots `qpos` (k, 19) at rest: (k, 4) which feet touch the ground
    (LEGS order) and (k,) how many other robot geoms (trunk, hips, legs) touch it."""
    data = mujoco.MjData(model)
    feet = _foot_geoms(model)
    touching = np.zeros((len(qpos), len(LEGS)), dtype=bool)
    others = np.zeros(len(qpos), dtype=int)
    for i, q in enumerate(np.asarray(qpos, dtype=float)):
        data.qpos[:], data.qvel[:] = q, 0.0
        mujoco.mj_forward(model, data)
        for c in range(data.ncon):
            pair = (data.contact[c].geom1, data.contact[c].geom2)
            robot = [g for g in pair if model.geom_bodyid[g] != 0]  # the ground belongs to the world body
            for g in robot:
                if g in feet:
                    touching[i, int(np.flatnonzero(feet == g)[0])] = True
                else:
                    others[i] += 1
    return touching, others


def forward_speed(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(k,) horizontal trunk velocity along the heading, m/s."""
    yaw = yaw_of(qpos[:, 3:7])
    return np.cos(yaw) * qvel[:, 0] + np.sin(yaw) * qvel[:, 1]


def gravity_body(qpos: np.ndarray) -> np.ndarray:
    return body_frame_quantities(qpos, np.zeros((len(qpos), 18)))["gravity"]
