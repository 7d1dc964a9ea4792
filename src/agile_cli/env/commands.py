"""Velocity commands: drawn uniformly in the configured ranges, scaled by the command
curriculum (legged_gym's), whose rule is `CommandConfig`'s: the scale grows after a
well-tracked epoch, at most once per command lifetime. `A1Batch` holds the scale and draws
from its own random stream."""

from __future__ import annotations

import numpy as np

from agile_cli.env.config import CommandConfig


def draw_commands(c: CommandConfig, rng: np.random.Generator, k: int, scale: float) -> np.ndarray:
    """(k, 3) commands (vx, vy, wz) in the ranges of `c` scaled by `scale`: uniform, but for a
    `corner_share` of them, which lie within `corner_band` of each axis's width from one of its ends."""
    lo = np.array([c.vx[0], c.vy[0], c.wz[0]])
    hi = np.array([c.vx[1], c.vy[1], c.wz[1]])
    command = rng.uniform(lo, hi, size=(k, 3))
    if c.corner_share > 0.0:  # draws only then: a run without corners keeps its random stream
        corner = rng.random(k) < c.corner_share
        end = np.where(rng.random((k, 3)) < 0.5, lo, hi)  # (k, 3): the corner, axis by axis
        towards_middle = rng.uniform(0.0, c.corner_band, size=(k, 3)) * (hi - lo)
        command[corner] = (end + np.sign(lo + hi - 2 * end) * towards_middle)[corner]
    return command * scale


def curriculum_grows(c: CommandConfig, scale: float, lin_vel_tracking: float, steps_since_change: int,
                     command_lifetime: int) -> bool:
    """Whether the scale grows after an epoch whose mean linear-velocity tracking term is
    `lin_vel_tracking`: it is below 1, the epoch tracked well enough, and every robot has drawn
    its command at the current scale (`command_lifetime` steps since the last change)."""
    return (c.grow_ranges and scale < 1.0 and lin_vel_tracking >= c.scale_threshold
            and steps_since_change >= command_lifetime)


def grown_scale(c: CommandConfig, scale: float) -> float:
    return min(1.0, scale + c.scale_step)
