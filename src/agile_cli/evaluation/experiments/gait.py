"""The gait: Fig. 2 (foot trajectories and stepping frequency) and Movie S6 (energy,
ground impacts and cadence)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agile_cli.env.config import EnvConfig
from agile_cli.control.batched import Controller
from agile_cli.evaluation.experiments.protocol import SETTLE_S, forward_commands, settle_at_zero
from agile_cli.evaluation.experiments.result import (
    Experiment, ExperimentResult, finite_median, fraction_true, group_slices,
)
from agile_cli.evaluation.plots import new_figure, note_if_empty, save_figure
from agile_cli.evaluation.rollout import Rollout
from agile_cli.evaluation.signals import stepping_frequency, touchdown_speeds
from agile_cli.robot.layout import LEGS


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
    settle_at_zero(rollout, settle_s)
    rollout.set_command(forward_commands(np.repeat(speeds, envs_per_speed), n))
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
    groups_idx = group_slices(len(speeds), envs_per_speed)
    groups = [
        {"command_mps": s, "measured_mps": finite_median(measured[g]), "stepping_frequency_hz": finite_median(frequency[g]),
         "stride_length_m": finite_median(stride[g]), "fallen": fraction_true(~trace.survived[g])}
        for s, g in zip(speeds, groups_idx)
    ]
    series: dict[str, np.ndarray] = {
        "speeds_mps": np.asarray(speeds), "frequency_hz": frequency.reshape(len(speeds), envs_per_speed),
        "measured_mps": measured.reshape(len(speeds), envs_per_speed), "trajectory_speeds_mps": np.asarray(trajectory_speeds, float),
    }
    summary: dict[str, Any] = {"fallen": fraction_true(~trace.survived)}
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
        summary[f"{label}_stepping_frequency_hz"] = finite_median(frequency[g])
        episodes.append(trace.episode(robot, f"foot_trajectories/{label}_speed"))
    return FOOT_TRAJECTORIES.result(
        definitions=(f"{envs_per_speed} robots per forward command, {duration_s:g} s each, measured over the last "
                     f"{measure_s:g} s. Foot trajectories: foot positions in the trunk frame (x forward, z up) of one "
                     "surviving robot; step length and height: the range of x and z, averaged over the feet. Stepping "
                     "frequency: touchdowns per foot per second (see evaluation.signals); stride length: measured "
                     "speed / stepping frequency."),
        summary=summary, groups=groups, series=series, episodes=episodes,
    )


def plot_foot_trajectories(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, axes = new_figure(3)
    both = np.concatenate([s["feet_low_m"], s["feet_high_m"]])
    margin = 0.03  # m around the feet's reach, the same for both panels so they compare
    xlim = (both[..., 0].min() - margin, both[..., 0].max() + margin)
    zlim = (both[..., 2].min() - margin, both[..., 2].max() + margin)
    for ax, label in zip(axes[:2], ("low", "high")):
        feet = s[f"feet_{label}_m"]
        for j, leg in enumerate(LEGS):
            ax.plot(feet[:, j, 0], feet[:, j, 2], lw=0.8, marker=".", markersize=1, label=leg)
        ax.set(xlabel="x, trunk frame (m)", ylabel="z, trunk frame (m)", xlim=xlim, ylim=zlim,
               aspect="equal", title=f"{label} speed: {r.summary[f'{label}_speed_mps']:g} m/s")
        ax.legend(fontsize=7)
    c = axes[2]
    speeds = s["speeds_mps"]
    for k, v in enumerate(speeds):
        c.scatter(np.full(s["frequency_hz"].shape[1], v), s["frequency_hz"][k], color="C0", s=14)
    c.set(xlabel="forward command (m/s)", ylabel="stepping frequency (Hz)", title="touchdowns per foot per second")
    return save_figure(fig, out_dir, r.name)


FOOT_TRAJECTORIES = Experiment(
    name="foot_trajectories", title="Fig. 2: foot trajectories and stepping frequency",
    paper=("The gait frequency and the foot trajectories change naturally with the body speed: at high speed the "
           "feet sweep longer, higher loops in the body frame than at low speed."),
    easier="Feet positions come straight from the simulator; the paper's came from the real robot's kinematics.",
    run=foot_trajectories, plot=plot_foot_trajectories,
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
    settle = settle_at_zero(rollout, settle_s)
    rollout.set_command(forward_commands(np.concatenate([np.repeat(speeds, envs_per_speed), np.full(envs_per_speed, ramp_from)]), n))
    for k in range(rollout.steps_for(duration)):
        rollout.set_command(forward_commands(ramp_from * max(0.0, 1.0 - k * rollout.dt / ramp_s), envs_per_speed), ramp)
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
    groups_idx = group_slices(len(speeds), envs_per_speed)
    groups = [
        {"command_mps": s, "torque_sum_nm": finite_median(torque[g]), "touchdown_speed_mps": finite_median(impact[g]),
         "stepping_frequency_hz": finite_median(frequency[g]), "fallen": fraction_true(~survived[g])}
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
        ramp_frequency[w] = finite_median(np.where(alive, f, np.nan))
        ramp_torque[w] = finite_median(np.where(alive, trace.torque_sum[a:b, ramp_idx].mean(axis=0), np.nan))
    by_speed = {row["command_mps"]: row for row in groups}
    lo, hi = min(speeds), max(speeds)
    return ENERGY.result(
        definitions=(f"{envs_per_speed} robots per constant forward command, measured over the last {measure_s:g} s of "
                     f"{duration:g} s; {envs_per_speed} more robots follow a command falling linearly from {ramp_from:g} "
                     f"m/s to 0 over {ramp_s:g} s, then {hold_s:g} s at 0, analysed in {window_s:g} s windows. Torque: "
                     "sum over the 12 joints of |tau| (N*m), averaged over time (the paper's energy term). Touchdown "
                     "speed: downward foot speed just before a touchdown (impact-noise proxy). Stepping frequency: "
                     "touchdowns per foot per second."),
        summary={
            f"torque_sum_at_{lo:g}_mps_nm": by_speed[lo]["torque_sum_nm"], f"torque_sum_at_{hi:g}_mps_nm": by_speed[hi]["torque_sum_nm"],
            f"stepping_frequency_at_{lo:g}_mps_hz": by_speed[lo]["stepping_frequency_hz"],
            f"stepping_frequency_at_{hi:g}_mps_hz": by_speed[hi]["stepping_frequency_hz"],
            "ramp_first_window_frequency_hz": float(ramp_frequency[0]) if windows else math.nan,
            "ramp_last_window_frequency_hz": float(ramp_frequency[-1]) if windows else math.nan,
            "fallen": fraction_true(~survived),
        },
        groups=groups,
        series={"speeds_mps": np.asarray(speeds), "torque_sum_nm": torque[:n_const].reshape(len(speeds), envs_per_speed),
                "touchdown_speed_mps": impact[:n_const].reshape(len(speeds), envs_per_speed),
                "frequency_hz": frequency[:n_const].reshape(len(speeds), envs_per_speed),
                "ramp_time_s": (np.arange(windows) + 0.5) * window_s, "ramp_command_mps": ramp_command,
                "ramp_frequency_hz": ramp_frequency, "ramp_torque_nm": ramp_torque},
        episodes=[trace.episode(int(ramp_idx[0]), "energy/ramp_down")],
    )


def plot_energy(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b, c) = new_figure(3)
    speeds = s["speeds_mps"]
    for ax, key, ylabel in ((a, "torque_sum_nm", "sum of |joint torque| (N*m)"),
                            (b, "touchdown_speed_mps", "foot touchdown speed (m/s)")):
        for k, v in enumerate(speeds):
            ax.scatter(np.full(s[key].shape[1], v), s[key][k], color="C0", s=14)
        ax.set(xlabel="forward command (m/s)", ylabel=ylabel)
    note_if_empty(b, s["touchdown_speed_mps"], "no touchdowns")
    a.set(title="energy proxy")
    b.set(title="ground-impact proxy")
    c.plot(s["ramp_time_s"], s["ramp_frequency_hz"], "o-", color="C0", label="stepping frequency (Hz)")
    c.plot(s["ramp_time_s"], s["ramp_command_mps"], "s--", color="k", label="command (m/s)")
    c.set(xlabel="time since ramp start (s)", title="cadence as the command goes to 0")
    c.legend(fontsize=8)
    return save_figure(fig, out_dir, r.name)


ENERGY = Experiment(
    name="energy", title="Movie S6: energy, ground impacts and cadence",
    paper=("An MPC controller steps at a high frequency even at zero commanded speed, which is noisy and wastes "
           "energy; the learned controller slows its cadence as the command is reduced, lowering energy use and "
           "ground-contact noise."),
    easier=("Torque stands in for electrical energy and the feet's touchdown speed for the measured noise; there is "
            "no MPC baseline here to compare with."),
    run=energy_and_impacts, plot=plot_energy,
)
