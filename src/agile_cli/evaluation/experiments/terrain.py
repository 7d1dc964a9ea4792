"""Terrains: Movie S5 (slippery floor, outdoor ground) and terrains never seen in training."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.env.terrain import EVALUATION_TERRAINS, TRAINING_TERRAINS
from agile_cli.evaluation.controllers import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, _commands, _constant_command_trace, _in_start_frame
from agile_cli.evaluation.experiments.result import Experiment, ExperimentResult, _fraction, _masked_mean, _mean, _median
from agile_cli.evaluation.plots import _figure, _save
from agile_cli.evaluation.signals import slip_speed, stepping_frequency


TERRAIN_SET: tuple[str, ...] = TRAINING_TERRAINS + EVALUATION_TERRAINS  # the training terrains as the reference
TERRAIN_SPEED = 1.0  # m/s forward command
TERRAIN_DURATION_S = 8.0
TERRAIN_ACCELERATE_S = 1.0  # excluded from the tracking error: the robot is still speeding up
# Robots per terrain: survival reads in steps of 1/32 = 0.03, fine enough for the 0.95 target
# of the training terrains (with 8 robots a single fall reads 0.875).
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
    return TERRAINS.result(
        definitions=(f"{envs_per_terrain} robots per terrain, forward command {speed:g} m/s for {duration_s:g} s; the "
                     f"first {accelerate_s:g} s after the command are excluded. Tracking error: mean |v_xy - c_xy| of "
                     "the body-frame velocity over samples before any fall; vx error: mean |v_x - c_x|. Distance: "
                     "forward progress along the starting heading (survivors). Foot slip: mean horizontal speed of the "
                     "feet while in contact. flat, slopes and steps are the training terrains (a curriculum policy "
                     f"has seen them); {', '.join(EVALUATION_TERRAINS)} were never seen in training."),
        summary=summary, groups=groups,
        series={"time_s": time if time is not None else np.zeros(0), "terrains": np.array(list(terrains)),
                "mean_vx_mps": np.stack(mean_vx, axis=1) if mean_vx else np.zeros((0, 0)), "command_mps": np.array(speed)},
        episodes=episodes,
    )


def plot_terrains(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    names = [row["terrain"] for row in r.groups]
    x = np.arange(len(names))
    survived = [row["survived"] for row in r.groups]
    error = [np.nan if row["tracking_error_mps"] is None else row["tracking_error_mps"] for row in r.groups]
    a.bar(x - 0.2, survived, width=0.4, label="survival rate")
    a.bar(x + 0.2, error, width=0.4, label="tracking error (m/s)")
    a.set_xticks(x, names, rotation=30)
    a.set(title=f"forward command {float(s['command_mps']):g} m/s")
    a.legend(fontsize=8)
    for k, name in enumerate(s["terrains"]):
        b.plot(s["time_s"], s["mean_vx_mps"][:, k], lw=1, label=str(name))
    b.axhline(float(s["command_mps"]), color="k", lw=1, ls="--")
    b.set(xlabel="time since command (s)", ylabel="forward speed (m/s), mean of standing robots", title="speed per terrain")
    b.legend(fontsize=7)
    return _save(fig, out_dir, r.name)


TERRAINS = Experiment(
    name="terrains", title="Movie S5 and unseen terrains: slippery floor, rough, soft, tiles, 20-degree slopes",
    paper=("On a wet, slippery floor the controller adjusts cadence and footfalls when a foot slips and crosses "
           "with stability where an MPC controller falls; outdoors it traverses mud, grass, gravel and slopes "
           "under 20 degrees never seen in training."),
    easier=("Mud, grass and gravel are approximated by a soft contact, low-friction tiles and 10 cm stones with "
            "tops within +-2 cm; the paper's outdoor ground was real and varied."),
    run=terrain_traversal, plot=plot_terrains,
)
