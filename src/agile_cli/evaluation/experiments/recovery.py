"""What the disturbance experiments (pushes, drop, roll recovery) share: the gaits a robot is
disturbed at, when the disturbance comes, and when a robot counts as recovered and back at its gait.
"""

from __future__ import annotations

import math

import numpy as np

from agile_cli.evaluation.experiments.result import wilson_interval
from agile_cli.evaluation.rollout import Trace

GAIT_SPEEDS = {"stand": 0.0, "trot": 1.5, "run": 3.5}  # m/s forward command while disturbed
COMMAND_RAMP_S = 1.0  # s the forward command takes to rise from zero to the gait's speed ...
ACCELERATE_S = 2.0  # ... within this long from the command's start to the disturbance window
DISTURBANCE_WINDOW_S = 0.6  # s; each robot's disturbance moment is uniform in this window (over a gait cycle)
RECOVERY_SPEED = 0.3  # m/s: horizontal and vertical trunk speed below this ...
RECOVERY_TILT_DEG = 10.0  # ... and tilt below this ...
RECOVERY_MIN_CONTACTS = 2  # ... with at least this many feet on the ground ...
RECOVERY_HOLD_S = 0.5  # ... for this long without a break
# A push or roll at a gait is passed only if the robot was at that gait before it and is at it
# again at the end: a robot that stands when told to trot survives most pushes, and must fail.
GAIT_TOLERANCE = 0.25  # at a gait: mean forward speed within this share of the gait's command ...
RESUME_S = 1.0  # ... before the disturbance (a push: disturbance.BEFORE_PUSH_S), and over the last RESUME_S watched


def at_gait(forward_mps: np.ndarray, command_mps: np.ndarray) -> np.ndarray:
    """(N,) bool: a mean forward speed within GAIT_TOLERANCE of a moving gait's command
    (NaN, e.g. a robot already fallen, is not at its gait)."""
    with np.errstate(invalid="ignore"):
        return np.abs(forward_mps - command_mps) <= GAIT_TOLERANCE * command_mps


def resumed(trace: Trace, command_mps: np.ndarray, resume_s: float = RESUME_S) -> np.ndarray:
    """(N,) bool: standing over the last `resume_s` of the trace and, at a moving gait
    (command > 0), at it again (`at_gait` on the mean forward speed there); at zero command,
    balanced there (horizontal trunk speed below RECOVERY_SPEED, tilt below RECOVERY_TILT_DEG)."""
    last = slice(trace.steps - max(1, int(round(resume_s / trace.dt))), trace.steps)
    alive = trace.alive[last].all(axis=0)
    forward = trace.lin_vel[last, :, 0].mean(axis=0)
    still = ((np.linalg.norm(trace.velocity[last, :, :2], axis=-1) < RECOVERY_SPEED).all(axis=0)
             & (trace.tilt_deg[last] < RECOVERY_TILT_DEG).all(axis=0))
    return alive & np.where(command_mps > 0, at_gait(forward, command_mps), still)


def wilson_share(mask: np.ndarray) -> tuple[float, float, float]:
    """Share of True in `mask` with its 95% Wilson interval (NaN, NaN, NaN when empty)."""
    tests = int(np.size(mask))
    if tests == 0:
        return math.nan, math.nan, math.nan
    passed = int(np.count_nonzero(mask))
    low, high = (round(bound, 12) for bound in wilson_interval(passed, tests))  # no 1e-18 for 0
    return passed / tests, low, high


def wilson_share_keys(prefix: str, mask: np.ndarray) -> dict[str, float]:
    """{prefix: share, prefix_low: Wilson lower bound} of `mask`."""
    share, low, _ = wilson_share(mask)
    return {prefix: share, f"{prefix}_low": low}


def recovery_ok(trace: Trace) -> np.ndarray:
    """(T, N) bool: the robot is standing balanced at this step (see RECOVERY_* constants)."""
    speed_xy = np.linalg.norm(trace.velocity[..., :2], axis=-1)
    feet_down = trace.foot_contact[trace.substeps - 1::trace.substeps].sum(axis=-1)
    return (trace.alive & (speed_xy < RECOVERY_SPEED) & (np.abs(trace.velocity[..., 2]) < RECOVERY_SPEED)
            & (trace.tilt_deg < RECOVERY_TILT_DEG) & (feet_down >= RECOVERY_MIN_CONTACTS))
