"""Joint and leg order of the simulated A1: the one place that defines it.

Everything that indexes joints (actuators, observations, the mirror maps, the exported
controller's metadata) imports these names instead of re-typing them.
"""

from __future__ import annotations

LEGS: tuple[str, ...] = ("FR", "FL", "RR", "RL")
"""Front-right, front-left, rear-right, rear-left (legged_gym / Unitree order)."""

LEG_JOINTS: tuple[str, ...] = ("hip", "thigh", "calf")
"""Per leg: hip abduction (axis x), thigh (axis y), calf/knee (axis y)."""

JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{j}" for leg in LEGS for j in LEG_JOINTS)
NUM_JOINTS = len(JOINT_NAMES)  # 12

LEG_SIDE: dict[str, int] = {"FR": -1, "FL": +1, "RR": -1, "RL": +1}
"""Sign of the body-frame y coordinate of each leg (y points left)."""

LEG_END: dict[str, int] = {"FR": +1, "FL": +1, "RR": -1, "RL": -1}
"""Sign of the body-frame x coordinate of each leg (x points forward)."""

MIRROR_LEG: dict[str, str] = {"FR": "FL", "FL": "FR", "RR": "RL", "RL": "RR"}
"""Left/right reflection (y -> -y) swaps each leg with its partner on the other side."""


def joint_index(leg: str, joint: str) -> int:
    """Index of `leg`'s `joint` in JOINT_NAMES, e.g. joint_index("RL", "calf") == 11."""
    return LEGS.index(leg) * len(LEG_JOINTS) + LEG_JOINTS.index(joint)
