"""The protocol every experiment shares: settling at zero command, constant commands.

Every batch runs on the nominal model (no domain randomization, pushes or observation
noise) with deterministic controller actions; robots spawn standing, 4 cm above a plane
(9 cm above the highest ground under the trunk on box grounds: slopes, steps, rough), and settle for SETTLE_S at zero command before the experiment proper starts. A
robot that falls (trunk or hip touches the ground, or it tips past the training
termination angle) is not reset; it counts as fallen and its later samples are ignored.
The definitions of derived numbers are in each experiment's `definitions` text (shown in
the report) and in `evaluation.signals`.

The robots are driven by any `control.batched.Controller` (`act(obs)`, `reset(mask)`): a run's
own (`run.controller.load_controller`) or a test's scripted one. Each experiment calls `reset`
once with an all-True mask of its batch size before its first step, so a controller can size
its per-robot state there.
"""

from __future__ import annotations

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.control.batched import Controller
from agile_cli.evaluation.rollout import Rollout, Trace

SETTLE_S = 1.0  # s at zero command after the spawn, before every experiment


def settle_at_zero(rollout: Rollout, settle_s: float) -> int:
    """Run the zero-command settling phase; returns its number of control steps (at least 1,
    so that the state at the start of the experiment proper is always in the trace)."""
    steps = max(1, rollout.steps_for(settle_s))
    for _ in range(steps):
        rollout.step()
    return steps


def constant_command_trace(controller: Controller, env_cfg: EnvConfig, seed: int, command: np.ndarray, *,
                            duration_s: float, settle_s: float, terrain: str = "flat") -> tuple[Trace, int]:
    """Settle at zero command, then hold `command` (N, 3) for `duration_s`: the trace and
    the number of settling steps (a `switch_command_trace` with nothing before the switch)."""
    return switch_command_trace(controller, env_cfg, seed, np.zeros_like(command), command, before_s=0.0,
                                 duration_s=duration_s, settle_s=settle_s, terrain=terrain)


def forward_commands(vx: np.ndarray | float, num_envs: int, wz: np.ndarray | float = 0.0) -> np.ndarray:
    command = np.zeros((num_envs, 3))
    command[:, 0] = vx
    command[:, 2] = wz
    return command


def in_start_frame(position: np.ndarray, start_xy: np.ndarray, start_yaw: np.ndarray) -> np.ndarray:
    """Horizontal positions (T, N, 3) relative to each robot's start, x along its start heading."""
    d = position[..., :2] - start_xy
    c, s = np.cos(start_yaw), np.sin(start_yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


WALK_START_MPS = 1.0  # m/s forward: the "from walking" start of an experiment (command grid)


def switch_command_trace(controller: Controller, env_cfg: EnvConfig, seed: int, before: np.ndarray,
                          after: np.ndarray, *, before_s: float, duration_s: float, settle_s: float,
                          terrain: str = "flat") -> tuple[Trace, int]:
    """Settle at zero command, hold `before` (N, 3) for `before_s`, then switch every robot to
    `after` (N, 3) for `duration_s`: the trace and the number of control steps before the
    switch (settling included), so trace index `switch - 1` is the state at the switch.
    A row of zeros in `before` is a start from rest (the robot keeps standing until the switch)."""
    if before.shape != after.shape:
        raise ValueError(f"before {before.shape} and after {after.shape} must both be (N, 3)")
    rollout = Rollout(controller, env_cfg, len(after), seed, duration_s=settle_s + before_s + duration_s,
                      terrain=terrain)
    switch = settle_at_zero(rollout, settle_s)
    rollout.set_command(before)
    for _ in range(rollout.steps_for(before_s)):
        rollout.step()
        switch += 1
    rollout.set_command(after)
    for _ in range(rollout.steps_for(duration_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()
    return trace, switch


def ramped_commands(vx: np.ndarray, step: int, ramp_steps: int) -> np.ndarray:
    """Forward commands (N, 3) at control step `step` (0 = the first) of a linear ramp from
    zero to `vx` (N,) over `ramp_steps` steps, held from then on."""
    vx = np.asarray(vx, dtype=float)
    return forward_commands(vx * min(1.0, (step + 1) / max(ramp_steps, 1)), len(vx))


def draw_steps(rng: np.random.Generator, first: int, count: int, num_envs: int) -> np.ndarray:
    """Each robot's own control step, uniform in [first, first + count): an event (a push, a
    set state) at a random moment, so at a random gait phase of a moving robot."""
    return first + rng.integers(0, max(count, 1), size=num_envs)


def aligned_windows(values: np.ndarray, start: np.ndarray, length: int) -> np.ndarray:
    """(length, N, ...) windows of `values` (T, N, ...), robot i's from its own index start[i]
    (indices past the ends are clipped to the first and last sample)."""
    index = np.clip(np.asarray(start)[None, :] + np.arange(length)[:, None], 0, values.shape[0] - 1)
    return values[index, np.arange(values.shape[1])[None, :]]
