"""PNG figures of the evaluation suite, one file per experiment (`<experiment>.png`).

Each plotter reads an `ExperimentResult`'s `series` and draws the paper's figure for it.
Figures are built with matplotlib's object API (`matplotlib.figure.Figure`, Agg canvas),
so no display and no global pyplot state are involved.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from agile_cli.evaluation.experiments import ExperimentResult
from agile_cli.robot.layout import LEGS

DPI = 110
PANEL = (4.6, 3.4)  # inches per panel


def _figure(panels: int) -> tuple[Figure, list]:
    fig = Figure(figsize=(PANEL[0] * panels, PANEL[1]), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig, list(axes)


def _save(fig: Figure, out_dir: Path, name: str) -> Path:
    path = Path(out_dir) / f"{name}.png"
    fig.savefig(path)
    return path


def _note_if_empty(ax, values: np.ndarray, note: str) -> None:
    """Say so on the panel when there is nothing to draw (e.g. no robot completed a turn)."""
    if not np.isfinite(values).any():
        ax.text(0.5, 0.5, note, transform=ax.transAxes, ha="center", va="center", color="grey")


def _identity(ax, values: np.ndarray) -> None:
    top = float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 1.0
    ax.plot([0, top], [0, top], color="grey", lw=1, ls="--", label="ideal")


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


def plot_foot_trajectories(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, axes = _figure(3)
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
    return _save(fig, out_dir, r.name)


def plot_disturbance(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["tilt_median_deg"][:, k], lw=1, label=str(label))
        b.plot(s["time_s"], s["speed_median_mps"][:, k], lw=1, label=str(label))
    a.set(xlabel="time since disturbance (s)", ylabel="tilt (deg), median of standing robots", title="attitude")
    b.set(xlabel="time since disturbance (s)", ylabel="horizontal speed (m/s)", title="trunk speed")
    a.legend(fontsize=7)
    return _save(fig, out_dir, r.name)


def plot_drop(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
    per_case = s["height_m"].shape[1] // max(len(s["case_labels"]), 1)
    for k, label in enumerate(s["case_labels"]):
        a.plot(s["time_s"], s["height_m"][:, k * per_case], color=f"C{k}", lw=1, label=str(label))
        b.plot(s["time_s"], s["forward_median_mps"][:, k], color=f"C{k}", lw=1, label=str(label))
    for ax in (a, b):
        ax.axvline(float(s["release_s"]), color="k", lw=1, ls="--")
    a.set(xlabel="time since the walk began (s)", ylabel="trunk height (m), first robot", title="lift, hold, drop")
    b.set(xlabel="time since the walk began (s)", ylabel="forward speed (m/s), median", title="walking on after landing")
    a.legend(fontsize=7)
    return _save(fig, out_dir, r.name)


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


def plot_energy(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b, c) = _figure(3)
    speeds = s["speeds_mps"]
    for ax, key, ylabel in ((a, "torque_sum_nm", "sum of |joint torque| (N*m)"),
                            (b, "touchdown_speed_mps", "foot touchdown speed (m/s)")):
        for k, v in enumerate(speeds):
            ax.scatter(np.full(s[key].shape[1], v), s[key][k], color="C0", s=14)
        ax.set(xlabel="forward command (m/s)", ylabel=ylabel)
    _note_if_empty(b, s["touchdown_speed_mps"], "no touchdowns")
    a.set(title="energy proxy")
    b.set(title="ground-impact proxy")
    c.plot(s["ramp_time_s"], s["ramp_frequency_hz"], "o-", color="C0", label="stepping frequency (Hz)")
    c.plot(s["ramp_time_s"], s["ramp_command_mps"], "s--", color="k", label="command (m/s)")
    c.set(xlabel="time since ramp start (s)", title="cadence as the command goes to 0")
    c.legend(fontsize=8)
    return _save(fig, out_dir, r.name)


def plot_rope(r: ExperimentResult, out_dir: Path) -> Path:
    s = r.series
    fig, (a, b) = _figure(2)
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
    return _save(fig, out_dir, r.name)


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


PLOTTERS: dict[str, Callable[[ExperimentResult, Path], Path]] = {
    "omnidirectional": plot_omnidirectional,
    "linear_speed": plot_linear_speed,
    "angular_speed": plot_angular_speed,
    "foot_trajectories": plot_foot_trajectories,
    "disturbance": plot_disturbance,
    "drop": plot_drop,
    "terrains": plot_terrains,
    "energy": plot_energy,
    "rope": plot_rope,
}
