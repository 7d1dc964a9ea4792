"""Fig. 1A: linear speed tracking, a forward command stepped up to 5.5 m/s; the top speed of the
median robot and the falls of the ramp. Fig. 1B is turning.py's; omnidirectional tracking and
the command grid are tracking.py's."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, forward_commands, settle_at_zero
from agile_cli.evaluation.experiments.result import (
    Target,
    Experiment, ExperimentResult, finite_mean, finite_median, fraction_true, masked_mean, masked_std,
)
from agile_cli.evaluation.plots import draw_identity, new_figure, note_if_empty, save_figure
from agile_cli.evaluation.rollout import Rollout, Trace
from agile_cli.robot.layout import LEGS


LINEAR_SPEED_STEPS = (1.0, 2.0, 3.0, 4.0, 5.0, 5.5)  # m/s, one per second (paper)
LINEAR_STAGE_S = 1.0
TRACKED_TOLERANCE = 0.2  # |mean speed - command| <= 20 % of the command
LEG_CONTACT_DISTANCE = 0.0  # m; front and rear leg capsules of one side this close = a leg collision
FOOT_CLEARANCE = 0.05  # m; front and rear feet of one side closer than this = feet too close (second metric)
KNEE_SHARE_UP_TO_MPS = 2.0  # the knee-contact share counts the stages up to this speed
TOP_SPEED_ROBOTS = 32  # the top speed is a median over robots: one robot cannot carry it
TOP_SPEED_WINDOW_S = 1.0  # top speed of a robot: its best window of this length (mean forward speed)
# What the benches judge it by. The median robot's fastest stage, a robot that fell anywhere in
# the ramp scoring 0 (issue 31; was the best of 32 robots, falls ignored).
FASTEST_TARGET = Target("linear_speed", "fastest_measured_speed_median_mps", low=4.7)
LINEAR_FALL_TARGET = Target("linear_speed", "fallen", high=0.05, set="skills")  # 32 robots: at most 1 falls
LINEAR_SPEED_TARGETS = (
    FASTEST_TARGET,
    Target("linear_speed", "highest_tracked_command_median_mps", low=4.0),
    Target("linear_speed", "knee_contact_step_share_up_to_2_mps", high=0.02),
    Target("linear_speed", "top_speed_median_best_1s_mps", low=4.7, set="skills"),
    LINEAR_FALL_TARGET,
)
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
    settle = settle_at_zero(rollout, settle_s)
    stage = rollout.steps_for(stage_s)
    for speed in speeds:
        rollout.set_command(forward_commands(speed, envs))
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
        {"command_mps": speed, "measured_mps": finite_mean(stage_mean[k][valid[k]]), "tracked": fraction_true(tracked[k]),
         "fallen": fraction_true(~standing[k]), "leg_collision": fraction_true(standing[k] & ~valid[k]),
         "knee_ground_contact": fraction_true(knee[k])}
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
                     f"the share of robots that fell (target <= {LINEAR_FALL_TARGET.high:g}). Knee contact share: control steps with a thigh or calf on "
                     f"the ground / control steps alive, over the stages up to {KNEE_SHARE_UP_TO_MPS:g} m/s. Feet too "
                     f"close: a front foot within {FOOT_CLEARANCE * 100:g} cm of the rear foot on its side (a second, "
                     f"geometric indicator). Top speed of a robot: its highest mean forward speed over {window_s:g} s "
                     f"({window} control steps) of the ramp, counting only windows that end before its first leg "
                     "collision (0 if there is none, or if the robot fell: it counts, it does not drop out); "
                     f"top_speed_median_best_{window_s:g}s_mps is the median over all {envs} robots, _max the best "
                     "robot."),
        summary={
            "highest_tracked_command_median_mps": finite_median(highest), "highest_tracked_command_max_mps": float(highest.max()),
            "fastest_measured_speed_median_mps": finite_median(fastest), "fastest_measured_speed_max_mps": float(fastest.max()),
            "fallen": fraction_true(~trace.survived), "leg_collision": fraction_true(collide[settle:].any(axis=0)),
            "feet_too_close": fraction_true(feet_close[settle:].any(axis=0)),
            "knee_contact_step_share_up_to_2_mps": knee_share,
            f"top_speed_median_best_{window_s:g}s_mps": finite_median(best),
            f"top_speed_max_best_{window_s:g}s_mps": float(best.max()), "top_speed_robots": envs,
        },
        groups=groups,
        series={
            "time_s": trace.time[settle - 1:] - trace.time[settle - 1], "command_mps": trace.command[settle - 1:, 0, 0],
            "measured_mean_mps": masked_mean(vx, alive, axis=1)[settle - 1:],
            "measured_std_mps": masked_std(vx, alive)[settle - 1:],
            "stage_commands_mps": np.asarray(speeds), "stage_mean_mps": stage_mean, "highest_tracked_mps": highest,
            "best_window_mps": best,
        },
        episodes=[trace.episode(0, "linear_speed/robot0")],
    )


def plot_linear_speed(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = new_figure(2)
    a.step(s["time_s"], s["command_mps"], where="post", color="k", label="command")
    mean, std = s["measured_mean_mps"], s["measured_std_mps"]
    a.plot(s["time_s"], mean, color="C0", label="measured (mean of standing robots)")
    a.fill_between(s["time_s"], mean - std, mean + std, color="C0", alpha=0.25)
    a.set(xlabel="time since first command (s)", ylabel="forward speed (m/s)", title="commanded vs measured")
    a.legend(fontsize=8)
    commands = s["stage_commands_mps"]
    for k, c in enumerate(commands):
        b.scatter(np.full(s["stage_mean_mps"].shape[1], c), s["stage_mean_mps"][k], color="C0", s=12)
    draw_identity(b, commands)
    note_if_empty(b, s["stage_mean_mps"], "no measurements")
    best = s["best_window_mps"]
    b.axhline(float(np.median(best)), color="C2", lw=1, label="top speed (median of best windows)")
    b.set(xlabel="command (m/s)", ylabel="mean speed, 2nd half of stage (m/s)",
          title=f"highest tracked {r.summary['highest_tracked_command_median_mps']:g} m/s, "
                f"top {np.median(best):.2f} m/s (medians)")
    b.legend(fontsize=8)
    return save_figure(fig, out_dir, r.name)


LINEAR_SPEED = Experiment(
    name="linear_speed", title="Fig. 1A: linear speed tracking",
    paper=("From standstill on a fixed heading the command starts at 1 m/s and rises by 1 m/s every second up to "
           "5.5 m/s; without front/rear leg collisions the robot exceeds 4.7 m/s (one robot, one run)."),
    easier=("No sensor noise, latency or model error, and a perfectly flat floor; the paper's robot ran on a real "
            "track with onboard estimation. Harder in one way: the top speed here is the median over robots of "
            "each one's best 1 s, so one lucky robot or one fast stage cannot carry it."),
    run=linear_speed_tracking, plot=plot_linear_speed, targets=LINEAR_SPEED_TARGETS,
)
