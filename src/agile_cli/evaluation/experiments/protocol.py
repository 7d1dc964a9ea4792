"""The protocol every experiment shares: settling at zero command, constant commands.

Every batch runs on the nominal model (no domain randomization, pushes or observation
noise) with deterministic controller actions; robots spawn standing, 4 cm above the
ground, and settle for SETTLE_S at zero command before the experiment proper starts. A
robot that falls (trunk or hip touches the ground, or it tips past the training
termination angle) is not reset; it counts as fallen and its later samples are ignored.
The definitions of derived numbers are in each experiment's `definitions` text (shown in
the report) and in `evaluation.signals`.
"""

from __future__ import annotations

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.rollout import Rollout, Trace

SETTLE_S = 1.0  # s at zero command after the spawn, before every experiment


def _settle(rollout: Rollout, settle_s: float) -> int:
    """Run the zero-command settling phase; returns its number of control steps (at least 1,
    so that the state at the start of the experiment proper is always in the trace)."""
    steps = max(1, rollout.steps_for(settle_s))
    for _ in range(steps):
        rollout.step()
    return steps


def _constant_command_trace(controller: Controller, env_cfg: EnvConfig, seed: int, command: np.ndarray, *,
                            duration_s: float, settle_s: float, terrain: str = "flat") -> tuple[Trace, int]:
    """Settle at zero command, then hold `command` (N, 3) for `duration_s`: the trace and
    the number of settling steps."""
    rollout = Rollout(controller, env_cfg, len(command), seed, duration_s=settle_s + duration_s, terrain=terrain)
    settle = _settle(rollout, settle_s)
    rollout.set_command(command)
    for _ in range(rollout.steps_for(duration_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()
    return trace, settle


def _commands(vx: np.ndarray | float, num_envs: int, wz: np.ndarray | float = 0.0) -> np.ndarray:
    command = np.zeros((num_envs, 3))
    command[:, 0] = vx
    command[:, 2] = wz
    return command


def _in_start_frame(position: np.ndarray, start_xy: np.ndarray, start_yaw: np.ndarray) -> np.ndarray:
    """Horizontal positions (T, N, 3) relative to each robot's start, x along its start heading."""
    d = position[..., :2] - start_xy
    c, s = np.cos(start_yaw), np.sin(start_yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
