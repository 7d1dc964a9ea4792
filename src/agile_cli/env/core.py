"""Pure, vectorized pieces of the environment: frames, observation, reward terms, termination.

Every function takes batched numpy arrays (leading dimension = environments) and returns
new arrays; none holds state. `env.batched` composes them around the MuJoCo thread pool.
"""

from __future__ import annotations

import numpy as np

from agile_cli.env.config import RewardConfig
from agile_cli.env.observation import OBS_LAYOUT, OBS_SIZE

# Physics state vector (mjSTATE_FULLPHYSICS of the A1): time (index 0), qpos (19), qvel (18).
STATE_QPOS = slice(1, 20)
STATE_QVEL = slice(20, 38)
STATE_SIZE = 38

GRAVITY_WORLD = np.array([0.0, 0.0, -1.0])

REWARD_TERMS: tuple[str, ...] = (
    "lin_vel",  # r_lv   = exp(-3 ||v_xy - c_xy||)
    "ang_vel_z",  # r_az   = exp(-3 (w_z - c_wz)^2)
    "lin_vel_z",  # r_lvp  = -v_z^2
    "ang_vel_xy",  # r_azp  = -(w_x^2 + w_y^2)
    "orientation",  # r_g    = -||g_b,xy||
    "torque",  # r_tau  = -sum |tau|
    "collision",  # r_collide = -1 on knee-ground contact
    "action_rate",  # r_ar   = -||a_t+1 - a_t||
)


def yaw_of(quat: np.ndarray) -> np.ndarray:
    """Heading angle (rad) of unit quaternions (..., 4) in (w, x, y, z) order: the direction
    of the body's forward axis in the horizontal plane."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3) body-to-world rotation matrices."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternions (..., 4), w first."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def attitude_quat(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 4) trunk orientations: heading `yaw`, then `pitch` about the trunk's y axis (+ nose
    down), then `roll` about its forward axis (+ left side up)."""
    def about(axis: int, angle: np.ndarray) -> np.ndarray:
        q = np.zeros((len(angle), 4))
        q[:, 0], q[:, 1 + axis] = np.cos(angle / 2), np.sin(angle / 2)
        return q
    yaw, pitch, roll = (np.asarray(v, dtype=float) for v in (yaw, pitch, roll))
    return quat_multiply(quat_multiply(about(2, yaw), about(1, pitch)), about(0, roll))


def body_frame_quantities(qpos: np.ndarray, qvel: np.ndarray) -> dict[str, np.ndarray]:
    """Body-frame linear velocity, angular velocity and gravity direction.

    MuJoCo's free joint stores the linear velocity in the world frame and the angular
    velocity in the body frame.
    """
    rot = quat_to_rotmat(qpos[:, 3:7])
    lin_vel = np.einsum("nji,nj->ni", rot, qvel[:, 0:3])  # R^T v
    gravity = rot[:, 2, :] * GRAVITY_WORLD[2]  # R^T e_g with e_g = -z
    return {"lin_vel": lin_vel, "ang_vel": qvel[:, 3:6].copy(), "gravity": gravity}


def observation(
    body: dict[str, np.ndarray],
    command: np.ndarray,
    joint_pos: np.ndarray,
    joint_vel: np.ndarray,
    default_joint_pos: np.ndarray,
    last_action: np.ndarray,
) -> np.ndarray:
    """The 48-value observation of Table S1, assembled by OBS_LAYOUT."""
    obs = np.empty((command.shape[0], OBS_SIZE))
    obs[:, OBS_LAYOUT.slice("base_lin_vel")] = body["lin_vel"]
    obs[:, OBS_LAYOUT.slice("base_ang_vel")] = body["ang_vel"]
    obs[:, OBS_LAYOUT.slice("command")] = command
    obs[:, OBS_LAYOUT.slice("gravity")] = body["gravity"]
    obs[:, OBS_LAYOUT.slice("joint_pos")] = joint_pos - default_joint_pos
    obs[:, OBS_LAYOUT.slice("joint_vel")] = joint_vel
    obs[:, OBS_LAYOUT.slice("last_action")] = last_action
    return obs


def observed_tracking_error(obs: np.ndarray, command: np.ndarray) -> np.ndarray:
    """(N, 3) command - (vx, vy, wz) as Table S1's observation `obs` (N, 48) has them: what a
    robot's own estimate says, noise included (the input of the filtered tracking error)."""
    lin, ang = obs[:, OBS_LAYOUT.slice("base_lin_vel")], obs[:, OBS_LAYOUT.slice("base_ang_vel")]
    return command - np.stack([lin[:, 0], lin[:, 1], ang[:, 2]], axis=1)


def reward_terms(
    body: dict[str, np.ndarray],
    command: np.ndarray,
    torques: np.ndarray,
    knee_contact: np.ndarray,
    action: np.ndarray,
    last_action: np.ndarray,
    sigma: float = 3.0,
) -> dict[str, np.ndarray]:
    """Each term of paper S2, unweighted, shape (N,).

    torques: (N, 12) the torques of the control step (the env passes their mean |tau|
    over substeps in torque-magnitude form, see `batched`); knee_contact: (N,) bool.
    """
    v, w, g = body["lin_vel"], body["ang_vel"], body["gravity"]
    return {
        "lin_vel": np.exp(-sigma * np.linalg.norm(v[:, :2] - command[:, :2], axis=1)),
        "ang_vel_z": np.exp(-sigma * (w[:, 2] - command[:, 2]) ** 2),
        "lin_vel_z": -(v[:, 2] ** 2),
        "ang_vel_xy": -(w[:, 0] ** 2 + w[:, 1] ** 2),
        "orientation": -np.linalg.norm(g[:, :2], axis=1),
        "torque": -np.abs(torques).sum(axis=1),
        "collision": -knee_contact.astype(float),
        "action_rate": -np.linalg.norm(action - last_action, axis=1),
    }


def total_reward(terms: dict[str, np.ndarray], weights: RewardConfig) -> np.ndarray:
    """r = sum_k w_k r_k with the weights of paper S2 (clipped at 0 if weights.only_positive)."""
    total = sum(getattr(weights, name) * terms[name] for name in REWARD_TERMS)
    return np.maximum(total, 0.0) if weights.only_positive else total


def tilted_over(gravity_body: np.ndarray, max_tilt_deg: float) -> np.ndarray:
    """True where the trunk's up axis is more than max_tilt_deg away from vertical."""
    cos_tilt = -gravity_body[:, 2]  # = up_body . up_world
    return cos_tilt < np.cos(np.radians(max_tilt_deg))


def command_side(command: np.ndarray, deadband: float = 0.0) -> np.ndarray:
    """Lateral side of each command: +1 left (vy > 0), -1 right (vy < 0), 0 none."""
    vy = command[:, 1]
    return np.where(vy > deadband, 1, np.where(vy < -deadband, -1, 0)).astype(np.int8)


SIDE_NAMES = {1: "left", -1: "right", 0: "none"}
