"""Speed tracking: Fig. 1A (linear speed), Fig. 1B (angular speed), omnidirectional
tracking over the training command ranges, and the command grid (the worst command of a
5 x 5 x 5 grid over those ranges, from rest and from walking)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.experiments.protocol import (
    SETTLE_S, WALK_START_MPS, _commands, _constant_command_trace, _in_start_frame, _settle, _switch_command_trace,
)
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, _fraction, _group_slices, _masked_mean, _masked_std, _mean, _median, wilson_interval,
)
from agile_cli.evaluation.plots import _figure, _identity, _note_if_empty, _save
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.evaluation.signals import net_yaw_change, tracking_errors, turn_time
from agile_cli.robot.layout import LEGS


# ============================================================================ Fig. 1A
LINEAR_SPEED_STEPS = (1.0, 2.0, 3.0, 4.0, 5.0, 5.5)  # m/s, one per second (paper)
LINEAR_STAGE_S = 1.0
TRACKED_TOLERANCE = 0.2  # |mean speed - command| <= 20 % of the command
LEG_CONTACT_DISTANCE = 0.0  # m; front and rear leg capsules of one side this close = a leg collision
FOOT_CLEARANCE = 0.05  # m; front and rear feet of one side closer than this = feet too close (second metric)
KNEE_SHARE_UP_TO_MPS = 2.0  # the knee-contact share counts the stages up to this speed
TOP_SPEED_ROBOTS = 32  # the top speed is a median over robots: one robot cannot carry it
TOP_SPEED_WINDOW_S = 1.0  # top speed of a robot: its best window of this length (mean forward speed)
LINEAR_FALL_TARGET = 0.05  # target: at most this share of the ramp's robots fall (32 robots: at most 1)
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


def best_window_speed(vx: np.ndarray, clean: np.ndarray, window: int) -> np.ndarray:
    """(N,) m/s: each robot's highest mean of `vx` (T, N) over `window` consecutive samples that
    all lie before its first unclean sample (`clean` (T, N) bool: standing, no leg collision);
    0 for a robot without such a window (it counts, as standing still: no robot drops out)."""
    steps = vx.shape[0]
    if not 1 <= window <= steps:
        raise ValueError(f"the top-speed window ({window} steps) must fit the ramp ({steps} steps)")
    intact = np.logical_and.accumulate(clean, axis=0)  # nothing unclean up to and including t
    total = np.concatenate([np.zeros((1, vx.shape[1])), np.cumsum(vx, axis=0)])
    means = (total[window:] - total[:-window]) / window  # (T - window + 1, N), window [i, i + window)
    ok = intact[window - 1:]
    best = np.where(ok, means, -np.inf).max(axis=0)
    return np.where(ok.any(axis=0), best, 0.0)


def linear_speed_tracking(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *, envs: int = TOP_SPEED_ROBOTS,
                          speeds: Sequence[float] = LINEAR_SPEED_STEPS, stage_s: float = LINEAR_STAGE_S,
                          window_s: float = TOP_SPEED_WINDOW_S, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Fig. 1A: from standstill, forward command raised stage by stage; commanded vs measured
    speed, and each robot's top speed (its best `window_s` window) as a median over robots."""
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
    # A robot that falls anywhere in the ramp scores 0 on every speed figure: a sprint that
    # ends in a fall is not a top speed (a controller must slow down rather than fall when
    # the command exceeds what it can do). No robot drops out: the medians are over all.
    survived = trace.survived
    highest = np.where(survived & (streak > 0), np.asarray(speeds)[np.maximum(streak - 1, 0)], 0.0)
    fastest = np.where(valid, stage_mean, -np.inf).max(axis=0)
    fastest = np.where(survived & np.isfinite(fastest), fastest, 0.0)
    window = rollout.steps_for(window_s)
    best = np.where(survived, best_window_speed(vx[settle:], trace.alive[settle:] & ~collide[settle:], window), 0.0)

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
                     "of tracked stages from the first (0 if the first fails). Fastest: a robot's highest stage-mean "
                     "speed before any leg collision; fastest_measured_speed_median_mps is the median over all robots, "
                     "_max the best robot. Falls: a robot that falls at any time of the ramp scores 0 on the highest "
                     "tracked, fastest and top speed figures (a sprint that ends in a fall is no top speed); fallen is "
                     f"the share of robots that fell (target <= {LINEAR_FALL_TARGET:g}). Knee contact share: control steps with a thigh or calf on "
                     f"the ground / control steps alive, over the stages up to {KNEE_SHARE_UP_TO_MPS:g} m/s. Feet too "
                     f"close: a front foot within {FOOT_CLEARANCE * 100:g} cm of the rear foot on its side (a second, "
                     f"geometric indicator). Top speed of a robot: its highest mean forward speed over {window_s:g} s "
                     f"({window} control steps) of the ramp, counting only windows that end before its first leg "
                     "collision (0 if there is none, or if the robot fell: it counts, it does not drop out); "
                     f"top_speed_median_best_{window_s:g}s_mps is the median over all {envs} robots, _max the best "
                     "robot."),
        summary={
            "highest_tracked_command_median_mps": _median(highest), "highest_tracked_command_max_mps": float(highest.max()),
            "fastest_measured_speed_median_mps": _median(fastest), "fastest_measured_speed_max_mps": float(fastest.max()),
            "fallen": _fraction(~trace.survived), "leg_collision": _fraction(collide[settle:].any(axis=0)),
            "feet_too_close": _fraction(feet_close[settle:].any(axis=0)),
            "knee_contact_step_share_up_to_2_mps": knee_share,
            f"top_speed_median_best_{window_s:g}s_mps": _median(best),
            f"top_speed_max_best_{window_s:g}s_mps": float(best.max()), "top_speed_robots": envs,
        },
        groups=groups,
        series={
            "time_s": trace.time[settle - 1:] - trace.time[settle - 1], "command_mps": trace.command[settle - 1:, 0, 0],
            "measured_mean_mps": _masked_mean(vx, alive, axis=1)[settle - 1:],
            "measured_std_mps": _masked_std(vx, alive)[settle - 1:],
            "stage_commands_mps": np.asarray(speeds), "stage_mean_mps": stage_mean, "highest_tracked_mps": highest,
            "best_window_mps": best,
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
    best = s["best_window_mps"]
    b.axhline(float(np.median(best)), color="C2", lw=1, label="top speed (median of best windows)")
    b.set(xlabel="command (m/s)", ylabel="mean speed, 2nd half of stage (m/s)",
          title=f"highest tracked {r.summary['highest_tracked_command_median_mps']:g} m/s, "
                f"top {np.median(best):.2f} m/s (medians)")
    b.legend(fontsize=8)
    return _save(fig, out_dir, r.name)


LINEAR_SPEED = Experiment(
    name="linear_speed", title="Fig. 1A: linear speed tracking",
    paper=("From standstill on a fixed heading the command starts at 1 m/s and rises by 1 m/s every second up to "
           "5.5 m/s; without front/rear leg collisions the robot exceeds 4.7 m/s (one robot, one run)."),
    easier=("No sensor noise, latency or model error, and a perfectly flat floor; the paper's robot ran on a real "
            "track with onboard estimation. Harder in one way: the top speed here is the median over robots of "
            "each one's best 1 s, so one lucky robot or one fast stage cannot carry it."),
    run=linear_speed_tracking, plot=plot_linear_speed,
)


# ============================================================================ Fig. 1B
# rad/s, 12 groups, both turning directions, up to the training range's 3.14 (the paper's 8 groups reach 2)
YAW_RATES = (-3.14, -2.5, -2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0, 2.5, 3.14)
YAW_ROBOTS_PER_RATE = 10  # a completed share reads in steps of 0.1: 0.9 = at most one of ten fails
V1_MAX_YAW_RATE = 2.0  # rad/s; the earlier (v1) figures keep their groups: up to 2 rad/s, completed turns only
YAW_COMPLETED_TARGET = 0.9  # a group meets the target with this share of completed turns ...
YAW_RATIO_BAND = (0.8, 1.2)  # ... and its median ratio to the command in this band
TURN_FORWARD_SPEED = 1.0  # m/s (paper)
TURN_TIME_ALLOWANCE = 1.5  # run for this multiple of the slowest group's ideal 360-degree time
WRONG_TURN_MIN_RAD = 0.5  # a net heading change against the command beyond this is a wrong-way turn


def analyse_turns(yaw: np.ndarray, alive: np.ndarray, rate: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """Fig. 1B per robot, from its heading (T, N) since the first turning command:
    completed (a full turn in the commanded direction, and no fall in the whole record), turn_time_s (NaN
    unless completed), wrong_direction (the net heading change opposes the command by
    more than WRONG_TURN_MIN_RAD: heading drift of a robot that does not turn is not a turn)
    and achieved_rate_radps for every robot: 2*pi/t if completed, else its net heading change
    in the commanded direction (up to its fall; 0 if against it) over the whole record, so a
    robot that stalls or falls gets a low rate instead of dropping out."""
    t = turn_time(yaw, dt, np.sign(rate))
    turned = np.isfinite(t)
    completed = turned & alive[-1]  # a full turn that ends in a fall is not a completed turn
    net = np.sign(rate) * net_yaw_change(yaw, alive)
    wrong = net < -WRONG_TURN_MIN_RAD
    turn_s = np.where(completed, t, np.nan)
    duration = max(yaw.shape[0] - 1, 1) * dt
    achieved = np.where(completed, 2 * np.pi / np.where(completed, t, 1.0), np.maximum(net, 0.0) / duration)
    return {"completed": completed, "turn_time_s": turn_s, "wrong_direction": wrong, "achieved_rate_radps": achieved}


def angular_speed_tracking(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *,
                           envs_per_rate: int = YAW_ROBOTS_PER_RATE,
                           rates: Sequence[float] = YAW_RATES, forward_speed: float = TURN_FORWARD_SPEED,
                           max_turn_s: float | None = None, settle_s: float = SETTLE_S) -> ExperimentResult:
    """Fig. 1B: yaw-rate commands at 1 m/s; time t of a full turn and mean angular speed 2*pi/t;
    every robot counts (one that stalls or falls gets the rate it achieved in the time allowed)."""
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
    ratio = mean_rate / np.abs(rate)  # completed turns only (NaN otherwise): the v1 figures
    achieved = turns["achieved_rate_radps"]  # every robot, see analyse_turns
    ratio_all = achieved / np.abs(rate)
    groups_idx = _group_slices(len(rates_arr), envs_per_rate)
    lo, hi = YAW_RATIO_BAND
    groups = []
    for r, g in zip(rates_arr, groups_idx):
        share, group_ratio = _fraction(completed[g]), _median(ratio_all[g])
        groups.append({
            "command_radps": float(r), "turn": "left" if r > 0 else "right", "completed": share,
            "turn_time_s": _median(turn_s[g]), "mean_angular_speed_radps": _median(mean_rate[g]),
            "ratio_to_command": _median(ratio[g]), "ratio_all_robots": group_ratio,
            "wrong_direction": _fraction(wrong[g]), "fallen": _fraction(~trace.survived[g]),
            "met": bool(share >= YAW_COMPLETED_TARGET and lo <= group_ratio <= hi),
        })
    shares = np.array([g["completed"] for g in groups])
    group_ratios = np.array([g["ratio_all_robots"] for g in groups])
    # the worst group: the lowest completed share, then the median ratio farthest from 1
    worst = min(range(len(groups)), key=lambda k: (shares[k], -abs(group_ratios[k] - 1.0)))
    v1 = np.abs(rate) <= V1_MAX_YAW_RATE + 1e-9
    paths = _in_start_frame(trace.position[start:], trace.position[start, :, :2], trace.yaw[start])
    after_turn = completed & (np.arange(len(paths))[:, None] > done_index - start)
    paths[after_turn] = np.nan  # a robot is drawn until its turn is complete
    left, right = rate > 0, rate < 0
    first_robot = [g.start for g in groups_idx]
    return ANGULAR_SPEED.result(
        definitions=(f"{len(rates_arr)} groups of {envs_per_rate} robots, one yaw-rate command each "
                     f"({', '.join(f'{r:+g}' for r in rates_arr)} rad/s; + is a left turn), forward command "
                     f"{forward_speed:g} m/s, {max_turn_s:.1f} s for every group. t: first time the heading (unwrapped "
                     "yaw of the trunk) has changed by 2*pi in the commanded direction from the heading at the first "
                     "turning command; the turn is *completed* only if the robot never falls in the whole record (a turn "
                     "that ends in a fall is not completed). A robot that completes turns at 2*pi/t; one that stalls, falls or turns the wrong way turns at its net heading "
                     f"change in the commanded direction (0 if negative, up to its fall) / {max_turn_s:.1f} s, which is "
                     "below 2*pi over that time: every robot counts, none drops out. Ratio: that rate / |command|. A group "
                     f"meets the target with a completed share >= {YAW_COMPLETED_TARGET:g} and a median ratio within "
                     f"{lo:g}-{hi:g}; yaw_ratio_median_left / _right: medians over all robots of the left / right turns. "
                     "The v1 figures (ratio_to_command_median, ratio_left/right_turns_median, completed, wrong_direction, "
                     f"fallen) keep their earlier definition: groups up to {V1_MAX_YAW_RATE:g} rad/s, ratios of "
                     "completed turns only. Wrong direction: the net heading change (to the end, or to a fall) opposes "
                     f"the command by more than {WRONG_TURN_MIN_RAD:g} rad."),
        summary={
            "ratio_to_command_median": _median(ratio[v1]), "ratio_left_turns_median": _median(ratio[left & v1]),
            "ratio_right_turns_median": _median(ratio[right & v1]), "completed": _fraction(completed[v1]),
            "wrong_direction": _fraction(wrong[v1]), "fallen": _fraction(~trace.survived[v1]),
            "yaw_completed_share_min": float(shares.min()),
            "yaw_ratio_median_left": _median(ratio_all[left]), "yaw_ratio_median_right": _median(ratio_all[right]),
            "yaw_ratio_group_median_min": float(np.nanmin(group_ratios)) if np.isfinite(group_ratios).any() else math.nan,
            "yaw_ratio_group_median_max": float(np.nanmax(group_ratios)) if np.isfinite(group_ratios).any() else math.nan,
            "yaw_groups_met": int(sum(g["met"] for g in groups)), "yaw_groups": len(groups),
            "yaw_worst_group_radps": float(rates_arr[worst]), "yaw_fallen": _fraction(~trace.survived),
        },
        groups=groups,
        series={"rates_radps": rates_arr, "mean_rate_radps": mean_rate.reshape(len(rates_arr), envs_per_rate),
                "achieved_rate_radps": achieved.reshape(len(rates_arr), envs_per_rate),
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
        stalled = np.where(np.isnan(s["mean_rate_radps"][k]), s["achieved_rate_radps"][k], np.nan)
        a.scatter(np.full(stalled.shape, abs(rate)), stalled, color="C0" if rate > 0 else "C3", s=18, marker="x",
                  label="not completed (rate achieved)")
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
    b.legend(fontsize=6, ncol=2)
    return _save(fig, out_dir, r.name)


ANGULAR_SPEED = Experiment(
    name="angular_speed", title="Fig. 1B: angular speed tracking",
    paper=("Eight groups of yaw-rate commands (up to 2 rad/s, both directions) at a forward command of 1 m/s; the "
           "time t of a 360-degree turn gives the mean angular speed 2*pi/t, which tracks the command well."),
    easier=("The heading is the simulator's exact trunk yaw; the paper timed the turns on video. Harder here: the "
            "groups go on to the training range's 3.14 rad/s, and a robot that stalls or falls counts as not "
            "completed (with the rate it achieved) instead of dropping out of the median."),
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
    xy_error, wz_error = tracking_errors(trace.lin_vel[measured], trace.ang_vel[measured], trace.alive[measured], command)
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
                     "body-frame velocity over the measured samples, a fallen robot's samples after its fall counting "
                     "as standing still (error |c_xy|: a robot that falls early does not drop out of the error), "
                     "averaged over robots; wz error likewise. Fall rate: share of robots that fell."),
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


# ============================================================================ command grid (the worst command)
GRID_POINTS = 5  # per command axis: 5 x 5 x 5 cells over the training ranges (vx x vy x wz)
GRID_ROBOTS_PER_CELL = 8  # per cell and start: 8 x 125 x 2 = 2,000 robots in one batch
GRID_STARTS = ("rest", "walking")  # walking: at WALK_START_MPS forward for walk_s before the switch
GRID_WALK_S = 1.0
GRID_HOLD_S = 4.0  # s at the cell's command
GRID_ACCELERATE_S = 1.0  # after the switch, excluded from the tracking error
GRID_FALL_TARGET = 0.05  # no cell with more falls than this
GRID_ERROR_TARGET = 0.5  # m/s; no cell with a larger mean |v_xy - c_xy| (proposed: 2x the omnidirectional mean)
# rad/s; no cell with a larger mean |w_z - c_wz|: the yaw half of the command is gated too (a robot that
# ignores yaw errs by |c_wz|, up to 3.14 in the grid's outer cells); the xy bound's number, in rad/s
GRID_WZ_ERROR_TARGET = 0.5


def _cell_name(start: str, command: np.ndarray) -> str:
    vx, vy, wz = (float(x) for x in command)
    return f"{start}: vx {vx:+.3g}, vy {vy:+.3g}, wz {wz:+.3g}"


def command_grid(controller: Controller, env_cfg: EnvConfig, seed: int = 0, *,
                 envs_per_cell: int = GRID_ROBOTS_PER_CELL, points: int = GRID_POINTS,
                 starts: Sequence[str] = GRID_STARTS, walk_speed: float = WALK_START_MPS, walk_s: float = GRID_WALK_S,
                 hold_s: float = GRID_HOLD_S, accelerate_s: float = GRID_ACCELERATE_S,
                 settle_s: float = SETTLE_S) -> ExperimentResult:
    """Every command of a `points`^3 grid over the training ranges, from rest and from walking
    (`walk_speed` forward, then the switch): the fall rate and tracking error of each cell,
    and the worst cell. All robots in one batch."""
    starts = tuple(starts)
    if unknown := [s for s in starts if s not in GRID_STARTS]:
        raise ValueError(f"unknown grid start(s) {unknown}; choose from {GRID_STARTS}")
    if points < 1 or envs_per_cell < 1:
        raise ValueError(f"points and envs_per_cell must be at least 1, got {points}, {envs_per_cell}")
    c = env_cfg.commands
    axes = [np.linspace(lo, hi, points) for lo, hi in (c.vx, c.vy, c.wz)]
    cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)  # (C, 3), wz fastest
    num_cells, num_starts = len(cells), len(starts)
    command = np.tile(np.repeat(cells, envs_per_cell, axis=0), (num_starts, 1))  # robot order: start, cell, robot
    walking = np.repeat(np.array([s == "walking" for s in starts]), num_cells * envs_per_cell)
    before = np.zeros_like(command)
    before[walking, 0] = walk_speed
    trace, switch = _switch_command_trace(controller, env_cfg, seed, before, command, before_s=walk_s,
                                          duration_s=hold_s, settle_s=settle_s)
    measured = slice(switch + int(round(accelerate_s / trace.dt)), trace.steps)
    xy_error, wz_error = tracking_errors(trace.lin_vel[measured], trace.ang_vel[measured], trace.alive[measured],
                                         command)  # (N,) each
    fell = ~trace.survived  # falls from the first step on: a walking start that falls before the switch counts

    shape = (num_starts, num_cells, envs_per_cell)
    falls = fell.reshape(shape).sum(axis=2)
    fall_rate = falls / envs_per_cell  # (S, C)
    cell_xy = xy_error.reshape(shape).mean(axis=2)
    cell_wz = wz_error.reshape(shape).mean(axis=2)
    groups = []
    for s, start in enumerate(starts):
        for k, cell in enumerate(cells):
            groups.append({"start": start, "vx_mps": float(cell[0]), "vy_mps": float(cell[1]), "wz_radps": float(cell[2]),
                           "fall_rate": float(fall_rate[s, k]),
                           "fall_rate_upper95": wilson_interval(int(falls[s, k]), envs_per_cell)[1],
                           "xy_error_mps": float(cell_xy[s, k]), "wz_error_radps": float(cell_wz[s, k])})
    # the worst cell: the most falls, then the largest tracking error
    order = np.lexsort((-cell_xy.ravel(), -fall_rate.ravel()))
    worst = np.unravel_index(order[0], fall_rate.shape)
    worst_tracking = np.unravel_index(int(np.argmax(cell_xy)), cell_xy.shape)
    pooled_falls, robots = int(fell.sum()), int(fell.size)
    summary = {
        "grid_worst_fall_rate": float(fall_rate[worst]),
        "grid_worst_cell": _cell_name(starts[worst[0]], cells[worst[1]]),
        "grid_worst_tracking_error_mps": float(cell_xy[worst_tracking]),
        "grid_worst_tracking_cell": _cell_name(starts[worst_tracking[0]], cells[worst_tracking[1]]),
        "grid_worst_wz_error_radps": float(cell_wz.max()),
        "grid_cells_over_5pct_falls": int((fall_rate > GRID_FALL_TARGET).sum()), "grid_cells": int(fall_rate.size),
        "grid_fall_rate": pooled_falls / robots, "grid_fall_rate_upper95": wilson_interval(pooled_falls, robots)[1],
        "grid_tracking_error_mean_mps": float(cell_xy.mean()),
        **{f"grid_worst_fall_rate_{start}": float(fall_rate[s].max()) for s, start in enumerate(starts)},
        "grid_robots_per_cell": envs_per_cell,
        "grid_targets_met": bool(fall_rate.max() <= GRID_FALL_TARGET and cell_xy.max() <= GRID_ERROR_TARGET
                                 and cell_wz.max() <= GRID_WZ_ERROR_TARGET),
    }
    zero_of_n = wilson_interval(0, envs_per_cell)[1]
    detect = lambda p: 1 - (1 - p) ** envs_per_cell  # noqa: E731  (chance that a cell at fall rate p shows a fall)
    worst_robot = int(np.ravel_multi_index((worst[0], worst[1], 0), shape))
    return COMMAND_GRID.result(
        paper=COMMAND_GRID.paper.format(c=c),
        definitions=(f"{points} x {points} x {points} commands, evenly spaced over the training ranges (vx, vy "
                     f"{', '.join(f'{x:+.3g}' for x in axes[0])} m/s / {', '.join(f'{x:+.3g}' for x in axes[1])} m/s, "
                     f"wz {', '.join(f'{x:+.3g}' for x in axes[2])} rad/s), {envs_per_cell} robots per command and "
                     f"start ({robots} robots). Starts: {' and '.join(starts)}; all settle {settle_s:g} s at zero "
                     f"command, then for {walk_s:g} s the walking robots get {walk_speed:g} m/s forward while the "
                     f"others stand, then every robot gets its cell's command for {hold_s:g} s. Fall rate: share of a "
                     "cell's robots that fell at any time (a walking start that falls before the switch counts). "
                     f"Tracking error: mean |v_xy - c_xy| (body frame) over the last {hold_s - accelerate_s:g} s, a "
                     "fallen robot's samples after its fall counting as standing still (error |c_xy|), averaged over "
                     "the cell's robots; wz error likewise. The worst cell has the most falls, then the largest error. "
                     f"Targets: no cell above {GRID_FALL_TARGET:.0%} falls, no cell above {GRID_ERROR_TARGET:g} m/s "
                     f"and no cell above {GRID_WZ_ERROR_TARGET:g} rad/s (grid_targets_met). Resolution: with {envs_per_cell} robots a cell reads in steps of "
                     f"1/{envs_per_cell}, so above {GRID_FALL_TARGET:.0%} means any fall in the cell; a cell that truly "
                     f"falls 5% / 10% / 25% of the time shows a fall with probability {detect(0.05):.0%} / "
                     f"{detect(0.1):.0%} / {detect(0.25):.0%}, no fall in {envs_per_cell} bounds a cell below "
                     f"{zero_of_n:.0%} (Wilson 95%, fall_rate_upper95), and the pooled rate over {robots} robots "
                     f"resolves {wilson_interval(0, robots)[1]:.2%} (grid_fall_rate_upper95 with no fall)."),
        summary=summary,
        groups=groups,
        series={"axes_vx": axes[0], "axes_vy": axes[1], "axes_wz": axes[2], "starts": np.array(starts),
                "fall_rate": fall_rate.reshape(num_starts, points, points, points),
                "xy_error_mps": cell_xy.reshape(num_starts, points, points, points)},
        episodes=[trace.episode(worst_robot, "command_grid/worst_cell")],
    )


def plot_command_grid(r: ExperimentResult, out_dir: Path) -> Path:
    """Per start, the worst over wz of each (vx, vy): the fall rate, then the tracking error."""
    s = r.series
    starts = list(s["starts"])
    fig, axes = _figure(2 * len(starts))
    vx, vy = s["axes_vx"], s["axes_vy"]
    panels = [(s["fall_rate"], "fall rate", GRID_FALL_TARGET, 1.0), (s["xy_error_mps"], "|v_xy - c_xy| (m/s)",
                                                                      GRID_ERROR_TARGET, None)]
    k = 0
    for values, label, target, top in panels:
        for i, start in enumerate(starts):
            ax = axes[k]
            k += 1
            worst = values[i].max(axis=2)  # (vx, vy)
            vmax = top or max(float(worst.max()), 1e-6)
            image = ax.imshow(worst.T, origin="lower", cmap="magma_r", vmin=0.0, vmax=vmax, aspect="auto")
            for a in range(len(vx)):
                for b in range(len(vy)):  # over the target: marked with *
                    ax.text(a, b, f"{worst[a, b]:.2g}{'*' if worst[a, b] > target else ''}", ha="center",
                            va="center", fontsize=7, color="white" if worst[a, b] > 0.5 * vmax else "black")
            ax.set_xticks(range(len(vx)), [f"{x:+.3g}" for x in vx])
            ax.set_yticks(range(len(vy)), [f"{y:+.3g}" for y in vy])
            fig.colorbar(image, ax=ax, shrink=0.8)
            ax.grid(False)
            ax.set(xlabel="vx command (m/s)", ylabel="vy command (m/s)", title=f"{label}, from {start} (worst over wz)")
    return _save(fig, out_dir, r.name)


COMMAND_GRID = Experiment(
    name="command_grid", title="The worst command: a grid over the training command ranges, from rest and walking",
    # a template: the run fills in the training command ranges (c = env_cfg.commands)
    paper=("Not an experiment of the paper, which trains on commands drawn uniformly from vx, vy in [{c.vx[0]:g}, "
           "{c.vx[1]:g}] m/s and wz in [{c.wz[0]:g}, {c.wz[1]:g}] rad/s and shows selected commands (Fig. 1); "
           "here every corner and edge of those ranges is tried, and the worst command is reported, not the average."),
    easier=("The nominal model on flat ground, with at most one command switch per robot; the robots per cell "
            "resolve a cell's fall rate coarsely (see the definitions), the pooled rate finely."),
    run=command_grid, plot=plot_command_grid,
)
