"""Speed tracking: Fig. 1A (linear speed), Fig. 1B (angular speed) and omnidirectional
tracking over the training command ranges."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, _commands, _constant_command_trace, _in_start_frame, _settle
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, _fraction, _group_slices, _masked_mean, _masked_std, _mean, _median,
)
from agile_cli.evaluation.plots import _figure, _identity, _note_if_empty, _save
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.evaluation.signals import net_yaw_change, turn_time
from agile_cli.robot.layout import LEGS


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
    return LINEAR_SPEED.result(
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


def plot_linear_speed(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    a.step(s["time_s"], s["command_mps"], where="post", color="k", label="command")
    mean, std = s["measured_mean_mps"], s["measured_std_mps"]
    a.plot(s["time_s"], mean, color="C0", label="measured (mean of standing robots)")
    a.fill_between(s["time_s"], mean - std, mean + std, color="C0", alpha=0.25)
    a.set(xlabel="time since first command (s)", ylabel="forward speed (m/s)", title="commanded vs measured")
    a.legend(fontsize=8)
    commands = s["stage_commands_mps"]
    for k, c in enumerate(commands):
        b.scatter(np.full(s["stage_mean_mps"].shape[1], c), s["stage_mean_mps"][k], color="C0", s=12)
    _identity(b, commands)
    _note_if_empty(b, s["stage_mean_mps"], "no measurements")
    b.set(xlabel="command (m/s)", ylabel="mean speed, 2nd half of stage (m/s)",
          title=f"highest tracked: {r.summary['highest_tracked_command_median_mps']:g} m/s (median)")
    b.legend(fontsize=8)
    return _save(fig, out_dir, r.name)


LINEAR_SPEED = Experiment(
    name="linear_speed", title="Fig. 1A: linear speed tracking",
    paper=("From standstill on a fixed heading the command starts at 1 m/s and rises by 1 m/s every second up to "
           "5.5 m/s; without front/rear leg collisions the robot exceeds 4.7 m/s."),
    easier=("No sensor noise, latency or model error, and a perfectly flat floor; the paper's robot ran on a real "
            "track with onboard estimation."),
    run=linear_speed_tracking, plot=plot_linear_speed,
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
    return ANGULAR_SPEED.result(
        definitions=(f"{envs_per_rate} robots per yaw-rate command, forward command {forward_speed:g} m/s, at most "
                     f"{max_turn_s:.1f} s. t: first time the heading (unwrapped yaw of the trunk) has changed by 2*pi "
                     "in the commanded direction from the heading at the first turning command, counted only if the "
                     "robot has not fallen by then; mean angular speed = 2*pi/t. Ratio: mean angular speed / |command|. "
                     "Wrong direction: the net heading change (to the end, or to a fall) opposes the command by more "
                     f"than {WRONG_TURN_MIN_RAD:g} rad."),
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


def plot_angular_speed(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    rates = s["rates_radps"]
    for k, rate in enumerate(rates):
        a.scatter(np.full(s["mean_rate_radps"].shape[1], abs(rate)), s["mean_rate_radps"][k],
                  color="C0" if rate > 0 else "C3", s=14, label=("left turns" if rate > 0 else "right turns"))
    _identity(a, np.abs(rates))
    _note_if_empty(a, s["mean_rate_radps"], "no robot completed a 360-degree turn")
    handles, labels = a.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    a.legend(unique.values(), unique.keys(), fontsize=8)
    a.set(xlabel="|yaw-rate command| (rad/s)", ylabel="mean angular speed 2*pi/t (rad/s)", title="360-degree turns")
    for k, rate in enumerate(rates):
        path = s["paths_m"][k]
        b.plot(path[:, 0], path[:, 1], lw=1, label=f"{rate:+g} rad/s")
    b.set(xlabel="x along start heading (m)", ylabel="y (m)", title="trunk paths (one robot per command)",
          aspect="equal", adjustable="datalim")
    b.legend(fontsize=7, ncol=2)
    return _save(fig, out_dir, r.name)


ANGULAR_SPEED = Experiment(
    name="angular_speed", title="Fig. 1B: angular speed tracking",
    paper=("Eight groups of yaw-rate commands at a forward command of 1 m/s; the time t of a 360-degree turn gives "
           "the mean angular speed 2*pi/t, which tracks the command well."),
    easier="The heading is the simulator's exact trunk yaw; the paper timed the turns on video.",
    run=angular_speed_tracking, plot=plot_angular_speed,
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
    return OMNIDIRECTIONAL.result(
        paper=OMNIDIRECTIONAL.paper.format(c=c),
        definitions=(f"{envs} robots, each with one command drawn uniformly from the training ranges, held for "
                     f"{duration_s:g} s; the first {accelerate_s:g} s are excluded. xy error: mean |v_xy - c_xy| of the "
                     "body-frame velocity over samples before any fall, averaged over robots; wz error likewise. Fall "
                     "rate: share of robots that fell."),
        summary={"xy_error_mps": _mean(xy_error), "wz_error_radps": _mean(wz_error),
                 "fall_rate": _fraction(~trace.survived)},
        groups=groups,
        series={"command": command, "xy_error_mps": xy_error, "wz_error_radps": wz_error},
        episodes=[trace.episode(int(np.argmax(speed)), "omnidirectional/fastest_command")],
    )


def plot_omnidirectional(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    command = s["command"]
    fig, (a, b) = _figure(2)
    a.scatter(np.linalg.norm(command[:, :2], axis=1), s["xy_error_mps"], s=12)
    a.set(xlabel="|c_xy| commanded (m/s)", ylabel="mean |v_xy - c_xy| (m/s)", title="linear velocity error")
    _note_if_empty(a, s["xy_error_mps"], "no samples")
    b.scatter(np.abs(command[:, 2]), s["wz_error_radps"], s=12, color="C1")
    b.set(xlabel="|c_wz| commanded (rad/s)", ylabel="mean |w_z - c_wz| (rad/s)", title="yaw rate error")
    return _save(fig, out_dir, r.name)


OMNIDIRECTIONAL = Experiment(
    name="omnidirectional", title="Omnidirectional velocity tracking over the training command ranges",
    # a template: the run fills in the training command ranges (c = env_cfg.commands)
    paper=("Training commands are drawn uniformly from vx, vy in [{c.vx[0]:g}, {c.vx[1]:g}] m/s and wz in "
           "[{c.wz[0]:g}, {c.wz[1]:g}] rad/s; the controller tracks them (the paper reports the linear and angular "
           "speed experiments of Fig. 1; this experiment checks all directions at once)."),
    easier="Not an experiment of the paper: a check of the training objective, on the nominal model.",
    run=omnidirectional_tracking, plot=plot_omnidirectional,
)
