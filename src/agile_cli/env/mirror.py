"""Left/right reflection (y -> -y) of observations, actions and physics states.

A reflection of the robot through its sagittal plane is a *signed permutation*, not a
diagonal matrix: the right legs become the left legs (FR <-> FL, RR <-> RL) and some
components change sign. The paper describes its mirror layers as "diagonal matrices whose
elements are 1.0 or -1.0"; a diagonal map that does not swap legs only flips signs of each
leg's own joints and is not a reflection of the robot. We implement the full map and call
it M: y = sign * x[perm], i.e. the matrix with M[i, perm[i]] = sign[i].

Under y -> -y: polar vectors (velocity, gravity) flip their y component; axial vectors
(angular velocity) flip x and z; the command (vx, vy, wz) becomes (vx, -vy, -wz); joints
swap legs with their partners and the hip-abduction angles change sign.

The maps are derived from the observation layout (`env.observation`) and the joint layout
(`robot.layout`) alone, so they live in `env/`: PPO receives them as `SymmetryMaps`
(`A1_SYMMETRY`) and knows nothing of the robot, as rsl_rl's PPO takes its symmetry
function from its config.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from agile_cli.env.observation import OBS_LAYOUT, ObservationLayout
from agile_cli.robot.layout import JOINT_NAMES, LEG_JOINTS, LEGS, MIRROR_LEG, NUM_JOINTS, joint_index

POLAR_SIGN = np.array([1.0, -1.0, 1.0])  # velocity, gravity, position
AXIAL_SIGN = np.array([-1.0, 1.0, -1.0])  # angular velocity
COMMAND_SIGN = np.array([1.0, -1.0, -1.0])  # vx, vy, wz
JOINT_SIGN = {"hip": -1.0, "thigh": 1.0, "calf": 1.0}


@dataclass(frozen=True)
class SignedPermutation:
    """y = sign * x[..., perm]; works on numpy arrays and torch tensors alike."""

    perm: np.ndarray
    sign: np.ndarray

    def __call__(self, x):
        if isinstance(x, torch.Tensor):
            perm = torch.as_tensor(self.perm, device=x.device)
            return x[..., perm] * torch.as_tensor(self.sign, dtype=x.dtype, device=x.device)
        return np.asarray(x)[..., self.perm] * self.sign

    def matrix(self) -> np.ndarray:
        """Dense matrix M with M @ x == self(x)."""
        m = np.zeros((len(self.perm), len(self.perm)))
        m[np.arange(len(self.perm)), self.perm] = self.sign
        return m


def _joint_map() -> tuple[np.ndarray, np.ndarray]:
    perm = np.empty(NUM_JOINTS, dtype=int)
    sign = np.empty(NUM_JOINTS)
    for leg in LEGS:
        for j in LEG_JOINTS:
            i = joint_index(leg, j)
            perm[i] = joint_index(MIRROR_LEG[leg], j)
            sign[i] = JOINT_SIGN[j]
    return perm, sign


JOINT_MIRROR = SignedPermutation(*_joint_map())
"""Mirror of any 12-vector in JOINT_NAMES order (joint angles, velocities, torques, actions)."""

ACTION_MIRROR = JOINT_MIRROR


def observation_mirror(layout: ObservationLayout = OBS_LAYOUT) -> SignedPermutation:
    """Mirror of an observation built from the layout's block names."""
    block_maps = {
        "base_lin_vel": (np.arange(3), POLAR_SIGN),
        "base_ang_vel": (np.arange(3), AXIAL_SIGN),
        "command": (np.arange(3), COMMAND_SIGN),
        "gravity": (np.arange(3), POLAR_SIGN),
        "joint_pos": (JOINT_MIRROR.perm, JOINT_MIRROR.sign),
        "joint_vel": (JOINT_MIRROR.perm, JOINT_MIRROR.sign),
        "last_action": (JOINT_MIRROR.perm, JOINT_MIRROR.sign),
        "tracking_error_lowpass": (np.arange(3), COMMAND_SIGN),  # command - (vx, vy, wz): as the command
    }
    perm = np.empty(layout.size, dtype=int)
    sign = np.empty(layout.size)
    for name, _ in layout.blocks:
        sl = layout.slice(name)
        p, s = block_maps[name]
        perm[sl] = sl.start + p
        sign[sl] = s
    return SignedPermutation(perm, sign)


OBS_MIRROR = observation_mirror()


@dataclass(frozen=True)
class SymmetryMaps:
    """What train-time symmetry needs of a robot: its observation and action reflections
    (each an involution: applying it twice gives the input back)."""

    observation: Callable
    action: Callable


def a1_symmetry(layout: ObservationLayout = OBS_LAYOUT) -> SymmetryMaps:
    """The A1's symmetry maps for an observation layout (`EnvConfig.obs_layout`)."""
    return SymmetryMaps(observation=observation_mirror(layout), action=ACTION_MIRROR)


A1_SYMMETRY = a1_symmetry()  # Table S1's layout


def mirror_qpos(qpos: np.ndarray) -> np.ndarray:
    """Reflect free-joint + 12-joint qpos arrays (..., 19) through the world xz-plane.

    A reflected rotation R' = S R S with S = diag(1, -1, 1) has quaternion (w, -x, y, -z).
    """
    q = np.array(qpos, dtype=float, copy=True)
    q[..., 0:3] *= POLAR_SIGN
    q[..., 3:7] *= np.array([1.0, -1.0, 1.0, -1.0])
    q[..., 7:19] = JOINT_MIRROR(qpos[..., 7:19])
    return q


def mirror_qvel(qvel: np.ndarray) -> np.ndarray:
    """Reflect (..., 18) qvel: world linear velocity, body angular velocity, joint velocities."""
    v = np.array(qvel, dtype=float, copy=True)
    v[..., 0:3] *= POLAR_SIGN
    v[..., 3:6] *= AXIAL_SIGN
    v[..., 6:18] = JOINT_MIRROR(qvel[..., 6:18])
    return v


assert len(JOINT_NAMES) == NUM_JOINTS
