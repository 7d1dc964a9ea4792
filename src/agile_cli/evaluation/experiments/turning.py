"""Fig. 1B: angular speed tracking, turning on the spot and while walking, both directions, up
to the training range's 3.14 rad/s; completed turns and the ratio of the turn rate to the command.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, forward_commands, in_start_frame, settle_at_zero
from agile_cli.evaluation.experiments.result import (
    Target,
    Experiment, ExperimentResult, finite_median, fraction_true, group_slices,
)
from agile_cli.evaluation.plots import draw_identity, new_figure, note_if_empty, save_figure
from agile_cli.evaluation.rollout import Rollout
from agile_cli.evaluation.signals import net_yaw_change, turn_time


# rad/s, 12 groups, both turning directions, up to the training range's 3.14 (the paper's 8 groups reach 2)
YAW_RATES = (-3.14, -2.5, -2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0, 2.5, 3.14)
YAW_ROBOTS_PER_RATE = 10  # a completed share reads in steps of 0.1: 0.9 = at most one of ten fails
PAPER_SET_MAX_YAW_RATE = 2.0  # rad/s; the paper set's figures keep their groups: up to 2 rad/s, completed turns only
# A group of turns meets the target with a share of completed turns of at least ...
YAW_COMPLETED_TARGET = Target("angular_speed", "yaw_completed_share_min", low=0.9, set="skills")
# ... and its median ratio to the command in this band
YAW_RATIO_MIN_TARGET = Target("angular_speed", "yaw_ratio_group_median_min", low=0.8, set="skills")
YAW_RATIO_MAX_TARGET = Target("angular_speed", "yaw_ratio_group_median_max", high=1.2, set="skills")
ANGULAR_SPEED_TARGETS = (
    Target("angular_speed", "ratio_to_command_median", low=0.9, high=1.1),
    YAW_COMPLETED_TARGET, YAW_RATIO_MIN_TARGET, YAW_RATIO_MAX_TARGET,
)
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
    settle = settle_at_zero(rollout, settle_s)
    rollout.set_command(forward_commands(forward_speed, n, rate))
    for _ in range(rollout.steps_for(max_turn_s)):
        rollout.step()
    trace = rollout.trace()
    rollout.close()

    start = settle - 1  # trace index of the state at the first turning command
    turns = analyse_turns(trace.yaw[start:], trace.alive[start:], rate, trace.dt)
    completed, turn_s, wrong = turns["completed"], turns["turn_time_s"], turns["wrong_direction"]
    done_index = start + np.round(np.where(completed, turn_s, 0.0) / trace.dt).astype(int)
    mean_rate = 2 * np.pi / turn_s
    ratio = mean_rate / np.abs(rate)  # completed turns only (NaN otherwise): the paper set's figures
    achieved = turns["achieved_rate_radps"]  # every robot, see analyse_turns
    ratio_all = achieved / np.abs(rate)
    groups_idx = group_slices(len(rates_arr), envs_per_rate)
    lo, hi = YAW_RATIO_MIN_TARGET.low, YAW_RATIO_MAX_TARGET.high
    groups = []
    for r, g in zip(rates_arr, groups_idx):
        share, group_ratio = fraction_true(completed[g]), finite_median(ratio_all[g])
        groups.append({
            "command_radps": float(r), "turn": "left" if r > 0 else "right", "completed": share,
            "turn_time_s": finite_median(turn_s[g]), "mean_angular_speed_radps": finite_median(mean_rate[g]),
            "ratio_to_command": finite_median(ratio[g]), "ratio_all_robots": group_ratio,
            "wrong_direction": fraction_true(wrong[g]), "fallen": fraction_true(~trace.survived[g]),
            "met": bool(share >= YAW_COMPLETED_TARGET.low and lo <= group_ratio <= hi),
        })
    shares = np.array([g["completed"] for g in groups])
    group_ratios = np.array([g["ratio_all_robots"] for g in groups])
    # the worst group: the lowest completed share, then the median ratio farthest from 1
    worst = min(range(len(groups)), key=lambda k: (shares[k], -abs(group_ratios[k] - 1.0)))
    paper_set = np.abs(rate) <= PAPER_SET_MAX_YAW_RATE + 1e-9
    paths = in_start_frame(trace.position[start:], trace.position[start, :, :2], trace.yaw[start])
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
                     f"meets the target with a completed share >= {YAW_COMPLETED_TARGET.low:g} and a median ratio within "
                     f"{lo:g}-{hi:g}; yaw_ratio_median_left / _right: medians over all robots of the left / right turns. "
                     "The paper set's figures (ratio_to_command_median, ratio_left/right_turns_median, completed, wrong_direction, "
                     f"fallen) keep their earlier definition: groups up to {PAPER_SET_MAX_YAW_RATE:g} rad/s, ratios of "
                     "completed turns only. Wrong direction: the net heading change (to the end, or to a fall) opposes "
                     f"the command by more than {WRONG_TURN_MIN_RAD:g} rad."),
        summary={
            "ratio_to_command_median": finite_median(ratio[paper_set]), "ratio_left_turns_median": finite_median(ratio[left & paper_set]),
            "ratio_right_turns_median": finite_median(ratio[right & paper_set]), "completed": fraction_true(completed[paper_set]),
            "wrong_direction": fraction_true(wrong[paper_set]), "fallen": fraction_true(~trace.survived[paper_set]),
            "yaw_completed_share_min": float(shares.min()),
            "yaw_ratio_median_left": finite_median(ratio_all[left]), "yaw_ratio_median_right": finite_median(ratio_all[right]),
            "yaw_ratio_group_median_min": float(np.nanmin(group_ratios)) if np.isfinite(group_ratios).any() else math.nan,
            "yaw_ratio_group_median_max": float(np.nanmax(group_ratios)) if np.isfinite(group_ratios).any() else math.nan,
            "yaw_groups_met": int(sum(g["met"] for g in groups)), "yaw_groups": len(groups),
            "yaw_worst_group_radps": float(rates_arr[worst]), "yaw_fallen": fraction_true(~trace.survived),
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
    fig, (a, b) = new_figure(2)
    rates = s["rates_radps"]
    for k, rate in enumerate(rates):
        a.scatter(np.full(s["mean_rate_radps"].shape[1], abs(rate)), s["mean_rate_radps"][k],
                  color="C0" if rate > 0 else "C3", s=14, label=("left turns" if rate > 0 else "right turns"))
        stalled = np.where(np.isnan(s["mean_rate_radps"][k]), s["achieved_rate_radps"][k], np.nan)
        a.scatter(np.full(stalled.shape, abs(rate)), stalled, color="C0" if rate > 0 else "C3", s=18, marker="x",
                  label="not completed (rate achieved)")
    draw_identity(a, np.abs(rates))
    note_if_empty(a, s["mean_rate_radps"], "no robot completed a 360-degree turn")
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
    return save_figure(fig, out_dir, r.name)


ANGULAR_SPEED = Experiment(
    name="angular_speed", title="Fig. 1B: angular speed tracking",
    paper=("Eight groups of yaw-rate commands (up to 2 rad/s, both directions) at a forward command of 1 m/s; the "
           "time t of a 360-degree turn gives the mean angular speed 2*pi/t, which tracks the command well."),
    easier=("The heading is the simulator's exact trunk yaw; the paper timed the turns on video. Harder here: the "
            "groups go on to the training range's 3.14 rad/s, and a robot that stalls or falls counts as not "
            "completed (with the rate it achieved) instead of dropping out of the median."),
    run=angular_speed_tracking, plot=plot_angular_speed, targets=ANGULAR_SPEED_TARGETS,
)
