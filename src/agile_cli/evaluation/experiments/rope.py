"""Movie S3: the rope-guided entertainment mode.

Entertainment mode: no remote command. The rope is a spring with slack, from the trunk
to a pull point that a person walks along a path; the robot's command input follows the
body velocity it feels (its velocity observation) and fades with time:
    c_xy <- ROPE_DECAY * c_xy + ROPE_GAIN * v_body_xy,   c_wz = 0,
clipped to the training command ranges. With ROPE_DECAY + ROPE_GAIN < 1 the command
shrinks by 2 % per control step while the body merely follows it (a time constant of
about 1 s), so without a pull the robot slows down to rest; a pull makes the body faster
than the command and the command grows in the pull's direction.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import OBS_LAYOUT
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, in_start_frame, settle_at_zero
from agile_cli.evaluation.experiments.recovery import RECOVERY_HOLD_S
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, finite_median, fraction_true, group_slices, masked_mean, nanmedian_rows,
)
from agile_cli.evaluation.plots import new_figure, save_figure
from agile_cli.evaluation.rollout import Rollout
from agile_cli.evaluation.signals import first_sustained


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
    settle = settle_at_zero(rollout, settle_s)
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
    mean_distance = masked_mean(distance[pulled], trace.alive[pulled], axis=0)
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
    groups_idx = group_slices(2 * len(ROPE_TURNS), envs_per_turn)
    survived = trace.survived
    followed = np.where(survived, follow, np.nan)
    modes = [("mode", name) for name, _ in ROPE_TURNS] + [("baseline (command 0)", name) for name, _ in ROPE_TURNS]
    groups = [
        {"mode": mode, "turn": name, "survived": fraction_true(survived[g]), "follow_ratio": finite_median(followed[g]),
         "mean_distance_m": finite_median(mean_distance[g]), "distance_at_release_m": finite_median(np.where(survived[g], distance[release, g], np.nan)),
         "peak_command_mps": finite_median(command_speed[:, g].max(axis=0)), "speed_last_second_mps": finite_median(final_speed[g]),
         "time_to_rest_s": finite_median(rest_s_after[g])}
        for (mode, name), g in zip(modes, groups_idx)
    ]
    on, off = finite_median(followed[adapt]), finite_median(followed[~adapt])
    follows = (np.isfinite(on) and np.isfinite(off) and on >= ROPE_FOLLOW_MIN and on - off >= ROPE_EARNED_MIN)
    groups_idx = groups_idx[:len(ROPE_TURNS)]  # the plots and episodes show the mode
    start = settle - 1
    frame = (trace.position[start, :, :2], trace.yaw[start])
    first_robot = [g.start for g in groups_idx]
    return ROPE.result(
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
        summary={
            "survived": fraction_true(survived[adapt]), "follow_ratio_median": on, "follow_ratio_baseline_median": off,
            "follow_ratio_earned_by_mode": on - off if np.isfinite(on) and np.isfinite(off) else math.nan,
            "follows_rope": bool(follows),
            "mean_distance_median_m": finite_median(mean_distance[adapt]), "speed_last_second_median_mps": finite_median(final_speed[adapt]),
            "time_to_rest_median_s": finite_median(rest_s_after[adapt]), "came_to_rest": fraction_true(np.isfinite(rest_s_after[adapt])),
        },
        groups=groups,
        series={"time_s": trace.time[start:] - trace.time[start], "release_s": np.array(pull_steps * trace.dt),
                "turns": np.array([name for name, _ in ROPE_TURNS]),
                "distance_median_m": np.stack([nanmedian_rows(np.where(trace.alive[start:, g], distance[start:, g], np.nan)) for g in groups_idx], 1),
                "speed_median_mps": np.stack([nanmedian_rows(np.where(trace.alive[start:, g], speed[start:, g], np.nan)) for g in groups_idx], 1),
                "command_median_mps": np.stack([nanmedian_rows(command_speed[start:, g]) for g in groups_idx], 1),
                "robot_paths_m": in_start_frame(trace.position[start:, first_robot], frame[0][first_robot], frame[1][first_robot]).transpose(1, 0, 2),
                "pull_paths_m": in_start_frame(pull_path[start:, first_robot], frame[0][first_robot], frame[1][first_robot]).transpose(1, 0, 2)},
        episodes=[trace.episode(r, f"rope/{name}_turn", markers={"pull_point": pull_path}) for r, (name, _) in zip(first_robot, ROPE_TURNS)],
    )


def plot_rope(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = new_figure(2)
    for k, turn in enumerate(s["turns"]):
        robot, pull = s["robot_paths_m"][k], s["pull_paths_m"][k]
        a.plot(robot[:, 0], robot[:, 1], color=f"C{k}", label=f"trunk ({turn} turn)")
        a.plot(pull[:, 0], pull[:, 1], color=f"C{k}", ls="--", label=f"pull point ({turn} turn)")
    a.set(xlabel="x along start heading (m)", ylabel="y (m)", title="following the rope", aspect="equal", adjustable="datalim")
    a.legend(fontsize=7)
    for k, turn in enumerate(s["turns"]):
        b.plot(s["time_s"], s["distance_median_m"][:, k], color=f"C{k}", label=f"distance to pull point ({turn})")
        b.plot(s["time_s"], s["speed_median_mps"][:, k], color=f"C{k}", ls=":", label=f"speed, m/s ({turn})")
    b.axvline(float(s["release_s"]), color="k", lw=1, ls="--", label="release")
    b.set(xlabel="time (s)", ylabel="m  or  m/s", title="distance and speed (median)")
    b.legend(fontsize=7)
    return save_figure(fig, out_dir, r.name)


ROPE = Experiment(
    name="rope", title="Movie S3: rope-guided entertainment mode",
    paper=("Without remote commands a person guides the robot with a rope: the pull changes the body velocity, the "
           "command input follows it so the robot walks where it is pulled, and the command decays with time so "
           "the robot comes to rest when the rope goes slack."),
    easier="The rope is an ideal horizontal spring at the trunk's centre of mass; the paper's was held by a person.",
    run=rope_guidance, plot=plot_rope,
)
