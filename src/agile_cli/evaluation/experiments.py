"""The experiments of the paper's RESULTS section, in simulation (Fig. 1A/1B, Fig. 2, Movies S3-S6).

Each experiment is a function `(controller, env_cfg, seed, size knobs) -> ExperimentResult`
that runs all its robots at once in one batch (the terrain experiment runs one batch per
terrain, because the ground is part of the MuJoCo model) and returns:
  summary   headline numbers (JSON-able scalars),
  groups    one row per group of robots (a speed, a terrain, a disturbance case),
  series    arrays for the plots,
  episodes  a few representative robots' full records (MCAP log, videos).

Common protocol: every batch runs on the nominal model (no domain randomization, pushes
or observation noise) with deterministic controller actions; robots spawn standing,
4 cm above the ground, and settle for SETTLE_S at zero command before the experiment
proper starts. A robot that falls (trunk or hip touches the ground, or it tips past the
training termination angle) is not reset; it counts as fallen and its later samples are
ignored. The definitions of derived numbers are in each experiment's `DEFINITIONS`
text (shown in the report) and in `evaluation.signals`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.observation import OBS_LAYOUT
from agile_cli.env.terrain import EVALUATION_TERRAINS, TRAINING_TERRAINS
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.rollout import EpisodeLog, Rollout, Trace
from agile_cli.evaluation.signals import (
    first_sustained, net_yaw_change, slip_speed, stepping_frequency, touchdown_speeds, turn_time,
)
from agile_cli.robot import a1
from agile_cli.robot.layout import LEGS

SETTLE_S = 1.0  # s at zero command after the spawn, before every experiment


# ------------------------------------------------------------------------------ result
@dataclass
class ExperimentResult:
    name: str
    title: str
    paper: str  # what the paper shows, one or two sentences
    definitions: str  # how this experiment's numbers are defined
    summary: dict[str, Any]
    groups: list[dict[str, Any]]
    series: dict[str, np.ndarray]
    episodes: list[EpisodeLog] = field(default_factory=list)
    easier: str = ""  # where this experiment is easier than the paper's (or differs), one sentence

    def metrics(self) -> dict[str, Any]:
        """The JSON-able part: title, summary and groups (NaN becomes null)."""
        return json_safe({"title": self.title, "summary": self.summary, "groups": self.groups})


def json_safe(value: Any) -> Any:
    """numpy scalars to Python numbers, NaN and infinities to None, recursively."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


# ------------------------------------------------------------------------------ helpers
def _median(values: np.ndarray) -> float:
    """Median of the finite values; NaN if there are none."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else math.nan


def _mean(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else math.nan


def _masked_mean(values: np.ndarray, mask: np.ndarray, axis: int) -> np.ndarray:
    """Mean of `values` where `mask`, along `axis`; NaN where the mask is empty."""
    count = mask.sum(axis=axis)
    total = np.where(mask, values, 0.0).sum(axis=axis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _masked_std(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Standard deviation over robots (axis 1) where `mask`; NaN where the mask is empty."""
    mean = _masked_mean(values, mask, axis=1)
    return np.sqrt(np.maximum(_masked_mean(values**2, mask, axis=1) - mean**2, 0.0))


def _masked_max(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Maximum over time (axis 0) where `mask`; NaN where the mask is empty."""
    return np.where(mask.any(axis=0), np.where(mask, values, -np.inf).max(axis=0), np.nan)


def _nanmedian_rows(values: np.ndarray) -> np.ndarray:
    """Median over axis 1 ignoring NaN; NaN for rows without any value (no warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(values, axis=1) if values.shape[1] else np.full(values.shape[0], np.nan)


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


def _group_slices(num_groups: int, per_group: int) -> list[slice]:
    return [slice(g * per_group, (g + 1) * per_group) for g in range(num_groups)]


def _fraction(mask: np.ndarray) -> float:
    return float(np.mean(mask)) if np.size(mask) else math.nan


# ============================================================================ Fig. 1A
LINEAR_SPEED_STEPS = (1.0, 2.0, 3.0, 4.0, 5.0, 5.5)  # m/s, one per second (paper)
LINEAR_STAGE_S = 1.0
TRACKED_TOLERANCE = 0.2  # |mean speed - command| <= 20 % of the command
LEG_CONTACT_DISTANCE = 0.0  # m; front and rear leg capsules of one side this close = a leg collision
FOOT_CLEARANCE = 0.05  # m; front and rear feet of one side closer than this = feet too close (second metric)
KNEE_SHARE_UP_TO_MPS = 2.0  # the knee-contact share counts the stages up to this speed
_FRONT_REAR_PAIRS = ((LEGS.index("FR"), LEGS.index("RR")), (LEGS.index("FL"), LEGS.index("RL")))


def _legs_collide(trace: Trace) -> np.ndarray:
    """(T, N) bool: in the control step, a thigh or calf capsule of a front leg touched one
    of the rear leg on its side. Measured by distance sensors on the capsule pairs, which
    detect without simulating (the model's legs collide only with the ground)."""
    return trace.leg_gap <= LEG_CONTACT_DISTANCE


def _feet_too_close(trace: Trace) -> np.ndarray:
    """(T, N) bool: at some physics step of the control step, a front foot came within
    FOOT_CLEARANCE of the rear foot on its side (feet positions in the trunk frame)."""
    feet = trace.foot_pos
    gap = np.minimum(*(np.linalg.norm(feet[:, :, f] - feet[:, :, r], axis=-1) for f, r in _FRONT_REAR_PAIRS))
    return (gap < FOOT_CLEARANCE).reshape(trace.steps, trace.substeps, -1).any(axis=1)


def linear_speed_tracking(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs: int = 16,
                          speeds: Sequence[float] = LINEAR_SPEED_STEPS, stage_s: float = LINEAR_STAGE_S,
                          settle_s: float = SETTLE_S) -> ExperimentResult:
    """Fig. 1A: from standstill, forward command raised stage by stage; commanded vs measured speed."""
    speeds = tuple(float(s) for s in speeds)
    if list(speeds) != sorted(speeds):
        raise ValueError(f"linear speed stages must increase, got {speeds}")
    rollout = Rollout(controller, env_cfg, envs, seed, duration_s=settle_s + stage_s * len(speeds))
    settle = _settle(rollout, settle_s)
    stage = rollout.steps_for(stage_s)
    for speed in speeds:
        rollout.set_command(_commands(speed, envs))
        for _ in range(stage):
            rollout.step()
    trace = rollout.trace()
    rollout.close()

    vx = trace.lin_vel[..., 0]
    collide = _legs_collide(trace)
    feet_close = _feet_too_close(trace)
    stage_mean = np.zeros((len(speeds), envs))
    standing = np.zeros((len(speeds), envs), dtype=bool)  # not fallen at the stage's end
    valid = np.zeros((len(speeds), envs), dtype=bool)  # ... and no leg collision up to then
    knee = np.zeros((len(speeds), envs), dtype=bool)
    for k in range(len(speeds)):
        start, stop = settle + k * stage, settle + (k + 1) * stage
        stage_mean[k] = vx[start + stage // 2:stop].mean(axis=0)
        standing[k] = trace.alive[stop - 1]
        valid[k] = standing[k] & ~collide[settle:stop].any(axis=0)
        knee[k] = trace.knee_contact[start:stop].any(axis=0)
    command = np.asarray(speeds)[:, None]
    tracked = valid & (np.abs(stage_mean - command) <= TRACKED_TOLERANCE * command)
    streak = np.cumprod(tracked, axis=0).sum(axis=0)  # stages tracked in a row from the first
    highest = np.where(streak > 0, np.asarray(speeds)[np.maximum(streak - 1, 0)], 0.0)
    fastest = np.where(valid, stage_mean, -np.inf).max(axis=0)
    fastest = np.where(np.isfinite(fastest), fastest, np.nan)

    alive = trace.alive
    groups = [
        {"command_mps": speed, "measured_mps": _mean(stage_mean[k][valid[k]]), "tracked": _fraction(tracked[k]),
         "fallen": _fraction(~standing[k]), "leg_collision": _fraction(standing[k] & ~valid[k]),
         "knee_ground_contact": _fraction(knee[k])}
        for k, speed in enumerate(speeds)
    ]
    # share of the (alive) control steps with a thigh/calf ground contact, stages up to 2 m/s
    low_stages = sum(1 for s in speeds if s <= KNEE_SHARE_UP_TO_MPS)
    low = slice(settle, settle + low_stages * stage)
    alive_low = trace.alive[low]
    knee_share = float((trace.knee_contact[low] & alive_low).sum() / max(alive_low.sum(), 1)) if low_stages else math.nan
    return ExperimentResult(
        name="linear_speed", title="Fig. 1A: linear speed tracking",
        paper=("From standstill on a fixed heading the command starts at 1 m/s and rises by 1 m/s every second up to "
               "5.5 m/s; without front/rear leg collisions the robot exceeds 4.7 m/s."),
        definitions=(f"{envs} robots, stages {', '.join(f'{s:g}' for s in speeds)} m/s of {stage_s:g} s each. Measured "
                     "speed: body-frame forward velocity. A stage is *tracked* when the robot has not fallen, no thigh "
                     "or calf of a front leg has touched one of the rear leg on its side (leg collision, from distance "
                     "sensors between the capsules; the simulated legs would pass through each other), and the mean "
                     "speed over the stage's second half is within "
                     f"{TRACKED_TOLERANCE:.0%} of the command. Highest tracked speed: the last stage of an unbroken run "
                     "of tracked stages from the first (0 if the first fails). Fastest: the highest stage-mean speed "
                     "before any fall or leg collision. Knee contact share: control steps with a thigh or calf on "
                     f"the ground / control steps alive, over the stages up to {KNEE_SHARE_UP_TO_MPS:g} m/s. Feet too "
                     f"close: a front foot within {FOOT_CLEARANCE * 100:g} cm of the rear foot on its side (a second, "
                     "geometric indicator)."),
        easier=("No sensor noise, latency or model error, and a perfectly flat floor; the paper's robot ran on a real "
                "track with onboard estimation."),
        summary={
            "highest_tracked_command_median_mps": _median(highest), "highest_tracked_command_max_mps": float(highest.max()),
            "fastest_measured_speed_mps": float(np.nanmax(fastest)) if np.isfinite(fastest).any() else math.nan,
            "fallen": _fraction(~trace.survived), "leg_collision": _fraction(collide[settle:].any(axis=0)),
            "feet_too_close": _fraction(feet_close[settle:].any(axis=0)),
            "knee_contact_step_share_up_to_2_mps": knee_share,
        },
        groups=groups,
        series={
            "time_s": trace.time[settle - 1:] - trace.time[settle - 1], "command_mps": trace.command[settle - 1:, 0, 0],
            "measured_mean_mps": _masked_mean(vx, alive, axis=1)[settle - 1:],
            "measured_std_mps": _masked_std(vx, alive)[settle - 1:],
            "stage_commands_mps": np.asarray(speeds), "stage_mean_mps": stage_mean, "highest_tracked_mps": highest,
        },
        episodes=[trace.episode(0, "linear_speed/robot0")],
    )


# ============================================================================ Fig. 1B
YAW_RATES = (-2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0)  # rad/s, 8 groups; both turning directions
TURN_FORWARD_SPEED = 1.0  # m/s (paper)
TURN_TIME_ALLOWANCE = 1.5  # run for this multiple of the slowest group's ideal 360-degree time
WRONG_TURN_MIN_RAD = 0.5  # a net heading change against the command beyond this is a wrong-way turn


def analyse_turns(yaw: np.ndarray, alive: np.ndarray, rate: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Fig. 1B per robot, from its heading (T, N) since the first turning command:
    completed (a full turn in the commanded direction, before any fall), turn_time_s (NaN
    unless completed) and wrong_direction (the net heading change opposes the command by
    more than WRONG_TURN_MIN_RAD: heading drift of a robot that does not turn is not a turn)."""
    t = turn_time(yaw, dt, np.sign(rate))
    turned = np.isfinite(t)
    done_index = np.round(np.where(turned, t, 0.0) / dt).astype(int)
    completed = turned & alive[done_index, np.arange(yaw.shape[1])]
    wrong = np.sign(rate) * net_yaw_change(yaw, alive) < -WRONG_TURN_MIN_RAD
    return {"completed": completed, "turn_time_s": np.where(completed, t, np.nan), "wrong_direction": wrong}


def angular_speed_tracking(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_rate: int = 4,
                           rates: Sequence[float] = YAW_RATES, forward_speed: float = TURN_FORWARD_SPEED,
                           max_turn_s: float | None = None, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Fig. 1B: yaw-rate commands at 1 m/s; time t of a full turn and mean angular speed 2*pi/t."""
    rates_arr = np.asarray(rates, dtype=float)
    if max_turn_s is None:
        max_turn_s = TURN_TIME_ALLOWANCE * 2 * np.pi / np.abs(rates_arr).min()
    n = len(rates_arr) * envs_per_rate
    rate = np.repeat(rates_arr, envs_per_rate)
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + max_turn_s)
    settle = _settle(rollout, settle_s)
    rollout.set_command(_commands(forward_speed, n, rate))
    for _ in range(rollout.steps_for(max_turn_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    start = settle - 1  # trace index of the state at the first turning command
    turns = analyse_turns(trace.yaw[start:], trace.alive[start:], rate, trace.dt)
    completed, turn_s, wrong = turns["completed"], turns["turn_time_s"], turns["wrong_direction"]
    done_index = start + np.round(np.where(completed, turn_s, 0.0) / trace.dt).astype(int)
    mean_rate = 2 * np.pi / turn_s
    ratio = mean_rate / np.abs(rate)
    groups_idx = _group_slices(len(rates_arr), envs_per_rate)
    groups = [
        {"command_radps": float(r), "completed": _fraction(completed[g]), "turn_time_s": _median(turn_s[g]),
         "mean_angular_speed_radps": _median(mean_rate[g]), "ratio_to_command": _median(ratio[g]),
         "wrong_direction": _fraction(wrong[g]), "fallen": _fraction(~trace.survived[g])}
        for r, g in zip(rates_arr, groups_idx)
    ]
    paths = _in_start_frame(trace.position[start:], trace.position[start, :, :2], trace.yaw[start])
    after_turn = completed & (np.arange(len(paths))[:, None] > done_index - start)
    paths[after_turn] = np.nan  # a robot is drawn until its turn is complete
    left, right = rate > 0, rate < 0
    first_robot = [g.start for g in groups_idx]
    return ExperimentResult(
        name="angular_speed", title="Fig. 1B: angular speed tracking",
        paper=("Eight groups of yaw-rate commands at a forward command of 1 m/s; the time t of a 360-degree turn gives "
               "the mean angular speed 2*pi/t, which tracks the command well."),
        definitions=(f"{envs_per_rate} robots per yaw-rate command, forward command {forward_speed:g} m/s, at most "
                     f"{max_turn_s:.1f} s. t: first time the heading (unwrapped yaw of the trunk) has changed by 2*pi "
                     "in the commanded direction from the heading at the first turning command, counted only if the "
                     "robot has not fallen by then; mean angular speed = 2*pi/t. Ratio: mean angular speed / |command|. "
                     "Wrong direction: the net heading change (to the end, or to a fall) opposes the command by more "
                     f"than {WRONG_TURN_MIN_RAD:g} rad."),
        easier="The heading is the simulator's exact trunk yaw; the paper timed the turns on video.",
        summary={
            "ratio_to_command_median": _median(ratio), "ratio_left_turns_median": _median(ratio[left]),
            "ratio_right_turns_median": _median(ratio[right]), "completed": _fraction(completed),
            "wrong_direction": _fraction(wrong), "fallen": _fraction(~trace.survived),
        },
        groups=groups,
        series={"rates_radps": rates_arr, "mean_rate_radps": mean_rate.reshape(len(rates_arr), envs_per_rate),
                "paths_m": paths[:, first_robot].transpose(1, 0, 2)},
        episodes=[trace.episode(first_robot[int(np.argmax(rates_arr))], "angular_speed/left_turn"),
                  trace.episode(first_robot[int(np.argmin(rates_arr))], "angular_speed/right_turn")],
    )


# ============================================================================ Fig. 2
GAIT_SPEEDS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)  # m/s; training commands reach 2 m/s
FOOT_TRAJECTORY_SPEEDS = (0.5, 2.0)  # the low and high speed of Fig. 2
GAIT_DURATION_S = 4.0
GAIT_MEASURE_S = 2.0  # the last seconds, after the robot has reached its speed


def foot_trajectories(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_speed: int = 8,
                      speeds: Sequence[float] = GAIT_SPEEDS, trajectory_speeds: Sequence[float] = FOOT_TRAJECTORY_SPEEDS,
                      duration_s: float = GAIT_DURATION_S, measure_s: float = GAIT_MEASURE_S,
                      settle_s: float = SETTLE_S) -> ExperimentResult:
    """Fig. 2: body-frame foot trajectories at a low and a high speed; stepping frequency vs speed."""
    speeds = tuple(float(s) for s in speeds)
    missing = [s for s in trajectory_speeds if float(s) not in speeds]
    if missing:
        raise ValueError(f"trajectory speeds {missing} are not among the commanded speeds {speeds}")
    n = len(speeds) * envs_per_speed
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + duration_s)
    _settle(rollout, settle_s)
    rollout.set_command(_commands(np.repeat(speeds, envs_per_speed), n))
    for _ in range(rollout.steps_for(duration_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    measure = rollout.steps_for(measure_s)
    window = trace.physics_window(trace.steps - measure, trace.steps)
    contact = trace.foot_contact[window]
    frequency = np.where(trace.survived, stepping_frequency(contact, trace.physics_dt), np.nan)
    measured = np.where(trace.survived, trace.lin_vel[-measure:, :, 0].mean(axis=0), np.nan)
    stride = measured / np.where(frequency > 0, frequency, np.nan)  # m travelled per gait cycle
    groups_idx = _group_slices(len(speeds), envs_per_speed)
    groups = [
        {"command_mps": s, "measured_mps": _median(measured[g]), "stepping_frequency_hz": _median(frequency[g]),
         "stride_length_m": _median(stride[g]), "fallen": _fraction(~trace.survived[g])}
        for s, g in zip(speeds, groups_idx)
    ]
    series: dict[str, np.ndarray] = {
        "speeds_mps": np.asarray(speeds), "frequency_hz": frequency.reshape(len(speeds), envs_per_speed),
        "measured_mps": measured.reshape(len(speeds), envs_per_speed), "trajectory_speeds_mps": np.asarray(trajectory_speeds, float),
    }
    summary: dict[str, Any] = {"fallen": _fraction(~trace.survived)}
    episodes = []
    for label, s in zip(("low", "high"), trajectory_speeds):
        g = groups_idx[speeds.index(float(s))]
        alive = np.flatnonzero(trace.survived[g])
        robot = g.start + (int(alive[0]) if alive.size else 0)
        feet = trace.foot_pos[window, robot]  # (W * substeps, 4, 3) trunk frame
        series[f"feet_{label}_m"] = feet
        summary[f"{label}_speed_mps"] = float(s)
        summary[f"{label}_step_length_m"] = float(np.ptp(feet[..., 0], axis=0).mean())
        summary[f"{label}_step_height_m"] = float(np.ptp(feet[..., 2], axis=0).mean())
        summary[f"{label}_stepping_frequency_hz"] = _median(frequency[g])
        episodes.append(trace.episode(robot, f"foot_trajectories/{label}_speed"))
    return ExperimentResult(
        name="foot_trajectories", title="Fig. 2: foot trajectories and stepping frequency",
        paper=("The gait frequency and the foot trajectories change naturally with the body speed: at high speed the "
               "feet sweep longer, higher loops in the body frame than at low speed."),
        definitions=(f"{envs_per_speed} robots per forward command, {duration_s:g} s each, measured over the last "
                     f"{measure_s:g} s. Foot trajectories: foot positions in the trunk frame (x forward, z up) of one "
                     "surviving robot; step length and height: the range of x and z, averaged over the feet. Stepping "
                     "frequency: touchdowns per foot per second (see evaluation.signals); stride length: measured "
                     "speed / stepping frequency."),
        easier="Feet positions come straight from the simulator; the paper's came from the real robot's kinematics.",
        summary=summary, groups=groups, series=series, episodes=episodes,
    )


# ============================================================================ Movie S4
PUSH_SPEEDS = (0.5, 1.0, 1.5, 2.0)  # m/s, impulsive horizontal velocity changes (training pushes reach 1 m/s)
PUSH_FORCE_N = 40.0  # a steady horizontal force on the trunk ...
PUSH_FORCE_S = 1.0  # ... for this long
LIFT_HEIGHT = 0.7  # m, trunk height while held (paper: falls from 70 cm)
LIFT_S = 1.0  # s held in the air
DISTURBANCE_OBSERVE_S = 4.0  # s watched after each disturbance ends
RECOVERY_SPEED = 0.3  # m/s: horizontal and vertical trunk speed below this ...
RECOVERY_TILT_DEG = 10.0  # ... and tilt below this ...
RECOVERY_MIN_CONTACTS = 2  # ... with at least this many feet on the ground ...
RECOVERY_HOLD_S = 0.5  # ... for this long without a break


@dataclass(frozen=True)
class _Disturbance:
    label: str
    kind: str  # "push" or "force"
    magnitude: float
    duration_s: float  # 0 for an impulse


def _disturbances(push_speeds: Sequence[float], force_n: float, force_s: float) -> list[_Disturbance]:
    cases = [_Disturbance(f"push {v:g} m/s", "push", float(v), 0.0) for v in push_speeds]
    cases.append(_Disturbance(f"force {force_n:g} N for {force_s:g} s", "force", force_n, force_s))
    return cases


def recovery_ok(trace: Trace) -> np.ndarray:
    """(T, N) bool: the robot is standing balanced at this step (see RECOVERY_* constants)."""
    speed_xy = np.linalg.norm(trace.velocity[..., :2], axis=-1)
    feet_down = trace.foot_contact[trace.substeps - 1::trace.substeps].sum(axis=-1)
    return (trace.alive & (speed_xy < RECOVERY_SPEED) & (np.abs(trace.velocity[..., 2]) < RECOVERY_SPEED)
            & (trace.tilt_deg < RECOVERY_TILT_DEG) & (feet_down >= RECOVERY_MIN_CONTACTS))


def anti_disturbance(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 8,
                     push_speeds: Sequence[float] = PUSH_SPEEDS, force_n: float = PUSH_FORCE_N,
                     force_s: float = PUSH_FORCE_S, observe_s: float = DISTURBANCE_OBSERVE_S,
                     settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S4: zero command; impulsive pushes and a steady push; survival and recovery."""
    cases = _disturbances(push_speeds, force_n, force_s)
    n = len(cases) * envs_per_case
    case_of = np.repeat(np.arange(len(cases)), envs_per_case)
    kind = np.array([cases[c].kind for c in case_of])
    magnitude = np.array([cases[c].magnitude for c in case_of])
    longest = max(c.duration_s for c in cases)
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + longest + observe_s, external_forces=True)
    settle = _settle(rollout, settle_s)
    end_steps = np.array([rollout.steps_for(c.duration_s) for c in cases])  # steps after the start
    angle = seeded_rng(seed, "disturbance_directions").uniform(-np.pi, np.pi, n)  # random horizontal directions
    direction = np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
    sim = rollout.sim
    push, force = (np.flatnonzero(kind == k) for k in ("push", "force"))
    force_steps = rollout.steps_for(force_s)
    sim.add_trunk_velocity(magnitude[push, None] * direction[push, :2], kind == "push")
    for k in range(rollout.steps_for(longest + observe_s)):
        sim.trunk_force[force] = (magnitude[force, None] * direction[force]) if k < force_steps else 0.0
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    ok = recovery_ok(trace)
    hold = max(1, int(round(RECOVERY_HOLD_S / trace.dt)))
    recovery_s = np.full(n, np.nan)
    groups_idx = _group_slices(len(cases), envs_per_case)
    for c, g in enumerate(groups_idx):
        end = settle + end_steps[c]  # first trace index after the disturbance has ended
        first = first_sustained(ok[end:, g], hold)
        recovery_s[g] = np.where((first >= 0) & trace.survived[g], (first + 1) * trace.dt, np.nan)
    after = slice(settle, None)
    max_tilt = _masked_max(trace.tilt_deg[after], trace.alive[after])
    groups = [{"case": cases[c].label, "survived": _fraction(trace.survived[g]),
               "recovered": _fraction(np.isfinite(recovery_s[g])), "recovery_time_s": _median(recovery_s[g]),
               "max_tilt_deg": _median(max_tilt[g])} for c, g in enumerate(groups_idx)]
    is_push = kind == "push"
    time = trace.time[settle - 1:] - trace.time[settle - 1]
    speed = np.linalg.norm(trace.velocity[settle - 1:, :, :2], axis=-1)
    tilt = trace.tilt_deg[settle - 1:]
    alive = trace.alive[settle - 1:]
    logged = [c for c, case in enumerate(cases) if case.kind != "push"]  # the force ...
    if len(push_speeds):
        logged.insert(0, len(push_speeds) - 1)  # ... and the strongest push
    episodes = [trace.episode(groups_idx[c].start, f"disturbance/{cases[c].kind}_{cases[c].magnitude:g}") for c in logged]
    return ExperimentResult(
        name="disturbance", title="Movie S4: anti-disturbance",
        paper=("At zero command the robot keeps its balance under continuous forces from different directions and "
               "under instantaneous impacts, recovering from more than 45 degrees of roll with three feet in the air."),
        definitions=(f"{envs_per_case} robots per case, zero command, directions drawn uniformly at random. Push: the "
                     "trunk's horizontal velocity changes instantly by the given amount. Force: a steady horizontal "
                     "force at the trunk. Survived: never fell. Recovered: after the disturbance ends the trunk's "
                     f"horizontal and vertical speeds stay below {RECOVERY_SPEED:g} m/s, its tilt below "
                     f"{RECOVERY_TILT_DEG:g} deg and at least {RECOVERY_MIN_CONTACTS} feet on the ground for "
                     f"{RECOVERY_HOLD_S:g} s; recovery time: from the end of the disturbance to the start of that period. "
                     "Max tilt: largest tilt after the disturbance began, before any fall."),
        easier=("The paper's pushes are a person's kicks of unknown size; here they are velocity changes of set size, "
                "in random horizontal directions, on the nominal model."),
        summary={
            "push_survival": _fraction(trace.survived[is_push]), "push_recovery_time_median_s": _median(recovery_s[is_push]),
            "force_survival": _fraction(trace.survived[force]),
        },
        groups=groups,
        series={"time_s": time, "case_labels": np.array([c.label for c in cases]),
                "tilt_median_deg": np.stack([_nanmedian_rows(np.where(alive[:, g], tilt[:, g], np.nan)) for g in groups_idx], 1),
                "speed_median_mps": np.stack([_nanmedian_rows(np.where(alive[:, g], speed[:, g], np.nan)) for g in groups_idx], 1),
                "recovery_s": recovery_s.reshape(len(cases), envs_per_case),
                "survived": trace.survived.reshape(len(cases), envs_per_case)},
        episodes=episodes,
    )


# ============================================================================ Movie S4, the drop
DROP_WALK_S = 2.0  # s walking at the command before the lift
DROP_SPEED = 1.0  # m/s forward command of the walking cases
DROP_AFTER_S = 2.0  # forward speed is averaged over this long after recovery
DROP_OBSERVE_S = 5.0  # s watched after the release
DROP_WALKS_ON = 0.5  # "goes on walking": mean forward speed after landing >= this share of the command


@dataclass(frozen=True)
class _Drop:
    label: str
    command_mps: float
    trunk_height_m: float


def _drop_cases(lift_height: float, speed: float) -> list[_Drop]:
    feet_at = lift_height + a1.STANDING_HEIGHT  # trunk height with the (hanging) feet at lift_height
    return [
        _Drop(f"walking {speed:g} m/s, trunk held at {lift_height:g} m (paper)", speed, lift_height),
        _Drop(f"walking {speed:g} m/s, feet held {lift_height:g} m up", speed, feet_at),
        _Drop(f"zero command, trunk held at {lift_height:g} m", 0.0, lift_height),
    ]


def drop_test(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_case: int = 8,
              lift_height: float = LIFT_HEIGHT, lift_s: float = LIFT_S, speed: float = DROP_SPEED,
              walk_s: float = DROP_WALK_S, observe_s: float = DROP_OBSERVE_S, after_s: float = DROP_AFTER_S,
              settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S4's drop: a robot walking forward is lifted, held in the air, released, and
    must go on walking; and the same at zero command."""
    cases = _drop_cases(lift_height, speed)
    n = len(cases) * envs_per_case
    case_of = np.repeat(np.arange(len(cases)), envs_per_case)
    command_vx = np.array([cases[c].command_mps for c in case_of])
    height = np.array([cases[c].trunk_height_m for c in case_of])
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + walk_s + lift_s + observe_s)
    settle = _settle(rollout, settle_s)
    sim = rollout.sim
    rollout.set_command(_commands(command_vx, n))
    walk, held = rollout.steps_for(walk_s), rollout.steps_for(lift_s)
    for _ in range(walk):
        rollout.step()
    everyone = np.ones(n, dtype=bool)
    lift_xy, lift_yaw = sim.qpos[:, :2].copy(), sim.trunk_yaw()
    for _ in range(held):
        sim.hold_trunk(everyone, lift_xy, height, lift_yaw)
        rollout.step()
    for _ in range(rollout.steps_for(observe_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    release = settle + walk + held  # first trace index after the release
    alive_at_lift = trace.alive[settle + walk - 1]  # a robot that fell while walking is not dropped
    upright = (trace.alive & (trace.tilt_deg < RECOVERY_TILT_DEG) & (np.abs(trace.velocity[..., 2]) < RECOVERY_SPEED)
               & (trace.foot_contact[trace.substeps - 1::trace.substeps].sum(axis=-1) >= RECOVERY_MIN_CONTACTS))
    hold = max(1, int(round(RECOVERY_HOLD_S / trace.dt)))
    first = first_sustained(upright[release:], hold)
    recovered = (first >= 0) & trace.survived
    recovery_s = np.where(recovered, (first + 1) * trace.dt, np.nan)
    after = rollout.steps_for(after_s)
    forward = np.full(n, np.nan)
    for i in np.flatnonzero(recovered):
        a = release + first[i]
        window = trace.lin_vel[a:min(a + after, trace.steps), i, 0]
        forward[i] = window.mean() if window.size else np.nan
    walks_on = np.isfinite(forward) & (forward >= DROP_WALKS_ON * command_vx) & (command_vx > 0)
    held_contacts = trace.foot_contact[trace.physics_window(settle + walk, release)].any(axis=(0, 2))
    groups_idx = _group_slices(len(cases), envs_per_case)
    groups = [{"case": cases[c].label, "walking_before_lift": _fraction(alive_at_lift[g]),
               "survived": _fraction(trace.survived[g]), "recovered": _fraction(recovered[g]),
               "recovery_time_s": _median(recovery_s[g]), "forward_speed_after_landing_mps": _mean(forward[g]),
               "walks_on": _fraction(walks_on[g]) if cases[c].command_mps > 0 else math.nan,
               "feet_touching_ground_while_held": _fraction(held_contacts[g])}
              for c, g in enumerate(groups_idx)]
    paper_case = groups_idx[0]
    zero_case = groups_idx[2]
    time = trace.time[settle - 1:] - trace.time[settle - 1]
    return ExperimentResult(
        name="drop", title="Movie S4: lifted while walking, dropped from 70 cm",
        paper=("A robot walking forward is lifted, held in the air with its legs under control, and dropped from 70 cm; "
               "it lands and continues to move forward stably."),
        definitions=(f"{envs_per_case} robots per case. The robots walk at the command for {walk_s:g} s, are held still "
                     f"and upright for {lift_s:g} s (trunk at the case's height, legs free, command unchanged), then "
                     f"released and watched for {observe_s:g} s. Recovered: tilt below {RECOVERY_TILT_DEG:g} deg, vertical "
                     f"speed below {RECOVERY_SPEED:g} m/s and at least {RECOVERY_MIN_CONTACTS} feet on the ground for "
                     f"{RECOVERY_HOLD_S:g} s; recovery time from the release. Forward speed after landing: mean "
                     f"body-frame forward velocity over the {after_s:g} s after recovery. Walks on: that speed is at "
                     f"least {DROP_WALKS_ON:.0%} of the command. 'Trunk held at {lift_height:g} m' is the paper's "
                     f"reading (feet about {lift_height - a1.STANDING_HEIGHT:.2f} m up); 'feet held {lift_height:g} m up' "
                     "drops from the stricter height."),
        easier="The paper's robot is lifted by hand and may swing; here it is held perfectly still and upright.",
        summary={
            "drop_survival": _fraction(trace.survived[paper_case]),
            "drop_recovery_time_median_s": _median(recovery_s[paper_case]),
            "drop_forward_speed_after_landing_mps": _mean(forward[paper_case]),
            "drop_walks_on": _fraction(walks_on[paper_case]),
            "drop_feet_height_survival": _fraction(trace.survived[groups_idx[1]]),
            "drop_zero_command_survival": _fraction(trace.survived[zero_case]),
            "drop_zero_command_recovery_time_median_s": _median(recovery_s[zero_case]),
            "feet_touching_ground_while_held": _fraction(held_contacts),
        },
        groups=groups,
        series={"time_s": time, "case_labels": np.array([c.label for c in cases]),
                "height_m": trace.position[settle - 1:, :, 2], "release_s": np.array((walk + held) * trace.dt),
                "forward_median_mps": np.stack([_nanmedian_rows(np.where(trace.alive[settle - 1:, g], trace.lin_vel[settle - 1:, g, 0], np.nan))
                                                for g in groups_idx], 1)},
        episodes=[trace.episode(g.start, f"drop/case{c}") for c, g in enumerate(groups_idx)],
    )


# ============================================================================ Movie S5, terrains
TERRAIN_SET: tuple[str, ...] = TRAINING_TERRAINS + EVALUATION_TERRAINS  # the training terrains as the reference
TERRAIN_SPEED = 1.0  # m/s forward command
TERRAIN_DURATION_S = 8.0
TERRAIN_ACCELERATE_S = 1.0  # excluded from the tracking error: the robot is still speeding up
# Robots per terrain. The survival targets of issue 8 are 0.95 (training terrains) and 0.8 (unseen):
# with 8 robots a survival can only read 0, 0.125, ..., 1, so one fall of 8 (0.875) already failed
# 0.95; 32 robots resolve 1/32 = 0.03 and cost ~4x the (batched) terrain experiment's seconds.
TERRAIN_ROBOTS = 32


def terrain_traversal(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_terrain: int = TERRAIN_ROBOTS,
                      terrains: Sequence[str] = TERRAIN_SET, speed: float = TERRAIN_SPEED,
                      duration_s: float = TERRAIN_DURATION_S, accelerate_s: float = TERRAIN_ACCELERATE_S,
                      settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S5 and unseen terrains: survival and tracking at a fixed forward command, per terrain."""
    groups, episodes = [], []
    mean_vx, time = [], None
    for terrain in terrains:  # one batch per terrain: the ground is part of the model
        trace, settle = _constant_command_trace(controller, env_cfg, seed, _commands(speed, envs_per_terrain),
                                                duration_s=duration_s, settle_s=settle_s, terrain=terrain)
        measured = slice(settle + int(round(accelerate_s / trace.dt)), trace.steps)
        alive = trace.alive[measured]
        v, c = trace.lin_vel[measured], trace.command[measured]
        error_xy = _masked_mean(np.linalg.norm(v[..., :2] - c[..., :2], axis=-1), alive, axis=0)
        error_vx = _masked_mean(np.abs(v[..., 0] - c[..., 0]), alive, axis=0)
        yaw_rate = _masked_mean(np.abs(trace.ang_vel[measured, :, 2]), alive, axis=0)
        window = trace.physics_window(measured.start, trace.steps)
        contact, survived = trace.foot_contact[window], trace.survived
        frequency = np.where(survived, stepping_frequency(contact, trace.physics_dt), np.nan)
        slip = np.where(survived, slip_speed(contact, trace.foot_vel[window][..., :2]), np.nan)
        start = settle - 1
        progress = _in_start_frame(trace.position[-1:], trace.position[start, :, :2], trace.yaw[start])[0, :, 0]
        groups.append({
            "terrain": terrain, "robots": envs_per_terrain, "survived": _fraction(survived),
            "tracking_error_mps": _mean(error_xy),
            "vx_error_mps": _mean(error_vx), "abs_yaw_rate_radps": _mean(yaw_rate),
            "distance_m": _median(np.where(survived, progress, np.nan)), "stepping_frequency_hz": _median(frequency),
            "foot_slip_mps": _median(slip),
        })
        mean_vx.append(_masked_mean(trace.lin_vel[start:, :, 0], trace.alive[start:], axis=1))
        time = trace.time[start:] - trace.time[start]
        episodes.append(trace.episode(0, f"terrains/{terrain}"))
    by_name = {row["terrain"]: row for row in groups}
    unseen = [row for row in groups if row["terrain"] in EVALUATION_TERRAINS]
    summary = {
        "survival_unseen_terrains": _mean([row["survived"] for row in unseen]),
        "tracking_error_unseen_mps": _mean([row["tracking_error_mps"] for row in unseen]),
    }
    for name in ("flat", "slopes", "steps", "slippery"):
        if name in by_name:
            summary[f"{name}_survived"] = by_name[name]["survived"]
            summary[f"{name}_tracking_error_mps"] = by_name[name]["tracking_error_mps"]
            summary[f"{name}_foot_slip_mps"] = by_name[name]["foot_slip_mps"]
    return ExperimentResult(
        name="terrains", title="Movie S5 and unseen terrains: slippery floor, rough, soft, tiles, 20-degree slopes",
        paper=("On a wet, slippery floor the controller adjusts cadence and footfalls when a foot slips and crosses "
               "with stability where an MPC controller falls; outdoors it traverses mud, grass, gravel and slopes "
               "under 20 degrees never seen in training."),
        definitions=(f"{envs_per_terrain} robots per terrain, forward command {speed:g} m/s for {duration_s:g} s; the "
                     f"first {accelerate_s:g} s after the command are excluded. Tracking error: mean |v_xy - c_xy| of "
                     "the body-frame velocity over samples before any fall; vx error: mean |v_x - c_x|. Distance: "
                     "forward progress along the starting heading (survivors). Foot slip: mean horizontal speed of the "
                     "feet while in contact. flat, slopes and steps are the training terrains (a curriculum policy "
                     f"has seen them); {', '.join(EVALUATION_TERRAINS)} were never seen in training."),
        easier=("Mud, grass and gravel are approximated by a soft contact, low-friction tiles and 10 cm stones with "
                "tops within +-2 cm; the paper's outdoor ground was real and varied."),
        summary=summary, groups=groups,
        series={"time_s": time if time is not None else np.zeros(0), "terrains": np.array(list(terrains)),
                "mean_vx_mps": np.stack(mean_vx, axis=1) if mean_vx else np.zeros((0, 0)), "command_mps": np.array(speed)},
        episodes=episodes,
    )


# ============================================================================ omnidirectional tracking
OMNI_DURATION_S = 8.0  # s per command
OMNI_ACCELERATE_S = 1.0  # excluded from the tracking error: the robot is still reaching the command


def omnidirectional_tracking(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs: int = 64,
                             duration_s: float = OMNI_DURATION_S, accelerate_s: float = OMNI_ACCELERATE_S,
                             settle_s: float = SETTLE_S) -> ExperimentResult:
    """Commands drawn uniformly from the full training ranges (vx, vy, wz), held for
    `duration_s`: the velocity tracking the policy was trained for, everywhere at once."""
    c = env_cfg.commands
    rng = seeded_rng(seed, "omni_commands")
    lo, hi = np.array([c.vx[0], c.vy[0], c.wz[0]]), np.array([c.vx[1], c.vy[1], c.wz[1]])
    command = rng.uniform(lo, hi, size=(envs, 3))
    trace, settle = _constant_command_trace(controller, env_cfg, seed, command, duration_s=duration_s, settle_s=settle_s)
    measured = slice(settle + int(round(accelerate_s / trace.dt)), trace.steps)
    alive = trace.alive[measured]
    v, w = trace.lin_vel[measured], trace.ang_vel[measured, :, 2]
    xy_error = _masked_mean(np.linalg.norm(v[..., :2] - command[:, :2], axis=-1), alive, axis=0)
    wz_error = _masked_mean(np.abs(w - command[:, 2]), alive, axis=0)
    speed = np.linalg.norm(command[:, :2], axis=1)
    bands = ((0.0, 1.0), (1.0, 2.0), (2.0, np.inf))
    groups = []
    for a, b in bands:
        g = (speed >= a) & (speed < b)
        groups.append({"command_speed_mps": f"{a:g}-{b:g}" if np.isfinite(b) else f">= {a:g}", "robots": int(g.sum()),
                       "xy_error_mps": _mean(xy_error[g]), "wz_error_radps": _mean(wz_error[g]),
                       "fallen": _fraction(~trace.survived[g])})
    return ExperimentResult(
        name="omnidirectional", title="Omnidirectional velocity tracking over the training command ranges",
        paper=(f"Training commands are drawn uniformly from vx, vy in [{c.vx[0]:g}, {c.vx[1]:g}] m/s and wz in "
               f"[{c.wz[0]:g}, {c.wz[1]:g}] rad/s; the controller tracks them (the paper reports the linear and angular "
               "speed experiments of Fig. 1; this experiment checks all directions at once)."),
        definitions=(f"{envs} robots, each with one command drawn uniformly from the training ranges, held for "
                     f"{duration_s:g} s; the first {accelerate_s:g} s are excluded. xy error: mean |v_xy - c_xy| of the "
                     "body-frame velocity over samples before any fall, averaged over robots; wz error likewise. Fall "
                     "rate: share of robots that fell."),
        easier="Not an experiment of the paper: a check of the training objective, on the nominal model.",
        summary={"xy_error_mps": _mean(xy_error), "wz_error_radps": _mean(wz_error),
                 "fall_rate": _fraction(~trace.survived)},
        groups=groups,
        series={"command": command, "xy_error_mps": xy_error, "wz_error_radps": wz_error},
        episodes=[trace.episode(int(np.argmax(speed)), "omnidirectional/fastest_command")],
    )


# ============================================================================ Movie S6
ENERGY_SPEEDS = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0)  # m/s, constant commands
RAMP_FROM = 1.5  # m/s: a command falling linearly to 0 ...
RAMP_S = 6.0  # ... over this long, then held at 0 ...
RAMP_HOLD_S = 2.0  # ... for this long
ENERGY_MEASURE_S = 2.0  # constant-command robots: the last seconds
CADENCE_WINDOW_S = 1.0  # ramp robots: stepping frequency in windows of this length


def energy_and_impacts(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_speed: int = 8,
                       speeds: Sequence[float] = ENERGY_SPEEDS, ramp_from: float = RAMP_FROM, ramp_s: float = RAMP_S,
                       hold_s: float = RAMP_HOLD_S, measure_s: float = ENERGY_MEASURE_S,
                       window_s: float = CADENCE_WINDOW_S, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S6: torque and foot impact speed vs command; cadence as the command falls to 0."""
    speeds = tuple(float(s) for s in speeds)
    n_const = len(speeds) * envs_per_speed
    n = n_const + envs_per_speed  # the last group follows the ramp
    ramp = np.arange(n) >= n_const
    duration = ramp_s + hold_s
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + duration)
    settle = _settle(rollout, settle_s)
    rollout.set_command(_commands(np.concatenate([np.repeat(speeds, envs_per_speed), np.full(envs_per_speed, ramp_from)]), n))
    for k in range(rollout.steps_for(duration)):
        rollout.set_command(_commands(ramp_from * max(0.0, 1.0 - k * rollout.dt / ramp_s), envs_per_speed), ramp)
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    dt = trace.physics_dt
    measure = rollout.steps_for(measure_s)
    window = trace.physics_window(trace.steps - measure, trace.steps)
    survived = trace.survived
    contact = trace.foot_contact[window]
    torque = np.where(survived, trace.torque_sum[-measure:].mean(axis=0), np.nan)
    impact = np.where(survived, touchdown_speeds(contact, trace.foot_vel[window][..., 2], dt), np.nan)
    frequency = np.where(survived, stepping_frequency(contact, dt), np.nan)
    groups_idx = _group_slices(len(speeds), envs_per_speed)
    groups = [
        {"command_mps": s, "torque_sum_nm": _median(torque[g]), "touchdown_speed_mps": _median(impact[g]),
         "stepping_frequency_hz": _median(frequency[g]), "fallen": _fraction(~survived[g])}
        for s, g in zip(speeds, groups_idx)
    ]
    # the ramp robots, window by window after the settling phase
    per_window = rollout.steps_for(window_s)
    windows = (trace.steps - settle) // per_window
    ramp_idx = np.flatnonzero(ramp)
    ramp_command, ramp_frequency, ramp_torque = (np.full(windows, np.nan) for _ in range(3))
    for w in range(windows):
        a, b = settle + w * per_window, settle + (w + 1) * per_window
        alive = trace.alive[b - 1, ramp_idx]
        ramp_command[w] = trace.command[a:b, ramp_idx[0], 0].mean()
        f = stepping_frequency(trace.foot_contact[trace.physics_window(a, b)][:, ramp_idx], dt)
        ramp_frequency[w] = _median(np.where(alive, f, np.nan))
        ramp_torque[w] = _median(np.where(alive, trace.torque_sum[a:b, ramp_idx].mean(axis=0), np.nan))
    by_speed = {row["command_mps"]: row for row in groups}
    lo, hi = min(speeds), max(speeds)
    return ExperimentResult(
        name="energy", title="Movie S6: energy, ground impacts and cadence",
        paper=("An MPC controller steps at a high frequency even at zero commanded speed, which is noisy and wastes "
               "energy; the learned controller slows its cadence as the command is reduced, lowering energy use and "
               "ground-contact noise."),
        definitions=(f"{envs_per_speed} robots per constant forward command, measured over the last {measure_s:g} s of "
                     f"{duration:g} s; {envs_per_speed} more robots follow a command falling linearly from {ramp_from:g} "
                     f"m/s to 0 over {ramp_s:g} s, then {hold_s:g} s at 0, analysed in {window_s:g} s windows. Torque: "
                     "sum over the 12 joints of |tau| (N*m), averaged over time (the paper's energy term). Touchdown "
                     "speed: downward foot speed just before a touchdown (impact-noise proxy). Stepping frequency: "
                     "touchdowns per foot per second."),
        easier=("Torque stands in for electrical energy and the feet's touchdown speed for the measured noise; there is "
                "no MPC baseline here to compare with."),
        summary={
            f"torque_sum_at_{lo:g}_mps_nm": by_speed[lo]["torque_sum_nm"], f"torque_sum_at_{hi:g}_mps_nm": by_speed[hi]["torque_sum_nm"],
            f"stepping_frequency_at_{lo:g}_mps_hz": by_speed[lo]["stepping_frequency_hz"],
            f"stepping_frequency_at_{hi:g}_mps_hz": by_speed[hi]["stepping_frequency_hz"],
            "ramp_first_window_frequency_hz": float(ramp_frequency[0]) if windows else math.nan,
            "ramp_last_window_frequency_hz": float(ramp_frequency[-1]) if windows else math.nan,
            "fallen": _fraction(~survived),
        },
        groups=groups,
        series={"speeds_mps": np.asarray(speeds), "torque_sum_nm": torque[:n_const].reshape(len(speeds), envs_per_speed),
                "touchdown_speed_mps": impact[:n_const].reshape(len(speeds), envs_per_speed),
                "frequency_hz": frequency[:n_const].reshape(len(speeds), envs_per_speed),
                "ramp_time_s": (np.arange(windows) + 0.5) * window_s, "ramp_command_mps": ramp_command,
                "ramp_frequency_hz": ramp_frequency, "ramp_torque_nm": ramp_torque},
        episodes=[trace.episode(int(ramp_idx[0]), "energy/ramp_down")],
    )


# ============================================================================ Movie S3
# Entertainment mode: no remote command. The rope is a spring with slack, from the trunk
# to a pull point that a person walks along a path; the robot's command input follows the
# body velocity it feels (its velocity observation) and fades with time:
#     c_xy <- ROPE_DECAY * c_xy + ROPE_GAIN * v_body_xy,   c_wz = 0,
# clipped to the training command ranges. With ROPE_DECAY + ROPE_GAIN < 1 the command
# shrinks by 2 % per control step while the body merely follows it (a time constant of
# about 1 s), so without a pull the robot slows down to rest; a pull makes the body faster
# than the command and the command grows in the pull's direction.
ROPE_DECAY = 0.93
ROPE_GAIN = 0.05
ROPE_STIFFNESS = 100.0  # N/m once the rope is taut
ROPE_SLACK = 0.5  # m of rope before it pulls
ROPE_MAX_FORCE = 60.0  # N, about half the robot's weight
PULL_SPEED = 0.6  # m/s, the pull point's walking speed
PULL_STRAIGHT_S = 3.0  # straight ahead, then ...
PULL_TURN_S = 3.0  # ... at 90 degrees to the left or right, then the rope is released ...
ROPE_REST_S = 4.0  # ... and the robot is watched coming to rest
REST_SPEED = 0.1  # m/s: at rest below this horizontal speed for RECOVERY_HOLD_S
PULL_POINT_HEIGHT = 0.3  # m, only for drawing the pull point
ROPE_TURNS = (("left", np.pi / 2), ("right", -np.pi / 2))
ROPE_FOLLOW_MIN = 0.5  # "follows the rope": keeps at least half the pull's displacement ...
ROPE_EARNED_MIN = 0.2  # ... of which at least this much more than being dragged (the baseline)


def rope_command(command: np.ndarray, body_velocity_xy: np.ndarray, limit_xy: np.ndarray) -> np.ndarray:
    """The entertainment-mode command law (see above): (N, 3) -> (N, 3)."""
    out = np.zeros_like(command)
    out[:, :2] = np.clip(ROPE_DECAY * command[:, :2] + ROPE_GAIN * body_velocity_xy, -limit_xy, limit_xy)
    return out


def rope_force(trunk_xy: np.ndarray, pull_xy: np.ndarray) -> np.ndarray:
    """Horizontal rope force (N, 3) on the trunk: a spring with slack, capped at ROPE_MAX_FORCE."""
    d = pull_xy - trunk_xy
    distance = np.linalg.norm(d, axis=1, keepdims=True)
    magnitude = np.minimum(ROPE_STIFFNESS * np.maximum(distance - ROPE_SLACK, 0.0), ROPE_MAX_FORCE)
    force = np.zeros((len(d), 3))
    force[:, :2] = magnitude * d / np.maximum(distance, 1e-9)
    return force


def rope_guidance(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs_per_turn: int = 8,
                  pull_speed: float = PULL_SPEED, straight_s: float = PULL_STRAIGHT_S, turn_s: float = PULL_TURN_S,
                  rest_s: float = ROPE_REST_S, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Movie S3: the robot follows a rope pulled along an L-shaped path, then comes to rest.

    Every path is walked twice in the same batch: with the command adaptation on (the
    mode), and off (the command stays 0: the baseline, a robot only dragged by the rope).
    The difference is what the mode itself earns."""
    paths = len(ROPE_TURNS) * envs_per_turn
    n = 2 * paths
    turn = np.tile(np.repeat([angle for _, angle in ROPE_TURNS], envs_per_turn), 2)
    adapt = np.arange(n) < paths  # first half: the mode; second half: the baseline
    rollout = Rollout(controller, env_cfg, n, seed, duration_s=settle_s + straight_s + turn_s + rest_s, external_forces=True)
    settle = _settle(rollout, settle_s)
    sim = rollout.sim
    start_xy = sim.unwrapped_xy().copy()
    heading = sim.trunk_yaw()
    first_leg = np.stack([np.cos(heading), np.sin(heading)], 1)
    second_leg = np.stack([np.cos(heading + turn), np.sin(heading + turn)], 1)

    def pull_point(t: float) -> np.ndarray:
        along = pull_speed * min(t, straight_s)
        across = pull_speed * min(max(t - straight_s, 0.0), turn_s)
        return start_xy + along * first_leg + across * second_leg

    c = env_cfg.commands
    limit = np.array([max(abs(c.vx[0]), abs(c.vx[1])), max(abs(c.vy[0]), abs(c.vy[1]))])
    velocity_obs = OBS_LAYOUT.slice("base_lin_vel")
    pull_steps = rollout.steps_for(straight_s + turn_s)
    points = []
    for k in range(pull_steps + rollout.steps_for(rest_s)):
        pulling = k < pull_steps
        point = pull_point(k * rollout.dt)
        sim.trunk_force[:] = rope_force(sim.unwrapped_xy(), point) if pulling else 0.0
        rollout.set_command(rope_command(sim.command, sim.obs[:, velocity_obs][:, :2], limit)[adapt], adapt)
        points.append(np.concatenate([point, np.full((n, 1), PULL_POINT_HEIGHT)], axis=1))
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    pull_path = np.concatenate([np.repeat(points[0][None], settle, axis=0), np.stack(points)])  # (T, N, 3)
    distance = np.linalg.norm(trace.position[..., :2] - pull_path[..., :2], axis=-1)
    release = settle + pull_steps - 1  # trace index of the last pulled step
    pulled = slice(settle, release + 1)
    mean_distance = _masked_mean(distance[pulled], trace.alive[pulled], axis=0)
    moved = trace.position[release, :, :2] - start_xy
    pulled_by = pull_path[release, :, :2] - start_xy
    follow = np.sum(moved * pulled_by, axis=1) / np.maximum(np.sum(pulled_by**2, axis=1), 1e-9)
    speed = np.linalg.norm(trace.velocity[..., :2], axis=-1)
    last_second = slice(max(release + 1, trace.steps - rollout.steps_for(1.0)), trace.steps)
    final_speed = np.where(trace.survived, speed[last_second].mean(axis=0), np.nan)
    hold = max(1, int(round(RECOVERY_HOLD_S / trace.dt)))
    first = first_sustained((speed < REST_SPEED)[release + 1:], hold)
    rest_s_after = np.where((first >= 0) & trace.survived, (first + 1) * trace.dt, np.nan)
    command_speed = np.linalg.norm(trace.command[..., :2], axis=-1)
    groups_idx = _group_slices(2 * len(ROPE_TURNS), envs_per_turn)
    survived = trace.survived
    followed = np.where(survived, follow, np.nan)
    modes = [("mode", name) for name, _ in ROPE_TURNS] + [("baseline (command 0)", name) for name, _ in ROPE_TURNS]
    groups = [
        {"mode": mode, "turn": name, "survived": _fraction(survived[g]), "follow_ratio": _median(followed[g]),
         "mean_distance_m": _median(mean_distance[g]), "distance_at_release_m": _median(np.where(survived[g], distance[release, g], np.nan)),
         "peak_command_mps": _median(command_speed[:, g].max(axis=0)), "speed_last_second_mps": _median(final_speed[g]),
         "time_to_rest_s": _median(rest_s_after[g])}
        for (mode, name), g in zip(modes, groups_idx)
    ]
    on, off = _median(followed[adapt]), _median(followed[~adapt])
    follows = (np.isfinite(on) and np.isfinite(off) and on >= ROPE_FOLLOW_MIN and on - off >= ROPE_EARNED_MIN)
    groups_idx = groups_idx[:len(ROPE_TURNS)]  # the plots and episodes show the mode
    start = settle - 1
    frame = (trace.position[start, :, :2], trace.yaw[start])
    first_robot = [g.start for g in groups_idx]
    return ExperimentResult(
        name="rope", title="Movie S3: rope-guided entertainment mode",
        paper=("Without remote commands a person guides the robot with a rope: the pull changes the body velocity, the "
               "command input follows it so the robot walks where it is pulled, and the command decays with time so "
               "the robot comes to rest when the rope goes slack."),
        definitions=(f"{envs_per_turn} robots per path. The pull point starts at the trunk and walks at {pull_speed:g} m/s, "
                     f"{straight_s:g} s straight ahead then {turn_s:g} s at 90 degrees to the left or right, then the rope "
                     f"is released and the robot is watched for {rest_s:g} s. Rope: a spring of {ROPE_STIFFNESS:g} N/m "
                     f"with {ROPE_SLACK:g} m slack, at most {ROPE_MAX_FORCE:g} N, horizontal, at the trunk's centre of "
                     f"mass. Command law per control step: c_xy <- {ROPE_DECAY:g} c_xy + {ROPE_GAIN:g} v_body_xy "
                     "(v_body: the robot's own body-velocity observation), c_wz = 0, clipped to the training ranges. "
                     "Follow ratio: the trunk's displacement projected on the pull point's displacement at release, "
                     "divided by the latter's length squared (1 = kept up). Baseline: the same rope and path with the "
                     "command held at 0, so the robot is only dragged; earned by the mode = follow ratio - baseline. "
                     f"Follows the rope: follow ratio >= {ROPE_FOLLOW_MIN:g} and earned >= {ROPE_EARNED_MIN:g}. Time to "
                     f"rest: from release until the horizontal speed stays below {REST_SPEED:g} m/s for "
                     f"{RECOVERY_HOLD_S:g} s. Summary numbers other than the baseline's are the mode's."),
        easier="The rope is an ideal horizontal spring at the trunk's centre of mass; the paper's was held by a person.",
        summary={
            "survived": _fraction(survived[adapt]), "follow_ratio_median": on, "follow_ratio_baseline_median": off,
            "follow_ratio_earned_by_mode": on - off if np.isfinite(on) and np.isfinite(off) else math.nan,
            "follows_rope": bool(follows),
            "mean_distance_median_m": _median(mean_distance[adapt]), "speed_last_second_median_mps": _median(final_speed[adapt]),
            "time_to_rest_median_s": _median(rest_s_after[adapt]), "came_to_rest": _fraction(np.isfinite(rest_s_after[adapt])),
        },
        groups=groups,
        series={"time_s": trace.time[start:] - trace.time[start], "release_s": np.array(pull_steps * trace.dt),
                "turns": np.array([name for name, _ in ROPE_TURNS]),
                "distance_median_m": np.stack([_nanmedian_rows(np.where(trace.alive[start:, g], distance[start:, g], np.nan)) for g in groups_idx], 1),
                "speed_median_mps": np.stack([_nanmedian_rows(np.where(trace.alive[start:, g], speed[start:, g], np.nan)) for g in groups_idx], 1),
                "command_median_mps": np.stack([_nanmedian_rows(command_speed[start:, g]) for g in groups_idx], 1),
                "robot_paths_m": _in_start_frame(trace.position[start:, first_robot], frame[0][first_robot], frame[1][first_robot]).transpose(1, 0, 2),
                "pull_paths_m": _in_start_frame(pull_path[start:, first_robot], frame[0][first_robot], frame[1][first_robot]).transpose(1, 0, 2)},
        episodes=[trace.episode(r, f"rope/{name}_turn", markers={"pull_point": pull_path}) for r, (name, _) in zip(first_robot, ROPE_TURNS)],
    )
